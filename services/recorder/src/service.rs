//! The `aorta recorder` process and `aorta replay`.
//!
//! The recorder subscribes to everything of its cell (`aorta/<site>/<cell>/**`). A
//! `planner/status` naming a new exam opens `<dir>/<exam id>.mcap`; every message of the cell is
//! written to it until that exam's `exam/report` (written too) closes it cleanly. A shutdown
//! closes an open recording as well; a crash leaves it readable up to the last flush.

use std::path::{Path, PathBuf};
use std::time::Duration;

use aorta_proto::{KeySpace, Topic, v1};
use aorta_runtime::{ConfigError, Node, RuntimeError, ServiceConfig, Shutdown};

use crate::{RecorderError, Recording};

/// Liveliness name of this service (`alive/recorder`).
pub const NAME: &str = "recorder";

/// Settings of the `[service]` table.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Settings {
    /// Folder of the recordings (created).
    pub dir: String,
    /// Data reaches the file at least this often, s (what a crash can lose).
    pub flush_interval_s: f64,
    /// Key suffixes not recorded (e.g. `["us/frame"]` to leave the raw frames out).
    pub exclude: Vec<String>,
    /// A recording whose exam shows no status for this long is closed, s.
    pub idle_close_s: f64,
}

impl Default for Settings {
    fn default() -> Self {
        Self { dir: ".aorta/recordings".into(), flush_interval_s: 0.5, exclude: Vec::new(), idle_close_s: 30.0 }
    }
}

impl Settings {
    /// Checks the settings; errors name the key.
    pub fn validate(&self) -> Result<(), String> {
        if self.dir.trim().is_empty() {
            return Err("service.dir must name a folder".into());
        }
        if !(self.flush_interval_s.is_finite() && (0.01..=60.0).contains(&self.flush_interval_s)) {
            return Err(format!("service.flush_interval_s = {} must be within [0.01, 60]", self.flush_interval_s));
        }
        if !(self.idle_close_s.is_finite() && (1.0..=3600.0).contains(&self.idle_close_s)) {
            return Err(format!("service.idle_close_s = {} must be within [1, 3600]", self.idle_close_s));
        }
        for e in &self.exclude {
            if Topic::from_suffix(e).is_none() {
                return Err(format!("service.exclude: {e:?} is not a topic of this system"));
            }
        }
        Ok(())
    }
}

/// The header every `aorta.v1` message carries as field 1 (for the publish stamp).
#[derive(Clone, PartialEq, prost::Message)]
struct HeaderOnly {
    #[prost(message, optional, tag = "1")]
    header: Option<v1::Header>,
}

fn publish_stamp(data: &[u8]) -> u64 {
    <HeaderOnly as prost::Message>::decode(data).ok().and_then(|h| h.header).map_or(0, |h| h.stamp_ns)
}

/// A message as received.
struct Received {
    key: String,
    data: Vec<u8>,
    at_ns: u64,
}

struct Open {
    exam_id: String,
    recording: Recording,
    last_status_ns: u64,
}

/// A file name for `exam_id` in `dir` that does not exist yet.
fn file_for(dir: &Path, exam_id: &str) -> PathBuf {
    let safe: String =
        exam_id.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' { c } else { '_' }).collect();
    let first = dir.join(format!("{safe}.mcap"));
    if !first.exists() {
        return first;
    }
    (1..).map(|i| dir.join(format!("{safe}-{i}.mcap"))).find(|p| !p.exists()).unwrap_or(first)
}

fn close(open: Open, why: &str) {
    let id = open.exam_id.clone();
    match open.recording.finish() {
        Ok(s) => {
            tracing::info!(exam = %id, file = %s.path.display(), messages = s.messages, channels = s.channels, "recording closed: {why}")
        }
        Err(e) => tracing::error!(exam = %id, "recording could not be closed: {e}"),
    }
}

