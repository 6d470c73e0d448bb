//! Faults and careless use on the system `aorta up` runs (router and every service as separate
//! processes on 127.0.0.1), as a fault probe found them:
//!
//! * swept exams start from the REST API and from `aorta exam start --sweep`, and measure;
//! * ten exams aborted in a row leave the probe where the first began, and the next one
//!   measures (they used to retract 30 mm above an untouched start each, until no exam could
//!   reach the skin);
//! * a service killed mid-exam is restarted by `aorta up`, the exam's pause names it and the
//!   exam still measures; the gateway stays up throughout;
//! * a frozen robot (SIGSTOP) shows `silent` in `/api/health` within about a second, though its
//!   liveliness token stays until its lease ends;
//! * `aorta exam start --wait` notices the planner's death at once, and the restarted planner
//!   reports the interrupted exam;
//! * a router that takes no more sessions gives `aorta exam start` and `aorta status` a clear
//!   error instead of a silent hang.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use aorta_planner::store::ExamStore;
use aorta_proto::{Topic, v1};
use aorta_runtime::{Node, Shutdown};
use serde_json::{Value, json};

mod common;
use common::web::{Session, api, login};
use common::*;

/// `aorta exam …` against the cell on `port`.
fn exam_cli(port: u16, cell: &str, args: &[&str]) -> std::process::Output {
    Command::new(AORTA)
        .arg("exam")
        .args(args)
        .args(["--connect", &format!("tcp/127.0.0.1:{port}"), "--site", "it", "--cell", cell])
        .output()
        .expect("aorta exam")
}

/// Polls the gateway until exam `id` has a report.
fn report_via_api(http: u16, s: &Session, id: &str, timeout: Duration) -> Value {
    let deadline = Instant::now() + timeout;
    loop {
        let (status, r) = api("127.0.0.1", http, s, "GET", &format!("/api/exams/{id}"), None);
        if status == 200 {
            return r;
        }
        assert!(Instant::now() < deadline, "no report of {id} in the gateway after {timeout:?}");
        std::thread::sleep(Duration::from_millis(250));
    }
}

/// Starts an exam from the API, retrying while the planner waits for its first robot state.
fn start_via_api(http: u16, s: &Session, body: &Value) -> String {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let (status, r) = api("127.0.0.1", http, s, "POST", "/api/exams", Some(body));
        if status == 202 {
            return r["exam_id"].as_str().unwrap().to_owned();
        }
        let e = r["error"].as_str().unwrap_or_default().to_owned();
        assert!(e.contains("robot state") && Instant::now() < deadline, "POST /api/exams {body}: {status} {r}");
        std::thread::sleep(Duration::from_millis(300));
    }
}

