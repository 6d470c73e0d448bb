//! The planner service end to end: router, sim robot, perception, tracker, mpc and planner as
//! real processes (the MPC moves the probe); a test node commands exams on `exam/command` and
//! reads `planner/status`, `exam/report`, `robot/state` and `mpc/diag`;
//! the exam record is read back from the real SQLite file — also after the planner was killed
//! with SIGKILL mid-exam.
#![allow(clippy::unwrap_used)]

use std::sync::{Arc, Mutex};
use std::time::Duration;

use aorta_planner::store::ExamStore;
use aorta_proto::{Topic, v1};
use aorta_runtime::{Node, QueryError, Shutdown};

mod common;
use common::*;

#[test]
fn an_exam_over_zenoh_measures_the_aorta_and_is_recorded() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("exams.sqlite");
    let (site, cell) = ("it", "planner-e2e");
    let system = exam_system(dir.path(), site, cell, true, &db);
    let (port, planner) = (system.port, &system.planner);
    rt().block_on(async {
        let node = Node::start("tester", &client_config(port, site, cell), Shutdown::new()).await.unwrap();
        let reports: Arc<Mutex<Vec<v1::ExamReport>>> = Default::default();
        let states: Arc<Mutex<Vec<i32>>> = Default::default();
        let modes: Arc<Mutex<Vec<i32>>> = Default::default();
        let diags: Arc<Mutex<Vec<v1::MpcDiagnostics>>> = Default::default();
        let (r, s, m, d) = (reports.clone(), states.clone(), modes.clone(), diags.clone());
        let _a = node.subscribe(Topic::ExamReport, move |m: v1::ExamReport| r.lock().unwrap().push(m)).await.unwrap();
        let _b =
            node.subscribe(Topic::ExamStatus, move |m: v1::ExamStatus| s.lock().unwrap().push(m.state)).await.unwrap();
        let _c =
            node.subscribe(Topic::RobotState, move |x: v1::RobotState| m.lock().unwrap().push(x.mode)).await.unwrap();
        let _d = node
            .subscribe(Topic::MpcDiagnostics, move |x: v1::MpcDiagnostics| d.lock().unwrap().push(x))
            .await
            .unwrap();

        // Refusals: a name is not a pseudonym (refused by validation, field named); nothing to abort.
        match ask(&node, &start_request("John Smith")).await {
            Err(QueryError::Invalid(e)) => assert!(e.to_string().contains("patient_pseudonym"), "{e}"),
            other => panic!("a name as pseudonym must be refused: {other:?}"),
        }
        let abort = exam_command(v1::exam_command::Command::Abort(v1::AbortExam {
            exam_id: String::new(),
            reason: String::new(),
        }));
        let mut refused = None;
        for _ in 0..100 {
            match ask(&node, &abort).await {
                Ok(r) => {
                    refused = Some(r);
                    break;
                }
                Err(_) => tokio::time::sleep(Duration::from_millis(200)).await,
            }
        }
        let refused = refused.expect("planner answers");
        assert!(!refused.accepted && refused.message.contains("no exam"), "{refused:?}");

        let id = start_exam(&node, "IT-0001").await;
        assert!(id.starts_with("EX-"));
        let again = ask(&node, &start_request("IT-0002")).await.unwrap();
        assert!(!again.accepted && again.message.contains("already running"), "{again:?}");

        eventually(Duration::from_secs(180), "the exam report", || !reports.lock().unwrap().is_empty()).await;
        let report = reports.lock().unwrap()[0].clone();
        assert_eq!(report.exam_id, id);
        assert_eq!(report.patient_pseudonym, "IT-0001");
        assert_eq!(report.outcome, v1::ExamOutcome::Measured as i32, "{report:?}\n{}", planner.log_text());
        // The built-in patient P017 measures about 20–21 mm where the exam starts.
        assert!((report.minor_diameter_mm - 20.7).abs() < 3.0, "{report:?}");
        assert_eq!(report.classification, v1::AortaClassification::Normal as i32);
        assert!(report.max_force_n > 0.5 && report.max_force_n <= 25.0, "{report:?}");
        let idle = v1::ExamState::Idle as i32;
        eventually(Duration::from_secs(5), "idle after the exam", || states.lock().unwrap().last() == Some(&idle))
            .await;
        let seen = states.lock().unwrap().clone();
        for state in [v1::ExamState::Searching, v1::ExamState::Measuring, v1::ExamState::Done] {
            assert!(seen.contains(&(state as i32)), "{state:?} never published: {seen:?}");
        }
        // The MPC moved the probe: its twists drove the robot, both layers solved, no clamp was
        // needed, and it stands still once the retraction is done and the reference stops.
        assert!(modes.lock().unwrap().contains(&(v1::RobotMode::Twist as i32)), "{}", system.mpc.log_text());
        {
            let ds = diags.lock().unwrap();
            let driving: Vec<&v1::MpcDiagnostics> = ds.iter().filter(|d| d.commanding).collect();
            assert!(driving.len() > 10, "mpc/diag commanding during the exam\n{}", system.mpc.log_text());
            let solved =
                |d: &v1::MpcDiagnostics, layer: u32| d.layers.iter().any(|l| l.layer == layer && l.solve_time_s > 0.0);
            assert!(driving.iter().all(|d| solved(d, 2)), "layer 2 solves every period");
            // Layer 1 runs on its own thread: its first plan may come after the first command.
            assert!(driving.iter().any(|d| solved(d, 1)), "layer 1 plans");
            assert!(ds.iter().all(|d| d.clamp_count == 0), "no last-resort clamp");
        }
        eventually(Duration::from_secs(15), "zero velocity after the exam, with the reason", || {
            diags.lock().unwrap().last().is_some_and(|d| !d.commanding && d.reason.contains("planner reference"))
        })
        .await;

        let store = ExamStore::open(&db).unwrap();
        let rec = store.get(&id).unwrap();
        assert_eq!(rec.state, "done");
        assert_eq!(rec.pseudonym, "IT-0001");
        assert!((rec.minor_diameter_mm.unwrap() - report.minor_diameter_mm).abs() < 1e-9);
        assert!(rec.classification.as_deref() == Some("normal") && rec.recommendation.is_some());
        assert!(rec.transitions.len() >= 4, "{:?}", rec.transitions);
        assert!(rec.configuration.contains("grid") && !rec.software_version.is_empty());
        let png = store.best_frame(&id).unwrap().expect("the best frame is stored");
        assert_eq!(&png[1..4], b"PNG");

        // Abort mid-exam: reported and recorded as aborted, with who asked.
        let second = start_exam(&node, "IT-0003").await;
        tokio::time::sleep(Duration::from_millis(800)).await;
        let abort = exam_command(v1::exam_command::Command::Abort(v1::AbortExam {
            exam_id: second.clone(),
            reason: "patient moved".into(),
        }));
        let r = ask(&node, &abort).await.unwrap();
        assert!(r.accepted, "{r:?}");
        eventually(Duration::from_secs(10), "the abort report", || reports.lock().unwrap().len() == 2).await;
        let aborted = reports.lock().unwrap()[1].clone();
        assert_eq!(aborted.outcome, v1::ExamOutcome::Aborted as i32);
        assert!(aborted.reason.contains("patient moved") && aborted.reason.contains("integration-test"), "{aborted:?}");
        assert_eq!(store.get(&second).unwrap().state, "aborted");
        node.close().await;
    });
}

