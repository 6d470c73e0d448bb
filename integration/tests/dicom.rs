//! An exam's DICOM objects checked by tools this project did not write: `aorta simulate-exam` on
//! the example patient, `aorta dicom export`, then dicom3tools' IOD validator `dciodvfy` on every
//! object (no error allowed) and pydicom reading every tag the export writes back
//! (`integration/dicom/read.py`); and `aorta dicom send` (C-STORE) to a real PACS, Debian's
//! Orthanc, in a network namespace the test makes (loopback only), checked through Orthanc's
//! REST API — also over TLS (certificates by openssl) — and `aorta bench dicom` against it.
//! `integration/run-tests` installs Debian's `dicom3tools` and `orthanc` and a venv with
//! the pinned pydicom (`integration/dicom/requirements.txt`) under
//! `${AORTA_PY_CACHE:-$HOME/.cache/aorta}/dicom-venv`.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;
use std::time::Instant;

use serde_json::Value;

mod common;
use common::pacs::*;
use common::*;

/// 2026-12-22T12:48:46.5Z.
const STARTED_NS: &str = "1797943726500000000";

fn export(report: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    Command::new(AORTA)
        .args(["dicom", "export", "--report"])
        .arg(report)
        .arg("--out")
        .arg(out)
        .args(["--started-ns", STARTED_NS])
        .args(extra)
        .output()
        .expect("aorta dicom export")
}

/// The content item of `items` whose concept name starts with `concept` and, for NUMs, whose
/// method modifier is `method`.
fn find<'a>(items: &'a [Value], concept: &str, method: Option<&str>) -> &'a Value {
    items
        .iter()
        .find(|i| {
            i["concept"].as_str().unwrap().starts_with(concept)
                && method.is_none_or(|m| {
                    i["children"]
                        .as_array()
                        .into_iter()
                        .flatten()
                        .any(|c| c["value"].as_str().is_some_and(|v| v.starts_with(m)))
                })
        })
        .unwrap_or_else(|| panic!("no {concept} {method:?} in {items:?}"))
}

/// One simulated exam of the example patient, shared by the tests: its folder and report.
struct Exam {
    dir: tempfile::TempDir,
    report_path: PathBuf,
    report: Value,
    cine_frames: usize,
}

fn exam() -> &'static Exam {
    static EXAM: OnceLock<Exam> = OnceLock::new();
    EXAM.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let report_path = dir.path().join("exam.json");
        let sim = Command::new(AORTA)
            .args(["simulate-exam", "--seed", "1", "--patient"])
            .arg(repo().join("services/sim/examples/P017.json"))
            .arg("--out")
            .arg(&report_path)
            .output()
            .expect("aorta simulate-exam");
        assert!(sim.status.success(), "{}", String::from_utf8_lossy(&sim.stderr));
        let report: Value = serde_json::from_slice(&std::fs::read(&report_path).unwrap()).unwrap();
        let cine_frames = std::fs::read_dir(dir.path().join("exam.cine"))
            .unwrap()
            .filter(|e| e.as_ref().unwrap().path().extension().is_some_and(|x| x == "png"))
            .count();
        Exam { dir, report_path, report, cine_frames }
    })
}