#[test]
fn swept_exams_start_from_the_api_and_the_cli_and_aborted_exams_do_not_climb() {
    let dir = tempfile::tempdir().expect("tempdir");
    let _turn = exam_turn();
    let (port, http, cell) = (free_port(), free_port(), "sweep");
    let up = aorta_up(dir.path(), port, http, cell, &[]);
    let session = login("127.0.0.1", http, "operator", &up_operator_password(&up));

    rt().block_on(async {
        let node = Node::start("tester", &client_config(port, "it", cell), Shutdown::new()).await.unwrap();
        let (_r, robot) = node.subscribe_latest::<v1::RobotState>(Topic::RobotState).await.unwrap();
        let (_s, status) = node.subscribe_latest::<v1::ExamStatus>(Topic::ExamStatus).await.unwrap();
        let height = || robot.borrow().as_ref().and_then(|r| r.ee_pose).and_then(|p| p.position).map(|p| p.z);
        let idle = || status.borrow().as_ref().is_some_and(|s| s.state == v1::ExamState::Idle as i32);

        // Ten exams aborted during the approach, each from wherever the last left the probe.
        let mut starts = Vec::new();
        for i in 0..10 {
            eventually(Duration::from_secs(30), "robot state and an idle planner", || height().is_some() && idle())
                .await;
            // Wait for the retraction of the previous exam to end (the probe at rest).
            let mut last = height().unwrap();
            loop {
                tokio::time::sleep(Duration::from_millis(500)).await;
                let now = height().unwrap();
                if (now - last).abs() < 2e-4 {
                    break;
                }
                last = now;
            }
            starts.push(last);
            let id = tokio::task::block_in_place(|| {
                start_via_api(http, &session, &json!({ "patient_pseudonym": format!("IT-{:04}", 100 + i) }))
            });
            tokio::time::sleep(Duration::from_millis(700)).await;
            let (code, r) = tokio::task::block_in_place(|| {
                api("127.0.0.1", http, &session, "POST", &format!("/api/exams/{id}/abort"), None)
            });
            assert_eq!(code, 202, "abort {id}: {r}");
            eventually(Duration::from_secs(10), "the aborted exam's end", &idle).await;
        }
        // The first exam may touch the skin within its 0.7 s (then it retracts 30 mm above it);
        // from then on every exam starts at the same height.
        let climbed_mm: Vec<f64> = starts.iter().map(|z| (z - starts[0]) * 1000.0).collect();
        println!("start heights of ten aborted exams, mm above the first: {climbed_mm:.1?}");
        assert!(climbed_mm[1] < 35.0, "{climbed_mm:.1?}");
        assert!(
            climbed_mm[1..].iter().all(|d| (d - climbed_mm[1]).abs() < 5.0),
            "exams start higher and higher: {climbed_mm:.1?} mm"
        );

        // A swept exam from the dashboard's API measures (it used to be refused: step 0 mm).
        let id = tokio::task::block_in_place(|| {
            start_via_api(http, &session, &json!({ "patient_pseudonym": "IT-0201", "sweep": true }))
        });
        let report = tokio::task::block_in_place(|| report_via_api(http, &session, &id, Duration::from_secs(240)));
        assert_eq!(report["outcome"], "measured", "{report}");
        let sections = report["sweep"].as_array().map_or(0, Vec::len);
        assert!(sections >= 3, "a sweep of several sections: {report}");
        println!("swept exam from the API: {sections} sections, max {} mm", report["max_diameter_mm"]);
    });

    // And one from the CLI, whose status lines are this exam's only.
    let out = exam_cli(port, cell, &["start", "--patient", "IT-0202", "--sweep", "--wait", "--timeout-s", "240"]);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "aorta exam start --sweep: {err}");
    let report: Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("report JSON: {e}\n{err}"));
    assert_eq!(report["outcome"], "measured", "{report}");
    assert!(report["sweep"].as_array().map_or(0, Vec::len) >= 3, "{report}");
    assert_eq!(report["schema_version"], 4, "{report}");
    assert!(
        report["max_diameter_measurement"]["frames_used"].as_u64().is_some(),
        "the report says how the largest diameter was measured: {report}"
    );
    let id = report["exam_id"].as_str().unwrap();
    assert!(err.contains("sweeping"), "the sweep was followed: {err}");
    let lines: Vec<&str> = err.lines().filter(|l| l.starts_with('[')).collect();
    assert!(!lines.is_empty(), "{err}");
    let rec = ExamStore::open(&dir.path().join(".aorta/exams.sqlite")).unwrap().get(id).unwrap();
    assert_eq!(rec.state, "done", "{rec:?}");
    drop(up);
}

