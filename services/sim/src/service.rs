//! The `aorta sim scanner` process: wiring only. It keeps the newest `robot/state`, and a
//! renderer thread turns it into a `us/frame` at the configured rate with [`scanner::image`]
//! (rendering takes milliseconds, so it never runs on the async side); frames go out on zenoh.
//! `us/settings` requests are applied by the renderer before its next frame
//! ([`ScannerControl::apply`]); a refusal is logged naming the field and shows in the frames.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use aorta_proto::{Topic, v1};
use aorta_runtime::{ConfigError, Node, RuntimeError, ServiceConfig, Shutdown};
use tokio::sync::mpsc;

use crate::control::ScannerControl;
use crate::scanner::{self, ScannerServiceSettings};

/// Liveliness name (`alive/scanner`).
pub const NAME: &str = "scanner";

/// Runs `aorta sim scanner` until `shutdown`.
pub async fn run(config: ServiceConfig<ScannerServiceSettings>, shutdown: Shutdown) -> Result<(), RuntimeError> {
    let s = config.service.clone();
    let invalid = |e: String| RuntimeError::Config(ConfigError::Invalid(e));
    s.check().map_err(invalid)?;
    let world = s.world().map_err(invalid)?;
    let mut control = ScannerControl::new(s.scanner.clone(), s.scanner_threads)
        .map_err(|e| invalid(format!("service.scanner: {e}")))?;
    let node = Node::start(NAME, &config, shutdown.clone()).await?;
    let frames = node.publisher::<v1::UltrasoundFrame>(Topic::UltrasoundFrame).await?;
    let latest: Arc<Mutex<Option<v1::RobotState>>> = Arc::default();
    let l = latest.clone();
    let _states = node
        .subscribe(Topic::RobotState, move |m: v1::RobotState| {
            if let Ok(mut g) = l.lock() {
                *g = Some(m);
            }
        })
        .await?;
    // Settings requests are rare: a short queue, applied by the renderer between frames.
    let (settings_tx, settings_rx) = std::sync::mpsc::sync_channel::<v1::ScannerSettings>(16);
    let _settings = node
        .subscribe(Topic::ScannerSettings, move |m: v1::ScannerSettings| {
            if settings_tx.try_send(m).is_err() {
                tracing::warn!("us/settings queue full: request dropped");
            }
        })
        .await?;
    tracing::info!(rate_hz = s.frame_rate_hz, "scanner ready: imaging the robot's probe pose");

    // Rendering takes milliseconds: its own thread, frames handed to the publisher.
    let (tx, mut rx) = mpsc::channel::<v1::UltrasoundFrame>(2);
    let stop = shutdown.clone();
    let period = Duration::from_secs_f64(1.0 / s.frame_rate_hz);
    let renderer = std::thread::spawn(move || {
        let (mut seq, mut next) = (0u64, Instant::now());
        let mut tissue = crate::TissueState::default();
        while !stop.is_triggered() {
            next += period;
            for request in settings_rx.try_iter() {
                control.apply_logged(&request);
            }
            let state = latest.lock().ok().and_then(|g| g.clone());
            if let Some(frame) = state.and_then(|st| {
                scanner::image(
                    &mut control,
                    &world,
                    &mut tissue,
                    &st,
                    aorta_runtime::now_ns(),
                    s.max_state_age_s,
                    seq + 1,
                )
            }) {
                seq += 1;
                if tx.try_send(frame).is_err() && tx.is_closed() {
                    break;
                }
            }
            std::thread::sleep(next.saturating_duration_since(Instant::now()));
        }
    });
    loop {
        tokio::select! {
            _ = shutdown.wait() => break,
            f = rx.recv() => match f {
                Some(f) => {
                    if let Err(e) = frames.put(&f).await {
                        tracing::warn!("us/frame not sent: {e}");
                    }
                }
                None => break,
            },
        }
    }
    drop(rx);
    let _ = renderer.join();
    node.close().await;
    Ok(())
}
