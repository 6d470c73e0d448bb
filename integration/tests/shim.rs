//! The C shim end to end: gcc compiles `services/shim/examples/robot_controller.c` against
//! `aorta_shim.h` and `libaorta_shim.so`; the C controller then runs against a real `aorta router`
//! and a Rust node on loopback that commands it like the MPC does.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use aorta_proto::{Topic, v1};
use aorta_runtime::{Node, Shutdown};

mod common;
use common::*;

/// The directory holding `libaorta_shim.so` (Cargo builds it as a dependency of this package,
/// next to this test binary).
fn shim_lib_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let deps = exe.parent().unwrap().to_path_buf();
    for dir in [deps.clone(), deps.parent().unwrap().to_path_buf()] {
        if dir.join("libaorta_shim.so").exists() {
            return dir;
        }
    }
    panic!("libaorta_shim.so not found next to {}", exe.display());
}

fn compile(out: &Path) {
    let lib = shim_lib_dir();
    let status = Command::new("gcc")
        .args(["-std=c11", "-Wall", "-Wextra", "-Werror", "-pedantic", "-I"])
        .arg(repo().join("services/shim/include"))
        .arg(repo().join("services/shim/examples/robot_controller.c"))
        .arg("-L")
        .arg(&lib)
        .arg(format!("-Wl,-rpath,{}", lib.display()))
        .args(["-laorta_shim", "-lpthread", "-lm", "-o"])
        .arg(out)
        .status()
        .expect("gcc (the test suite installs it: integration/run-tests)");
    assert!(status.success(), "gcc failed");
}