/// Runs the service until `shutdown`.
pub async fn run(config: ServiceConfig<Settings>, shutdown: Shutdown) -> Result<(), RuntimeError> {
    let s = config.service.clone();
    s.validate().map_err(|e| RuntimeError::Config(ConfigError::Invalid(e)))?;
    let dir = PathBuf::from(&s.dir);
    std::fs::create_dir_all(&dir)
        .map_err(|e| RuntimeError::Config(ConfigError::Invalid(format!("service.dir = {}: {e}", dir.display()))))?;
    let node = Node::start(NAME, &config, shutdown.clone()).await?;
    let keys = node.keys().clone();
    let (tx, mut rx) = tokio::sync::mpsc::channel::<Received>(4096);
    let dropped = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let d = dropped.clone();
    let _sub = node
        .session()
        .declare_subscriber(keys.everything())
        .callback(move |sample| {
            let r = Received {
                key: sample.key_expr().as_str().to_owned(),
                data: sample.payload().to_bytes().into_owned(),
                at_ns: aorta_runtime::now_ns(),
            };
            if tx.try_send(r).is_err() {
                d.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            }
        })
        .await
        .map_err(|e| RuntimeError::Zenoh(e.to_string()))?;
    tracing::info!(dir = %dir.display(), "recorder ready");
    let flush_ns = (s.flush_interval_s * 1e9) as u64;
    let mut open: Option<Open> = None;
    let mut closed: Vec<String> = Vec::new();
    let mut tick = tokio::time::interval(Duration::from_millis(200));
    let mut errors = 0u64;
    loop {
        tokio::select! {
            _ = shutdown.wait() => break,
            _ = tick.tick() => {
                let now = aorta_runtime::now_ns();
                if let Some(o) = open.as_mut() {
                    if let Err(e) = o.recording.flush() {
                        errors += 1;
                        tracing::warn!(errors, "flush: {e}");
                    }
                    if now.saturating_sub(o.last_status_ns) > (s.idle_close_s * 1e9) as u64
                        && let Some(o) = open.take()
                    {
                        remember(&mut closed, &o.exam_id);
                        close(o, "no status from its exam");
                    }
                }
            }
            Some(msg) = rx.recv() => {
                if let Err(e) = handle(&keys, &s, &dir, flush_ns, &mut open, &mut closed, msg) {
                    errors += 1;
                    tracing::warn!(errors, "recording: {e}");
                }
            }
        }
    }
    if let Some(o) = open.take() {
        close(o, "recorder shutting down");
    }
    let lost = dropped.load(std::sync::atomic::Ordering::Relaxed);
    if lost > 0 {
        tracing::warn!(lost, "messages dropped because the recorder fell behind");
    }
    node.close().await;
    Ok(())
}

/// Keeps the ids of the last few recorded exams.
fn remember(closed: &mut Vec<String>, id: &str) {
    if closed.len() >= 16 {
        closed.remove(0);
    }
    closed.push(id.to_owned());
}

fn handle(
    keys: &KeySpace,
    s: &Settings,
    dir: &Path,
    flush_ns: u64,
    open: &mut Option<Open>,
    closed: &mut Vec<String>,
    msg: Received,
) -> Result<(), RecorderError> {
    let Some(topic) = keys.topic_of(&msg.key) else { return Ok(()) };
    if s.exclude.iter().any(|e| e == topic.suffix()) {
        return Ok(());
    }
    if topic == Topic::ExamStatus
        && let Ok(status) = aorta_proto::decode::<v1::ExamStatus>(&msg.data)
    {
        match open.as_mut() {
            Some(o) if o.exam_id == status.exam_id => o.last_status_ns = msg.at_ns,
            Some(_) if !status.exam_id.is_empty() => {
                // A new exam without the old one's report: close the old file first.
                if let Some(o) = open.take() {
                    remember(closed, &o.exam_id);
                    close(o, "a new exam started");
                }
            }
            _ => {}
        }
        // Statuses on other keys can arrive after the report (zenoh orders per key, and the
        // report has a higher priority): a finished or already recorded exam opens nothing.
        let ended = [v1::ExamState::Idle, v1::ExamState::Done, v1::ExamState::Aborted, v1::ExamState::Failed]
            .iter()
            .any(|st| *st as i32 == status.state);
        if open.is_none() && !status.exam_id.is_empty() && !ended && !closed.contains(&status.exam_id) {
            let path = file_for(dir, &status.exam_id);
            let recording = Recording::create(&path, &status.exam_id, flush_ns)?;
            tracing::info!(exam = %status.exam_id, file = %path.display(), "recording");
            *open = Some(Open { exam_id: status.exam_id.clone(), recording, last_status_ns: msg.at_ns });
        }
    }
    let Some(o) = open.as_mut() else { return Ok(()) };
    o.recording.write(&msg.key, topic, msg.at_ns, publish_stamp(&msg.data), &msg.data)?;
    if topic == Topic::ExamReport
        && aorta_proto::decode::<v1::ExamReport>(&msg.data).is_ok_and(|r| r.exam_id == o.exam_id)
        && let Some(o) = open.take()
    {
        remember(closed, &o.exam_id);
        close(o, "exam report received");
    }
    Ok(())
}

/// Topics replay never republishes: commands would move the robot, start exams or change the
/// scanner's settings.
pub const NOT_REPLAYED: [Topic; 5] =
    [Topic::TwistCommand, Topic::ImpedanceTarget, Topic::EStop, Topic::ExamCommand, Topic::ScannerSettings];

/// The topic of a recorded key, whatever site and cell it was recorded in.
fn topic_of_recorded(key: &str) -> Option<Topic> {
    let mut parts = key.splitn(4, '/');
    let (_root, _site, _cell) = (parts.next()?, parts.next()?, parts.next()?);
    Topic::from_suffix(parts.next()?)
}

/// What a replay did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ReplayCounts {
    /// Messages republished.
    pub published: u64,
    /// Command messages left out ([`NOT_REPLAYED`]).
    pub commands_skipped: u64,
    /// Messages on keys that are not topics of this system.
    pub unknown_skipped: u64,
}

