//! The robot service end to end: `aorta router` + `aorta robot` (sim driver) as real processes,
//! a test node commanding it over zenoh.
#![allow(clippy::unwrap_used)]

use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use aorta_proto::{Topic, v1};
use aorta_runtime::{Node, Shutdown};

mod common;
use common::*;

type Latest<M> = Arc<Mutex<Vec<M>>>;

fn last<M: Clone>(v: &Latest<M>) -> Option<M> {
    v.lock().unwrap().last().cloned()
}

/// FNV-1a of a frame's pixels.
fn checksum(px: &[u8]) -> u64 {
    px.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ u64::from(*b)).wrapping_mul(0x100_0000_01b3))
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

    // A same-host consumer of the zero-copy frames (iceoryx2), as perception would be.
    let shm_frames: Latest<(u64, u32, u32, u64)> = Arc::default();
    let shm_stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let shm_thread = {
        let (frames, stop) = (shm_frames.clone(), shm_stop.clone());
        let keys = aorta_proto::KeySpace::new(site, cell).unwrap();
        std::thread::spawn(move || {
            let sub = aorta_runtime::shm::FrameSubscriber::new(&keys).unwrap();
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                sub.drain(|h, px| frames.lock().unwrap().push((h.seq, h.width, h.height, checksum(px)))).unwrap();
                std::thread::sleep(Duration::from_millis(5));
            }
        })
    };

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

        // Rates: states every 10th loop period, frames scheduled at 30 Hz. Their sequence
        // numbers over the stamps give the schedule; how many arrive is only checked for being
        // alive, because a loaded machine makes the scanner drop frames (by design, never
        // control periods). Timing figures live in `aorta bench robot` and `robot/diag`.
        let (n_s, n_f) = (states.lock().unwrap().len(), frames.lock().unwrap().len());
        let f0 = last(&frames).unwrap().header.unwrap();
        tokio::time::sleep(Duration::from_secs(2)).await;
        let state_hz = (states.lock().unwrap().len() - n_s) as f64 / 2.0;
        let frame_hz = (frames.lock().unwrap().len() - n_f) as f64 / 2.0;
        let f1 = last(&frames).unwrap().header.unwrap();
        let scheduled_hz = (f1.seq - f0.seq) as f64 / ((f1.stamp_ns - f0.stamp_ns) as f64 * 1e-9);
        assert!((25.0..=35.0).contains(&scheduled_hz), "frames scheduled at {scheduled_hz} Hz");
        assert!((40.0..=130.0).contains(&state_hz), "robot/state at {state_hz} Hz");
        assert!((3.0..=35.0).contains(&frame_hz), "us/frame delivered at {frame_hz} Hz");
        let fr = last(&frames).unwrap();
        assert_eq!(fr.pixels.len(), (fr.width * fr.height) as usize);
        assert!(fr.probe_pose.is_some() && fr.mm_per_px > 0.0);
        // The same frames arrived through shared memory, byte for byte.
        let zenoh_frames: Vec<(u64, u64)> = frames
            .lock()
            .unwrap()
            .iter()
            .map(|f| (f.header.as_ref().map_or(0, |h| h.seq), checksum(&f.pixels)))
            .collect();
        let shm = shm_frames.lock().unwrap().clone();
        assert!(shm.len() >= 10, "{} frames through shared memory", shm.len());
        let matched = shm
            .iter()
            .filter(|(seq, w, h, sum)| {
                *w == fr.width && *h == fr.height && zenoh_frames.iter().any(|(zs, zsum)| zs == seq && zsum == sum)
            })
            .count();
        assert!(matched >= 10, "{matched} of {} shared-memory frames equal their zenoh twin", shm.len());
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
        send_bad_twists(&node, seq + 1).await;
        tokio::time::sleep(Duration::from_millis(200)).await;
        let held = last(&states).unwrap();
        assert_eq!(held.mode, v1::RobotMode::Hold as i32);
        assert!(robot.still_running());

        // E-stop: latched; twists are rejected and the arm does not move; reset → IDLE.
        let estops = node.publisher::<v1::EStop>(Topic::EStop).await.unwrap();
        estops.put(&estop(true, "test")).await.unwrap();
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
        estops.put(&estop(false, "test")).await.unwrap();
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
    shm_stop.store(true, std::sync::atomic::Ordering::Relaxed);
    shm_thread.join().unwrap();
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

