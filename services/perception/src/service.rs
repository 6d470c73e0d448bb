//! The `aorta perception` process: wiring only. A worker thread owns the [`Pipeline`] and
//! always takes the **newest** `us/frame` — from iceoryx2 shared memory (`frames = "shm"`, the
//! robot on the same host) or zenoh (`frames = "zenoh"`) — so a slow frame is skipped, never
//! queued. Every processed frame gives a `perception/aorta`; `us/preview` follows at its rate.
//!
//! Faults never stop the service: frames that fail validation are counted by the runtime,
//! frames the pipeline refuses are counted here, and a missing or corrupt model file is
//! reported, counted and retried every `model_retry_s` (no measurement is published meanwhile:
//! "no model" must not read as "no aorta"). Counters are logged every 10 s.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

use aorta_proto::{Topic, v1};
use aorta_runtime::shm::FrameSubscriber;
use aorta_runtime::{ConfigError, Node, RuntimeError, ServiceConfig, Shutdown};
use tokio::sync::mpsc;

use crate::engine::EngineKind;
use crate::error::PerceptionError;
use crate::pipeline::{FrameIn, Output, Pipeline, PipelineSettings};
use crate::segment::{PostSettings, Segmenter};

/// Liveliness name of this service (`alive/perception`).
pub const NAME: &str = "perception";

/// Where frames come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FrameSource {
    /// `us/frame` over zenoh (any host).
    Zenoh,
    /// iceoryx2 shared memory (the robot service on this host, `shm_frames = true`).
    Shm,
}

/// Settings of the `[service]` table.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Settings {
    /// Model directory (`weights.bpk` + `model.json`); empty: the model built into the binary
    /// (`services/perception/models/aorta-unet`).
    pub model: String,
    /// `zenoh` or `shm`.
    pub frames: FrameSource,
    /// Inference engine for the weights: `tract` or `burn` (measured by `aorta bench perception`).
    pub engine: EngineKind,
    /// How often to retry a model that failed to load, s.
    pub model_retry_s: f64,
    /// Threshold and minimum detected area.
    pub post: PostSettings,
    /// Preview rate and quality.
    pub pipeline: PipelineSettings,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            model: String::new(),
            frames: FrameSource::Zenoh,
            engine: EngineKind::default(),
            model_retry_s: 5.0,
            post: PostSettings::default(),
            pipeline: PipelineSettings::default(),
        }
    }
}

impl Settings {
    /// Checks the settings; errors name the key.
    pub fn check(&self) -> Result<(), String> {
        if !(self.model_retry_s.is_finite() && (0.1..=3600.0).contains(&self.model_retry_s)) {
            return Err(format!("service.model_retry_s = {} must be in [0.1, 3600]", self.model_retry_s));
        }
        self.post.validate().map_err(|e| format!("service.post: {e}"))?;
        self.pipeline.validate().map_err(|e| format!("service.pipeline: {e}"))
    }

    fn load_model(&self) -> Result<Segmenter, PerceptionError> {
        let segmenter = if self.model.is_empty() {
            Segmenter::builtin(self.post)?
        } else {
            Segmenter::load(&PathBuf::from(&self.model), self.post)?
        };
        segmenter.with_engine(self.engine)
    }
}

/// The newest frame from zenoh, replaced by each arrival.
#[derive(Default)]
struct LatestFrame {
    slot: Mutex<Option<v1::UltrasoundFrame>>,
    ready: Condvar,
}

/// What the worker hands to the async side to publish.
enum Outbound {
    Measurement(v1::AortaMeasurement),
    Preview(v1::UltrasoundPreview),
}

/// Counters of the worker, logged every 10 s.
#[derive(Clone, Copy, Debug, Default)]
struct WorkerCounters {
    processed: u64,
    detected: u64,
    superseded: u64,
    rejected: u64,
    no_model: u64,
    model_errors: u64,
    transport_errors: u64,
    dropped_outputs: u64,
}

