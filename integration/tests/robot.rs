//! The robot service end to end: `aorta router` + `aorta robot` (sim driver) as real processes,
//! a test node commanding it over zenoh.
#![allow(clippy::unwrap_used)]

use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use aorta_proto::{Topic, v1};
use aorta_runtime::{Node, Shutdown};
use prost::Message;

mod common;
use common::*;

type Latest<M> = Arc<Mutex<Vec<M>>>;

fn twist(vx: f64, seq: u64) -> v1::TwistCommand {
    v1::TwistCommand {
        header: Some(v1::Header { stamp_ns: aorta_runtime::now_ns(), seq, frame_id: "base".into() }),
        twist: Some(v1::Twist {
            linear: Some(v1::Vector3 { x: vx, y: 0.0, z: 0.0 }),
            angular: Some(v1::Vector3 { x: 0.0, y: 0.0, z: 0.0 }),
        }),
        source: "it".into(),
    }
}

fn estop(engaged: bool) -> v1::EStop {
    v1::EStop {
        header: Some(v1::Header { stamp_ns: aorta_runtime::now_ns(), seq: 1, frame_id: String::new() }),
        engaged,
        source: "it".into(),
        reason: "test".into(),
    }
}

fn last<M: Clone>(v: &Latest<M>) -> Option<M> {
    v.lock().unwrap().last().cloned()
}

fn x_of(s: &v1::RobotState) -> f64 {
    s.ee_pose.as_ref().and_then(|p| p.position.as_ref()).map_or(f64::NAN, |p| p.x)
}