#[test]
fn an_exams_dicom_objects_pass_dciodvfy_and_read_back_with_pydicom() {
    let python = python();
    let Exam { dir, report_path, report, cine_frames } = exam();
    let (report_path, cine_frames) = (report_path.as_path(), *cine_frames);
    assert!(cine_frames >= 8, "{cine_frames} measuring frames");

    let out = dir.path().join("dicom");
    let exported = export(report_path, &out, &["--institution", "Test clinic"]);
    assert!(exported.status.success(), "{}", String::from_utf8_lossy(&exported.stderr));
    let files: Vec<PathBuf> = ["best-frame.dcm", "cine.dcm", "report-sr.dcm"].iter().map(|f| out.join(f)).collect();

    // 1. dciodvfy: no error in any object.
    for f in &files {
        let (errors, warnings) = dciodvfy(f);
        assert!(errors.is_empty(), "{}: {errors:#?}", f.display());
        println!(
            "dciodvfy {}: 0 errors, {} warnings {warnings:?}",
            f.file_name().unwrap().to_string_lossy(),
            warnings.len()
        );
    }

    // 2. pydicom reads every tag back.
    let read = Command::new(&python).arg(repo().join("integration/dicom/read.py")).args(&files).output().unwrap();
    assert!(read.status.success(), "read.py: {}", String::from_utf8_lossy(&read.stderr));
    let objects: Value = serde_json::from_slice(&read.stdout).unwrap();
    let [best, cine, sr] = [0, 1, 2].map(|i| objects[files[i].to_str().unwrap()].clone());
    for o in [&best, &cine, &sr] {
        assert_eq!(o["study"], best["study"], "one study");
        assert_eq!(o["patient_id"], "P017");
        assert_eq!(o["patient_name"], "P017^", "the pseudonym as the family name");
        assert_eq!(o["study_date"], "20261222");
        assert_eq!(o["charset"], "ISO_IR 192");
        assert_eq!(o["transfer_syntax"], "1.2.840.10008.1.2.1");
    }
    assert_eq!(best["sop_class"], "1.2.840.10008.5.1.4.1.1.6.1");
    assert_eq!((best["photometric"].as_str(), best["samples"].as_u64()), (Some("RGB"), Some(3)));
    assert_eq!((best["rows"].as_u64(), best["columns"].as_u64()), (Some(512), Some(512)));
    assert_eq!(best["burned_in"], "YES");
    assert_eq!(best["image_type"][0], "DERIVED");
    let mm_per_px = report["best_frame_mm_per_px"].as_f64().unwrap();
    assert!((best["delta_x_cm"].as_f64().unwrap() - mm_per_px / 10.0).abs() < 1e-12, "{best}");
    assert_eq!(cine["sop_class"], "1.2.840.10008.5.1.4.1.1.3.1");
    assert_eq!(cine["frames"].as_u64(), Some(cine_frames as u64));
    assert_eq!(cine["pixel_bytes"].as_u64(), Some(512 * 512 * cine_frames as u64));
    assert_eq!(cine["photometric"], "MONOCHROME2");
    let index: Value = serde_json::from_slice(&std::fs::read(dir.path().join("exam.cine/cine.json")).unwrap()).unwrap();
    assert_eq!(cine["frame_time_ms"], index["frame_time_ms"], "the simulation's frame interval (33 ms)");
    assert_ne!(best["series"], cine["series"]);

    assert_eq!(sr["sop_class"], "1.2.840.10008.5.1.4.1.1.88.22");
    assert_eq!(sr["completion"], "COMPLETE");
    assert_eq!(sr["title"], "125100|DCM|Vascular Ultrasound Procedure Report");
    let content = sr["content"].as_array().unwrap();
    for (method, key) in [("MEC|99AORTA", "mec_diameter_mm"), ("ELLMIN|99AORTA", "minor_diameter_mm")] {
        let num = find(content, "81827009|SCT|Diameter", Some(method));
        let want = report[key].as_f64().unwrap();
        assert!((num["value"].as_f64().unwrap() - want).abs() < 1e-5, "{key}: {num} vs {want}");
        assert_eq!(num["units"], "mm|UCUM|mm");
        let children = num["children"].as_array().unwrap();
        assert_eq!(find(children, "363698007|SCT", None)["value"], "7832008|SCT|Abdominal aorta");
        let images: Vec<&Value> = children.iter().filter(|c| c["type"] == "IMAGE").map(|c| &c["value"]).collect();
        assert_eq!(images, [&best["sop_instance"], &cine["sop_instance"]], "measured on the best frame and the cine");
    }
    assert_eq!(report["classification"], "normal");
    assert_eq!(find(content, "121071|DCM|Finding", None)["value"], "17621005|SCT|Normal");
    assert_eq!(find(content, "121075|DCM", None)["value"], report["recommendation"]);
    assert_eq!(find(content, "121005|DCM", None)["value"], "121007|DCM|Device");
    assert_eq!(sr["evidence"], serde_json::json!([best["sop_instance"], cine["sop_instance"]]));
    println!(
        "exported and read back: best frame {} B RGB, cine {cine_frames} frames, SR MEC {:.2} / minor {:.2} mm",
        best["pixel_bytes"],
        report["mec_diameter_mm"].as_f64().unwrap(),
        report["minor_diameter_mm"].as_f64().unwrap()
    );

    // 3. Exporting again gives the same UIDs (a PACS keeps one copy); another root, others.
    let again = dir.path().join("again");
    assert!(export(report_path, &again, &[]).status.success());
    let other = dir.path().join("other-root");
    assert!(export(report_path, &other, &["--uid-root", "1.2.826.0.1.3680043.10.1234"]).status.success());
    let uids = |d: &Path| {
        let out = Command::new(&python)
            .arg(repo().join("integration/dicom/read.py"))
            .arg(d.join("report-sr.dcm"))
            .output()
            .unwrap();
        let v: Value = serde_json::from_slice(&out.stdout).unwrap();
        v.as_object().unwrap().values().next().unwrap()["sop_instance"].clone()
    };
    assert_eq!(uids(&again), sr["sop_instance"]);
    let other_uid = uids(&other);
    assert!(other_uid.as_str().unwrap().starts_with("1.2.826.0.1.3680043.10.1234.3."), "{other_uid}");

    // 4. Bad input: named, nothing written.
    let refused = |report: &Path, extra: &[&str], want: &str| {
        let out_dir = dir.path().join("refused");
        let o = export(report, &out_dir, extra);
        let why = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && why.contains(want), "{want}: {why}");
        assert!(!out_dir.join("report-sr.dcm").exists());
    };
    refused(report_path, &["--uid-root", "1.02"], "may not start with 0");
    let mut bad = (*report).clone();
    bad["mec_diameter_mm"] = serde_json::json!(-3.0);
    let bad_path = dir.path().join("bad.json");
    std::fs::write(&bad_path, bad.to_string()).unwrap();
    refused(&bad_path, &[], "findings.mec_diameter_mm");
    bad["mec_diameter_mm"] = report["mec_diameter_mm"].clone();
    bad["classification"] = serde_json::json!("Normal");
    std::fs::write(&bad_path, bad.to_string()).unwrap();
    refused(&bad_path, &[], "findings.classification");
    bad["minor_diameter_mm"] = Value::Null;
    std::fs::write(&bad_path, bad.to_string()).unwrap();
    refused(&bad_path, &[], "measured nothing");
}

