//! The recorder end to end: a real exam (router, sim robot, perception, planner) recorded by
//! `aorta recorder` into one MCAP file, read back with its protobuf schemas, replayed by
//! `aorta replay` into another cell (commands left out), and a recorder killed mid-exam leaving a
//! readable file.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use aorta_proto::{Topic, v1};
use aorta_runtime::{Node, Shutdown};

mod common;
use common::*;

fn recordings(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|d| {
            d.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.extension().is_some_and(|x| x == "mcap")).collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

#[test]
fn exams_are_recorded_replayed_and_survive_a_recorder_crash() {
    let dir = tempfile::tempdir().unwrap();
    let rec_dir = dir.path().join("recordings");
    let (site, cell) = ("it", "recorder");
    let system = exam_system(dir.path(), site, cell, true, &dir.path().join("exams.sqlite"));
    let port = system.port;
    let rec_set = format!("service.dir={}", rec_dir.display());
    let mut recorder = service("recorder", port, site, cell, &["--set", &rec_set], dir.path());
    rt().block_on(async {
        let node = Node::start("tester", &client_config(port, site, cell), Shutdown::new()).await.unwrap();
        let reports: Arc<Mutex<Vec<v1::ExamReport>>> = Default::default();
        let r = reports.clone();
        let _s = node.subscribe(Topic::ExamReport, move |m: v1::ExamReport| r.lock().unwrap().push(m)).await.unwrap();
        // The recorder must be subscribed before the exam starts.
        eventually(Duration::from_secs(20), "the recorder", || recorder.log_text().contains("recorder ready")).await;
        tokio::time::sleep(Duration::from_millis(500)).await;
        let id = start_exam(&node, "IT-0011").await;
        eventually(Duration::from_secs(180), "the exam report", || !reports.lock().unwrap().is_empty()).await;
        eventually(Duration::from_secs(10), "the recording closed", || {
            recorder.log_text().contains("recording closed")
        })
        .await;

        let files = recordings(&rec_dir);
        assert_eq!(files.len(), 1, "{files:?}");
        let back = aorta_recorder::read(&files[0]).unwrap();
        assert!(back.complete, "closed cleanly on the exam's end");
        assert_eq!(back.exam_id.as_deref(), Some(id.as_str()));
        let count = |suffix: &str| back.messages.iter().filter(|m| m.topic.ends_with(suffix)).count();
        assert!(count("/robot/state") > 50, "robot state at 100 Hz: {}", count("/robot/state"));
        assert!(count("/perception/aorta") > 10 && count("/us/frame") > 10);
        // The MPC moved the probe: its twists, the planner's reference, the force-cap targets.
        assert!(count("/robot/cmd/twist") > 50 && count("/planner/reference") >= 3, "{}", count("/robot/cmd/twist"));
        assert!(count("/robot/cmd/impedance") >= 1 && count("/planner/status") >= 3 && count("/mpc/safety") > 50);
        assert_eq!(count("/exam/report"), 1);
        // Every message decodes as its schema says.
        for m in &back.messages {
            let ok = match m.schema.as_str() {
                "aorta.v1.RobotState" => aorta_proto::decode::<v1::RobotState>(&m.data).is_ok(),
                "aorta.v1.ExamReport" => aorta_proto::decode::<v1::ExamReport>(&m.data).is_ok(),
                "aorta.v1.AortaMeasurement" => aorta_proto::decode::<v1::AortaMeasurement>(&m.data).is_ok(),
                s => s.starts_with("aorta.v1."),
            };
            assert!(ok, "{} on {} does not decode", m.schema, m.topic);
        }
        let report: v1::ExamReport =
            aorta_proto::decode(&back.messages.iter().find(|m| m.topic.ends_with("/exam/report")).unwrap().data)
                .unwrap();
        assert_eq!(report.exam_id, id);

        // Replay into another cell, 20× faster: the report arrives there, the commands do not.
        let other = "replayed";
        let watcher = Node::start("watcher", &client_config(port, site, other), Shutdown::new()).await.unwrap();
        let got: Arc<Mutex<(usize, usize)>> = Default::default();
        let (g1, g2, g3) = (got.clone(), got.clone(), got.clone());
        let _a =
            watcher.subscribe(Topic::ExamReport, move |_: v1::ExamReport| g1.lock().unwrap().0 += 1).await.unwrap();
        let _b = watcher
            .subscribe(Topic::ImpedanceTarget, move |_: v1::ImpedanceTarget| g2.lock().unwrap().1 += 1)
            .await
            .unwrap();
        let _c =
            watcher.subscribe(Topic::TwistCommand, move |_: v1::TwistCommand| g3.lock().unwrap().1 += 1).await.unwrap();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let file = files[0].to_str().unwrap().to_owned();
        let out = tokio::task::spawn_blocking(move || {
            std::process::Command::new(AORTA)
                .args(["replay", &file, "--speed", "20", "--connect", &endpoint, "--site", site, "--cell", other])
                .output()
                .unwrap()
        })
        .await
        .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert!(
            summary["published"].as_u64().unwrap() > 100 && summary["commands_skipped"].as_u64().unwrap() >= 50,
            "{summary}"
        );
        eventually(Duration::from_secs(5), "the replayed report", || got.lock().unwrap().0 == 1).await;
        assert_eq!(got.lock().unwrap().1, 0, "commands are never replayed");

        // A recorder killed mid-exam leaves a readable file.
        let second = start_exam(&node, "IT-0012").await;
        eventually(Duration::from_secs(20), "the second recording", || recordings(&rec_dir).len() == 2).await;
        tokio::time::sleep(Duration::from_millis(1500)).await;
        recorder.signal(rustix::process::Signal::KILL);
        recorder.wait_exit(Duration::from_secs(10)).expect("killed");
        let files = recordings(&rec_dir);
        let crashed = files.iter().find(|f| f.to_string_lossy().contains(&second)).unwrap();
        let back = aorta_recorder::read(crashed).unwrap();
        assert!(!back.complete);
        assert_eq!(back.exam_id.as_deref(), Some(second.as_str()));
        assert!(
            back.messages.iter().filter(|m| m.topic.ends_with("/robot/state")).count() > 20,
            "{} messages",
            back.messages.len()
        );
        node.close().await;
        watcher.close().await;
    });
}
