//! The perception service end to end: `aorta router` + `aorta perception` as real processes, a
//! test node feeding it simulated frames over zenoh or iceoryx2 shared memory (as the robot
//! does) and reading `perception/aorta` and `us/preview`.
#![allow(clippy::unwrap_used)]

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use aorta_proto::{Topic, v1};
use aorta_runtime::{Node, Shutdown};
use aorta_sim::{EXAMPLE_PATIENT, Patient, ProbePose, ScannerSettings, Simulator};

mod common;
use common::*;

type Log<M> = Arc<Mutex<Vec<M>>>;

/// A 512×512 frame over the example patient's aorta and the true section diameter, mm.
fn frame_over_the_aorta() -> (Vec<u8>, f64, f64) {
    let patient = Patient::from_json(EXAMPLE_PATIENT).unwrap();
    let mut sim = Simulator::new(ScannerSettings::default()).unwrap();
    let y = patient.aorta.centerline_mm[0][1] + 60.0;
    let pose = ProbePose::from_xyz_rxyz_deg([patient.aorta_center(y)[0], y, 0.0, 0.0, 0.0, 0.0]).unwrap();
    let frame = sim.render_patient(&patient, &pose, 8.0, 0.0, &aorta_sim::TissueState::default());
    let truth = sim.section(&patient, &pose, 8.0, 0.0).diameter_mm;
    (frame.pixels, frame.mm_per_px, truth)
}

fn wire_frame(pixels: &[u8], side: u32, mm_per_px: f64, seq: u64) -> v1::UltrasoundFrame {
    let mut f = aorta_proto::samples::ultrasound_frame(side, side);
    f.header = Some(v1::Header { stamp_ns: aorta_runtime::now_ns(), seq, frame_id: "image".into() });
    f.mm_per_px = mm_per_px;
    f.pixels = pixels.to_vec();
    f
}

struct Outputs {
    measurements: Log<v1::AortaMeasurement>,
    previews: Log<v1::UltrasoundPreview>,
    _subs: (aorta_runtime::Subscription, aorta_runtime::Subscription),
}

async fn listen(node: &Node) -> Outputs {
    let (measurements, previews): (Log<v1::AortaMeasurement>, Log<v1::UltrasoundPreview>) = Default::default();
    let (m, p) = (measurements.clone(), previews.clone());
    let a = node.subscribe(Topic::AortaMeasurement, move |x| m.lock().unwrap().push(x)).await.unwrap();
    let b = node.subscribe(Topic::UltrasoundPreview, move |x| p.lock().unwrap().push(x)).await.unwrap();
    Outputs { measurements, previews, _subs: (a, b) }
}

/// Checks a run of measurements of the example frame: detected, near the truth, fresh.
fn check_measurements(ms: &[v1::AortaMeasurement], truth_mm: f64) {
    assert!(ms.len() >= 10, "{} measurements", ms.len());
    for m in ms {
        assert!(m.detected, "{m:?}");
        assert!((m.minor_diameter_mm - truth_mm).abs() < 3.0, "minor {} vs true {truth_mm}", m.minor_diameter_mm);
        assert!((m.mec_diameter_mm - truth_mm).abs() < 4.0, "MEC {} vs true {truth_mm}", m.mec_diameter_mm);
        assert!(m.confidence > 0.5 && m.latency_ms > 0.0 && m.latency_ms < 2000.0, "{m:?}");
    }
}

