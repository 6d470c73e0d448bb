//! `aorta simulate-exam` / `simulate-cohort` end to end: the whole exam (sim robot, scanner,
//! perception model, planner) in simulated time — the report's contract, determinism, the sweep
//! finding a localised aneurysm the single section misses, and bad inputs refused clearly.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::process::Command;

const AORTA: &str = env!("CARGO_BIN_EXE_aorta-it");
mod common;

fn p017() -> std::path::PathBuf {
    common::repo().join("services/sim/examples/P017.json")
}

fn simulate(patient: &Path, extra: &[&str], out: &Path) -> (bool, String) {
    let o = Command::new(AORTA)
        .args(["simulate-exam", "--patient"])
        .arg(patient)
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .unwrap();
    (o.status.success(), String::from_utf8_lossy(&o.stderr).into_owned())
}

fn report(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn an_exam_measures_p017_within_the_targets_and_is_deterministic() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a.json"), dir.path().join("b.json"));
    for out in [&a, &b] {
        let (ok, err) = simulate(&p017(), &["--seed", "3"], out);
        assert!(ok, "{err}");
    }
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap(), "same inputs, same report");
    let r = report(&a);
    assert_eq!(r["schema_version"], 4, "{r}");
    for key in [
        "patient_id",
        "detected",
        "mec_diameter_mm",
        "minor_diameter_mm",
        "classification",
        "level1_iterations",
        "level2_iterations",
        "layers_used",
        "final_offset_mm",
        "exam_time_s",
        "max_force_n",
        "measurement_pose",
        "sweep",
        "max_diameter_mm",
        "failure",
    ] {
        assert!(r.get(key).is_some(), "report.json lacks {key}: {r}");
    }
    assert_eq!(r["patient_id"], "P017");
    assert_eq!(r["detected"], true, "{r}");
    assert!(r["failure"].is_null());
    let minor = r["minor_diameter_mm"].as_f64().unwrap();
    let truth = r["truth"]["diameter_mm"].as_f64().unwrap();
    assert!((minor - truth).abs() < 2.5, "measured {minor} mm, true {truth} mm");
    assert!(
        r["mec_diameter_mm"].as_f64().unwrap() >= minor - 0.5,
        "the enclosing circle is not smaller than the minor axis"
    );
    assert_eq!(r["classification"], "normal");
    assert!(r["level1_iterations"].as_u64().unwrap() >= 1 && r["layers_used"].as_u64().unwrap() >= 1);
    let time = r["exam_time_s"].as_f64().unwrap();
    assert!(time > 1.0 && time < 60.0, "{time} s");
    let force = r["max_force_n"].as_f64().unwrap();
    assert!(force > 1.0 && force <= 20.0 * 1.25, "contact, within the cap: {force} N");
    let pose = &r["measurement_pose"];
    assert_eq!(pose["position_mm"].as_array().unwrap().len(), 3);
    let q: Vec<f64> = pose["quaternion"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    assert!((q.iter().map(|v| v * v).sum::<f64>() - 1.0).abs() < 1e-6, "unit quaternion {q:?}");
    let y = pose["position_mm"][1].as_f64().unwrap();
    assert!((0.0..60.0).contains(&y), "measured a few cm cranial of the navel: y = {y}");
    let png = std::fs::read(a.with_extension("png")).unwrap();
    assert_eq!(&png[1..4], b"PNG", "the best frame with its overlay");
}

