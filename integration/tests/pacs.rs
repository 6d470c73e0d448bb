//! A live exam reaches a real PACS (Debian's Orthanc with its Modality Worklists plugin), the
//! way a clinic runs it, in a network namespace the test makes (loopback only): `aorta up` with
//! the gateway's `[service.pacs]` on.
//!
//! * The worklist (files written by pydicom, `integration/dicom/worklist.py`, served by Orthanc)
//!   lists the scheduled screening; the exam is started for it through the API, so its patient
//!   ID, name and accession number go into every object and the printed report.
//! * The PACS is down for the whole exam and the gateway is killed (and restarted by `aorta up`)
//!   while the objects wait: nothing is lost, the dashboard shows them pending with the reason.
//! * The PACS comes back, full (`MaximumStorageSize`): it stores the small objects and refuses
//!   the cine, and the report shows the refusal's status and meaning; with room again, an
//!   operator's retry sends the cine. Orthanc then holds each object exactly once, with the
//!   tags we wrote.
//! * The printable report (`report.pdf`) is read by poppler (`pdfinfo`, `pdftotext`,
//!   `pdftoppm`); the live objects pass dciodvfy; the audit log has every export, send,
//!   failure, refusal and retry.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use serde_json::{Value, json};

mod common;
use common::pacs::*;
use common::web::{Dashboard, assert_measured};
use common::*;

const CELL: &str = "pacs";

fn poll<T>(timeout: Duration, what: &str, mut f: impl FnMut() -> Option<T>, why: impl Fn() -> String) -> T {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(Instant::now() < deadline, "{what} not within {timeout:?}\n{}", why());
        std::thread::sleep(Duration::from_millis(250));
    }
}

fn objects(report: &Value) -> Vec<Value> {
    report["pacs"]["objects"].as_array().cloned().unwrap_or_default()
}

fn states(report: &Value) -> Vec<(String, String)> {
    objects(report)
        .iter()
        .map(|o| (o["object"].as_str().unwrap().to_owned(), o["state"].as_str().unwrap().to_owned()))
        .collect()
}

fn instances(ns: &Netns, uids: bool) -> Vec<String> {
    let ids = rest(ns, "/instances").unwrap();
    let ids: Vec<String> = ids.as_array().unwrap().iter().map(|i| i.as_str().unwrap().to_owned()).collect();
    if !uids {
        return ids;
    }
    ids.iter()
        .map(|id| {
            rest(ns, &format!("/instances/{id}/simplified-tags")).unwrap()["SOPInstanceUID"]
                .as_str()
                .unwrap()
                .to_owned()
        })
        .collect()
}

