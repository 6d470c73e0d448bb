//! End-to-end over real processes on 127.0.0.1: `aorta router`, services built on the runtime, a
//! test node in this process, and `aorta up`.

use std::io::Read;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use aorta_proto::{KeySpace, Topic, samples, v1};
use aorta_runtime::{LinkState, Node, Shutdown};
use prost::Message;

mod common;
use common::*;

const ECHO: &str = env!("CARGO_BIN_EXE_aorta-echo");

type Events = Arc<Mutex<Vec<(String, bool)>>>;

fn alive(events: &Events, service: &str) -> bool {
    let ev = events.lock().expect("events");
    ev.iter().rev().find(|(s, _)| s == service).is_some_and(|(_, up)| *up)
}

fn twist_with_seq(seq: u64) -> v1::TwistCommand {
    let mut t = samples::twist_command();
    t.header = samples::header(aorta_runtime::now_ns(), seq);
    t
}

/// Publishes twists with `seq` until the echo service's robot state carries it back.
async fn round_trip(
    publisher: &aorta_runtime::TypedPublisher<v1::TwistCommand>,
    states: &mut tokio::sync::mpsc::Receiver<v1::RobotState>,
    seq: u64,
    timeout: Duration,
) -> v1::RobotState {
    let deadline = Instant::now() + timeout;
    loop {
        assert!(Instant::now() < deadline, "no echo of seq {seq} within {timeout:?}");
        publisher.put(&twist_with_seq(seq)).await.expect("publish");
        if let Ok(Some(s)) = tokio::time::timeout(Duration::from_millis(100), states.recv()).await
            && s.driver == "echo"
            && s.header.as_ref().is_some_and(|h| h.seq == seq)
        {
            return s;
        }
    }
}

