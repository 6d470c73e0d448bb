//! `aorta sim …` end to end: the commands, the exact patient schema, clear errors.

use std::process::Command;

const AORTA: &str = env!("CARGO_BIN_EXE_aorta-it");

/// The documented example patient P017 (`services/sim/examples/P017.json`), verbatim.
const EXAMPLE: &str = aorta_sim::EXAMPLE_PATIENT;

fn run(args: &[&str]) -> std::process::Output {
    Command::new(AORTA).args(args).output().expect("run aorta")
}

/// `aorta sim frame` on `patient` with the reference probe pose, plus `extra` arguments.
fn frame(patient: &std::path::Path, out: &std::path::Path, extra: &[&str]) -> std::process::Output {
    let mut args =
        vec!["sim", "frame", "--patient", patient.to_str().expect("utf-8"), "--out", out.to_str().expect("utf-8")];
    if !extra.contains(&"--probe") {
        args.extend(["--probe", "0,0,0,0,0,0"]);
    }
    args.extend(extra);
    run(&args)
}

fn is_png(path: &std::path::Path) -> bool {
    std::fs::read(path).map(|b| b.starts_with(b"\x89PNG\r\n\x1a\n")).unwrap_or(false)
}

#[test]
fn cohort_writes_valid_patients_and_a_summary() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("cohort");
    let o = run(&["sim", "cohort", "--seed", "3", "--n", "12", "--out", out.to_str().expect("utf-8")]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let files: Vec<_> = std::fs::read_dir(&out)
        .expect("dir")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .filter(|p| p.file_name().is_some_and(|n| n != "cohort_stats.json"))
        .collect();
    assert_eq!(files.len(), 12);
    for f in &files {
        aorta_sim::Patient::load(f).unwrap_or_else(|e| panic!("{e}"));
    }
    let csv = std::fs::read_to_string(out.join("cohort.csv")).expect("cohort.csv");
    assert_eq!(csv.lines().count(), 13);
    assert!(csv.starts_with("id,seed,bmi,"));
    assert!(csv.lines().next().is_some_and(|h| h.contains("gas_class") && h.contains("start_rz_deg")), "{csv}");
    let stats: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("cohort_stats.json")).expect("stats")).expect("json");
    assert_eq!(stats["n"], 12);
    assert!(String::from_utf8_lossy(&o.stdout).contains("BMI ≥ 35"), "the statistics are printed");
    let again = dir.path().join("again");
    assert!(
        run(&["sim", "cohort", "--seed", "3", "--n", "12", "--out", again.to_str().expect("utf-8")]).status.success()
    );
    assert_eq!(std::fs::read(out.join("P0007.json")).ok(), std::fs::read(again.join("P0007.json")).ok(), "seeded");
}

#[test]
fn frame_writes_image_mask_and_true_section_for_the_documented_schema() {
    let dir = tempfile::tempdir().expect("tempdir");
    let patient = dir.path().join("P017.json");
    std::fs::write(&patient, EXAMPLE).expect("write");
    let out = dir.path().join("frame.png");
    let o = run(&[
        "sim",
        "frame",
        "--patient",
        patient.to_str().expect("utf-8"),
        "--probe",
        "-2,0,0,0,-5,0",
        "--force",
        "10",
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(is_png(&out) && is_png(&dir.path().join("frame.mask.png")));
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("frame.json")).expect("frame.json"))
            .expect("json");
    let s = &meta["section"];
    assert_eq!(s["visible"], true);
    assert!((s["diameter_mm"].as_f64().expect("diameter") - 21.0).abs() < 0.05, "{s}");
    let mm = meta["mm_per_px"].as_f64().expect("mm/px");
    assert!(mm > 0.1 && mm < 1.0);
    let c = s["center_px"].as_array().expect("centre");
    assert!(c[0].as_f64().expect("x") > 0.0 && c[1].as_f64().expect("y") > 0.0);
}

#[test]
fn broken_patient_files_and_arguments_are_clear_errors() {
    let dir = tempfile::tempdir().expect("tempdir");
    let bad = dir.path().join("bad.json");
    let negative = EXAMPLE.replace("\"diameter_mm\": [18.0, 21.0, 19.5]", "\"diameter_mm\": [18.0, -21.0, 19.5]");
    std::fs::write(&bad, negative).expect("w");
    let out = dir.path().join("f.png");
    let o = frame(&bad, &out, &[]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("$.aorta.diameter_mm[1]") && err.contains("bad.json"), "{err}");
    assert!(!out.exists(), "nothing written for a bad patient");

    std::fs::write(&bad, EXAMPLE.replace("\"bmi\"", "\"bmii\"")).expect("w");
    assert!(String::from_utf8_lossy(&frame(&bad, &out, &[]).stderr).contains("bmii"));

    let good = dir.path().join("good.json");
    std::fs::write(&good, EXAMPLE).expect("w");
    let o = frame(&good, &out, &["--probe", "0,0,0"]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("x,y,z,rx,ry,rz"));
    let c = frame(&good, &dir.path().join("good.png"), &[]);
    assert!(!c.status.success() && String::from_utf8_lossy(&c.stderr).contains("overwrite"));
    aorta_sim::Patient::load(&good).expect("patient file intact");
    let o = frame(&good, &out, &["--force", "-3"]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("--force"));
}