#[test]
fn c_robot_controller_runs_on_the_shim_against_the_rust_services() {
    let dir = tempfile::tempdir().unwrap();
    let exe = dir.path().join("robot_controller");
    compile(&exe);

    // A broken configuration is a clear error from aorta_open, not a crash.
    let out = Command::new(&exe).args(["nonsense", "it", "shim", "1"]).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("aorta_open") && err.contains("\"nonsense\" has no protocol"), "{err}");

    let port = free_port();
    let (site, cell) = ("it", "shim");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let _router = router(port, site, cell, dir.path());
    let controller = std::process::Command::new(&exe)
        .args([endpoint.as_str(), site, cell, "6"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();

    rt().block_on(async {
        let node = Node::start("mpc-stand-in", &client_config(port, site, cell), Shutdown::new()).await.unwrap();
        let states: Arc<Mutex<Vec<v1::RobotState>>> = Arc::default();
        let s = states.clone();
        let _sub = node
            .subscribe(Topic::RobotState, move |m: v1::RobotState| {
                if m.driver == "shim" {
                    s.lock().unwrap().push(m);
                }
            })
            .await
            .unwrap();
        let last = || states.lock().unwrap().last().cloned();
        let x = |s: &v1::RobotState| s.ee_pose.as_ref().and_then(|p| p.position).map_or(f64::NAN, |p| p.x);
        eventually(Duration::from_secs(15), "state from the C controller", || last().is_some()).await;
        let s0 = last().unwrap();
        assert_eq!(s0.mode, v1::RobotMode::Idle as i32);
        assert_eq!(s0.joint_names.len(), 7);
        assert_eq!(s0.joint_names[0], "lbr_A1");

        // Twists from the Rust side reach the C callback; the controller moves and reports TWIST.
        let twists = node.publisher::<v1::TwistCommand>(Topic::TwistCommand).await.unwrap();
        let x0 = x(&s0);
        let start = Instant::now();
        let mut seq = 0;
        while start.elapsed() < Duration::from_millis(600) {
            seq += 1;
            twists.put(&twist(0.1, seq)).await.unwrap();
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        let moving = last().unwrap();
        assert_eq!(moving.mode, v1::RobotMode::Twist as i32);
        let dx = x(&moving) - x0;
        assert!((0.03..0.09).contains(&dx), "moved {dx} m at 0.1 m/s for 0.6 s");

        // Its watchdog holds after 50 ms without a fresh twist.
        eventually(Duration::from_secs(1), "watchdog HOLD", || {
            last()
                .is_some_and(|s| s.mode == v1::RobotMode::Hold as i32 && s.faults.iter().any(|f| f.code == "watchdog"))
        })
        .await;

        // A malformed and a NaN twist never reach the C code; they are counted by the shim.
        send_bad_twists(&node, seq + 1).await;

        // E-stop reaches the controller.
        let estops = node.publisher::<v1::EStop>(Topic::EStop).await.unwrap();
        let e = estop(true, "shim test");
        estops.put(&e).await.unwrap();
        eventually(Duration::from_secs(2), "ESTOP from the C controller", || {
            last().is_some_and(|s| s.mode == v1::RobotMode::Estop as i32)
        })
        .await;
        node.close().await;
    });

    let out = controller.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    let field = |name: &str| -> i64 {
        stdout
            .split_whitespace()
            .find_map(|kv| kv.strip_prefix(&format!("{name}=")))
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("{name} missing from {stdout}"))
    };
    assert!(field("twists") >= 40, "{stdout}");
    assert_eq!(field("estops"), 1, "{stdout}");
    assert!(field("published") >= 500, "{stdout}");
    assert_eq!(field("publish_errors"), 0);
    assert_eq!(field("rejected"), 2, "both bad twists counted: {stdout}");
    assert!(stderr.contains("e-stop engaged by it (shim test)"), "{stderr}");
}

/// The exam of `planner_service.rs` with the robot service replaced by the C controller: it
/// moves the probe from the MPC's twists and reads its force sensor from a simulated abdomen
/// (P017's skin plane and stiffness), `aorta sim scanner` images P017 at the pose the C
/// controller publishes, and perception, tracker, mpc and planner run as always.
#[test]
fn a_whole_exam_runs_with_the_c_controller_as_the_robot() {
    let dir = tempfile::tempdir().unwrap();
    let exe = dir.path().join("robot_controller");
    compile(&exe);
    let _turn = exam_turn();
    let port = free_port();
    let (site, cell) = ("it", "shim-exam");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let _router = router(port, site, cell, dir.path());
    // Navel (skin) at z = 0.25 m and P017's 0.45 N/mm, as the sim robot's defaults place it.
    let controller = Proc::spawn(
        &exe.display().to_string(),
        &[&endpoint, site, cell, "300", "0.25", "0.45"],
        dir.path(),
        "controller",
    );
    let _scanner = Proc::spawn(
        AORTA,
        &["sim", "scanner", "--connect", &endpoint, "--site", site, "--cell", cell],
        dir.path(),
        "scanner",
    );
    let _perception = service("perception", port, site, cell, &[], dir.path());
    let _tracker = service("tracker", port, site, cell, &[], dir.path());
    let _mpc = service("mpc", port, site, cell, &[], dir.path());
    let db = dir.path().join("exams.sqlite");
    let planner = planner(port, site, cell, &db, dir.path());

    let report = rt().block_on(async {
        let node = Node::start("tester", &client_config(port, site, cell), Shutdown::new()).await.unwrap();
        let (_r, mut reports) = node.subscribe_queue::<v1::ExamReport>(Topic::ExamReport, 4).await.unwrap();
        let (_s, states) = node.subscribe_latest::<v1::RobotState>(Topic::RobotState).await.unwrap();
        let id = start_exam(&node, "SHIM-0001").await;
        let report = tokio::time::timeout(Duration::from_secs(150), async {
            loop {
                if let Some(r) = reports.recv().await
                    && r.exam_id == id
                {
                    return r;
                }
            }
        })
        .await
        .unwrap_or_else(|_| panic!("no report within 150 s:\n{}", tail(&dir.path().join("planner.log"), 30)));
        let s = states.borrow().clone().expect("robot state");
        assert_eq!(s.driver, "shim", "the robot on the network is the C controller");
        node.close().await;
        report
    });
    println!(
        "exam on the C controller: {:?}, MEC {:.2} mm, minor {:.2} mm, {} iterations, max force {:.1} N, {:.1} s",
        v1::ExamOutcome::try_from(report.outcome),
        report.mec_diameter_mm,
        report.minor_diameter_mm,
        report.iterations,
        report.max_force_n,
        (report.finished_ns - report.started_ns) as f64 * 1e-9
    );
    assert_eq!(report.outcome, v1::ExamOutcome::Measured as i32, "{report:?}\n{}", planner.log_text());
    // P017's aorta is 20.6–20.7 mm across (its file); the sim robot's exams read 20.4–20.8 on
    // the minor axis (simulate-exam, seeds 1–4).
    assert!((report.minor_diameter_mm - 20.6).abs() < 1.5, "{report:?}");
    assert!(report.max_force_n > 1.0 && report.max_force_n <= 20.0 * 1.25, "{report:?}");
    let mut controller = controller;
    assert!(controller.still_running(), "{}", controller.log_text());
}
