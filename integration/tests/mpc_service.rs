//! The `aorta mpc` service as it is today, the speed-and-separation monitor: router, sim robot,
//! tracker (the thesis' sphere) and mpc as processes; `mpc/safety` follows the sphere, and a
//! tracker that falls silent drops the speed limit to zero.
#![allow(clippy::unwrap_used)]

use std::sync::{Arc, Mutex};
use std::time::Duration;

use aorta_proto::{Topic, v1};
use aorta_runtime::{Node, Shutdown};

mod common;
use common::*;

#[test]
fn safety_status_follows_the_humans_and_stale_tracks_stop_the_robot() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let (site, cell) = ("it", "mpc-ssm");
    let _router = router(port, site, cell, dir.path());
    let _robot = service("robot", port, site, cell, &["--set", "service.shm_frames=false"], dir.path());
    let mut tracker = service("tracker", port, site, cell, &[], dir.path());
    let mpc = service("mpc", port, site, cell, &[], dir.path());
    rt().block_on(async {
        let node = Node::start("tester", &client_config(port, site, cell), Shutdown::new()).await.unwrap();
        let log: Arc<Mutex<Vec<v1::SafetyStatus>>> = Default::default();
        let l = log.clone();
        let _s =
            node.subscribe(Topic::SafetyStatus, move |m: v1::SafetyStatus| l.lock().unwrap().push(m)).await.unwrap();
        eventually(Duration::from_secs(30), "mpc/safety with a human", || {
            log.lock().unwrap().iter().filter(|m| m.human_present).count() > 60
        })
        .await;
        {
            let ms = log.lock().unwrap();
            let present: Vec<&v1::SafetyStatus> = ms.iter().filter(|m| m.human_present).collect();
            let (lo, hi) = present.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), m| {
                (a.min(m.min_distance_m), b.max(m.min_distance_m))
            });
            assert!(hi - lo > 0.05, "the sphere moves: distance {lo}..{hi} m\n{}", mpc.log_text());
            assert!(
                present.iter().all(|m| (0.0..=0.25).contains(&m.speed_limit_m_s) && m.protective_separation_m > 0.0)
            );
        }
        tracker.signal(rustix::process::Signal::KILL);
        tracker.wait_exit(Duration::from_secs(10)).unwrap();
        let seen = log.lock().unwrap().len();
        eventually(Duration::from_secs(5), "the limit at zero without tracks", || {
            let ms = log.lock().unwrap();
            ms.len() > seen + 20 && ms[ms.len() - 10..].iter().all(|m| !m.human_present && m.speed_limit_m_s == 0.0)
        })
        .await;
        node.close().await;
    });
}