/// Runs the service until `shutdown`.
pub async fn run(config: ServiceConfig<Settings>, shutdown: Shutdown) -> Result<(), RuntimeError> {
    let s = config.service.clone();
    s.check().map_err(|e| RuntimeError::Config(ConfigError::Invalid(e)))?;
    let node = Node::start(NAME, &config, shutdown.clone()).await?;
    let measurement_pub = node.publisher::<v1::AortaMeasurement>(Topic::AortaMeasurement).await?;
    let preview_pub = node.publisher::<v1::UltrasoundPreview>(Topic::UltrasoundPreview).await?;

    let latest = Arc::new(LatestFrame::default());
    let superseded = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let _frames = match s.frames {
        FrameSource::Zenoh => {
            let (l, sup) = (latest.clone(), superseded.clone());
            Some(
                node.subscribe(Topic::UltrasoundFrame, move |f: v1::UltrasoundFrame| {
                    if let Ok(mut slot) = l.slot.lock() {
                        if slot.replace(f).is_some() {
                            sup.fetch_add(1, Ordering::Relaxed);
                        }
                        l.ready.notify_one();
                    }
                })
                .await?,
            )
        }
        FrameSource::Shm => None,
    };

    let stop = Arc::new(AtomicBool::new(false));
    let counters = Arc::new(Mutex::new(WorkerCounters::default()));
    let (out_tx, mut out_rx) = mpsc::channel::<Outbound>(8);
    let worker = {
        let (stop, counters, keys, s) = (stop.clone(), counters.clone(), config.keys(), s.clone());
        std::thread::Builder::new()
            .name("perception-worker".into())
            .spawn(move || worker(s, keys, latest, superseded, stop, counters, out_tx))
            .map_err(|e| RuntimeError::Zenoh(format!("cannot start the worker thread: {e}")))?
    };
    tracing::info!(frames = ?s.frames, engine = ?s.engine, model = %if s.model.is_empty() { "built-in" } else { &s.model }, "perception ready");

    let mut report = tokio::time::interval(Duration::from_secs(10));
    report.tick().await;
    loop {
        tokio::select! {
            _ = shutdown.wait() => break,
            Some(out) = out_rx.recv() => {
                let sent = match &out {
                    Outbound::Measurement(m) => measurement_pub.put(m).await,
                    Outbound::Preview(p) => preview_pub.put(p).await,
                };
                if let Err(e) = sent {
                    tracing::warn!("publish failed: {e}");
                }
            }
            _ = report.tick() => {
                if let Ok(c) = counters.lock() {
                    tracing::info!(
                        processed = c.processed, detected = c.detected, superseded = c.superseded,
                        rejected = c.rejected, no_model = c.no_model, model_errors = c.model_errors,
                        transport_errors = c.transport_errors, dropped_outputs = c.dropped_outputs,
                        invalid_messages = node.stats().total_rejected(), "perception counters"
                    );
                }
            }
            else => break,
        }
    }
    stop.store(true, Ordering::SeqCst);
    let _ = tokio::task::spawn_blocking(move || worker.join()).await;
    node.close().await;
    Ok(())
}