/// A fake external controller (what a KUKA Sunrise application would be): receives COMMAND
/// datagrams, moves its TCP towards the commanded equilibrium (first order, τ = 20 ms, capped at
/// the commanded speed) and answers with STATE datagrams at 1 kHz. Also sends one corrupted and
/// one replayed datagram, which the robot must refuse.
struct FakeController {
    stop: Arc<std::sync::atomic::AtomicBool>,
    modes: Arc<Mutex<Vec<u8>>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl FakeController {
    fn start(bind: std::net::SocketAddr, robot: std::net::SocketAddr) -> FakeController {
        use aorta_robot::control::ArmState;
        use aorta_robot::udp::{StateDatagram, decode_command, encode_state};
        let socket = std::net::UdpSocket::bind(bind).unwrap();
        socket.connect(robot).unwrap();
        socket.set_nonblocking(true).unwrap();
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let modes: Arc<Mutex<Vec<u8>>> = Arc::default();
        let (st, md) = (stop.clone(), modes.clone());
        let thread = std::thread::spawn(move || {
            let mut pose = nalgebra::Isometry3::translation(0.55, 0.0, 0.28);
            let (mut seq, mut buf, mut out) = (0u64, [0u8; 2048], Vec::new());
            let mut target: Option<(nalgebra::Isometry3<f64>, f64)> = None;
            while !st.load(std::sync::atomic::Ordering::Relaxed) {
                while let Ok(n) = socket.recv(&mut buf) {
                    if let Ok((_, _, c)) = decode_command(&buf[..n]) {
                        md.lock().unwrap().push(c.mode);
                        target = Some((c.equilibrium, c.max_speed_m_s));
                    }
                }
                let mut v = nalgebra::Vector3::zeros();
                if let Some((eq, vmax)) = target {
                    v = (eq.translation.vector - pose.translation.vector) / 0.02;
                    if v.norm() > vmax {
                        v *= vmax / v.norm().max(1e-12);
                    }
                    pose.translation.vector += v * 1e-3;
                }
                seq += 1;
                let measured = ArmState {
                    pose,
                    linear_velocity: v,
                    angular_velocity: nalgebra::Vector3::zeros(),
                    contact_force: nalgebra::Vector3::zeros(),
                    joints: vec![0.0, 0.6, 0.0, -1.4, 0.0, 1.0, 0.0],
                    joint_velocities: vec![0.0; 7],
                };
                encode_state(
                    &mut out,
                    &StateDatagram { seq, stamp_ns: aorta_runtime::now_ns(), mode: 2, fault_bits: 0, measured },
                );
                let _ = socket.send(&out);
                if seq == 500 {
                    let _ = socket.send(&out); // replayed sequence number
                    let mut bad = out.clone();
                    bad[30] ^= 0x10; // corrupted in transit
                    let _ = socket.send(&bad);
                }
                std::thread::sleep(Duration::from_millis(1));
            }
        });
        FakeController { stop, modes, thread: Some(thread) }
    }

    fn halt(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            t.join().unwrap();
        }
    }
}

impl Drop for FakeController {
    fn drop(&mut self) {
        self.halt();
    }
}

fn free_udp_addr() -> std::net::SocketAddr {
    std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap()
}