#[test]
fn frame_takes_scanner_settings_and_rejects_bad_ones() {
    let dir = tempfile::tempdir().expect("tempdir");
    let patient = dir.path().join("P017.json");
    std::fs::write(&patient, EXAMPLE).expect("write");
    let settings = dir.path().join("scanner.json");
    std::fs::write(&settings, r#"{"frequency_mhz": 6.0, "depth_mm": 120, "width_px": 256, "height_px": 200}"#)
        .expect("w");
    let out = dir.path().join("f6.png");
    let args = |s: &std::path::Path, o: &std::path::Path| {
        run(&[
            "sim",
            "frame",
            "--patient",
            patient.to_str().expect("utf-8"),
            "--probe",
            "0,0,0,0,0,0",
            "--settings",
            s.to_str().expect("utf-8"),
            "--out",
            o.to_str().expect("utf-8"),
        ])
    };
    let o = args(&settings, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("f6.json")).expect("json")).expect("json");
    assert_eq!(meta["width"], 256);
    assert_eq!(meta["height"], 200);
    std::fs::write(&settings, r#"{"frequency_mhz": 12.0}"#).expect("w");
    let o = args(&settings, &out);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("frequency_mhz"));
    std::fs::write(&settings, r#"{"frequncy_mhz": 3.0}"#).expect("w");
    let o = args(&settings, &out);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("frequncy_mhz"));
}

#[test]
fn gallery_renders_a_contact_sheet() {
    let dir = tempfile::tempdir().expect("tempdir");
    let o = run(&["sim", "gallery", "--out", dir.path().to_str().expect("utf-8")]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(is_png(&dir.path().join("gallery.png")));
}

#[test]
fn bench_sim_prints_json() {
    let o = run(&["bench", "sim", "--frames", "10"]);
    assert!(o.status.success());
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    assert_eq!(v["width"], 512);
    assert!(v["frames_per_s"].as_f64().expect("fps") > 0.0);
}

/// `aorta sim upgrade`: the v1 example becomes a v2 file with the documented defaults, which
/// loads to the same patient; a v2 file is rewritten unchanged; a broken file is refused by name.
#[test]
fn upgrade_writes_v2_from_a_v1_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let v1 = dir.path().join("P017.json");
    std::fs::write(&v1, EXAMPLE).expect("write");
    assert!(EXAMPLE.contains("aorta.patient.v1"), "the example stays the v1 reference");
    let v2 = dir.path().join("P017.v2.json");
    let o = run(&["sim", "upgrade", v1.to_str().expect("utf-8"), "-o", v2.to_str().expect("utf-8")]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(&v2).expect("v2 written");
    let json: serde_json::Value = serde_json::from_str(&text).expect("json");
    assert_eq!(json["schema"], "aorta.patient.v2");
    assert_eq!(json["aorta"]["bifurcation_y_mm"], -20.0, "the documented v1 default");
    assert_eq!(json["branches"]["renal"]["above_bifurcation_mm"], 100.0);
    assert!(json.get("gas").is_none() && json["bowel"].is_array(), "gas pockets became bowel loops");
    let from_v1 = aorta_sim::Patient::load(&v1).expect("v1 loads");
    let from_v2 = aorta_sim::Patient::load(&v2).expect("v2 loads");
    assert_eq!(from_v1, from_v2, "upgrading changes nothing the simulator sees");
    // v2 in, the same v2 out (to stdout).
    let again = run(&["sim", "upgrade", v2.to_str().expect("utf-8")]);
    assert!(again.status.success());
    assert_eq!(String::from_utf8_lossy(&again.stdout), text);
    // A broken v1 file: refused, the field named, nothing written.
    let bad = dir.path().join("bad.json");
    std::fs::write(&bad, EXAMPLE.replacen("\"wall_mm\"", "\"wall_mmm\"", 1)).expect("write");
    let out = dir.path().join("bad.v2.json");
    let o = run(&["sim", "upgrade", bad.to_str().expect("utf-8"), "-o", out.to_str().expect("utf-8")]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("wall_mmm"), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!out.exists());
}
