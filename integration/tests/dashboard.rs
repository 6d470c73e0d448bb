//! The dashboard in a real browser: `aorta up` on loopback (the tracker's scripted human reaching
//! in), then `integration/browser/dashboard.mjs` drives Debian's Chromium through playwright-core:
//! log in as operator, pick the patient from the PACS's worklist (Orthanc with its worklist plugin,
//! in the test's network namespace with everything else) and start the exam, see the diameter and
//! the plots update and the distance plot move, read the report (the worklist's identifiers, the
//! objects stored in the PACS, the printable PDF), abort a second exam, e-stop and reset, a request without the CSRF token
//! refused, a viewer refused a start. Screenshots of every step and the measured live figures
//! (`live.json`) go to `integration/browser/artifacts/` (or `$AORTA_ARTIFACTS`).
//!
//! `integration/run-tests` installs what this needs (chromium, Node.js packages) before it runs.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

mod common;
use common::pacs::*;
use common::*;

fn chromium() -> String {
    std::env::var("AORTA_CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into())
}

/// What the browser test needs, or a message naming what is missing and how to get it.
fn prerequisites(browser_dir: &Path) -> Result<(), String> {
    let hint = "integration/run-tests installs it (Debian's chromium, npm ci in integration/browser)";
    if !Path::new(&chromium()).is_file() {
        return Err(format!("no Chromium at {} (set AORTA_CHROMIUM): {hint}", chromium()));
    }
    if Command::new("node").arg("--version").output().is_err() {
        return Err(format!("Node.js (node) is not on PATH: {hint}"));
    }
    if !browser_dir.join("node_modules/playwright-core").is_dir() {
        return Err(format!("playwright-core is not installed in {}: {hint}", browser_dir.display()));
    }
    Ok(())
}

#[test]
fn the_dashboard_watches_and_drives_an_exam_in_a_real_browser() {
    let browser_dir = repo().join("integration/browser");
    if let Err(e) = prerequisites(&browser_dir) {
        panic!("the browser test cannot run: {e}");
    }
    assert!(rustix::process::geteuid().is_root(), "this test makes a network namespace (CI runs as root)");
    // The clinic's PACS with its worklist beside the cell: all of it, the browser included, in
    // a network namespace of its own (loopback only).
    Netns::new().run(move |ns| in_the_clinic(ns, &browser_dir));
}

fn in_the_clinic(ns: &Netns, browser_dir: &Path) {
    let _turn = exam_turn();
    let dir = tempfile::tempdir().expect("tempdir");
    let worklist = scheduled_worklist(&dir.path().join("worklist"));
    let pacs = orthanc(ns, &dir.path().join("orthanc"), &worklist);
    let mut pacs_settings = gateway_pacs_settings(&[]);
    let (port, http_port) = (free_port(), free_port());
    let scenario = repo().join("services/tracker/scenarios/reaching_human.toml");
    let logs = dir.path().join("logs");
    let mut up = Graceful(Proc::spawn_in(
        AORTA,
        &[
            "up",
            "--port",
            &port.to_string(),
            "--site",
            "it",
            "--cell",
            "dashboard",
            "--dashboard-port",
            &http_port.to_string(),
            "--log-dir",
            logs.to_str().expect("utf-8 path"),
            "--start-timeout-s",
            "60",
            "--set",
            &format!("tracker.service.scenario={}", scenario.display()),
            "--set",
            &format!("gateway.service.web_root={}", web_root().display()),
        ]
        .into_iter()
        .map(str::to_owned)
        .chain(pacs_settings.drain(..))
        .collect::<Vec<_>>()
        .iter()
        .map(String::as_str)
        .collect::<Vec<_>>(),
        dir.path(),
        "up",
    ));
    // The dashboard build (when stale) comes first, then the services.
    let deadline = Instant::now() + Duration::from_secs(300);
    while !up.0.log_text().contains("Ctrl-C stops everything") {
        assert!(up.0.still_running(), "aorta up exited:\n{}", up.0.log_text());
        assert!(Instant::now() < deadline, "aorta up not ready:\n{}", up.0.log_text());
        std::thread::sleep(Duration::from_millis(100));
    }
    let text = up.0.log_text();
    let password = text
        .lines()
        .find_map(|l| l.trim().strip_prefix("password: "))
        .unwrap_or_else(|| panic!("aorta up printed no first operator:\n{text}"))
        .to_owned();
    let viewer_password = "a viewer's long password";
    let mut add = Command::new(AORTA)
        .args(["gateway", "user", "add", "viewer", "--role", "viewer", "--password-stdin", "--database"])
        .arg(dir.path().join(".aorta/gateway.sqlite"))
        .stdin(std::process::Stdio::piped())
        .spawn()
        .expect("aorta gateway user add");
    std::io::Write::write_all(add.stdin.as_mut().expect("stdin"), viewer_password.as_bytes()).expect("password");
    drop(add.stdin.take());
    assert!(add.wait().expect("user add").success(), "viewer not added");

    let artifacts = std::env::var("AORTA_ARTIFACTS")
        .map_or_else(|_| browser_dir.join("artifacts"), PathBuf::from)
        .join("dashboard");
    let _ = std::fs::remove_dir_all(&artifacts);
    let out = Command::new("node")
        .current_dir(browser_dir)
        .arg("dashboard.mjs")
        .args(["--url", &format!("http://127.0.0.1:{http_port}")])
        .args(["--operator", &format!("operator:{password}")])
        .args(["--viewer", &format!("viewer:{viewer_password}")])
        .args(["--chromium", &chromium()])
        .args(["--worklist", "ACC-0001"])
        .arg("--out")
        .arg(&artifacts)
        .output()
        .expect("node dashboard.mjs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let services = ["planner", "mpc", "robot", "gateway"]
        .iter()
        .map(|s| format!("--- {s}.log (tail)\n{}", tail(&logs.join(format!("{s}.log")), 15)))
        .collect::<Vec<_>>()
        .join("\n");
    assert!(out.status.success(), "browser test failed:\n{stdout}\n{stderr}\n{services}\n{}", pacs.log_text());

    // The figures the page measured: written for run-tests to print, and checked for sense.
    let live = stdout
        .lines()
        .find_map(|l| l.strip_prefix("DASHBOARD_LIVE "))
        .unwrap_or_else(|| panic!("no DASHBOARD_LIVE line:\n{stdout}"));
    let figures: serde_json::Value = serde_json::from_str(live).expect("DASHBOARD_LIVE JSON");
    std::fs::write(artifacts.join("live.json"), serde_json::to_string_pretty(&figures).expect("json"))
        .expect("live.json");
    let safety = &figures["mpc/safety"];
    assert!(safety["received_hz"].as_f64().unwrap_or(0.0) > 0.0, "{figures}");
    assert!(safety["latency_ms"]["n"].as_u64().unwrap_or(0) > 0, "{figures}");
    let shots = std::fs::read_dir(&artifacts).expect("artifacts").filter_map(Result::ok).count();
    assert!(shots >= 12, "a screenshot per step in {}", artifacts.display());
}
