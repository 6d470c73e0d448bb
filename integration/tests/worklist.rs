//! The modality worklist SCU (`aorta_dicom::worklist`) against Orthanc 1.10's Modality
//! Worklists plugin (Debian), in a network namespace the test makes: the worklist files are
//! written by pydicom (`integration/dicom/worklist.py`), not by us; the plugin's matching on
//! Modality, Scheduled Station AE Title and the start date (single, range) inside the Scheduled
//! Procedure Step Sequence gives exactly the scheduled steps asked for, every field intact (a
//! Greek name: UTF-8 throughout); a wrong called AE and an unknown calling AE are refused, named.
#![allow(clippy::unwrap_used)]

use std::time::{Duration, Instant};

use aorta_dicom::store::Pacs;
use aorta_dicom::worklist::{WorklistError, WorklistItem, WorklistQuery, query};
use serde_json::{Value, json};

mod common;
use common::pacs::*;

fn item(v: &Value) -> WorklistItem {
    let f = |k: &str| v[k].as_str().unwrap().to_owned();
    WorklistItem {
        patient_name: f("patient_name"),
        patient_id: f("patient_id"),
        issuer_of_patient_id: f("issuer_of_patient_id"),
        birth_date: f("birth_date"),
        sex: f("sex"),
        accession_number: f("accession_number"),
        requested_procedure_id: f("requested_procedure_id"),
        requested_procedure_description: f("requested_procedure_description"),
        study_instance_uid: f("study_instance_uid"),
        scheduled_station_ae_title: f("scheduled_station_ae_title"),
        scheduled_start_date: f("scheduled_start_date"),
        scheduled_start_time: f("scheduled_start_time"),
        modality: f("modality"),
        scheduled_procedure_step_id: f("scheduled_procedure_step_id"),
        scheduled_procedure_step_description: f("scheduled_procedure_step_description"),
    }
}

fn step(n: u32, name: &str, modality: &str, date: &str, station: &str, study: &str) -> Value {
    json!({
        "patient_name": name, "patient_id": format!("P-{n:04}"), "issuer_of_patient_id": if n == 1 { "HOSP-A" } else { "" },
        "birth_date": if n == 1 { "19510317" } else { "" }, "sex": "M", "accession_number": format!("ACC-{n}"),
        "requested_procedure_id": format!("RP-{n}"), "requested_procedure_description": format!("procedure {n}"),
        "study_instance_uid": study, "scheduled_station_ae_title": station, "scheduled_start_date": date,
        "scheduled_start_time": "093000", "modality": modality, "scheduled_procedure_step_id": format!("SPS-{n}"),
        "scheduled_procedure_step_description": format!("step {n}"),
    })
}

#[test]
fn orthancs_worklist_answers_exactly_the_scheduled_steps_asked_for() {
    assert!(rustix::process::geteuid().is_root(), "this test makes a network namespace (CI runs as root)");
    Netns::new().run(|ns| {
        let dir = tempfile::tempdir().unwrap();
        let worklists = dir.path().join("worklists");
        std::fs::create_dir_all(&worklists).unwrap();
        let now = aorta_runtime::now_ns();
        let (today, _) = aorta_dicom::date_time_utc(now);
        let (tomorrow, _) = aorta_dicom::date_time_utc(now + 86_400_000_000_000);
        let steps = [
            step(1, "Müller^Jürgen", "US", &today, "AORTA_ROBOT1", "2.25.314159265358979323846264338327950288"),
            step(2, "Παπαδόπουλος^Γιώργος", "US", &tomorrow, "AORTA_ROBOT1", ""),
            step(3, "Patient3^Test", "CT", &today, "CT_SCANNER", ""),
        ];
        let o = std::process::Command::new(python())
            .arg(common::repo().join("integration/dicom/worklist.py"))
            .arg(&worklists)
            .arg(Value::from(steps.to_vec()).to_string())
            .output()
            .unwrap();
        assert!(o.status.success(), "worklist.py: {}", String::from_utf8_lossy(&o.stderr));
        let config = json!({
            "Plugins": ["/usr/share/orthanc/plugins/libModalityWorklists.so"],
            "Worklists": { "Enable": true, "Database": worklists },
            "DicomModalities": { "aorta": ["AORTA", "127.0.0.1", 104] },
            "DefaultEncoding": "Utf8",
        });
        let orthanc = orthanc(ns, &dir.path().join("orthanc"), &config);
        let pacs = |calling: &str, called: &str| Pacs {
            address: format!("127.0.0.1:{DICOM_PORT}"),
            called_ae_title: called.into(),
            calling_ae_title: calling.into(),
            timeout: Duration::from_secs(5),
            tls: None,
        };
        let [a, b, c] = steps.map(|s| item(&s));
        let ask = |q: WorklistQuery| {
            let mut items = query(&pacs("AORTA", "ORTHANC"), &q)
                .unwrap_or_else(|e| panic!("{q:?}: {e}\nOrthanc's log:\n{}", orthanc.log_text()));
            items.sort_by(|x, y| x.accession_number.cmp(&y.accession_number));
            items
        };
        let us = |date: &str| WorklistQuery { modality: "US".into(), scheduled_date: date.into(), ..WorklistQuery::default() };
        let t0 = Instant::now();
        assert_eq!(ask(WorklistQuery::default()), [a.clone(), b.clone(), c.clone()]);
        let first_ms = t0.elapsed().as_secs_f64() * 1e3;
        assert_eq!(ask(us(&today)), std::slice::from_ref(&a), "every field of the one matching step");
        assert_eq!(ask(us(&format!("{today}-{tomorrow}"))), [a.clone(), b.clone()]);
        assert_eq!(ask(us(&tomorrow)), std::slice::from_ref(&b));
        assert_eq!(ask(WorklistQuery { scheduled_date: today.clone(), ..WorklistQuery::default() }), [a, c.clone()]);
        assert_eq!(ask(WorklistQuery { station_ae_title: "CT_SCANNER".into(), ..WorklistQuery::default() }), [c]);
        assert_eq!(ask(us("19990101-19991231")), []);
        let e = query(&pacs("AORTA", "NOT_ORTHANC"), &WorklistQuery::default()).unwrap_err();
        assert!(
            matches!(&e, WorklistError::Association { ae, message, .. } if ae == "NOT_ORTHANC" && message.contains("rejected")),
            "{e}"
        );
        let e = query(&pacs("STRANGER", "ORTHANC"), &WorklistQuery::default()).unwrap_err();
        assert!(matches!(&e, WorklistError::Response(m) if m.contains("aborted")), "{e}");
        println!("Orthanc worklist: first query {first_ms:.0} ms");
    });
}
