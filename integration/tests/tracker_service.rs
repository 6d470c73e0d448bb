//! The tracker service end to end: `aorta router` + `aorta tracker` as real processes, a test
//! node reading `humans/capsules`; the shipped scenarios and a broken one.
#![allow(clippy::unwrap_used)]

use std::sync::{Arc, Mutex};
use std::time::Duration;

use aorta_proto::{Topic, v1};
use aorta_runtime::{Node, Shutdown};

mod common;
use common::*;

fn position(c: &v1::Capsule) -> [f64; 3] {
    let p = c.pose.as_ref().and_then(|p| p.position.as_ref()).unwrap();
    [p.x, p.y, p.z]
}

#[test]
fn the_sphere_and_the_reaching_human_are_published_at_their_rate() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let _router = router(port, "it", "trk", dir.path());
    let scenarios = repo().join("services/tracker/scenarios");
    let sphere = format!("service.scenario={}", scenarios.join("sphere.toml").display());
    let human = format!("service.scenario={}", scenarios.join("reaching_human.toml").display());
    rt().block_on(async {
        let node = Node::start("probe", &client_config(port, "it", "trk"), Shutdown::new()).await.unwrap();
        let got: Arc<Mutex<Vec<v1::HumanState>>> = Arc::default();
        let g = got.clone();
        let _sub =
            node.subscribe(Topic::HumanCapsules, move |m: v1::HumanState| g.lock().unwrap().push(m)).await.unwrap();
        // The sphere: one capsule moving at −0.25 m/s along x, about 66 messages a second.
        {
            let _tracker = service("tracker", port, "it", "trk", &["--set", &sphere], dir.path());
            eventually(Duration::from_secs(20), "sphere messages", || got.lock().unwrap().len() >= 40).await;
            tokio::time::sleep(Duration::from_millis(1000)).await;
            let msgs = got.lock().unwrap().clone();
            let (first, last) = (&msgs[0], msgs.last().unwrap());
            assert_eq!(first.capsules.len(), 1);
            let dt = (last.header.as_ref().unwrap().stamp_ns - first.header.as_ref().unwrap().stamp_ns) as f64 * 1e-9;
            let rate = (msgs.len() - 1) as f64 / dt;
            assert!((40.0..80.0).contains(&rate), "rate {rate} Hz");
            let moved = position(&first.capsules[0])[0] - position(&last.capsules[0])[0];
            assert!((moved / dt - 0.25).abs() < 0.03, "speed {} m/s", moved / dt);
            let v = last.capsules[0].velocity.as_ref().and_then(|t| t.linear.as_ref()).unwrap();
            assert!((v.x + 0.25).abs() < 1e-6);
        }
        got.lock().unwrap().clear();
        // The scripted person: eight body capsules, the right hand moving.
        let _tracker = service("tracker", port, "it", "trk", &["--set", &human], dir.path());
        eventually(Duration::from_secs(20), "human messages", || got.lock().unwrap().len() >= 60).await;
        let msgs = got.lock().unwrap().clone();
        assert!(msgs.iter().all(|m| m.capsules.len() == 8));
        let hand = |m: &v1::HumanState| position(m.capsules.iter().find(|c| c.id == 5).unwrap());
        let (a, b) = (hand(&msgs[0]), hand(msgs.last().unwrap()));
        assert!(a != b, "the person moves");
        node.close().await;
    });
}

#[test]
fn a_broken_scenario_is_refused_with_the_file_and_field_named() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.toml");
    std::fs::write(
        &bad,
        "kind = \"sphere_line\"\nstart = [0.8, 0.0, 0.3]\nvelocity = [0.0, 0.0, 0.0]\nradius = -1.0\n",
    )
    .unwrap();
    let unknown = dir.path().join("unknown.toml");
    std::fs::write(&unknown, "kind = \"dragon\"\n").unwrap();
    let port = free_port();
    for (file, expect) in [(&bad, "radius"), (&unknown, "dragon")] {
        let set = format!("service.scenario={}", file.display());
        let mut p = service("tracker", port, "it", "trkbad", &["--set", &set], dir.path());
        let status = p.wait_exit(Duration::from_secs(20)).expect("tracker exits");
        assert!(!status.success());
        let log = p.log_text();
        assert!(log.contains(&file.display().to_string()) && log.contains(expect), "{log}");
    }
}