#[test]
fn gas_over_the_start_section_hides_the_aorta_until_compression_or_another_pose_clears_it() {
    // P017 with a gas pocket between the start pose and the aorta. The bowel is at rest when the
    // operator places the probe and follows the force over seconds, so the first grid point sees
    // the gas's shadow, not a bowel already pushed aside.
    let dir = tempfile::tempdir().unwrap();
    let mut patient: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(p017()).unwrap()).unwrap();
    patient["gas"].as_array_mut().unwrap().push(serde_json::json!({"center_mm": [0.0, 30.0, -50.0], "radius_mm": 7.0}));
    let gassy = dir.path().join("P017-gas.json");
    std::fs::write(&gassy, serde_json::to_string(&patient).unwrap()).unwrap();
    let (clear, hidden) = (dir.path().join("clear.json"), dir.path().join("hidden.json"));
    for (file, out) in [(p017(), &clear), (gassy, &hidden)] {
        let (ok, err) = simulate(&file, &["--seed", "3"], out);
        assert!(ok, "{err}");
    }
    let (clear, hidden) = (report(&clear), report(&hidden));
    assert_eq!(clear["level1_iterations"], 1, "{clear}");
    assert!(hidden["level1_iterations"].as_u64().unwrap() >= 2, "the first point sees the gas: {hidden}");
    assert_eq!(hidden["detected"], true, "{hidden}");
    let (minor, truth) =
        (hidden["minor_diameter_mm"].as_f64().unwrap(), hidden["truth"]["diameter_mm"].as_f64().unwrap());
    assert!((minor - truth).abs() < 2.5, "measured {minor} mm, true {truth} mm");
}

#[test]
fn with_the_mpc_between_planner_and_robot_the_exam_still_measures() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("mpc.json");
    let (ok, err) = simulate(&p017(), &["--with-mpc", "--seed", "3"], &out);
    assert!(ok, "{err}");
    let r = report(&out);
    assert_eq!(r["detected"], true, "{r}");
    let minor = r["minor_diameter_mm"].as_f64().unwrap();
    let truth = r["truth"]["diameter_mm"].as_f64().unwrap();
    assert!((minor - truth).abs() < 2.5, "measured {minor} mm, true {truth} mm");
    let mpc = &r["mpc"];
    assert!(mpc["solves"].as_u64().unwrap() > 100, "one layer-2 solve per 15 ms: {mpc}");
    let speed = mpc["max_speed_m_s"].as_f64().unwrap();
    assert!(speed > 0.01 && speed <= 0.25, "moved, within v_max: {speed}");
    assert_eq!(mpc["clamps"], 0);
    let plain = dir.path().join("plain.json");
    assert!(simulate(&p017(), &["--seed", "3"], &plain).0);
    assert!(report(&plain)["mpc"].is_null(), "no MPC section without --with-mpc");
}

#[test]
fn the_sweep_finds_a_localised_aneurysm_below_the_start_section() {
    let dir = tempfile::tempdir().unwrap();
    let mut p: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(p017()).unwrap()).unwrap();
    // A 38 mm saccular bulge 10 mm caudal of the navel, just above the bifurcation (20 mm below
    // the navel: the v1 upgrade's default); the section the exam starts on is normal.
    p["id"] = "P017-bulge".into();
    p["aorta"]["centerline_mm"] = serde_json::json!([
        [2, -80, -72],
        [1.2, -22, -71.2],
        [1, -10, -71.0],
        [0.6, 2, -70.8],
        [0, 10, -70],
        [-3, 120, -66]
    ]);
    p["aorta"]["diameter_mm"] = serde_json::json!([18.0, 19.0, 38.0, 20.0, 21.0, 19.5]);
    let patient = dir.path().join("bulge.json");
    std::fs::write(&patient, p.to_string()).unwrap();

    let single = dir.path().join("single.json");
    let (ok, err) = simulate(&patient, &[], &single);
    assert!(ok, "{err}");
    let r = report(&single);
    assert_eq!(r["classification"], "normal", "one section misses it: {r}");
    assert_eq!(r["truth"]["classification"], "aneurysm-small");

    let swept = dir.path().join("swept.json");
    let (ok, err) = simulate(&patient, &["--sweep"], &swept);
    assert!(ok, "{err}");
    let r = report(&swept);
    let minor = r["minor_diameter_mm"].as_f64().unwrap();
    assert!(minor < 25.0);
    let truth = r["truth"]["diameter_mm"].as_f64().unwrap();
    assert!(
        (minor - truth).abs() < 2.5,
        "the truth is taken at the measured section, not the sweep's last: {minor} vs {truth}"
    );
    let max = r["max_diameter_mm"].as_f64().unwrap();
    let at = r["max_diameter_y_mm"].as_f64().unwrap();
    assert!(max > 30.0, "the sweep measured the bulge: {max} mm");
    let m = &r["max_diameter_measurement"];
    assert!(
        m["consistent"] == true && m["frames_used"].as_u64().unwrap_or(0) >= 8,
        "the widest station measured again over a pulse cycle: {m}"
    );
    assert!((at + 10.0).abs() <= 10.0, "where it is: y = {at} mm");
    assert_eq!(r["classification"], "aneurysm-small", "classified by the largest section: {r}");
    let sweep = r["sweep"].as_array().unwrap();
    // The sweep runs from the measured section down to the bifurcation and up the infrarenal
    // aorta: sections every step, both ends reported.
    assert!(sweep.len() >= 8, "{} sections: {r}", sweep.len());
    assert!(r["sweep_caudal_end"]["status"].is_string() && r["sweep_cranial_end"]["status"].is_string(), "{r}");
    assert!(sweep.iter().all(|s| s.get("y_mm").is_some() && s.get("minor_diameter_mm").is_some()));
}