#[test]
fn sim_robot_publishes_state_frames_diagnostics_and_obeys_the_safety_layer() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let (site, cell) = ("it", "robot");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let _router = router(port, site, cell, dir.path());
    let mut robot = Proc::spawn(
        AORTA,
        &["robot", "--connect", &endpoint, "--site", site, "--cell", cell, "--set", "service.scanner_threads=1"],
        dir.path(),
        "robot",
    );

    rt().block_on(async {
        let node = Node::start("tester", &client_config(port, site, cell), Shutdown::new()).await.unwrap();
        let states: Latest<v1::RobotState> = Arc::default();
        let frames: Latest<v1::UltrasoundFrame> = Arc::default();
        let diags: Latest<v1::RobotDiagnostics> = Arc::default();
        let (s, f, d) = (states.clone(), frames.clone(), diags.clone());
        let _s = node.subscribe(Topic::RobotState, move |m: v1::RobotState| s.lock().unwrap().push(m)).await.unwrap();
        let _f = node
            .subscribe(Topic::UltrasoundFrame, move |m: v1::UltrasoundFrame| f.lock().unwrap().push(m))
            .await
            .unwrap();
        let _d = node
            .subscribe(Topic::RobotDiagnostics, move |m: v1::RobotDiagnostics| d.lock().unwrap().push(m))
            .await
            .unwrap();
        eventually(Duration::from_secs(20), "robot state, frames and diagnostics", || {
            !states.lock().unwrap().is_empty()
                && !frames.lock().unwrap().is_empty()
                && !diags.lock().unwrap().is_empty()
        })
        .await;

        // State: the sim KUKA at home, 30 mm over the navel (0.55, 0, 0.25), idle.
        let s0 = last(&states).unwrap();
        assert_eq!(s0.driver, "sim");
        assert_eq!(s0.joint_positions.len(), 7);
        assert_eq!(s0.mode, v1::RobotMode::Idle as i32, "{:?}", s0.faults);
        let p = s0.ee_pose.as_ref().and_then(|p| p.position).unwrap();
        assert!((p.x - 0.55).abs() < 1e-3 && p.y.abs() < 1e-3 && (p.z - 0.28).abs() < 1e-3, "{p:?}");
        assert_eq!(s0.force_cap_n, 20.0);

        // Rates: 100 Hz state, 30 Hz frames.
        let (n_s, n_f) = (states.lock().unwrap().len(), frames.lock().unwrap().len());
        tokio::time::sleep(Duration::from_secs(2)).await;
        let state_hz = (states.lock().unwrap().len() - n_s) as f64 / 2.0;
        let frame_hz = (frames.lock().unwrap().len() - n_f) as f64 / 2.0;
        assert!((70.0..=130.0).contains(&state_hz), "robot/state at {state_hz} Hz");
        assert!((10.0..=40.0).contains(&frame_hz), "us/frame at {frame_hz} Hz");
        let fr = last(&frames).unwrap();
        assert_eq!(fr.pixels.len(), (fr.width * fr.height) as usize);
        assert!(fr.probe_pose.is_some() && fr.mm_per_px > 0.0);
        let d = last(&diags).unwrap();
        assert_eq!(d.loop_period_nominal_s, 0.001);
        assert!(d.loop_period_p50_s > 0.0009 && d.loop_period_p50_s < 0.002, "{d:?}");

        // Twist at 100 Hz for 0.5 s moves the TCP along +x (speed clamped to 0.25 m/s: 0.5 m/s asked).
        let twists = node.publisher::<v1::TwistCommand>(Topic::TwistCommand).await.unwrap();
        let x0 = x_of(&last(&states).unwrap());
        let mut seq = 0;
        let mut saw_twist = false;
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_millis(500) {
            seq += 1;
            twists.put(&twist(0.5, seq)).await.unwrap();
            saw_twist |= last(&states).is_some_and(|s| s.mode == v1::RobotMode::Twist as i32);
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        assert!(saw_twist, "mode TWIST while commands flow");
        let moved = x_of(&last(&states).unwrap()) - x0;
        assert!(moved > 0.05 && moved < 0.25 * 0.6, "moved {moved} m in 0.5 s");
        let top_speed = states
            .lock()
            .unwrap()
            .iter()
            .filter_map(|s| s.ee_twist.as_ref().and_then(|t| t.linear))
            .map(|v| (v.x * v.x + v.y * v.y + v.z * v.z).sqrt())
            .fold(0.0, f64::max);
        assert!(top_speed <= 0.25 + 1e-9, "EE speed {top_speed}");

        // Watchdog: no fresh twist for 50 ms while moving → HOLD.
        eventually(Duration::from_millis(500), "watchdog hold", || {
            last(&states)
                .is_some_and(|s| s.mode == v1::RobotMode::Hold as i32 && s.faults.iter().any(|f| f.code == "watchdog"))
        })
        .await;

        // Malformed input never moves the robot and does not crash it.
        let key = node.keys().topic(Topic::TwistCommand);
        node.session().put(key.clone(), vec![0xFFu8, 0xFF, 0xFF, 0x0F]).await.unwrap();
        let mut nan = twist(0.1, seq + 1);
        nan.twist.as_mut().and_then(|t| t.linear.as_mut()).unwrap().x = f64::NAN;
        node.session().put(key, nan.encode_to_vec()).await.unwrap();
        tokio::time::sleep(Duration::from_millis(200)).await;
        let held = last(&states).unwrap();
        assert_eq!(held.mode, v1::RobotMode::Hold as i32);
        assert!(robot.still_running());

        // E-stop: latched; twists are rejected and the arm does not move; reset → IDLE.
        let estops = node.publisher::<v1::EStop>(Topic::EStop).await.unwrap();
        estops.put(&estop(true)).await.unwrap();
        eventually(Duration::from_secs(2), "ESTOP", || {
            last(&states).is_some_and(|s| s.mode == v1::RobotMode::Estop as i32)
        })
        .await;
        let frozen = last(&states).unwrap().joint_positions;
        for _ in 0..30 {
            seq += 1;
            twists.put(&twist(0.1, seq)).await.unwrap();
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        let s = last(&states).unwrap();
        assert_eq!(s.mode, v1::RobotMode::Estop as i32);
        assert_eq!(s.joint_positions, frozen, "nothing moves under e-stop");
        estops.put(&estop(false)).await.unwrap();
        eventually(Duration::from_secs(2), "reset to IDLE", || {
            last(&states).is_some_and(|s| s.mode == v1::RobotMode::Idle as i32)
        })
        .await;

        // The safety layer counted the twists refused under e-stop.
        eventually(Duration::from_secs(3), "rejections in diagnostics", || {
            last(&diags).is_some_and(|d| d.commands_rejected >= 30 && d.speed_clamps > 0)
        })
        .await;
        node.close().await;
    });
    robot.signal(rustix::process::Signal::TERM);
    let status = robot.wait_exit(Duration::from_secs(5)).expect("robot exits on SIGTERM");
    let log = robot.log_text();
    assert!(status.success(), "{status}: {log}");
    assert!(log.contains("dropped message"), "wire rejects logged: {log}");
}

#[test]
fn robot_configuration_errors_name_the_key() {
    let cases: [(&[&str], &[&str]); 4] = [
        (&["--set", "service.safety.force_cap_n=150"], &["force_cap_n", "ISO/TS 15066"]),
        (&["--set", "service.patient=/nonexistent/patient.json"], &["service.patient", "/nonexistent/patient.json"]),
        (&["--set", "service.model=/nonexistent.urdf"], &["service.model"]),
        (&["--set", "service.loop_rate_hz=5"], &["service.loop_rate_hz"]),
    ];
    for (args, needles) in cases {
        let out = Command::new(AORTA).args(["robot", "--connect", "tcp/127.0.0.1:9"]).args(args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} was accepted");
        for n in needles {
            assert!(err.contains(n), "{args:?}: {n:?} not in {err}");
        }
    }
}
