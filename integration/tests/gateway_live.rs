//! The gateway's live WebSocket over real processes: `aorta router`, `aorta gateway`, `aorta
//! tracker`, and this test as a zenoh publisher and as a (hand-written, RFC 6455) WebSocket
//! client: a page is refused what is not on the allow-list, receives telemetry as JSON and
//! previews as binary frames, and sees a killed service go down at once.

use std::time::{Duration, Instant};

use aorta_proto::{Topic, samples, v1};
use aorta_runtime::{Node, Shutdown};
use serde_json::{Value, json};

mod common;
use common::web::{Frame, Ws, http, login};
use common::*;

#[test]
fn pages_get_allow_listed_streams_json_and_jpeg_and_see_a_dead_service_at_once() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (port, http_port) = (free_port(), free_port());
    let (site, cell) = ("it", "live");
    let _router = router(port, site, cell, dir.path());
    let db = dir.path().join("gateway.sqlite");
    let listen = format!("service.listen=127.0.0.1:{http_port}");
    let database = format!("service.database={}", db.display());
    let web = format!("service.web_root={}", web_root().display());
    let _gateway =
        service("gateway", port, site, cell, &["--set", &listen, "--set", &database, "--set", &web], dir.path());
    let tracker = service("tracker", port, site, cell, &[], dir.path());

    rt().block_on(async {
        let node = Node::start("tester", &client_config(port, site, cell), Shutdown::new()).await.expect("node");
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            let names = node.alive_services(Duration::from_millis(300)).await.unwrap_or_default();
            if names.iter().any(|n| n == "gateway") && names.iter().any(|n| n == "tracker") {
                break;
            }
            assert!(Instant::now() < deadline, "gateway and tracker not alive: {names:?}");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        let password = std::fs::read_to_string(dir.path().join("first-operator.txt")).expect("first operator");
        let password = password.lines().find_map(|l| l.strip_prefix("password: ")).expect("password").to_owned();
        let cookie = login("127.0.0.1", http_port, "operator", &password).cookie;

        let refused =
            Ws::open("127.0.0.1", http_port, &cookie, "http://evil.example").err().expect("cross-origin refused");
        assert!(refused.contains(" 403 "), "{refused}");
        assert!(
            Ws::open("127.0.0.1", http_port, "aorta_session=forged", &format!("http://127.0.0.1:{http_port}")).is_err()
        );

        let origin = format!("http://127.0.0.1:{http_port}");
        let mut ws =
            tokio::task::block_in_place(|| Ws::open("127.0.0.1", http_port, &cookie, &origin)).expect("upgrade");
        tokio::task::block_in_place(|| {
            ws.send(r#"{"subscribe": ["robot/cmd/twist"]}"#);
            let e = ws.text_until(Duration::from_secs(5), "refusal", |v| v.get("error").is_some());
            let e = e["error"].as_str().unwrap_or_default();
            assert!(e.contains("robot/cmd/twist") && e.contains("allowed: robot/state"), "{e}");
            ws.send(r#"{"subscribe": ["robot/state", "us/preview", "health"]}"#);
            let s = ws.text_until(Duration::from_secs(5), "subscription", |v| v.get("subscribed").is_some());
            assert_eq!(s["subscribed"], json!(["robot/state", "us/preview", "health"]), "{s}");
        });

        // Telemetry as JSON, the preview as binary; published here over zenoh.
        let states = node.publisher::<v1::RobotState>(Topic::RobotState).await.expect("publisher");
        let previews = node.publisher::<v1::UltrasoundPreview>(Topic::UltrasoundPreview).await.expect("publisher");
        let mut preview = samples::ultrasound_preview();
        preview.jpeg = vec![0xff, 0xd8, 0xff, 0xe0, 1, 2, 3, 0xff, 0xd9];
        let (mut got_state, mut got_preview) = (false, false);
        let deadline = Instant::now() + Duration::from_secs(10);
        while !(got_state && got_preview) {
            assert!(Instant::now() < deadline, "state {got_state}, preview {got_preview}");
            let mut s = samples::robot_state();
            s.header = samples::header(aorta_runtime::now_ns(), 1);
            s.mode = v1::RobotMode::Estop as i32;
            states.put(&s).await.expect("put");
            previews.put(&preview).await.expect("put");
            match tokio::task::block_in_place(|| ws.recv()) {
                Frame::Text(v) if v["topic"] == "robot/state" => {
                    assert_eq!(v["data"]["mode"], "estop", "{v}");
                    got_state = true;
                }
                Frame::Binary(b) => {
                    let n = u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize;
                    let header: Value = serde_json::from_slice(&b[4..4 + n]).expect("header");
                    assert_eq!(header["topic"], "us/preview");
                    assert_eq!(&b[4 + n..], &preview.jpeg[..]);
                    got_preview = true;
                }
                Frame::Text(_) => {}
            }
        }

        // A killed service is reported down by the next health frame, not a poll later.
        tokio::task::block_in_place(|| {
            ws.text_until(Duration::from_secs(5), "tracker alive", |v| {
                v["topic"] == "health" && v["data"]["services"]["tracker"] == true
            });
        });
        tracker.signal(rustix::process::Signal::KILL);
        let killed = Instant::now();
        tokio::task::block_in_place(|| {
            ws.text_until(Duration::from_secs(10), "tracker down", |v| {
                v["topic"] == "health" && v["data"]["services"]["tracker"] == false
            });
        });
        let seen = killed.elapsed();
        println!("tracker killed → shown down on the page after {:.0} ms", seen.as_secs_f64() * 1e3);
        assert!(seen < Duration::from_secs(2), "down only after {seen:?}");
        let (_, _, health) =
            http("127.0.0.1", http_port, "GET /api/health HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n");
        let h: Value = serde_json::from_str(&health).expect("health JSON");
        assert!(h["live"]["rejected"].as_u64() >= Some(1) && h["live"]["connected"].as_u64() >= Some(1), "{h}");
        node.close().await;
    });
}
