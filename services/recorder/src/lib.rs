//! Recorder: one MCAP file per exam with protobuf schemas (opens in Foxglove), and replay.
//!
//! * [`Recording`] — an MCAP writer: one channel per key expression (the full
//!   `aorta/<site>/<cell>/...` key as the topic), message encoding `protobuf`, and one schema per
//!   message type whose data is the project's `FileDescriptorSet` (the MCAP protobuf profile
//!   Foxglove reads). Chunked and indexed; flushed to the file at least every `flush_every_ns`
//!   so that a recorder that dies loses at most that much, and finished (summary, indexes,
//!   footer) when the exam ends.
//! * [`read`] — reads a recording back, including one whose writer died before finishing it
//!   (everything up to the last complete record).
//! * [`service`] — the `aorta recorder` process.

use std::collections::HashMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use aorta_proto::keys::Topic;

pub mod service;

/// What this crate does today, shown by `aorta up`.
pub const STATUS: &str = "one MCAP per exam (protobuf schemas, chunked, indexed); aorta replay";

/// Errors of the recorder library.
#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    /// Creating, writing or reading a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The MCAP library refused.
    #[error("{path}: MCAP: {source}")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// The MCAP error.
        source: mcap::McapError,
    },
}

/// The MCAP library identifying the writer.
const LIBRARY: &str = concat!("aorta-recorder ", env!("CARGO_PKG_VERSION"));

/// Target chunk size, bytes (a frame is 256 KiB: about one frame per chunk).
const CHUNK_BYTES: u64 = 256 * 1024;

/// An exam's MCAP file being written.
pub struct Recording {
    writer: mcap::Writer<BufWriter<File>>,
    path: PathBuf,
    schemas: HashMap<&'static str, u16>,
    channels: HashMap<String, u16>,
    sequence: u32,
    messages: u64,
    flush_every_ns: u64,
    last_flush_ns: u64,
}

/// What a finished recording holds.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordingSummary {
    /// The file.
    pub path: PathBuf,
    /// Messages written.
    pub messages: u64,
    /// Channels (keys) seen.
    pub channels: usize,
}

impl Recording {
    /// Creates `path` (refusing to overwrite an existing file) for exam `exam_id`; the file is
    /// flushed at least every `flush_every_ns` of log time.
    pub fn create(path: &Path, exam_id: &str, flush_every_ns: u64) -> Result<Recording, RecorderError> {
        let io = |source| RecorderError::Io { path: path.to_owned(), source };
        let file = File::options().write(true).create_new(true).open(path).map_err(io)?;
        let mcap_err = |source| RecorderError::Mcap { path: path.to_owned(), source };
        let mut writer = mcap::WriteOptions::new()
            .profile("")
            .library(LIBRARY)
            .compression(None)
            .chunk_size(Some(CHUNK_BYTES))
            .create(BufWriter::new(file))
            .map_err(mcap_err)?;
        let metadata = mcap::records::Metadata {
            name: "exam".into(),
            metadata: [("exam_id".to_owned(), exam_id.to_owned())].into_iter().collect(),
        };
        writer.write_metadata(&metadata).map_err(mcap_err)?;
        Ok(Recording {
            writer,
            path: path.to_owned(),
            schemas: HashMap::new(),
            channels: HashMap::new(),
            sequence: 0,
            messages: 0,
            flush_every_ns,
            last_flush_ns: 0,
        })
    }

    /// Writes one message published on `key` carrying `topic`'s type, received at `log_time_ns`
    /// and stamped `publish_time_ns` by its publisher.
    pub fn write(
        &mut self,
        key: &str,
        topic: Topic,
        log_time_ns: u64,
        publish_time_ns: u64,
        data: &[u8],
    ) -> Result<(), RecorderError> {
        let channel = match self.channels.get(key) {
            Some(c) => *c,
            None => {
                let name = topic.message_type();
                let schema = match self.schemas.get(name) {
                    Some(s) => *s,
                    None => {
                        let s = self
                            .writer
                            .add_schema(name, "protobuf", aorta_proto::FILE_DESCRIPTOR_SET)
                            .map_err(|source| RecorderError::Mcap { path: self.path.clone(), source })?;
                        self.schemas.insert(name, s);
                        s
                    }
                };
                let c = self
                    .writer
                    .add_channel(schema, key, "protobuf", &std::collections::BTreeMap::new())
                    .map_err(|source| RecorderError::Mcap { path: self.path.clone(), source })?;
                self.channels.insert(key.to_owned(), c);
                c
            }
        };
        self.sequence = self.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: self.sequence,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|source| RecorderError::Mcap { path: self.path.clone(), source })?;
        self.messages += 1;
        if log_time_ns.saturating_sub(self.last_flush_ns) >= self.flush_every_ns {
            self.flush()?;
            self.last_flush_ns = log_time_ns;
        }
        Ok(())
    }

    /// Ends the current chunk and hands everything written so far to the operating system.
    pub fn flush(&mut self) -> Result<(), RecorderError> {
        let path = &self.path;
        self.writer.flush().map_err(|source| RecorderError::Mcap { path: path.clone(), source })
    }

    /// Messages written so far.
    pub fn messages(&self) -> u64 {
        self.messages
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes the summary, the indexes and the footer, and closes the file.
    pub fn finish(mut self) -> Result<RecordingSummary, RecorderError> {
        let path = self.path.clone();
        self.writer.finish().map_err(|source| RecorderError::Mcap { path: path.clone(), source })?;
        let mut inner = self.writer.into_inner();
        std::io::Write::flush(&mut inner).map_err(|source| RecorderError::Io { path: path.clone(), source })?;
        inner.get_ref().sync_all().map_err(|source| RecorderError::Io { path: path.clone(), source })?;
        Ok(RecordingSummary { path, messages: self.messages, channels: self.channels.len() })
    }
}