fn send(ns: &Netns, dir: &Path) -> std::process::Output {
    ns.command(AORTA)
        .args([
            "dicom",
            "send",
            "--to",
            &format!("127.0.0.1:{DICOM_PORT}"),
            "--called-ae",
            "ORTHANC",
            "--timeout-s",
            "5",
        ])
        .arg(dir)
        .output()
        .unwrap()
}

#[test]
fn an_exams_objects_are_stored_in_orthanc_once_and_a_refusing_pacs_is_named() {
    assert!(rustix::process::geteuid().is_root(), "this test makes a network namespace (CI runs as root)");
    let exam = exam();
    let objects = exam.dir.path().join("pacs-objects");
    let o = export(&exam.report_path, &objects, &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let ours: Vec<String> =
        String::from_utf8_lossy(&o.stdout).lines().map(|l| l.split_whitespace().nth(2).unwrap().to_owned()).collect();
    let ns = Netns::new();
    let pacs_dir = exam.dir.path().join("orthanc");

    // Down: the send fails naming the PACS, nothing claims to be stored.
    let down = send(&ns, &objects);
    let why = String::from_utf8_lossy(&down.stderr);
    assert!(!down.status.success() && why.contains("association with ORTHANC@127.0.0.1:4242"), "{why}");

    // Up: all three stored, their tags as we wrote them; sent again, still one copy each.
    let mut pacs = orthanc(&ns, &pacs_dir, &serde_json::json!({}));
    let t0 = Instant::now();
    let sent = send(&ns, &objects);
    let send_s = t0.elapsed().as_secs_f64();
    let lines = String::from_utf8_lossy(&sent.stdout).into_owned();
    assert!(sent.status.success(), "{lines}{}\n{}", String::from_utf8_lossy(&sent.stderr), pacs.log_text());
    assert_eq!(lines.matches("  stored (status 0x0000, success)").count(), 3, "{lines}");
    let instances = rest(&ns, "/instances").unwrap();
    assert_eq!(instances.as_array().map(Vec::len), Some(3), "{instances}");
    let mut stored_uids = Vec::new();
    for id in instances.as_array().unwrap() {
        let tags = rest(&ns, &format!("/instances/{}/simplified-tags", id.as_str().unwrap())).unwrap();
        assert_eq!(tags["PatientID"], "P017");
        assert_eq!(tags["StudyDate"], "20261222");
        stored_uids.push(tags["SOPInstanceUID"].as_str().unwrap().to_owned());
    }
    stored_uids.sort();
    let mut want = ours.clone();
    want.sort();
    assert_eq!(stored_uids, want);
    let studies = rest(&ns, "/studies").unwrap();
    assert_eq!(studies.as_array().map(Vec::len), Some(1), "one study: {studies}");
    assert!(send(&ns, &objects).status.success());
    assert_eq!(rest(&ns, "/instances").unwrap().as_array().map(Vec::len), Some(3), "sent twice, stored once");
    println!("C-STORE of 3 objects to Orthanc (loopback, one association): {send_s:.2} s including process start");
    drop(pacs);

    // A PACS that does not take our AE title: the send fails naming the object, nothing stored.
    let refusing_dir = exam.dir.path().join("orthanc-refusing");
    pacs = orthanc(&ns, &refusing_dir, &serde_json::json!({ "DicomAlwaysAllowStore": false, "DicomModalities": {} }));
    let refused = send(&ns, &objects);
    let why = String::from_utf8_lossy(&refused.stderr).into_owned();
    assert!(!refused.status.success(), "{}", String::from_utf8_lossy(&refused.stdout));
    // Orthanc aborts the association at the first C-STORE (while a large object may still be on
    // its way: then the socket is reset under the writer).
    assert!(why.contains(&ours[0]) && (why.contains("aborted the association") || why.contains("reset")), "{why}");
    assert_eq!(rest(&ns, "/instances").unwrap().as_array().map(Vec::len), Some(0));
    assert!(pacs.log_text().contains("AET AORTA"), "Orthanc's log names the refused AE:\n{}", pacs.log_text());
    println!("a PACS that refuses our AE title: {}", why.trim());
    drop(pacs);

    // The benchmark: export + C-STORE of one exam (512² frame, 30-frame cine) on loopback.
    let bench_dir = exam.dir.path().join("orthanc-bench");
    pacs = orthanc(&ns, &bench_dir, &serde_json::json!({}));
    let o = ns
        .command(AORTA)
        .args(["bench", "dicom", "--to", &format!("127.0.0.1:{DICOM_PORT}"), "--runs", "3"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}\n{}", String::from_utf8_lossy(&o.stderr), pacs.log_text());
    let bench: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(bench["frames"], 30);
    assert_eq!(rest(&ns, "/instances").unwrap().as_array().map(Vec::len), Some(9), "3 exams × 3 objects");
    println!("aorta bench dicom: {bench}");
    drop(pacs);

    // TLS (PS3.15 B.1) with certificates made by openssl: the PACS's (its IP in the SAN) and
    // ours, both from a test CA; Orthanc requires ours.
    let tls = exam.dir.path().join("tls");
    test_certificates(&tls);
    let tls_dir = exam.dir.path().join("orthanc-tls");
    let path = |n: &str| tls.join(n).display().to_string();
    pacs = orthanc(
        &ns,
        &tls_dir,
        &serde_json::json!({
            "DicomTlsEnabled": true,
            "DicomTlsCertificate": path("pacs.pem"),
            "DicomTlsPrivateKey": path("pacs.key"),
            "DicomTlsTrustedCertificates": path("ca.pem"),
            "DicomTlsRemoteCertificateRequired": true,
        }),
    );
    let send_tls = |extra: &[&str]| {
        let mut c = ns.command(AORTA);
        c.args(["dicom", "send", "--to", &format!("127.0.0.1:{DICOM_PORT}"), "--timeout-s", "5"]).args(extra);
        c.arg(&objects).output().unwrap()
    };
    let plain = send_tls(&[]);
    assert!(!plain.status.success(), "plain TCP to a TLS port must fail");
    let other_ca = exam.dir.path().join("tls-other");
    test_certificates(&other_ca);
    let wrong = send_tls(&["--tls-ca", &other_ca.join("ca.pem").display().to_string()]);
    let why = String::from_utf8_lossy(&wrong.stderr).into_owned();
    assert!(!wrong.status.success() && why.to_lowercase().contains("certificate"), "a PACS our CA did not sign: {why}");
    let ok =
        send_tls(&["--tls-ca", &path("ca.pem"), "--tls-cert", &path("aorta.pem"), "--tls-key", &path("aorta.key")]);
    let lines = String::from_utf8_lossy(&ok.stdout).into_owned();
    assert!(ok.status.success(), "{lines}{}\n{}", String::from_utf8_lossy(&ok.stderr), pacs.log_text());
    assert_eq!(lines.matches("  stored (status 0x0000, success)").count(), 3, "{lines}");
    assert_eq!(rest(&ns, "/instances").unwrap().as_array().map(Vec::len), Some(3));
    println!("over TLS: {} objects stored; a wrong CA: {}", 3, why.trim());
}

/// A CA and two certificates it signs (ECDSA P-256, by openssl): `pacs` for 127.0.0.1 and our
/// `aorta`, as PEM files in `dir`.
fn test_certificates(dir: &Path) {
    std::fs::create_dir_all(dir).unwrap();
    let openssl = |args: &[&str]| {
        let o = Command::new("openssl").args(args).current_dir(dir).output().expect("openssl");
        assert!(o.status.success(), "openssl {args:?}: {}", String::from_utf8_lossy(&o.stderr));
    };
    let ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"];
    let mut ca = vec!["req", "-x509"];
    ca.extend(ec);
    ca.extend(["-keyout", "ca.key", "-out", "ca.pem", "-days", "7", "-subj", "/CN=aorta test CA"]);
    ca.extend(["-addext", "basicConstraints=critical,CA:TRUE", "-addext", "keyUsage=critical,keyCertSign,cRLSign"]);
    openssl(&ca);
    for (name, san) in [("pacs", "IP:127.0.0.1"), ("aorta", "DNS:aorta")] {
        let (key, csr, pem, ext) =
            (format!("{name}.key"), format!("{name}.csr"), format!("{name}.pem"), format!("{name}.ext"));
        let mut req = vec!["req"];
        req.extend(ec);
        req.extend(["-keyout", &key, "-out", &csr, "-subj"]);
        let subject = format!("/CN={name}");
        req.push(&subject);
        openssl(&req);
        let extensions = format!(
            "subjectAltName={san}\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n"
        );
        std::fs::write(dir.join(&ext), extensions).unwrap();
        openssl(&[
            "x509",
            "-req",
            "-in",
            &csr,
            "-CA",
            "ca.pem",
            "-CAkey",
            "ca.key",
            "-CAcreateserial",
            "-out",
            &pem,
            "-days",
            "7",
            "-extfile",
            &ext,
        ]);
    }
}
