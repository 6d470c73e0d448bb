//! `aorta mpc solve|modulate` end to end: the contract's formats, both solvers on the same
//! problem, and bad files refused with the field named.
#![allow(clippy::unwrap_used)]

use std::process::Command;

const AORTA: &str = env!("CARGO_BIN_EXE_aorta-it");
mod common;

fn example_file(file: &str) -> std::path::PathBuf {
    common::repo().join("services/mpc/examples").join(file)
}

fn run(args: &[&str], file: &std::path::Path) -> (bool, serde_json::Value, String) {
    let out = Command::new(AORTA).args(args).arg(file).output().unwrap();
    let json = serde_json::from_slice(&out.stdout).unwrap_or(serde_json::Value::Null);
    (out.status.success(), json, String::from_utf8_lossy(&out.stderr).into_owned())
}

fn example() -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(example_file("problem.json")).unwrap()).unwrap()
}

fn solve(problem: &serde_json::Value) -> (bool, serde_json::Value, String) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("p.json");
    std::fs::write(&path, problem.to_string()).unwrap();
    run(&["mpc", "solve", "--problem"], &path)
}

#[test]
fn both_solvers_answer_the_contract_and_agree_when_the_limit_binds() {
    let mut p = example();
    // Reference faster than v_max and the obstacle close: the speed limit and the modulation matter.
    let ph = p["ph"].as_u64().unwrap() as usize;
    let t = p["T"].as_f64().unwrap();
    p["reference"]["v"] = serde_json::json!(vec![[0.35, 0.0, 0.0]; ph]);
    p["reference"]["p"] =
        serde_json::json!((1..=ph).map(|i| [0.5 + 0.35 * t * i as f64, 0.0, 0.3]).collect::<Vec<_>>());
    let mut results = Vec::new();
    for solver in ["sqp", "alm"] {
        p["solver"] = solver.into();
        let (ok, out, err) = solve(&p);
        assert!(ok, "{solver}: {err}");
        for key in ["u", "cost", "max_violation", "converged", "status", "iterations", "solve_time_s", "predicted"] {
            assert!(!out[key].is_null(), "{solver}: no {key} in {out}");
        }
        let u = out["u"].as_array().unwrap();
        assert_eq!(u.len(), ph);
        assert!(u.iter().all(|r| r.as_array().unwrap().len() == 6));
        assert_eq!(out["predicted"]["p"].as_array().unwrap().len(), ph);
        assert_eq!(out["predicted"]["v"].as_array().unwrap().len(), ph);
        assert_eq!(out["converged"], true, "{solver}: {out}");
        assert!(out["max_violation"].as_f64().unwrap() <= 1e-6, "{solver}: {out}");
        // Every input within the bound, and v_e,1 too.
        for r in u {
            let r: Vec<f64> = r.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
            assert!((r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt() <= 0.25 + 1e-6);
        }
        results.push(out["cost"].as_f64().unwrap());
    }
    assert!((results[0] - results[1]).abs() <= 0.005 * results[0], "sqp {} vs alm {}", results[0], results[1]);
}

#[test]
fn a_warm_start_is_clipped_and_a_timeout_is_reported() {
    let mut p = example();
    let ph = p["ph"].as_u64().unwrap() as usize;
    p["warm_start"] = serde_json::json!(vec![[5.0, 0.0, 0.0, 0.0, 0.0, 0.0]; ph]);
    let (ok, out, err) = solve(&p);
    assert!(ok, "{err}");
    assert!(out["max_violation"].as_f64().unwrap() <= 1e-9);
    p["timeout_s"] = 1e-9.into();
    let (ok, out, err) = solve(&p);
    assert!(ok, "{err}");
    let status = out["status"].as_str().unwrap();
    assert!(status.starts_with("timeout"), "{status}");
}

/// An edit that breaks a problem file.
type Edit = Box<dyn Fn(&mut serde_json::Value)>;

#[test]
fn bad_problems_name_the_field() {
    let cases: Vec<(&str, Edit)> = vec![
        ("reference.v has 3 rows", Box::new(|p| p["reference"]["v"] = serde_json::json!(vec![[0, 0, 0]; 3]))),
        ("obstacle_capsule.radius", Box::new(|p| p["obstacle_capsule"]["radius"] = (-0.1).into())),
        ("v_max", Box::new(|p| p["v_max"] = 0.0.into())),
        ("solver", Box::new(|p| p["solver"] = "newton".into())),
        ("warm_start has 2 rows", Box::new(|p| p["warm_start"] = serde_json::json!(vec![[0, 0, 0, 0, 0, 0]; 2]))),
        ("q_ee", Box::new(|p| p["state"]["q_ee"] = serde_json::json!([0, 0, 0, 0]))),
        ("T", Box::new(|p| p["T"] = 0.0.into())),
        ("unknown field `colour`", Box::new(|p| p["colour"] = "red".into())),
    ];
    for (expect, edit) in cases {
        let mut p = example();
        edit(&mut p);
        let (ok, _, err) = solve(&p);
        assert!(!ok, "{expect}: accepted");
        assert!(err.contains(expect), "{expect}: {err}");
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("broken.json");
    std::fs::write(&path, "{\"solver\": ").unwrap();
    let (ok, _, err) = run(&["mpc", "solve", "--problem"], &path);
    assert!(!ok && err.contains("broken.json"), "{err}");
}

#[test]
fn modulate_reports_the_geometry_of_the_example() {
    let (ok, out, err) = run(&["mpc", "modulate", "--input"], &example_file("modulate.json"));
    assert!(ok, "{err}");
    // Robot axis x = 0.5, z 0.3…0.42; sphere at (0.7, 0.05, 0.3), r 0.05; robot r 0.04.
    let l = (0.2f64 * 0.2 + 0.05 * 0.05).sqrt();
    assert!((out["distance"].as_f64().unwrap() - (l - 0.09)).abs() < 1e-12);
    assert!((out["gamma"].as_f64().unwrap() - ((l - 0.04) / 0.05).powi(2)).abs() < 1e-9);
    let n: Vec<f64> = out["normal"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    assert!((n[0] + 0.2 / l).abs() < 1e-12 && (n[1] + 0.05 / l).abs() < 1e-12);
    // M is symmetric with eigenvalue λ_n along n.
    let m: Vec<Vec<f64>> = out["M"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect())
        .collect();
    let g = out["gamma"].as_f64().unwrap();
    let mn: Vec<f64> = (0..3).map(|r| (0..3).map(|c| m[r][c] * n[c]).sum()).collect();
    for k in 0..3 {
        assert!((mn[k] - (1.0 - 1.0 / g) * n[k]).abs() < 1e-12);
        assert!((m[k][(k + 1) % 3] - m[(k + 1) % 3][k]).abs() < 1e-15);
    }
}

#[test]
fn the_experiment_writes_its_metrics_and_trace_and_refuses_unknown_scenarios() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ds");
    let status = Command::new(AORTA)
        .args(["mpc", "experiment", "--scenario", "virtual-obstacle", "--mode", "ds", "--trials", "2", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(status.status.success(), "{}", String::from_utf8_lossy(&status.stderr));
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    for key in [
        "c_rms",
        "e_rms_v",
        "e_rms_p",
        "dt_l1_mean_s",
        "dt_l2_mean_s",
        "dt_l2_p99_s",
        "min_distance_m",
        "max_speed_mps",
        "speed_violations",
        "collisions",
        "l2_timeouts",
    ] {
        assert!(!m[key].is_null(), "no {key} in {m}");
    }
    // DS modulation alone exceeds the limit (thesis Fig. 30).
    assert!(m["max_speed_mps"].as_f64().unwrap() > 0.25 && m["speed_violations"].as_u64().unwrap() > 0);
    let trace = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    let rows = trace.lines().count();
    assert!(rows > 2 * 300, "{rows} rows");
    assert!(trace.starts_with("trial,t_s,px"));
    for figure in ["distance.png", "speed.png", "trajectory.png", "position_error.png"] {
        let bytes = std::fs::read(out.join(figure)).unwrap();
        assert!(bytes.len() > 1000 && bytes.starts_with(b"\x89PNG"), "{figure}");
    }
    let bad = Command::new(AORTA)
        .args(["mpc", "experiment", "--scenario", "moon", "--mode", "ds", "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("moon"));
}

#[test]
fn the_dual_layer_avoids_a_reaching_hand_without_speed_violations() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(AORTA)
        .args(["mpc", "experiment", "--scenario", "hand", "--mode", "dual", "--trials", "2", "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let m: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(m["trials"], 2);
    assert_eq!(m["collisions"], 0, "{m}");
    assert_eq!(m["speed_violations"], 0, "{m}");
    assert!(m["min_distance_m"].as_f64().unwrap() >= 0.0, "{m}");
}