#[test]
fn bad_inputs_are_refused_with_what_is_wrong() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("r.json");
    let broken = dir.path().join("broken.json");
    std::fs::write(&broken, r#"{"schema":"aorta.patient.v1","id":"X","bmi":"heavy"}"#).unwrap();
    let (ok, err) = simulate(&broken, &[], &out);
    assert!(!ok && err.contains("bmi"), "{err}");
    let settings = dir.path().join("exam.toml");
    std::fs::write(&settings, "[grid]\nlayers = 0\n").unwrap();
    let (ok, err) = simulate(&p017(), &["--settings", settings.to_str().unwrap()], &out);
    assert!(!ok && err.contains("grid.layers"), "{err}");
    std::fs::write(&settings, "[grid]\nlayer = 2\n").unwrap();
    let (ok, err) = simulate(&p017(), &["--settings", settings.to_str().unwrap()], &out);
    assert!(!ok && err.contains("layer"), "{err}");
    assert!(!out.exists(), "no report is written for a refused exam");
}

#[test]
fn a_cohort_gives_a_table_a_summary_and_plots() {
    let dir = tempfile::tempdir().unwrap();
    let patients = dir.path().join("patients");
    let o = Command::new(AORTA)
        .args(["sim", "cohort", "--seed", "5", "--n", "2", "--out"])
        .arg(&patients)
        .output()
        .unwrap();
    assert!(o.status.success());
    let csv = dir.path().join("results.csv");
    let o =
        Command::new(AORTA).args(["simulate-cohort", "--dir"]).arg(&patients).arg("--out").arg(&csv).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let summary: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(summary["patients"], 2);
    assert_eq!(summary["measured"], 2, "{summary}");
    // Two patients are a check of the wiring, not of accuracy (the 60-patient figures are in
    // services/planner/experiments/cohort60): each measured the aorta, not a neighbour.
    assert!(summary["minor_abs_error_p95_mm"].as_f64().unwrap() < 8.0, "{summary}");
    let table = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(table.lines().count(), 3, "{table}");
    assert!(table.starts_with("patient,detected,mec_diameter_mm,minor_diameter_mm,"));
    for png in ["results.bland-altman.png", "results.costs.png"] {
        assert_eq!(&std::fs::read(dir.path().join(png)).unwrap()[1..4], b"PNG");
    }
    let o = Command::new(AORTA)
        .args(["simulate-cohort", "--dir"])
        .arg(dir.path().join("none"))
        .arg("--out")
        .arg(&csv)
        .output()
        .unwrap();
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("--dir"));
}