#[test]
fn crashed_services_are_restarted_named_and_survived() {
    let dir = tempfile::tempdir().expect("tempdir");
    let _turn = exam_turn();
    let (port, http, cell) = (free_port(), free_port(), "crash");
    let mut up = aorta_up(dir.path(), port, http, cell, &[]);
    let session = login("127.0.0.1", http, "operator", &up_operator_password(&up));
    let kill = |service: &str, sig: rustix::process::Signal, pid: i32| {
        rustix::process::kill_process(rustix::process::Pid::from_raw(pid).unwrap(), sig)
            .unwrap_or_else(|e| panic!("signal {service}: {e}"));
    };
    let restarted_pid = |service: &str| {
        let text = up.0.log_text();
        let line = format!("aorta up: {service} restarted (pid ");
        text.lines().rev().find_map(|l| l.strip_prefix(line.as_str())?.trim_end_matches(')').parse::<i32>().ok())
    };

    rt().block_on(async {
        let node = Node::start("tester", &client_config(port, "it", cell), Shutdown::new()).await.unwrap();
        let statuses: Arc<Mutex<Vec<v1::ExamStatus>>> = Arc::default();
        let s = statuses.clone();
        let _s = node.subscribe(Topic::ExamStatus, move |m: v1::ExamStatus| s.lock().unwrap().push(m)).await.unwrap();

        // Perception frozen, then killed mid-exam: the pause names it, aorta up restarts it, the
        // exam still measures.
        let id =
            tokio::task::block_in_place(|| start_via_api(http, &session, &json!({ "patient_pseudonym": "IT-0301" })));
        let searching = v1::ExamState::Searching as i32;
        eventually(Duration::from_secs(60), "the exam searching with frames", || {
            statuses
                .lock()
                .unwrap()
                .iter()
                .any(|m| m.exam_id == id && m.state == searching && m.message.contains("level 1"))
        })
        .await;
        // Frozen first, so that the exam surely waits for frames while it is gone (a quick
        // restart can fall between two observations), then killed.
        let perception = up_pid(&up, "perception");
        kill("perception", rustix::process::Signal::STOP, perception);
        let paused = v1::ExamState::Paused as i32;
        eventually(Duration::from_secs(20), "the exam paused for perception", || {
            statuses.lock().unwrap().iter().any(|m| m.exam_id == id && m.state == paused)
        })
        .await;
        kill("perception", rustix::process::Signal::KILL, perception);
        eventually(Duration::from_secs(30), "perception restarted", || restarted_pid("perception").is_some()).await;
        let (code, h) = tokio::task::block_in_place(|| api("127.0.0.1", http, &session, "GET", "/api/health", None));
        assert_eq!(code, 200, "the gateway stays up: {h}");
        let report = tokio::task::block_in_place(|| report_via_api(http, &session, &id, Duration::from_secs(240)));
        assert_eq!(report["outcome"], "measured", "{report}\n{}", up.0.log_text());
        let paused: Vec<String> = statuses
            .lock()
            .unwrap()
            .iter()
            .filter(|m| m.exam_id == id && m.state == v1::ExamState::Paused as i32)
            .map(|m| m.message.clone())
            .collect();
        assert!(paused.iter().any(|m| m.contains("perception service")), "the pause names perception: {paused:?}");
        assert!(!paused.iter().any(|m| m.contains("shutting down")), "{paused:?}");
        println!(
            "perception frozen, then killed mid-exam: paused with {:?}, then measured {} mm",
            paused.first(),
            report["mec_diameter_mm"]
        );

        // A frozen robot keeps its token, but health shows it silent at once.
        let robot = up_pid(&up, "robot");
        kill("robot", rustix::process::Signal::STOP, robot);
        let frozen = Instant::now();
        let silent = || {
            let (_, h) = api("127.0.0.1", http, &session, "GET", "/api/health", None);
            h["state"]["robot"].as_str().map(str::to_owned)
        };
        let mut seen = None;
        while frozen.elapsed() < Duration::from_secs(5) {
            if tokio::task::block_in_place(silent).as_deref() == Some("silent") {
                seen = Some(frozen.elapsed());
                break;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        kill("robot", rustix::process::Signal::CONT, robot);
        let seen = seen.expect("a frozen robot shown silent within 5 s");
        println!("frozen robot shown silent after {:.2} s", seen.as_secs_f64());
        assert!(seen < Duration::from_secs(3), "{seen:?}");
        let back = Instant::now();
        while tokio::task::block_in_place(silent).as_deref() != Some("alive") {
            assert!(back.elapsed() < Duration::from_secs(10), "robot alive again after SIGCONT");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    });

    // The planner killed while the CLI waits for its exam: the CLI says so at once; the
    // restarted planner reports the exam as interrupted.
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut waiting = Command::new(AORTA)
        .args(["exam", "start", "--patient", "IT-0302", "--wait", "--timeout-s", "600"])
        .args(["--connect", &endpoint, "--site", "it", "--cell", cell])
        .stderr(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let db = dir.path().join(".aorta/exams.sqlite");
    let deadline = Instant::now() + Duration::from_secs(30);
    let id = loop {
        let store = ExamStore::open(&db).unwrap();
        let running = store.list().unwrap().into_iter().find(|id| store.get(id).is_ok_and(|r| r.state == "running"));
        if let Some(id) = running {
            break id;
        }
        assert!(Instant::now() < deadline, "no running exam");
        std::thread::sleep(Duration::from_millis(100));
    };
    std::thread::sleep(Duration::from_millis(500));
    kill("planner", rustix::process::Signal::KILL, up_pid(&up, "planner"));
    let killed = Instant::now();
    let out = loop {
        if let Some(status) = waiting.try_wait().unwrap() {
            break status;
        }
        assert!(
            killed.elapsed() < Duration::from_secs(15),
            "aorta exam start --wait still waits after the planner died"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let noticed = killed.elapsed();
    let mut err = String::new();
    std::io::Read::read_to_string(&mut waiting.stderr.take().unwrap(), &mut err).unwrap();
    assert!(!out.success() && err.contains("the planner stopped"), "{err}");
    println!("aorta exam start --wait noticed the planner's death after {:.2} s", noticed.as_secs_f64());
    let report = report_via_api(http, &session, &id, Duration::from_secs(30));
    assert_eq!(report["outcome"], "aborted", "{report}");
    assert!(report["reason"].as_str().unwrap_or_default().contains("interrupted"), "{report}");
    assert!(up.0.still_running(), "aorta up keeps running:\n{}", up.0.log_text());
    drop(up);
}

/// A router configuration like the loopback one, accepting at most `sessions` sessions.
fn small_router_config(dir: &Path, sessions: usize) -> std::path::PathBuf {
    let base = std::fs::read_to_string(repo().join("deploy/router/loopback.json5")).unwrap();
    let text = base.replace("max_sessions: 256", &format!("max_sessions: {sessions}"));
    assert_ne!(text, base, "the loopback profile sets max_sessions");
    let path = dir.join("small-router.json5");
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn a_router_full_of_idle_sessions_gives_tools_a_clear_error() {
    let dir = tempfile::tempdir().expect("tempdir");
    let port = free_port();
    let listen = format!("tcp/127.0.0.1:{port}");
    let config = small_router_config(dir.path(), 3);
    let cfg = format!("zenoh.config_file={}", config.display());
    let _router = Proc::spawn(AORTA, &["router", "--listen", &listen, "--set", &cfg], dir.path(), "router");
    rt().block_on(async {
        // Idle clients take every session the router accepts.
        let mut idle = Vec::new();
        let deadline = Instant::now() + Duration::from_secs(20);
        while idle.len() < 3 {
            match zenoh::open(client_config(port, "it", "full").zenoh_config().unwrap()).await {
                Ok(s) => idle.push(s),
                Err(_) => {
                    assert!(Instant::now() < deadline, "router not up");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            }
        }
        for args in [&["exam", "start", "--patient", "IT-0401"][..], &["status"][..]] {
            let began = Instant::now();
            // Killed after 30 s: before, the tool retried for ever without a word.
            let out = tokio::task::block_in_place(|| {
                let mut child = Command::new(AORTA)
                    .args(args)
                    .args(["--connect", &listen, "--site", "it", "--cell", "full"])
                    .stdout(std::process::Stdio::piped())
                    .stderr(std::process::Stdio::piped())
                    .spawn()
                    .unwrap();
                while child.try_wait().unwrap().is_none() && began.elapsed() < Duration::from_secs(30) {
                    std::thread::sleep(Duration::from_millis(50));
                }
                let _ = child.kill();
                child.wait_with_output().unwrap()
            });
            let took = began.elapsed();
            let err = String::from_utf8_lossy(&out.stderr);
            println!(
                "aorta {}: exit {:?} after {:.1} s: {}",
                args[0],
                out.status.code(),
                took.as_secs_f64(),
                err.trim()
            );
            assert!(!out.status.success(), "aorta {args:?} with no session left: {err}");
            assert!(err.contains("max_sessions"), "the error names the limit: {err}");
            assert!(took < Duration::from_secs(30), "gave up in bounded time: {took:?}");
        }
        for s in idle {
            let _ = s.close().await;
        }
    });
}