/// A poppler tool's standard output for `file` (`pdftotext` writes to `-`: stdout).
fn poppler(tool: &str, args: &[&str], file: &Path) -> String {
    let o = Command::new(tool)
        .args(args)
        .arg(file)
        .args(if tool == "pdftotext" { &["-"][..] } else { &[] })
        .output()
        .unwrap_or_else(|e| panic!("{tool} (Debian poppler-utils; integration/run-tests installs it): {e}"));
    assert!(o.status.success(), "{tool}: {}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

#[test]
fn a_live_exam_from_the_worklist_reaches_the_pacs_once_through_an_outage_a_restart_and_a_refusal() {
    assert!(rustix::process::geteuid().is_root(), "this test makes a network namespace (CI runs as root)");
    // The namespace's owner keeps it; the work runs on a thread inside it.
    Netns::new().run(live_exam_to_the_pacs);
}

fn live_exam_to_the_pacs(ns: &Netns) {
    let _turn = exam_turn();
    let dir = tempfile::tempdir().unwrap();
    let pacs_dir = dir.path().join("orthanc");
    let with_worklist = scheduled_worklist(&dir.path().join("worklist"));
    let mut pacs = Some(orthanc(ns, &pacs_dir, &with_worklist));

    let (port, http_port) = (free_port(), free_port());
    let extra = gateway_pacs_settings(&["first_retry_s=1.0", "max_retry_s=3.0"]);
    let extra: Vec<&str> = extra.iter().map(String::as_str).collect();
    let up = aorta_up(dir.path(), port, http_port, CELL, &extra);
    let password = up_operator_password(&up);
    let mut web = Dashboard::login("127.0.0.1", http_port, "operator", &password);
    let up_log = || up.0.log_text();

    // The worklist: the ultrasound screening only (Modality US), with every identifier.
    let (status, wl) = web.api("GET", "/api/worklist", None);
    assert_eq!(status, 200, "{wl}");
    let listed = wl["items"].as_array().unwrap();
    assert_eq!(listed.len(), 1, "only the US item: {wl}");
    assert_eq!(listed[0]["patient_id"], "MRN-4711");
    assert_eq!(listed[0]["patient_name"], "DOE^JANE");
    assert_eq!(listed[0]["accession_number"], "ACC-0001");
    let (status, refused) =
        web.api("POST", "/api/exams", Some(&json!({ "patient_pseudonym": "PACS-1", "accession_number": "ACC-9999" })));
    assert_eq!(status, 400, "an accession number not on the worklist: {refused}");

    // The PACS goes down; the exam runs for the worklist's patient.
    drop(pacs.take());
    let body = json!({ "patient_pseudonym": "PACS-1", "accession_number": "ACC-0001" });
    let id = poll(
        Duration::from_secs(30),
        "the exam to start",
        || {
            let (status, reply) = web.api("POST", "/api/exams", Some(&body));
            (status == 202).then(|| reply["exam_id"].as_str().unwrap().to_owned())
        },
        up_log,
    );
    let report = web.wait_report(&id, Duration::from_secs(240), &up_log);
    assert_measured(&report, &up_log());
    assert_eq!(report["patient"]["patient_id"], "MRN-4711", "{report}");
    let pending = poll(
        Duration::from_secs(30),
        "three objects pending after a failed send",
        || {
            let (_, r) = web.api("GET", &format!("/api/exams/{id}"), None);
            let o = objects(&r);
            (o.len() == 3 && o.iter().all(|o| o["state"] == "pending" && o["attempts"].as_u64() >= Some(1)))
                .then_some(r)
        },
        up_log,
    );
    let reason = objects(&pending)[0]["detail"].as_str().unwrap_or_default().to_owned();
    assert!(reason.contains("association with ORTHANC@127.0.0.1:4242"), "the reason names the PACS: {reason}");
    let names: Vec<String> = states(&pending).into_iter().map(|(n, _)| n).collect();
    assert_eq!(names, ["best-frame.dcm", "cine.dcm", "report-sr.dcm"]);
    let (_, summary) = web.api("GET", "/api/pacs", None);
    assert_eq!(summary["pending"], 3, "{summary}");
    let sent_uids: Vec<String> =
        objects(&pending).iter().map(|o| o["sop_instance_uid"].as_str().unwrap().to_owned()).collect();

    // The gateway dies with the objects unsent; `aorta up` restarts it; they are still there.
    let gateway = up_pid(&up, "gateway");
    rustix::process::kill_process(rustix::process::Pid::from_raw(gateway).unwrap(), rustix::process::Signal::KILL)
        .unwrap();
    web = poll(
        Duration::from_secs(60),
        "the restarted gateway",
        || {
            std::thread::sleep(Duration::from_millis(500));
            let ok = std::net::TcpStream::connect(("127.0.0.1", http_port)).is_ok();
            ok.then(|| Dashboard::login("127.0.0.1", http_port, "operator", &password))
                .filter(|w| w.api("GET", &format!("/api/exams/{id}"), None).0 == 200)
        },
        up_log,
    );
    assert!(up_log().contains("restart"), "aorta up restarted the gateway:\n{}", up_log());

    // Back, but full: the PACS stores the best frame and the SR and refuses the cine.
    let full = json!({ "MaximumStorageSize": 1, "MaximumPatientCount": 0 });
    let mut merged = with_worklist.clone();
    merged.as_object_mut().unwrap().extend(full.as_object().unwrap().clone());
    pacs = Some(orthanc(ns, &pacs_dir, &merged));
    let answered = poll(
        Duration::from_secs(60),
        "the PACS's answers",
        || {
            let (_, r) = web.api("GET", &format!("/api/exams/{id}"), None);
            objects(&r).iter().all(|o| o["state"] != "pending").then_some(r)
        },
        || format!("{}\n{}", up_log(), pacs.as_ref().unwrap().log_text()),
    );
    let got = states(&answered);
    assert_eq!(
        got,
        [("best-frame.dcm", "stored"), ("cine.dcm", "rejected"), ("report-sr.dcm", "stored")]
            .map(|(a, b)| (a.to_owned(), b.to_owned())),
        "{answered}"
    );
    let cine = &objects(&answered)[1];
    let why = cine["detail"].as_str().unwrap();
    assert!(cine["status"].as_u64().is_some_and(|s| s != 0) && why.contains("0x"), "the refusal's status: {cine}");
    println!("a full PACS refused the cine: {why}");
    assert_eq!(instances(ns, false).len(), 2);
    drop(pacs.take());

    // Room again; an operator sends the refused cine again.
    pacs = Some(orthanc(ns, &pacs_dir, &with_worklist));
    let (status, retry) = web.api("POST", &format!("/api/exams/{id}/pacs/retry"), None);
    assert_eq!(status, 202, "{retry}");
    assert_eq!(retry["requeued"], 1);
    poll(
        Duration::from_secs(30),
        "all three stored",
        || {
            let (_, r) = web.api("GET", &format!("/api/exams/{id}"), None);
            objects(&r).iter().all(|o| o["state"] == "stored").then_some(())
        },
        up_log,
    );
    // Exactly once, with our UIDs and the worklist's identifiers.
    std::thread::sleep(Duration::from_secs(3));
    let mut stored = instances(ns, true);
    stored.sort();
    let mut want = sent_uids.clone();
    want.sort();
    assert_eq!(stored, want, "each object once");
    for i in rest(ns, "/instances").unwrap().as_array().unwrap() {
        let tags = rest(ns, &format!("/instances/{}/simplified-tags", i.as_str().unwrap())).unwrap();
        assert_eq!(tags["PatientID"], "MRN-4711", "{tags}");
        assert_eq!(tags["PatientName"], "DOE^JANE");
        assert_eq!(tags["AccessionNumber"], "ACC-0001");
        assert_eq!(tags["InstitutionName"], "aorta test clinic");
    }

    // The same objects, exported from the running system, pass dciodvfy.
    let export_dir = dir.path().join("export");
    let o = Command::new(AORTA)
        .args(["dicom", "export", "--exam", &id, "--out"])
        .arg(&export_dir)
        .arg("--outbox")
        .arg(dir.path().join(".aorta/dicom-outbox.sqlite"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for name in &names {
        let (errors, _) = dciodvfy(&export_dir.join(name));
        assert!(errors.is_empty(), "{name}: {errors:?}");
    }

    // The printable report.
    let (status, pdf) = web.get_bytes(&format!("/api/exams/{id}/report.pdf"));
    assert_eq!(status, 200, "{}", String::from_utf8_lossy(&pdf));
    let pdf_path = dir.path().join("report.pdf");
    std::fs::write(&pdf_path, &pdf).unwrap();
    let info = poppler("pdfinfo", &[], &pdf_path);
    assert!(info.lines().any(|l| l.starts_with("Pages:") && l.trim_end().ends_with(" 1")), "{info}");
    assert!(info.contains("595.28 x 841.89"), "A4: {info}");
    let text = poppler("pdftotext", &["-layout"], &pdf_path).replace("\n", " ");
    let mec = format!("{:.1} mm", report["mec_diameter_mm"].as_f64().unwrap());
    let minor = format!("{:.1} mm", report["minor_diameter_mm"].as_f64().unwrap());
    for want in ["MRN-4711", "ACC-0001", id.as_str(), mec.as_str(), minor.as_str(), "ESVS", "aorta test clinic"] {
        assert!(text.contains(want), "{want:?} not in the PDF's text:\n{text}");
    }
    let png = dir.path().join("report-page");
    let o =
        Command::new("pdftoppm").args(["-r", "60", "-png", "-singlefile"]).arg(&pdf_path).arg(&png).output().unwrap();
    assert!(o.status.success() && png.with_extension("png").is_file(), "pdftoppm rendered the page");
    if let Some(keep) = std::env::var_os("PACS_TEST_KEEP_PNG") {
        std::fs::copy(png.with_extension("png"), keep).unwrap();
    }

    // The audit log: the export, the failures while the PACS was down, the refusal, the
    // operator's retry and the sends.
    let (_, audit) = web.api("GET", "/api/audit", None);
    let rows = audit["audit"].as_array().unwrap();
    let has = |action: &str, outcome: &str| {
        rows.iter().any(|r| r["action"] == action && r["outcome"].as_str().unwrap_or_default().contains(outcome))
    };
    assert!(has("dicom.export", "3 object(s) queued"), "{audit}");
    assert!(has("pacs.failure", "association with ORTHANC"), "{audit}");
    assert!(has("pacs.send", "rejected"), "{audit}");
    assert!(has("pacs.send", "stored"), "{audit}");
    assert!(has("pacs.retry", "1 object(s) queued again"), "{audit}");
    assert!(has("worklist.query", "1 item(s)"), "{audit}");
    assert!(rows.iter().any(|r| r["action"] == "dicom.export" && r["user"] == "operator"), "who started it: {audit}");
    assert!(has("report.print", "ok"), "{audit}");
    drop(up);
    drop(pacs);
}