#[test]
fn pubsub_query_and_liveliness_through_a_real_router() {
    let dir = tempfile::tempdir().expect("tempdir");
    let port = free_port();
    let (site, cell) = ("it", "pubsub");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let _router = router(port, site, cell, dir.path());
    let mut echo = Proc::spawn(ECHO, &["--connect", &endpoint, "--site", site, "--cell", cell], dir.path(), "echo");
    let mut robot =
        Proc::spawn(AORTA, &["robot", "--connect", &endpoint, "--site", site, "--cell", cell], dir.path(), "robot");

    rt().block_on(async {
        let node = Node::start("tester", &client_config(port, site, cell), Shutdown::new()).await.expect("tester node");
        let events: Events = Arc::default();
        let ev = events.clone();
        let _live = node
            .session()
            .liveliness()
            .declare_subscriber(node.keys().alive_all())
            .history(true)
            .callback(move |s| {
                if let Some((_, _, svc)) = KeySpace::parse_alive(s.key_expr().as_str()) {
                    ev.lock().expect("events").push((svc.to_owned(), s.kind() == zenoh::sample::SampleKind::Put));
                }
            })
            .await
            .expect("liveliness subscriber");
        eventually(Duration::from_secs(15), "router, echo and robot tokens", || {
            ["router", "echo", "robot"].iter().all(|s| alive(&events, s))
        })
        .await;
        // The liveliness query (what `aorta status` does) lists them too. It is asked again while
        // the answer is incomplete: a query can race the router's view of tokens declared moments
        // ago on a loaded machine (seen once: an empty answer under a full parallel test run).
        let expected = ["echo", "robot", "router", "tester"];
        let deadline = Instant::now() + Duration::from_secs(10);
        let listed = loop {
            let listed = node.alive_services(Duration::from_secs(1)).await.expect("liveliness get");
            if expected.iter().all(|s| listed.iter().any(|l| l == s)) || Instant::now() > deadline {
                break listed;
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        };
        for s in expected {
            assert!(listed.iter().any(|l| l == s), "{s} missing from {listed:?}");
        }

        // Publish / subscribe round trip through the router and the echo process.
        let twist = node.publisher::<v1::TwistCommand>(Topic::TwistCommand).await.expect("publisher");
        let (_sub, mut states) =
            node.subscribe_queue::<v1::RobotState>(Topic::RobotState, 256).await.expect("subscriber");
        let state = round_trip(&twist, &mut states, 42, Duration::from_secs(10)).await;
        assert_eq!(state.ee_twist, samples::twist_command().twist);

        // Malformed and invalid messages are dropped and counted by the receiving service.
        let key = node.keys().topic(Topic::TwistCommand);
        node.session().put(key.clone(), vec![0xFFu8, 0xFF, 0xFF, 0x0F]).await.expect("raw put");
        let mut nan = twist_with_seq(666);
        nan.twist.as_mut().and_then(|t| t.linear.as_mut()).expect("linear").x = f64::NAN;
        node.session().put(key, nan.encode_to_vec()).await.expect("raw put");

        // Query round trip (and the echo's reject counter).
        let request = v1::ExamCommand { requested_by: "it-tester".into(), ..samples::exam_command_start() };
        let deadline = Instant::now() + Duration::from_secs(5);
        loop {
            let reply: v1::ExamReply =
                node.query(Topic::ExamCommand, &request, Duration::from_secs(2)).await.expect("query reply");
            assert!(reply.accepted);
            assert_eq!(reply.exam_id, "it-tester");
            if reply.message == "rejected=2" {
                break;
            }
            assert!(Instant::now() < deadline, "echo never counted both bad messages: {}", reply.message);
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        while let Ok(s) = states.try_recv() {
            if s.driver == "echo" {
                assert_ne!(s.header.map(|h| h.seq), Some(666), "the NaN command reached the service");
            }
        }

        // An invalid request gets an error reply naming the problem; it never reaches the handler.
        let replies = node
            .session()
            .get(node.keys().topic(Topic::ExamCommand))
            .payload(vec![0x08u8, 0x01])
            .timeout(Duration::from_secs(2))
            .await
            .expect("raw get");
        let reply = replies.recv_async().await.expect("a reply");
        let err = reply.result().expect_err("an error reply");
        let text = String::from_utf8_lossy(&err.payload().to_bytes()).into_owned();
        assert!(text.contains("ExamCommand"), "{text}");

        // Killing a service process makes its token vanish.
        robot.signal(rustix::process::Signal::KILL);
        eventually(Duration::from_secs(10), "robot token to vanish", || !alive(&events, "robot")).await;
        assert!(robot.wait_exit(Duration::from_secs(1)).is_some());
        assert!(alive(&events, "echo"), "other services unaffected");

        // SIGTERM is a graceful shutdown: exit status 0 and the token is withdrawn.
        echo.signal(rustix::process::Signal::TERM);
        let status = echo.wait_exit(Duration::from_secs(3)).expect("echo exits on SIGTERM");
        assert!(status.success(), "{status}: {}", echo.log_text());
        eventually(Duration::from_secs(5), "echo token to vanish", || !alive(&events, "echo")).await;
        node.close().await;
    });
}

#[test]
fn services_keep_retrying_and_recover_when_the_router_returns() {
    let dir = tempfile::tempdir().expect("tempdir");
    let port = free_port();
    let (site, cell) = ("it", "recover");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    // A service started before the router keeps retrying instead of exiting.
    let mut early =
        Proc::spawn(AORTA, &["mpc", "--connect", &endpoint, "--site", site, "--cell", cell], dir.path(), "mpc");
    std::thread::sleep(Duration::from_millis(800));
    assert!(early.still_running(), "mpc exited without a router:\n{}", early.log_text());
    assert!(early.log_text().contains("router unreachable"), "{}", early.log_text());

    let mut r = router(port, site, cell, dir.path());
    let mut echo = Proc::spawn(
        ECHO,
        &["--connect", &endpoint, "--site", site, "--cell", cell, "--set", "zenoh.reconnect_max_ms=500"],
        dir.path(),
        "echo",
    );
    rt().block_on(async {
        let node = Node::start("tester", &client_config(port, site, cell), Shutdown::new()).await.expect("tester");
        let twist = node.publisher::<v1::TwistCommand>(Topic::TwistCommand).await.expect("publisher");
        let (_sub, mut states) =
            node.subscribe_queue::<v1::RobotState>(Topic::RobotState, 256).await.expect("subscriber");
        round_trip(&twist, &mut states, 1, Duration::from_secs(10)).await;
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            let live = node.alive_services(Duration::from_millis(500)).await.expect("alive");
            if live.iter().any(|s| s == "mpc") {
                break;
            }
            assert!(Instant::now() < deadline, "early service never joined once the router came: {live:?}");
        }

        r.signal(rustix::process::Signal::KILL);
        assert!(r.wait_exit(Duration::from_secs(2)).is_some());
        let link = node.link_watch();
        eventually(Duration::from_secs(5), "tester to see the link drop", || *link.borrow() == LinkState::Disconnected)
            .await;

        let _r2 = router(port, site, cell, dir.path());
        eventually(Duration::from_secs(15), "tester to reconnect", || *link.borrow() == LinkState::Connected).await;
        round_trip(&twist, &mut states, 2, Duration::from_secs(15)).await;
        assert!(echo.still_running(), "echo recovered without restart");
        let live = node.alive_services(Duration::from_secs(1)).await.expect("alive");
        assert!(live.iter().any(|s| s == "echo") && live.iter().any(|s| s == "mpc"), "tokens re-declared: {live:?}");
        node.close().await;
    });
    assert!(echo.log_text().contains("disconnected"), "echo reported the outage:\n{}", echo.log_text());
}

fn pid_alive(pid: i32) -> bool {
    rustix::process::Pid::from_raw(pid).is_some_and(|p| rustix::process::test_kill_process(p).is_ok())
}

#[test]
fn aorta_up_starts_every_service_and_stops_on_ctrl_c() {
    let dir = tempfile::tempdir().expect("tempdir");
    let port = free_port();
    let http_port = free_port();
    let logs = dir.path().join("logs");
    let logs_s = logs.display().to_string();
    let mut up = aorta_up(dir.path(), port, http_port, "up", &["--log-dir", &logs_s]);
    let up = &mut up.0;
    let table = up.log_text();
    let pids: Vec<i32> = table
        .lines()
        .filter_map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            (f.len() >= 4 && f[2] == "alive").then(|| f[1].parse().ok()).flatten()
        })
        .collect();
    assert_eq!(pids.len(), 8, "router + 7 services in the table:\n{table}");
    assert!(table.contains(&format!("dashboard: http://127.0.0.1:{http_port}/")), "{table}");
    assert!(table.contains("first dashboard operator") && table.contains("password: "), "{table}");
    // The gateway answers HTTP on its port, with every service's liveliness (the planner's
    // token may take a moment to reach it on a loaded machine: asked again for up to 10 s).
    let health = || {
        let mut http = std::net::TcpStream::connect(("127.0.0.1", http_port)).expect("gateway HTTP");
        std::io::Write::write_all(&mut http, b"GET /api/health HTTP/1.1\r\nHost: t\r\nConnection: close\r\n\r\n")
            .unwrap();
        let mut reply = String::new();
        std::io::Read::read_to_string(&mut http, &mut reply).unwrap();
        reply
    };
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    let mut reply = health();
    while !reply.contains("\"planner\":true") && std::time::Instant::now() < deadline {
        std::thread::sleep(std::time::Duration::from_millis(200));
        reply = health();
    }
    assert!(reply.starts_with("HTTP/1.1 200") && reply.contains("\"planner\":true"), "{reply}");

    let out = Command::new(AORTA)
        .args(["status", "--connect", &format!("tcp/127.0.0.1:{port}"), "--site", "it", "--cell", "up", "--json"])
        .output()
        .expect("aorta status");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let list: serde_json::Value = serde_json::from_slice(&out.stdout).expect("status JSON");
    let names: Vec<&str> = list.as_array().expect("array").iter().filter_map(|e| e["service"].as_str()).collect();
    for s in ["router", "robot", "perception", "planner", "mpc", "tracker", "gateway", "recorder"] {
        assert!(names.contains(&s), "{s} not in aorta status: {names:?}");
    }
    // As a health check: every expected service alive, or exit 1 naming the missing ones.
    let expect = |services: &[&str]| {
        let mut args = vec!["status".to_owned(), "--connect".into(), format!("tcp/127.0.0.1:{port}")];
        args.extend(["--site", "it", "--cell", "up"].map(String::from));
        args.extend(services.iter().flat_map(|s| ["--expect".to_owned(), (*s).to_owned()]));
        Command::new(AORTA).args(&args).output().expect("aorta status --expect")
    };
    let healthy = expect(&["planner", "router"]);
    assert!(healthy.status.success(), "{}", String::from_utf8_lossy(&healthy.stderr));
    let sick = expect(&["planner", "vegan"]);
    let why = String::from_utf8_lossy(&sick.stderr);
    assert_eq!(sick.status.code(), Some(1), "{why}");
    assert!(why.contains("not alive in it/up") && why.ends_with("vegan\n"), "{why}");

    let t0 = Instant::now();
    up.signal(rustix::process::Signal::INT);
    let status = up.wait_exit(Duration::from_secs(5)).expect("aorta up exits");
    let took = t0.elapsed();
    assert!(status.success(), "{status}:\n{}", up.log_text());
    assert!(took < Duration::from_secs(2), "stopped in {took:?}");
    std::thread::sleep(Duration::from_millis(100));
    for pid in pids {
        assert!(!pid_alive(pid), "child {pid} survived aorta up");
    }
}