/// `aorta replay`: republishes a recording's messages on their topics in `node`'s site and cell
/// (so a recording can be replayed into another cell), paced by their log times divided by
/// `speed`. Commands are never replayed.
pub async fn replay(path: &Path, speed: f64, node: &Node) -> Result<ReplayCounts, String> {
    if !(speed.is_finite() && speed > 0.0 && speed <= 1000.0) {
        return Err(format!("--speed {speed}: must be within (0, 1000]"));
    }
    let back = crate::read(path).map_err(|e| e.to_string())?;
    if !back.complete {
        tracing::warn!(file = %path.display(), "the recording was not closed cleanly; replaying what is readable");
    }
    let mut counts = ReplayCounts::default();
    let Some(t0) = back.messages.first().map(|m| m.log_time_ns) else { return Ok(counts) };
    let start = tokio::time::Instant::now();
    for m in &back.messages {
        let Some(topic) = topic_of_recorded(&m.topic) else {
            counts.unknown_skipped += 1;
            continue;
        };
        if NOT_REPLAYED.contains(&topic) {
            counts.commands_skipped += 1;
            continue;
        }
        let due = Duration::from_secs_f64(m.log_time_ns.saturating_sub(t0) as f64 * 1e-9 / speed);
        tokio::time::sleep_until(start + due).await;
        let key = node.keys().topic(topic);
        node.session().put(&key, m.data.clone()).await.map_err(|e| format!("{key}: {e}"))?;
        counts.published += 1;
    }
    Ok(counts)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_file_per_exam_even_when_the_last_status_comes_after_the_report() {
        let dir = tempfile::tempdir().unwrap();
        let keys = KeySpace::default();
        let s = Settings::default();
        let (mut open, mut closed) = (None, Vec::new());
        let status = |state: v1::ExamState| v1::ExamStatus {
            header: Some(v1::Header { stamp_ns: 5, seq: 1, frame_id: String::new() }),
            exam_id: "EX-1".into(),
            state: state as i32,
            ..Default::default()
        };
        let report = v1::ExamReport {
            header: Some(v1::Header { stamp_ns: 9, seq: 1, frame_id: String::new() }),
            exam_id: "EX-1".into(),
            patient_pseudonym: "P1".into(),
            outcome: v1::ExamOutcome::Measured as i32,
            started_ns: 1,
            finished_ns: 9,
            ..Default::default()
        };
        let msg = |topic: Topic, data: Vec<u8>| Received { key: keys.topic(topic), data, at_ns: 10 };
        let enc = |m: &v1::ExamStatus| aorta_proto::encode(m).unwrap();
        for m in [
            msg(Topic::ExamStatus, enc(&status(v1::ExamState::Searching))),
            msg(Topic::ExamStatus, enc(&status(v1::ExamState::Measuring))),
            msg(Topic::ExamReport, aorta_proto::encode(&report).unwrap()),
            msg(Topic::ExamStatus, enc(&status(v1::ExamState::Done))),
            msg(Topic::ExamStatus, enc(&status(v1::ExamState::Searching))),
        ] {
            handle(&keys, &s, dir.path(), 1_000_000, &mut open, &mut closed, m).unwrap();
        }
        assert!(open.is_none(), "closed by the report and never reopened");
        let files: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(files.len(), 1);
        let back = crate::read(&dir.path().join("EX-1.mcap")).unwrap();
        assert!(back.complete);
        assert_eq!(back.messages.len(), 3, "two statuses and the report");
    }

    #[test]
    fn settings_name_what_is_wrong_and_stamps_come_from_the_header() {
        Settings::default().validate().unwrap();
        let bad = Settings { exclude: vec!["us/frames".into()], ..Settings::default() };
        assert!(bad.validate().unwrap_err().contains("us/frames"));
        let bad = Settings { flush_interval_s: 0.0, ..Settings::default() };
        assert!(bad.validate().unwrap_err().contains("flush_interval_s"));
        let m = v1::EStop {
            header: Some(v1::Header { stamp_ns: 42, seq: 1, frame_id: String::new() }),
            engaged: true,
            reason: "x".into(),
            source: "t".into(),
        };
        assert_eq!(publish_stamp(&aorta_proto::encode(&m).unwrap()), 42);
        assert_eq!(publish_stamp(b"\xff\xff"), 0);
        let dir = tempfile::tempdir().unwrap();
        let a = file_for(dir.path(), "EX/1");
        assert!(a.ends_with("EX_1.mcap"));
        std::fs::write(&a, b"").unwrap();
        assert!(file_for(dir.path(), "EX/1").ends_with("EX_1-1.mcap"));
        assert_eq!(topic_of_recorded("aorta/clinic/cell7/robot/cmd/twist"), Some(Topic::TwistCommand));
        assert_eq!(topic_of_recorded("aorta/clinic/cell7/nope"), None);
    }
}