/// One recorded message.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordedMessage {
    /// The key it was published on.
    pub topic: String,
    /// Its protobuf type.
    pub schema: String,
    /// When the recorder received it, ns since the epoch.
    pub log_time_ns: u64,
    /// The publisher's stamp, ns since the epoch.
    pub publish_time_ns: u64,
    /// The encoded message.
    pub data: Vec<u8>,
}

/// A recording read back.
#[derive(Clone, Debug, PartialEq)]
pub struct ReadBack {
    /// Every message in file order.
    pub messages: Vec<RecordedMessage>,
    /// The file was finished (it has a summary and a footer); false for one whose writer died.
    pub complete: bool,
    /// The exam id from the file's metadata.
    pub exam_id: Option<String>,
}

/// Reads the recording at `path`. A file whose writer died mid-exam reads up to its last
/// complete record, with `complete = false`.
pub fn read(path: &Path) -> Result<ReadBack, RecorderError> {
    use mcap::records::Record;
    let bytes = std::fs::read(path).map_err(|source| RecorderError::Io { path: path.to_owned(), source })?;
    let complete = mcap::read::footer(&bytes).is_ok();
    let options = mcap::read::Options::IgnoreEndMagic.into();
    let reader = mcap::read::ChunkFlattener::new_with_options(&bytes, options)
        .map_err(|source| RecorderError::Mcap { path: path.to_owned(), source })?;
    let mut channels: HashMap<u16, (String, u16)> = HashMap::new();
    let mut schemas: HashMap<u16, String> = HashMap::new();
    let mut out = ReadBack { messages: Vec::new(), complete, exam_id: None };
    for record in reader {
        // A truncated tail ends the readable part.
        let Ok(record) = record else { break };
        match record {
            Record::Schema { header, .. } => {
                schemas.insert(header.id, header.name);
            }
            Record::Channel(c) => {
                channels.insert(c.id, (c.topic, c.schema_id));
            }
            Record::Metadata(m) if m.name == "exam" => out.exam_id = m.metadata.get("exam_id").cloned(),
            Record::Message { header, data } => {
                let Some((topic, schema_id)) = channels.get(&header.channel_id) else { continue };
                out.messages.push(RecordedMessage {
                    topic: topic.clone(),
                    schema: schemas.get(schema_id).cloned().unwrap_or_default(),
                    log_time_ns: header.log_time,
                    publish_time_ns: header.publish_time,
                    data: data.into_owned(),
                });
            }
            _ => {}
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use aorta_proto::v1;

    fn status(seq: u64) -> Vec<u8> {
        let m = v1::ExamStatus {
            header: Some(v1::Header { stamp_ns: seq * 1000, seq, frame_id: String::new() }),
            exam_id: "EX-1".into(),
            state: v1::ExamState::Searching as i32,
            ..Default::default()
        };
        aorta_proto::encode(&m).unwrap()
    }

    #[test]
    fn finished_recordings_read_back_with_schemas_and_indexes() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("EX-1.mcap");
        let mut r = Recording::create(&path, "EX-1", 1_000_000_000).unwrap();
        for i in 1..=50u64 {
            r.write("aorta/local/cell0/planner/status", Topic::ExamStatus, i * 1_000_000, i * 1000, &status(i))
                .unwrap();
        }
        r.write("aorta/local/cell0/estop", Topic::EStop, 60_000_000, 1, &[]).unwrap();
        let s = r.finish().unwrap();
        assert_eq!((s.messages, s.channels), (51, 2));
        assert!(Recording::create(&path, "EX-1", 1).is_err(), "an existing recording is never overwritten");

        let back = read(&path).unwrap();
        assert!(back.complete);
        assert_eq!(back.exam_id.as_deref(), Some("EX-1"));
        assert_eq!(back.messages.len(), 51);
        let first = &back.messages[0];
        assert_eq!(first.topic, "aorta/local/cell0/planner/status");
        assert_eq!(first.schema, "aorta.v1.ExamStatus");
        let m: v1::ExamStatus = aorta_proto::decode(&first.data).unwrap();
        assert_eq!(m.header.unwrap().seq, 1);
        // The summary has the statistics and chunk indexes a viewer uses to seek.
        let bytes = std::fs::read(&path).unwrap();
        let summary = mcap::read::Summary::read(&bytes).unwrap().unwrap();
        assert_eq!(summary.stats.unwrap().message_count, 51);
        assert!(!summary.chunk_indexes.is_empty());
        assert_eq!(summary.schemas.values().next().unwrap().encoding, "protobuf");
    }

    #[test]
    fn a_recording_whose_writer_died_reads_up_to_the_last_flush() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("EX-2.mcap");
        let mut r = Recording::create(&path, "EX-2", 10_000_000).unwrap();
        for i in 1..=100u64 {
            r.write("aorta/local/cell0/planner/status", Topic::ExamStatus, i * 1_000_000, 0, &status(i)).unwrap();
        }
        // Dies without finishing: what was flushed (every 10 ms of log time) is on disk.
        std::mem::forget(r);
        let back = read(&path).unwrap();
        assert!(!back.complete);
        assert!(back.messages.len() >= 90, "{} of 100 messages readable", back.messages.len());
        // Cut the file mid-record too: still readable up to there.
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 7]).unwrap();
        assert!(read(&path).unwrap().messages.len() >= 80);
    }
}
