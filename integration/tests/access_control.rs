//! Mutual TLS and the router's access control on 127.0.0.1, over zenoh's QUIC and TLS links: certificates from `aorta certs`,
//! `aorta router` with `service.access_control = true`, the sim robot, and test nodes holding
//! the certificates of different identities. A denied put is dropped silently at the router
//! (the publisher sees `Ok`), so every check observes the receiving side.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use aorta_proto::{Topic, v1};
use aorta_runtime::{Node, NodeConfig, QueryError, Shutdown};

mod common;
use common::*;

type Latest<M> = Arc<Mutex<Vec<M>>>;

fn last<M: Clone>(v: &Latest<M>) -> Option<M> {
    v.lock().unwrap().last().cloned()
}

fn x_of(s: &v1::RobotState) -> f64 {
    s.ee_pose.as_ref().and_then(|p| p.position).map_or(f64::NAN, |p| p.x)
}

/// Publishes twists along +x at 100 Hz for 0.5 s from `node`.
async fn push_twists(node: &Node, vx: f64) {
    let twists = node.publisher::<v1::TwistCommand>(Topic::TwistCommand).await.unwrap();
    let t0 = Instant::now();
    let mut seq = 0;
    while t0.elapsed() < Duration::from_millis(500) {
        seq += 1;
        twists.put(&twist(vx, seq)).await.expect("the publisher sees Ok, denied or not");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

/// Whether a session with `config` gets through the router's TLS handshake within 5 s.
async fn can_open(config: &NodeConfig) -> bool {
    let Ok(z) = config.zenoh_config() else { return false };
    match tokio::time::timeout(Duration::from_secs(5), zenoh::open(z)).await {
        Ok(Ok(s)) => {
            let _ = s.close().await;
            true
        }
        _ => false,
    }
}

/// The clinic's transport: zenoh's QUIC link (TLS 1.3 inside QUIC; deploy/clinic uses it).
#[test]
fn over_quic_only_the_mpc_identity_moves_the_robot_and_only_the_gateway_commands_exams() {
    only_the_mpc_identity_moves_the_robot_and_only_the_gateway_commands_exams("quic");
}

/// zenoh's TLS-over-TCP link, with the same certificates and policy.
#[test]
fn over_tls_only_the_mpc_identity_moves_the_robot_and_only_the_gateway_commands_exams() {
    only_the_mpc_identity_moves_the_robot_and_only_the_gateway_commands_exams("tls");
}

fn only_the_mpc_identity_moves_the_robot_and_only_the_gateway_commands_exams(protocol: &str) {
    let _turn = exam_turn();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (site, cell) = ("it", "acl");
    let certs_dir = d.join("certs");
    certs(&certs_dir, &["--router-name", "127.0.0.1"]);
    certs(&certs_dir, &["--identity", "intruder"]);
    let foreign = d.join("foreign");
    certs(&foreign, &["--identity", "mpc"]);

    let port = free_port();
    let endpoint = format!("{protocol}/127.0.0.1:{port}");
    let router_toml = tls_service_toml(d, &certs_dir, "router", site, cell, "\n[service]\naccess_control = true\n");
    let mut router = Proc::spawn(
        AORTA,
        &["router", "--config", &router_toml.display().to_string(), "--listen", &endpoint],
        d,
        "router",
    );
    let robot_toml = tls_service_toml(d, &certs_dir, "robot", site, cell, "");
    let _robot = Proc::spawn(
        AORTA,
        &[
            "robot",
            "--config",
            &robot_toml.display().to_string(),
            "--connect",
            &endpoint,
            "--set",
            "service.scanner_threads=1",
            "--set",
            "service.shm_frames=false",
        ],
        d,
        "robot",
    );
    let as_identity = |id: &str| tls_client_config(&certs_dir, id, &endpoint, site, cell);

    rt().block_on(async {
        // The monitor identity sees the robot (state through the router's egress rule).
        let monitor = Node::start("monitor", &as_identity("monitor"), Shutdown::new()).await.unwrap();
        let states: Latest<v1::RobotState> = Arc::default();
        let s = states.clone();
        let _s =
            monitor.subscribe(Topic::RobotState, move |m: v1::RobotState| s.lock().unwrap().push(m)).await.unwrap();
        eventually(Duration::from_secs(30), "robot state through the TLS router", || last(&states).is_some()).await;
        assert!(router.still_running(), "{}", router.log_text());

        // Valid certificates of identities other than mpc: their twists never reach the robot.
        for id in ["intruder", "tracker", "gateway"] {
            let node = Node::start(id, &as_identity(id), Shutdown::new()).await.unwrap();
            let before = states.lock().unwrap().len();
            let x0 = x_of(&last(&states).unwrap());
            push_twists(&node, 0.5).await;
            tokio::time::sleep(Duration::from_millis(100)).await;
            let during: Vec<v1::RobotState> = states.lock().unwrap()[before..].to_vec();
            assert!(during.len() > 20, "robot state kept flowing ({} states)", during.len());
            assert!(during.iter().all(|s| s.mode != v1::RobotMode::Twist as i32), "{id}'s twists moved the robot");
            let moved = (x_of(&last(&states).unwrap()) - x0).abs();
            assert!(moved < 1e-4, "{id}'s twists moved the probe {moved} m");
            node.close().await;
        }

        // The mpc identity: the same twists move it (so the refusals above mean something).
        let mpc = Node::start("mpc", &as_identity("mpc"), Shutdown::new()).await.unwrap();
        let x0 = x_of(&last(&states).unwrap());
        push_twists(&mpc, 0.5).await;
        push_twists(&mpc, 0.5).await;
        let moved = x_of(&last(&states).unwrap()) - x0;
        assert!(moved > 0.03, "the mpc's twists moved the probe only {moved} m");
        mpc.close().await;

        // No certificate, or one from another CA, or plain TCP: no session at all.
        let mut no_cert = as_identity("mpc");
        no_cert.zenoh.tls.as_mut().unwrap().mutual = false;
        assert!(!can_open(&no_cert).await, "a client without a certificate got a session");
        let mut other_ca = tls_client_config(&foreign, "mpc", &endpoint, site, cell);
        other_ca.zenoh.tls.as_mut().unwrap().root_ca_certificate = certs_dir.join("ca.pem");
        assert!(!can_open(&other_ca).await, "a certificate from another CA got a session");
        let mut tcp = client_config(port, site, cell);
        tcp.zenoh.connect = vec![format!("tcp/127.0.0.1:{port}")];
        assert!(!can_open(&tcp).await, "plain TCP got a session");

        // Any authenticated identity may engage (and reset) the e-stop.
        let intruder = Node::start("intruder", &as_identity("intruder"), Shutdown::new()).await.unwrap();
        let estops = intruder.publisher::<v1::EStop>(Topic::EStop).await.unwrap();
        // Repeated until seen, like a held button: a session this new may not yet know that the
        // robot subscribes (the router's declarations follow the session by a moment), and a put
        // before that never leaves the publisher.
        for (engaged, mode, what) in
            [(true, v1::RobotMode::Estop, "e-stop from any identity"), (false, v1::RobotMode::Idle, "reset")]
        {
            let deadline = Instant::now() + Duration::from_secs(3);
            while last(&states).is_none_or(|s| s.mode != mode as i32) {
                assert!(Instant::now() < deadline, "timed out waiting for {what}");
                estops.put(&estop(engaged, "acl test")).await.unwrap();
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }

        // exam/command: a stand-in planner answers; the gateway gets its reply, others nothing.
        let planner = Node::start("planner", &as_identity("planner"), Shutdown::new()).await.unwrap();
        let mut requests = planner.queryable::<v1::ExamCommand, v1::ExamReply>(Topic::ExamCommand, 8).await.unwrap();
        let seen = Arc::new(Mutex::new(Vec::<String>::new()));
        let seen_by_planner = seen.clone();
        tokio::spawn(async move {
            while let Some(q) = requests.recv().await {
                seen_by_planner.lock().unwrap().push(q.request.requested_by.clone());
                let reply = v1::ExamReply {
                    header: Some(v1::Header { stamp_ns: aorta_runtime::now_ns(), seq: 1, frame_id: String::new() }),
                    accepted: true,
                    exam_id: "x".into(),
                    message: "ok".into(),
                };
                let _ = q.reply(&reply).await;
            }
        });
        let gateway = Node::start("gateway", &as_identity("gateway"), Shutdown::new()).await.unwrap();
        let mut answered = None;
        for _ in 0..50 {
            match ask(&gateway, &command_from("gateway")).await {
                Ok(r) => {
                    answered = Some(r);
                    break;
                }
                Err(QueryError::NoReply(_)) => tokio::time::sleep(Duration::from_millis(100)).await,
                Err(e) => panic!("gateway query: {e}"),
            }
        }
        assert!(answered.is_some_and(|r| r.accepted), "the gateway's exam command was not answered");
        for id in ["intruder", "mpc", "monitor"] {
            let node = Node::start(id, &as_identity(id), Shutdown::new()).await.unwrap();
            let r = ask(&node, &command_from(id)).await;
            assert!(matches!(r, Err(QueryError::NoReply(_))), "{id} commanded an exam: {r:?}");
            node.close().await;
        }
        assert!(seen.lock().unwrap().iter().all(|who| who == "gateway"), "{:?}", seen.lock().unwrap());

        // Liveliness: a token only under one's own name; `aorta status` as the monitor.
        let impostor = Node::start("perception", &as_identity("intruder"), Shutdown::new()).await.unwrap();
        let mut alive = Vec::new();
        for _ in 0..10 {
            alive = monitor.alive_services(Duration::from_millis(500)).await.unwrap();
            if alive.contains(&"robot".to_owned()) && alive.contains(&"planner".to_owned()) {
                break;
            }
        }
        assert!(alive.contains(&"robot".to_owned()) && alive.contains(&"planner".to_owned()), "{alive:?}");
        assert!(!alive.contains(&"perception".to_owned()), "the intruder claimed to be perception: {alive:?}");
        impostor.close().await;
        status_as_monitor(d, &certs_dir, &endpoint, site, cell);
        for n in [intruder, planner, gateway, monitor] {
            n.close().await;
        }
    });
    assert!(router.still_running(), "{}", router.log_text());
}

fn command_from(who: &str) -> v1::ExamCommand {
    let mut c = start_request("ACL-0001");
    c.requested_by = who.into();
    c
}

fn status_as_monitor(d: &Path, certs_dir: &Path, endpoint: &str, site: &str, cell: &str) {
    let toml = tls_service_toml(d, certs_dir, "monitor", site, cell, "");
    let out = std::process::Command::new(AORTA)
        .args(["status", "--json", "--config", &toml.display().to_string(), "--connect", endpoint])
        .output()
        .expect("aorta status");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let list: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    let names: Vec<&str> = list.as_array().unwrap().iter().filter_map(|e| e["service"].as_str()).collect();
    assert!(names.contains(&"robot") && names.contains(&"router"), "{names:?}");
}