#[test]
fn zenoh_frames_are_measured_previews_come_at_10_hz_and_bad_frames_are_survived() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let (site, cell) = ("it", "perc-zenoh");
    let _router = router(port, site, cell, dir.path());
    let mut perception = service("perception", port, site, cell, &[], dir.path());
    let (pixels, mm_per_px, truth) = frame_over_the_aorta();
    rt().block_on(async {
        let node = Node::start("tester", &client_config(port, site, cell), Shutdown::new()).await.unwrap();
        let out = listen(&node).await;
        let frames = node.publisher::<v1::UltrasoundFrame>(Topic::UltrasoundFrame).await.unwrap();
        // Feed 30 frames/s until measurements flow, then for 3 s more.
        let mut seq = 0;
        let start = Instant::now();
        while out.measurements.lock().unwrap().is_empty() {
            assert!(start.elapsed() < Duration::from_secs(30), "no measurement: {}", perception.log_text());
            seq += 1;
            frames.put(&wire_frame(&pixels, 512, mm_per_px, seq)).await.unwrap();
            tokio::time::sleep(Duration::from_millis(33)).await;
        }
        let (n_m, n_p, first_seq) = (out.measurements.lock().unwrap().len(), out.previews.lock().unwrap().len(), seq);
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(3) {
            seq += 1;
            frames.put(&wire_frame(&pixels, 512, mm_per_px, seq)).await.unwrap();
            tokio::time::sleep(Duration::from_millis(33)).await;
        }
        tokio::time::sleep(Duration::from_millis(300)).await;
        let elapsed = t0.elapsed().as_secs_f64();
        let ms: Vec<_> = out.measurements.lock().unwrap()[n_m..].to_vec();
        check_measurements(&ms, truth);
        // Measurements name the frames they came from, in order, never an old one after a newer.
        assert!(ms.windows(2).all(|w| w[0].frame_seq < w[1].frame_seq));
        assert!(ms.iter().all(|m| m.frame_seq + 3 > first_seq && m.frame_seq <= seq));
        let previews: Vec<_> = out.previews.lock().unwrap()[n_p..].to_vec();
        let rate = previews.len() as f64 / elapsed;
        assert!((4.0..=11.0).contains(&rate), "us/preview at {rate:.1} Hz");
        let p = previews.last().unwrap();
        assert_eq!((&p.jpeg[..2], p.width, p.height), (&[0xFF, 0xD8][..], 512, 512));

        // Bad input: undecodable bytes, a frame whose pixels do not match its size (refused by
        // validation), a non-square frame and a NaN spacing (refused by the pipeline).
        let key = node.keys().topic(Topic::UltrasoundFrame);
        node.session().put(key.clone(), vec![0xFFu8; 7]).await.unwrap();
        let mut short = wire_frame(&pixels, 512, mm_per_px, seq + 1);
        short.pixels.truncate(1000);
        use prost::Message;
        node.session().put(key.clone(), short.encode_to_vec()).await.unwrap();
        let mut wide = wire_frame(&pixels[..512 * 256], 512, mm_per_px, seq + 2);
        wide.height = 256;
        frames.put(&wide).await.unwrap();
        tokio::time::sleep(Duration::from_millis(100)).await;
        let mut nan = wire_frame(&pixels, 512, mm_per_px, seq + 3);
        nan.mm_per_px = f64::NAN;
        node.session().put(key, nan.encode_to_vec()).await.unwrap();
        tokio::time::sleep(Duration::from_millis(300)).await;
        assert!(perception.still_running(), "{}", perception.log_text());
        // Still measuring good frames afterwards.
        let n = out.measurements.lock().unwrap().len();
        for k in 0..10 {
            frames.put(&wire_frame(&pixels, 512, mm_per_px, seq + 10 + k)).await.unwrap();
            tokio::time::sleep(Duration::from_millis(33)).await;
        }
        eventually(Duration::from_secs(5), "measurements after bad frames", || {
            out.measurements.lock().unwrap().len() > n
        })
        .await;
        assert!(out.measurements.lock().unwrap().iter().all(|m| m.frame_seq != seq + 2 && m.frame_seq != seq + 3));
        node.close().await;
    });
    let log = perception.log_text();
    // Named in the log: the undecodable payload (the runtime's warning, rate-limited, so the
    // invalid frames after it may be suppressed) and the non-square frame (the pipeline).
    assert!(log.contains("malformed protobuf"), "{log}");
    assert!(log.contains("not square"), "{log}");
}

#[test]
fn shared_memory_frames_are_measured_and_a_missing_model_recovers_when_it_appears() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let (site, cell) = ("it", &*format!("perc-shm-{}", std::process::id()));
    let _router = router(port, site, cell, dir.path());
    let model_dir = dir.path().join("model");
    let model_arg = format!("service.model={}", model_dir.display());
    let extra = ["--set", "service.frames=shm", "--set", &model_arg, "--set", "service.model_retry_s=0.5"];
    let mut perception = service("perception", port, site, cell, &extra, dir.path());
    let (pixels, mm_per_px, truth) = frame_over_the_aorta();
    let keys = aorta_proto::KeySpace::new(site, cell).unwrap();
    rt().block_on(async {
        let node = Node::start("tester", &client_config(port, site, cell), Shutdown::new()).await.unwrap();
        let out = listen(&node).await;
        let publisher = aorta_runtime::shm::FramePublisher::new(&keys).unwrap();
        let send = |seq: u64| {
            let header = aorta_runtime::shm::FrameHeader {
                stamp_ns: aorta_runtime::now_ns(),
                seq,
                width: 512,
                height: 512,
                mm_per_px,
                ..Default::default()
            };
            publisher.send(&header, &pixels).unwrap();
        };
        // No model yet: the service stays up, says so, and publishes nothing.
        eventually(Duration::from_secs(20), "perception alive", || perception.log_text().contains("perception ready"))
            .await;
        let mut seq = 0;
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(2) {
            seq += 1;
            send(seq);
            tokio::time::sleep(Duration::from_millis(33)).await;
        }
        assert!(out.measurements.lock().unwrap().is_empty());
        assert!(perception.still_running());
        let log = perception.log_text();
        assert!(log.contains("model.json") && log.contains(&model_dir.display().to_string()), "{log}");
        let alive = node.alive_services(Duration::from_secs(2)).await.unwrap();
        assert!(alive.iter().any(|s| s == "perception"), "{alive:?}");

        // The model appears: measurements start, from shared-memory frames.
        let shipped = repo().join("services/perception/models/aorta-unet");
        std::fs::create_dir_all(&model_dir).unwrap();
        for f in ["model.json", "weights.bpk"] {
            std::fs::copy(shipped.join(f), model_dir.join(f)).unwrap();
        }
        let t0 = Instant::now();
        while out.measurements.lock().unwrap().len() < 15 {
            assert!(t0.elapsed() < Duration::from_secs(30), "no measurements: {}", perception.log_text());
            seq += 1;
            send(seq);
            tokio::time::sleep(Duration::from_millis(33)).await;
        }
        let ms = out.measurements.lock().unwrap().clone();
        check_measurements(&ms, truth);
        assert!(ms.iter().all(|m| m.frame_seq > 1 && m.frame_seq <= seq));
        node.close().await;
    });
    assert!(perception.log_text().contains("model loaded"));
}
