//! Live streams for the dashboard (`GET /api/live`, a WebSocket): which key expressions a page
//! may ask for, what it says to ask, and the frames it receives.
//!
//! The browser never joins zenoh. A page sends `{"subscribe": ["mpc/safety", …]}` (key suffixes
//! of DESIGN §4, plus `health`); the gateway subscribes to those on the allow-list and forwards
//! every sample: telemetry as a JSON text frame `{"topic", "data"}`, the `us/preview` JPEG as a
//! binary frame (`u32` little-endian length of a JSON header, the header `{"topic", "stamp_ns",
//! "frame_seq", "width", "height"}`, then the JPEG). Commands never travel this way: they are
//! REST calls. Raw frames, twist and impedance commands, references and human tracks are not on
//! the list.
//!
//! Also here: [`BestFrame`], which keeps the preview of the best measurement of the running
//! exam for its report page.

use std::collections::VecDeque;

use serde_json::{Value, json};

/// A stream a page may subscribe to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum LiveTopic {
    /// `robot/state` (mode, faults, TCP, speed, contact force and cap), 100 Hz.
    RobotState,
    /// `us/preview`, the JPEG with the segmentation overlay, 10 Hz (binary frames).
    UltrasoundPreview,
    /// `perception/aorta`, per frame.
    AortaMeasurement,
    /// `planner/status`, 5 Hz.
    ExamStatus,
    /// `exam/report`, once per exam (the page shows the last outcome).
    ExamReport,
    /// `mpc/safety` (distance, protective separation, speed and its limit), 66 Hz.
    SafetyStatus,
    /// `mpc/diag`, 10 Hz.
    MpcDiagnostics,
    /// `estop` events.
    EStop,
    /// `robot/diag`, 1 Hz.
    RobotDiagnostics,
    /// The gateway's own: service liveliness, on every change and every second.
    Health,
}

impl LiveTopic {
    /// The allow-list, in the order pages usually want them.
    pub const ALL: [LiveTopic; 10] = [
        LiveTopic::RobotState,
        LiveTopic::UltrasoundPreview,
        LiveTopic::AortaMeasurement,
        LiveTopic::ExamStatus,
        LiveTopic::ExamReport,
        LiveTopic::SafetyStatus,
        LiveTopic::MpcDiagnostics,
        LiveTopic::EStop,
        LiveTopic::RobotDiagnostics,
        LiveTopic::Health,
    ];

    /// The name a page uses: the key suffix (DESIGN §4) or `health`.
    pub const fn name(self) -> &'static str {
        match self {
            LiveTopic::RobotState => "robot/state",
            LiveTopic::UltrasoundPreview => "us/preview",
            LiveTopic::AortaMeasurement => "perception/aorta",
            LiveTopic::ExamStatus => "planner/status",
            LiveTopic::ExamReport => "exam/report",
            LiveTopic::SafetyStatus => "mpc/safety",
            LiveTopic::MpcDiagnostics => "mpc/diag",
            LiveTopic::EStop => "estop",
            LiveTopic::RobotDiagnostics => "robot/diag",
            LiveTopic::Health => "health",
        }
    }

    /// The topic named `name`, or why a page may not have it.
    pub fn parse(name: &str) -> Result<LiveTopic, String> {
        LiveTopic::ALL.into_iter().find(|t| t.name() == name).ok_or_else(|| {
            let allowed: Vec<&str> = LiveTopic::ALL.iter().map(|t| t.name()).collect();
            format!("{name:?} is not a live stream a page may subscribe to (allowed: {})", allowed.join(", "))
        })
    }
}

/// Most topics one request may name.
pub const MAX_TOPICS: usize = LiveTopic::ALL.len();
/// Largest request a page may send, bytes.
pub const MAX_REQUEST_BYTES: usize = 2048;

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Request {
    subscribe: Vec<String>,
}

/// Parses a page's request: `{"subscribe": [names]}`; errors name what is wrong.
pub fn parse_request(text: &str) -> Result<Vec<LiveTopic>, String> {
    if text.len() > MAX_REQUEST_BYTES {
        return Err(format!("request of {} bytes; at most {MAX_REQUEST_BYTES}", text.len()));
    }
    let r: Request =
        serde_json::from_str(text).map_err(|e| format!("request must be {{\"subscribe\": [names]}}: {e}"))?;
    if r.subscribe.len() > MAX_TOPICS {
        return Err(format!("{} topics asked for; at most {MAX_TOPICS}", r.subscribe.len()));
    }
    let mut topics = r.subscribe.iter().map(|n| LiveTopic::parse(n)).collect::<Result<Vec<_>, _>>()?;
    topics.sort();
    topics.dedup();
    Ok(topics)
}

/// One frame for the pages, built once per sample and shared by every connection.
#[derive(Clone, Debug, PartialEq)]
pub enum LiveFrame {
    /// A JSON text frame.
    Text(String),
    /// A binary frame (header length, JSON header, payload).
    Binary(Vec<u8>),
}

/// The text frame of a telemetry sample: `{"topic": name, "data": data}`.
pub fn telemetry_frame(topic: LiveTopic, data: Value) -> LiveFrame {
    LiveFrame::Text(json!({ "topic": topic.name(), "data": data }).to_string())
}

/// The text frame that tells a page its request failed.
pub fn error_frame(message: &str) -> LiveFrame {
    LiveFrame::Text(json!({ "error": message }).to_string())
}