#[test]
fn udp_driver_commands_an_external_controller_through_the_safety_layer() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let (site, cell) = ("it", "udp");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let (robot_addr, controller_addr) = (free_udp_addr(), free_udp_addr());
    let _router = router(port, site, cell, dir.path());
    let bind = format!("service.udp.bind={robot_addr}");
    let ctl = format!("service.udp.controller={controller_addr}");
    let mut robot = Proc::spawn(
        AORTA,
        &[
            "robot",
            "--connect",
            &endpoint,
            "--site",
            site,
            "--cell",
            cell,
            "--set",
            "service.driver=udp",
            "--set",
            &bind,
            "--set",
            &ctl,
        ],
        dir.path(),
        "robot-udp",
    );
    rt().block_on(async {
        let node = Node::start("tester", &client_config(port, site, cell), Shutdown::new()).await.unwrap();
        let states: Latest<v1::RobotState> = Arc::default();
        let diags: Latest<v1::RobotDiagnostics> = Arc::default();
        let (s, d) = (states.clone(), diags.clone());
        let _s = node.subscribe(Topic::RobotState, move |m: v1::RobotState| s.lock().unwrap().push(m)).await.unwrap();
        let _d = node
            .subscribe(Topic::RobotDiagnostics, move |m: v1::RobotDiagnostics| d.lock().unwrap().push(m))
            .await
            .unwrap();
        // Without a controller the robot holds with a link fault.
        eventually(Duration::from_secs(20), "udp robot state with a link fault", || {
            last(&states).is_some_and(|s| s.driver == "udp" && s.faults.iter().any(|f| f.code == "link"))
        })
        .await;
        assert_eq!(last(&states).unwrap().mode, v1::RobotMode::Hold as i32);

        let mut fake = FakeController::start(controller_addr, robot_addr);
        eventually(Duration::from_secs(3), "link up: IDLE at the controller's pose", || {
            last(&states).is_some_and(|s| s.mode == v1::RobotMode::Idle as i32 && s.faults.is_empty())
        })
        .await;
        let x0 = x_of(&last(&states).unwrap());
        assert!((x0 - 0.55).abs() < 1e-6, "the state is the controller's measurement: {x0}");

        let twists = node.publisher::<v1::TwistCommand>(Topic::TwistCommand).await.unwrap();
        let t0 = Instant::now();
        let mut seq = 0;
        while t0.elapsed() < Duration::from_millis(500) {
            seq += 1;
            twists.put(&twist(0.1, seq)).await.unwrap();
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        let moved = x_of(&last(&states).unwrap()) - x0;
        assert!((0.02..0.08).contains(&moved), "the external controller followed: {moved} m");
        assert!(fake.modes.lock().unwrap().contains(&(v1::RobotMode::Twist as u8)));
        eventually(Duration::from_millis(500), "watchdog HOLD", || {
            last(&states).is_some_and(|s| s.mode == v1::RobotMode::Hold as i32)
        })
        .await;

        let estops = node.publisher::<v1::EStop>(Topic::EStop).await.unwrap();
        let e = estop(true, "udp test");
        estops.put(&e).await.unwrap();
        eventually(Duration::from_secs(2), "ESTOP sent to the controller", || {
            fake.modes.lock().unwrap().last() == Some(&(v1::RobotMode::Estop as u8))
        })
        .await;

        eventually(Duration::from_secs(3), "refused datagrams counted", || {
            last(&diags).is_some_and(|d| d.link_datagrams_rejected >= 2 && d.driver == "udp")
        })
        .await;

        // The controller goes silent: the robot reports the lost link.
        fake.halt();
        eventually(Duration::from_secs(2), "link fault after the controller stops", || {
            last(&states).is_some_and(|s| s.faults.iter().any(|f| f.code == "link"))
        })
        .await;
        node.close().await;
    });
    robot.signal(rustix::process::Signal::TERM);
    assert!(robot.wait_exit(Duration::from_secs(5)).is_some_and(|s| s.success()), "{}", robot.log_text());
}

#[test]
fn deploy_robot_configs_load() {
    for (file, driver) in [("deploy/robot/sim.toml", "sim"), ("deploy/robot/udp.toml", "udp")] {
        let path = repo().join(file);
        let out = Command::new(AORTA).args(["robot", "--config"]).arg(&path).arg("--print-config").output().unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "{file}: {}", String::from_utf8_lossy(&out.stderr));
        assert!(
            text.contains(&format!("driver = \"{driver}\"")) && text.contains("force_cap_n = 20.0"),
            "{file}: {text}"
        );
    }
}

#[test]
fn robot_and_frame_benchmarks_print_json() {
    let out = Command::new(AORTA)
        .args(["bench", "robot", "--seconds", "0.3", "--ik-targets", "5", "--scanner-threads", "0"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(r["dof"], 7);
    assert!(r["fk_ns"].as_f64().unwrap() > 0.0 && r["ik"]["targets"] == 5);
    assert_eq!(r["loop_1khz"]["periods"], 300);
    assert!(r["loop_1khz"]["period_ms"]["p50"].as_f64().unwrap() > 0.5);

    let out = Command::new(AORTA).args(["bench", "frames", "--frames", "10"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let results = r["results"].as_array().unwrap();
    assert_eq!(results.len(), 3);
    for x in results {
        assert_eq!(x["frames"], 10, "{x}");
        assert!(x["median_us"].as_f64().unwrap() > 0.0);
    }
}