#[test]
fn aorta_up_exits_non_zero_naming_the_service_that_failed() {
    let dir = tempfile::tempdir().expect("tempdir");
    let port = free_port().to_string();
    let logs = dir.path().join("logs").display().to_string();
    // Every child rejects the unknown variable; the router starts first.
    let mut up = Proc::spawn_env(
        AORTA,
        &["up", "--port", &port, "--log-dir", &logs, "--site", "it", "--cell", "fail"],
        dir.path(),
        "up",
        &[("AORTA_BOGUS", "1")],
    );
    let status = up.wait_exit(Duration::from_secs(20)).expect("aorta up gives up");
    assert!(!status.success());
    let text = up.log_text();
    assert!(text.contains("router failed to start"), "{text}");
    assert!(text.contains("AORTA_BOGUS"), "the child's reason is shown: {text}");
}

#[test]
fn cli_config_errors_are_clear() {
    let dir = tempfile::tempdir().expect("tempdir");
    let bad = dir.path().join("robot.toml");
    std::fs::write(&bad, "site = \"s\"\n[zenoh]\nconect = [\"tcp/127.0.0.1:1\"]\n").expect("write");
    let out = Command::new(AORTA).args(["robot", "--config"]).arg(&bad).output().expect("run");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("conect") && err.contains("robot.toml"), "{err}");

    let out = Command::new(AORTA)
        .args(["router", "--set", "zenoh.config_file=/nonexistent/router.json5"])
        .output()
        .expect("run");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/router.json5"));

    let out = Command::new(AORTA)
        .args(["planner", "--site", "clinic-7", "--print-config"])
        .env("AORTA_ZENOH_CONNECT", "tcp/127.0.0.1:9999")
        .output()
        .expect("run");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("site = \"clinic-7\"") && text.contains("tcp/127.0.0.1:9999"), "{text}");
}

#[test]
fn bench_transport_prints_json() {
    let mut child = Command::new(AORTA)
        .args(["bench", "transport", "--quick"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("bench");
    let mut out = String::new();
    child.stdout.take().expect("stdout").read_to_string(&mut out).expect("read");
    assert!(child.wait().expect("wait").success());
    let v: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    let cases = v["cases"].as_array().expect("cases");
    assert_eq!(cases.len(), 4);
    for c in cases {
        let median = c["round_trip"]["median_us"].as_f64().expect("median");
        let p99 = c["round_trip"]["p99_us"].as_f64().expect("p99");
        assert!(median > 0.0 && p99 >= median, "{c}");
        assert_eq!(c["throughput"]["received"].as_u64(), c["throughput"]["messages"].as_u64(), "{c}");
    }
}