/// The worker thread: model (re)loading, frame intake and the pipeline.
fn worker(
    s: Settings,
    keys: aorta_proto::KeySpace,
    latest: Arc<LatestFrame>,
    superseded: Arc<std::sync::atomic::AtomicU64>,
    stop: Arc<AtomicBool>,
    counters: Arc<Mutex<WorkerCounters>>,
    out: mpsc::Sender<Outbound>,
) {
    let bump = |f: &dyn Fn(&mut WorkerCounters)| {
        if let Ok(mut c) = counters.lock() {
            f(&mut c);
        }
    };
    let mut pipeline: Option<Pipeline> = None;
    let mut next_model_try = std::time::Instant::now();
    let mut shm: Option<FrameSubscriber> = None;
    let mut next_shm_try = std::time::Instant::now();
    let mut last_error = String::new();
    while !stop.load(Ordering::SeqCst) {
        if pipeline.is_none() && std::time::Instant::now() >= next_model_try {
            match s.load_model().and_then(|seg| Pipeline::new(seg, s.pipeline)) {
                Ok(p) => {
                    tracing::info!("model loaded");
                    pipeline = Some(p);
                    last_error.clear();
                }
                Err(e) => {
                    bump(&|c| c.model_errors += 1);
                    if e.to_string() != last_error {
                        tracing::error!("{e}; no measurements until it loads (retry every {} s)", s.model_retry_s);
                        last_error = e.to_string();
                    }
                    next_model_try = std::time::Instant::now() + Duration::from_secs_f64(s.model_retry_s);
                }
            }
        }
        let frame = match s.frames {
            FrameSource::Zenoh => take_latest(&latest),
            FrameSource::Shm => {
                if shm.is_none() && std::time::Instant::now() >= next_shm_try {
                    match FrameSubscriber::new(&keys) {
                        Ok(sub) => shm = Some(sub),
                        Err(e) => {
                            bump(&|c| c.transport_errors += 1);
                            tracing::error!("shared-memory frames: {e}; retrying in 1 s");
                            next_shm_try = std::time::Instant::now() + Duration::from_secs(1);
                        }
                    }
                }
                let got = shm.as_ref().map(newest_shm);
                match got {
                    Some(Ok((frame, skipped))) => {
                        bump(&|c| c.superseded += skipped);
                        if frame.is_none() {
                            std::thread::sleep(Duration::from_millis(1));
                        }
                        frame
                    }
                    Some(Err(e)) => {
                        bump(&|c| c.transport_errors += 1);
                        tracing::warn!("shared-memory frame refused: {e}");
                        None
                    }
                    None => {
                        std::thread::sleep(Duration::from_millis(20));
                        None
                    }
                }
            }
        };
        bump(&|c| c.superseded += superseded.swap(0, Ordering::Relaxed));
        let Some(frame) = frame else { continue };
        let Some(p) = pipeline.as_mut() else {
            bump(&|c| c.no_model += 1);
            continue;
        };
        let input = FrameIn {
            stamp_ns: frame.header.as_ref().map_or(0, |h| h.stamp_ns),
            seq: frame.header.as_ref().map_or(0, |h| h.seq),
            width: frame.width as usize,
            height: frame.height as usize,
            mm_per_px: frame.mm_per_px,
            settings_seq: frame.settings_seq,
            pixels: &frame.pixels,
        };
        match p.process(&input, &mut aorta_runtime::now_ns) {
            Ok(Output { measurement, preview_due }) => {
                let detected = measurement.detected;
                bump(&|c| {
                    c.processed += 1;
                    c.detected += u64::from(detected);
                });
                if out.try_send(Outbound::Measurement(measurement)).is_err() {
                    bump(&|c| c.dropped_outputs += 1);
                }
                if preview_due {
                    match p.preview(&input) {
                        Ok(pv) => {
                            if out.try_send(Outbound::Preview(pv)).is_err() {
                                bump(&|c| c.dropped_outputs += 1);
                            }
                        }
                        Err(e) => tracing::warn!("preview failed: {e}"),
                    }
                }
            }
            Err(e) => {
                bump(&|c| c.rejected += 1);
                tracing::warn!(seq = input.seq, "frame refused: {e}");
            }
        }
    }
}

/// Waits up to 50 ms for a zenoh frame and takes it (leaving the slot empty).
fn take_latest(latest: &LatestFrame) -> Option<v1::UltrasoundFrame> {
    let slot = latest.slot.lock().ok()?;
    let (mut slot, _) = latest.ready.wait_timeout_while(slot, Duration::from_millis(50), |f| f.is_none()).ok()?;
    slot.take()
}

/// The newest frame waiting in shared memory and how many older ones were skipped.
fn newest_shm(sub: &FrameSubscriber) -> Result<(Option<v1::UltrasoundFrame>, u64), aorta_runtime::shm::ShmError> {
    let mut newest = None;
    let n = sub.drain(|h, px| {
        newest = Some(v1::UltrasoundFrame {
            header: Some(v1::Header { stamp_ns: h.stamp_ns, seq: h.seq, frame_id: "image".into() }),
            width: h.width,
            height: h.height,
            mm_per_px: h.mm_per_px,
            depth_mm: h.depth_mm,
            frequency_mhz: h.frequency_mhz,
            gain_db: h.gain_db,
            dynamic_range_db: h.dynamic_range_db,
            probe_pose: None,
            pixels: px.to_vec(),
            focal_depth_mm: h.focal_depth_mm,
            settings_seq: h.settings_seq,
            refused_settings_seq: 0,
            settings_refusal: String::new(),
        });
    })?;
    Ok((newest, n.saturating_sub(1) as u64))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_defaults_pass_and_bad_values_name_their_key() {
        assert!(Settings::default().check().is_ok());
        let bad = |s: Settings| s.check().unwrap_err();
        assert!(bad(Settings { model_retry_s: 0.0, ..Settings::default() }).contains("service.model_retry_s"));
        let post = PostSettings { threshold: f32::NAN, ..PostSettings::default() };
        assert!(bad(Settings { post, ..Settings::default() }).contains("service.post"));
        let pipeline = PipelineSettings { preview_interval_ms: 1.0, ..PipelineSettings::default() };
        assert!(bad(Settings { pipeline, ..Settings::default() }).contains("service.pipeline"));
        let parsed: Settings = toml::from_str("frames = \"shm\"\nengine = \"burn\"").unwrap();
        assert_eq!((parsed.frames, parsed.engine), (FrameSource::Shm, EngineKind::Burn));
        assert!(toml::from_str::<Settings>("frame = \"shm\"").is_err());
    }
}