/// The binary frame of an ultrasound preview.
pub fn preview_frame(stamp_ns: u64, frame_seq: u64, width: u32, height: u32, jpeg: &[u8]) -> LiveFrame {
    let header = json!({
        "topic": LiveTopic::UltrasoundPreview.name(),
        "stamp_ns": stamp_ns, "frame_seq": frame_seq, "width": width, "height": height,
    })
    .to_string();
    let mut out = Vec::with_capacity(4 + header.len() + jpeg.len());
    out.extend_from_slice(&u32::try_from(header.len()).unwrap_or(u32::MAX).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(jpeg);
    LiveFrame::Binary(out)
}

/// Measurements remembered to pair with previews of the same frame (previews are 10 Hz,
/// measurements per frame, and either may arrive first).
const PAIRING_WINDOW: usize = 64;

/// The preview of the running exam's best measurement: detected, highest confidence, frames
/// taken while the planner measures preferred over those of the search.
#[derive(Debug, Default)]
pub struct BestFrame {
    exam_id: String,
    measuring: bool,
    recent: VecDeque<(u64, f64)>,
    best: Option<(f64, Vec<u8>)>,
}

impl BestFrame {
    /// The planner's status: which exam runs and whether it is measuring.
    pub fn status(&mut self, exam_id: &str, state: &str) {
        if exam_id != self.exam_id {
            self.exam_id = exam_id.to_owned();
            self.best = None;
        }
        self.measuring = state == "measuring";
    }

    /// A measurement (frame sequence number, detected, confidence).
    pub fn measurement(&mut self, frame_seq: u64, detected: bool, confidence: f64) {
        if detected && confidence.is_finite() {
            if self.recent.len() == PAIRING_WINDOW {
                self.recent.pop_front();
            }
            self.recent.push_back((frame_seq, confidence));
        }
    }

    /// A preview; kept when its frame's measurement beats the best so far.
    pub fn preview(&mut self, frame_seq: u64, jpeg: &[u8]) {
        if self.exam_id.is_empty() {
            return;
        }
        let Some(&(_, confidence)) = self.recent.iter().find(|(s, _)| *s == frame_seq) else { return };
        let score = confidence + if self.measuring { 1.0 } else { 0.0 };
        if self.best.as_ref().is_none_or(|(b, _)| score >= *b) {
            self.best = Some((score, jpeg.to_vec()));
        }
    }

    /// The best preview of `exam_id`, when it is the exam followed (taken: once per report).
    pub fn take(&mut self, exam_id: &str) -> Option<Vec<u8>> {
        if exam_id != self.exam_id {
            return None;
        }
        self.best.take().map(|(_, jpeg)| jpeg)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_allow_listed_streams_can_be_asked_for() {
        let t = parse_request(r#"{"subscribe": ["mpc/safety", "us/preview", "mpc/safety", "health"]}"#).unwrap();
        assert_eq!(t, vec![LiveTopic::UltrasoundPreview, LiveTopic::SafetyStatus, LiveTopic::Health]);
        for denied in ["robot/cmd/twist", "robot/cmd/impedance", "us/frame", "humans/capsules", "**", "exam/command"] {
            let e = parse_request(&format!(r#"{{"subscribe": ["{denied}"]}}"#)).unwrap_err();
            assert!(e.contains(denied) && e.contains("allowed"), "{e}");
        }
        assert!(parse_request("subscribe mpc/safety").unwrap_err().contains("request must be"));
        assert!(parse_request(r#"{"subscribe": [], "publish": []}"#).unwrap_err().contains("publish"));
        let many = format!(r#"{{"subscribe": [{}]}}"#, ["\"health\""; MAX_TOPICS + 1].join(","));
        assert!(parse_request(&many).unwrap_err().contains("at most"));
        assert!(parse_request(&" ".repeat(MAX_REQUEST_BYTES + 1)).unwrap_err().contains("bytes"));
        for t in LiveTopic::ALL {
            assert_eq!(LiveTopic::parse(t.name()), Ok(t));
        }
    }

    #[test]
    fn a_preview_frame_carries_its_header_then_the_jpeg() {
        let LiveFrame::Binary(b) = preview_frame(42, 7, 320, 240, &[0xff, 0xd8, 1, 2]) else { panic!("binary") };
        let n = u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize;
        let header: Value = serde_json::from_slice(&b[4..4 + n]).unwrap();
        assert_eq!((header["topic"].as_str(), header["stamp_ns"].as_u64()), (Some("us/preview"), Some(42)));
        assert_eq!(&b[4 + n..], &[0xff, 0xd8, 1, 2]);
        let LiveFrame::Text(t) = telemetry_frame(LiveTopic::EStop, json!({"engaged": true})) else { panic!("text") };
        assert_eq!(serde_json::from_str::<Value>(&t).unwrap()["data"]["engaged"], json!(true));
    }

    #[test]
    fn the_best_frame_is_the_most_confident_one_while_measuring() {
        let mut b = BestFrame::default();
        b.preview(1, b"idle");
        b.status("EX-1", "searching");
        b.measurement(1, true, 0.9);
        b.preview(1, b"search 0.9");
        b.measurement(2, false, 0.99);
        b.preview(2, b"not detected");
        b.status("EX-1", "measuring");
        b.measurement(3, true, 0.6);
        b.preview(3, b"measuring 0.6");
        b.measurement(4, true, 0.5);
        b.preview(4, b"measuring 0.5");
        assert_eq!(b.take("EX-2"), None, "another exam's");
        assert_eq!(b.take("EX-1").as_deref(), Some(&b"measuring 0.6"[..]));
        assert_eq!(b.take("EX-1"), None, "taken once");
        b.status("EX-2", "searching");
        b.measurement(5, true, 0.7);
        b.preview(5, b"second exam");
        assert_eq!(b.take("EX-2").as_deref(), Some(&b"second exam"[..]));
    }
}