#[test]
fn a_planner_killed_mid_exam_leaves_a_record_read_as_interrupted() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("exams.sqlite");
    let _turn = exam_turn();
    let port = free_port();
    let (site, cell) = ("it", "planner-kill");
    let _router = router(port, site, cell, dir.path());
    let _robot = service("robot", port, site, cell, &["--set", "service.shm_frames=false"], dir.path());
    let _tracker = service("tracker", port, site, cell, &[], dir.path());
    let _mpc = service("mpc", port, site, cell, &[], dir.path());
    let mut first = planner(port, site, cell, &db, dir.path());
    rt().block_on(async {
        let node = Node::start("tester", &client_config(port, site, cell), Shutdown::new()).await.unwrap();
        let paused: Arc<Mutex<bool>> = Default::default();
        let p = paused.clone();
        let _s = node
            .subscribe(Topic::ExamStatus, move |m: v1::ExamStatus| {
                if m.state == v1::ExamState::Paused as i32 {
                    *p.lock().unwrap() = true;
                }
            })
            .await
            .unwrap();
        // No perception service: the exam pauses when frames are wanted and none are measured.
        let id = start_exam(&node, "IT-0021").await;
        eventually(Duration::from_secs(30), "the exam pausing without perception", || *paused.lock().unwrap()).await;
        // Perception comes back: the exam resumes by itself.
        let resumed: Arc<Mutex<bool>> = Default::default();
        let r = resumed.clone();
        let _r = node
            .subscribe(Topic::ExamStatus, move |m: v1::ExamStatus| {
                if m.state != v1::ExamState::Paused as i32 && m.message == "resumed" {
                    *r.lock().unwrap() = true;
                }
            })
            .await
            .unwrap();
        let _perception = service("perception", port, site, cell, &[], dir.path());
        eventually(Duration::from_secs(60), "the exam resuming", || *resumed.lock().unwrap()).await;
        first.signal(rustix::process::Signal::KILL);
        first.wait_exit(Duration::from_secs(10)).expect("killed");
        {
            let store = ExamStore::open(&db).unwrap();
            let rec = store.get(&id).unwrap();
            assert_eq!(rec.state, "running", "a kill gives the planner no chance to close the record");
            assert!(rec.transitions.iter().any(|t| t.1 == "paused"), "{:?}", rec.transitions);
            assert!(rec.transitions.iter().any(|t| t.2 == "resumed"), "{:?}", rec.transitions);
        }
        let second = planner(port, site, cell, &db, dir.path());
        let mut rec = None;
        for _ in 0..150 {
            let store = ExamStore::open(&db).unwrap();
            let r = store.get(&id).unwrap();
            if r.state != "running" {
                rec = Some(r);
                break;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        let rec = rec.unwrap_or_else(|| panic!("still running after the restart: {}", second.log_text()));
        assert_eq!(rec.state, "interrupted");
        assert!(rec.finished_ns.is_some() && rec.reason.as_deref().is_some_and(|r| r.contains("planner stopped")));
        assert!(second.log_text().contains("interrupted"), "{}", second.log_text());
        // The restarted planner takes new exams.
        let next = start_exam(&node, "IT-0022").await;
        assert_ne!(next, id);
        node.close().await;
    });
}

#[test]
fn deploy_files_document_the_defaults_and_bad_settings_are_named() {
    let root = repo();
    for (svc, file) in [
        ("planner", "deploy/planner/service.toml"),
        ("recorder", "deploy/recorder/service.toml"),
        ("mpc", "deploy/mpc/service.toml"),
        ("tracker", "deploy/tracker/service.toml"),
        ("gateway", "deploy/gateway/service.toml"),
    ] {
        let print = |extra: &[&str]| {
            let o = std::process::Command::new(AORTA)
                .arg(svc)
                .args(extra)
                .arg("--print-config")
                .current_dir(&root)
                .output()
                .unwrap();
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            String::from_utf8(o.stdout).unwrap()
        };
        assert_eq!(print(&["--config", file]), print(&[]), "{file} must show every key with its default");
    }
    let dir = tempfile::tempdir().unwrap();
    let o = std::process::Command::new(AORTA)
        .args(["planner", "--connect", "tcp/127.0.0.1:9", "--set", "service.exam.grid.layers=0"])
        .current_dir(dir.path())
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("grid.layers"), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn aorta_exam_start_wait_prints_the_report_and_abort_without_an_exam_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("exams.sqlite");
    let (site, cell) = ("it", "planner-cli");
    let system = exam_system(dir.path(), site, cell, true, &db);
    let endpoint = format!("tcp/127.0.0.1:{}", system.port);
    let exam = |args: &[&str]| {
        std::process::Command::new(AORTA)
            .arg("exam")
            .args(args)
            .args(["--connect", &endpoint, "--site", site, "--cell", cell])
            .output()
            .unwrap()
    };
    // The planner needs a moment for the robot's first state: retry while it says so.
    let mut out = exam(&["start", "--patient", "IT-0023", "--wait", "--timeout-s", "120"]);
    for _ in 0..50 {
        let err = String::from_utf8_lossy(&out.stderr).into_owned();
        if out.status.success() || !(err.contains("robot state") || err.contains("no reply")) {
            break;
        }
        std::thread::sleep(Duration::from_millis(300));
        out = exam(&["start", "--patient", "IT-0023", "--wait", "--timeout-s", "120"]);
    }
    let err = String::from_utf8_lossy(&out.stderr);
    let faults = |p: &Proc| p.log_text().lines().filter(|l| l.contains("WARN")).collect::<Vec<_>>().join("\n");
    let logs = || format!("robot: {}\nmpc: {}", faults(&system.robot), faults(&system.mpc));
    assert!(out.status.success(), "{err}\n{}", logs());
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["outcome"], "measured", "{report}\n{}", logs());
    assert_eq!(report["patient_pseudonym"], "IT-0023");
    assert!(err.contains("Measuring"), "progress lines on stderr: {err}");
    let out = exam(&["abort"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no exam is running"));
    let out = exam(&["start", "--patient", "Jane Doe"]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("patient_pseudonym"));
}
