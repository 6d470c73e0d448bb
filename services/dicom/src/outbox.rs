//! The durable outbox of DICOM objects on their way to the PACS: an exam's objects are written
//! to one SQLite file (WAL, `synchronous = FULL`) the moment the report is in, and leave it only
//! as the PACS's answer: **stored** (its C-STORE-RSP said success or warning), **rejected** (it
//! answered with a failure status — kept with the status and its Error Comment, retried only when
//! someone asks, [`Outbox::requeue`]), or still **pending** after a failed attempt (no
//! association, a broken connection: tried again after a backoff that doubles from
//! [`RetrySettings::first_retry_s`] up to [`RetrySettings::max_retry_s`]). A PACS outage of
//! any length therefore loses nothing, and a restart of the sender resumes where it stopped.
//!
//! Each object is queued once per SOP Instance UID (queuing an exam again changes nothing), and
//! a send that broke after the PACS stored an object but before its answer arrived sends the
//! same instance again, which a PACS keeps once: the UIDs are stable ([`crate::UidScheme`]).
//!
//! Pure storage: time comes in as arguments (ns since the Unix epoch); the network is
//! [`crate::store::send_due`]'s.

use std::path::Path;

use rusqlite::{Connection, OptionalExtension, params};

use crate::document::{DicomFile, DicomInstance};

/// Errors of the outbox.
#[derive(Debug, thiserror::Error)]
pub enum OutboxError {
    /// SQLite failed; says what was being done.
    #[error("DICOM outbox ({what}): {source}")]
    Sqlite {
        /// What the outbox was doing.
        what: &'static str,
        /// The SQLite error.
        source: rusqlite::Error,
    },
    /// An object could not be written or read back.
    #[error("DICOM outbox: object {uid}: {message}")]
    Object {
        /// Its SOP Instance UID.
        uid: String,
        /// What failed.
        message: String,
    },
    /// The file is from a newer version of aorta.
    #[error("DICOM outbox schema version {0} is newer than this build's")]
    TooNew(i64),
    /// A setting is out of range.
    #[error("DICOM outbox: {0}")]
    Settings(String),
}

fn sql(what: &'static str) -> impl FnOnce(rusqlite::Error) -> OutboxError {
    move |source| OutboxError::Sqlite { what, source }
}

/// When a failed send is tried again.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RetrySettings {
    /// Wait after the first failed attempt, s; doubled after each further one.
    pub first_retry_s: f64,
    /// The longest wait between attempts, s.
    pub max_retry_s: f64,
}

impl Default for RetrySettings {
    fn default() -> Self {
        Self { first_retry_s: 2.0, max_retry_s: 300.0 }
    }
}

impl RetrySettings {
    /// Checks the settings; the error names the key.
    pub fn validate(&self) -> Result<(), OutboxError> {
        if !(self.first_retry_s.is_finite() && (0.1..=3600.0).contains(&self.first_retry_s)) {
            return Err(OutboxError::Settings(format!(
                "first_retry_s = {} must be within [0.1, 3600]",
                self.first_retry_s
            )));
        }
        if !(self.max_retry_s.is_finite() && (self.first_retry_s..=86_400.0).contains(&self.max_retry_s)) {
            return Err(OutboxError::Settings(format!(
                "max_retry_s = {} must be within [first_retry_s, 86400]",
                self.max_retry_s
            )));
        }
        Ok(())
    }

    /// The wait after `attempts` failed attempts, s: first · 2^(attempts − 1), capped.
    pub fn backoff_s(&self, attempts: u32) -> f64 {
        let doublings = attempts.saturating_sub(1).min(40);
        (self.first_retry_s * f64::from(1u32 << doublings.min(30))).min(self.max_retry_s)
    }
}

/// Where an object is on its way to the PACS.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Delivery {
    /// Not stored yet; tried at `next_attempt_ns`.
    Pending,
    /// The PACS stored it.
    Stored,
    /// The PACS refused it with a failure status.
    Rejected,
}

impl Delivery {
    /// The name the API and the dashboard use.
    pub fn as_str(self) -> &'static str {
        match self {
            Delivery::Pending => "pending",
            Delivery::Stored => "stored",
            Delivery::Rejected => "rejected",
        }
    }

    fn parse(s: &str) -> Delivery {
        match s {
            "stored" => Delivery::Stored,
            "rejected" => Delivery::Rejected,
            _ => Delivery::Pending,
        }
    }
}

/// One object in the outbox, without its bytes.
#[derive(Clone, Debug, PartialEq)]
pub struct OutboxObject {
    /// The exam it belongs to.
    pub exam_id: String,
    /// Its SOP Instance UID.
    pub sop_instance_uid: String,
    /// Its SOP Class UID.
    pub sop_class_uid: String,
    /// Its file name in an export (`best-frame.dcm`, `cine.dcm`, `report-sr.dcm`).
    pub file_name: String,
    /// Where it is.
    pub delivery: Delivery,
    /// Attempts made.
    pub attempts: u32,
    /// When it was queued, ns.
    pub queued_ns: i64,
    /// When it is tried next (pending), ns.
    pub next_attempt_ns: i64,
    /// When the PACS answered for the last time (stored or rejected), ns.
    pub answered_ns: Option<i64>,
    /// The PACS's C-STORE-RSP status, once it answered.
    pub status: Option<u16>,
    /// Why the last attempt failed or what the PACS said (its Error Comment, the status's meaning).
    pub detail: Option<String>,
    /// Size of the object, bytes.
    pub bytes: u64,
}

/// Counts over the whole outbox.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct OutboxSummary {
    /// Objects not stored yet.
    pub pending: u64,
    /// Objects stored.
    pub stored: u64,
    /// Objects the PACS refused.
    pub rejected: u64,
    /// The oldest pending object's queue time, ns.
    pub oldest_pending_ns: Option<i64>,
    /// The latest failure's reason.
    pub last_failure: Option<String>,
}

/// The outbox: one SQLite file.
pub struct Outbox {
    conn: Connection,
    retry: RetrySettings,
}

const SCHEMA_VERSION: i64 = 1;

impl Outbox {
    /// Opens (creating) the outbox at `path`.
    pub fn open(path: &Path, retry: RetrySettings) -> Result<Outbox, OutboxError> {
        retry.validate()?;
        let conn = Connection::open(path).map_err(sql("open"))?;
        conn.pragma_update(None, "journal_mode", "WAL").map_err(sql("WAL"))?;
        // An object the PACS has not stored must survive a power cut once queued.
        conn.pragma_update(None, "synchronous", "FULL").map_err(sql("synchronous"))?;
        Self::with(conn, retry)
    }

    /// An outbox in memory (tests).
    pub fn in_memory(retry: RetrySettings) -> Result<Outbox, OutboxError> {
        retry.validate()?;
        Self::with(Connection::open_in_memory().map_err(sql("open"))?, retry)
    }

    fn with(conn: Connection, retry: RetrySettings) -> Result<Outbox, OutboxError> {
        conn.busy_timeout(std::time::Duration::from_secs(5)).map_err(sql("busy timeout"))?;
        let version: i64 = conn.query_row("PRAGMA user_version", [], |r| r.get(0)).map_err(sql("schema version"))?;
        if version > SCHEMA_VERSION {
            return Err(OutboxError::TooNew(version));
        }
        if version < 1 {
            conn.execute_batch(
                "BEGIN;
                 CREATE TABLE dicom_outbox (
                    sop_instance_uid TEXT PRIMARY KEY,
                    exam_id TEXT NOT NULL,
                    sop_class_uid TEXT NOT NULL,
                    file_name TEXT NOT NULL,
                    ordinal INTEGER NOT NULL,
                    object BLOB NOT NULL,
                    delivery TEXT NOT NULL,
                    attempts INTEGER NOT NULL DEFAULT 0,
                    queued_ns INTEGER NOT NULL,
                    next_attempt_ns INTEGER NOT NULL,
                    answered_ns INTEGER,
                    status INTEGER,
                    detail TEXT
                 );
                 CREATE INDEX dicom_outbox_due ON dicom_outbox(delivery, next_attempt_ns);
                 CREATE INDEX dicom_outbox_exam ON dicom_outbox(exam_id, ordinal);
                 PRAGMA user_version = 1;
                 COMMIT;",
            )
            .map_err(sql("create"))?;
        }
        Ok(Outbox { conn, retry })
    }

    /// The retry settings.
    pub fn retry(&self) -> RetrySettings {
        self.retry
    }

    /// Queues `objects` of `exam_id` (each once: an instance already queued is left as it is);
    /// returns how many were new. They are due at once.
    pub fn enqueue(&mut self, exam_id: &str, objects: &[DicomInstance], now_ns: i64) -> Result<usize, OutboxError> {
        let tx = self.conn.transaction().map_err(sql("enqueue"))?;
        let mut new = 0;
        for (ordinal, o) in objects.iter().enumerate() {
            let bytes = part10_bytes(&o.object, &o.sop_instance_uid)?;
            new += tx
                .execute(
                    "INSERT OR IGNORE INTO dicom_outbox (sop_instance_uid, exam_id, sop_class_uid, file_name, ordinal,
                        object, delivery, queued_ns, next_attempt_ns) VALUES (?1, ?2, ?3, ?4, ?5, ?6, 'pending', ?7, ?7)",
                    params![o.sop_instance_uid, exam_id, o.sop_class_uid, o.kind.file_name(), ordinal as i64, bytes, now_ns],
                )
                .map_err(sql("enqueue"))?;
        }
        tx.commit().map_err(sql("enqueue"))?;
        Ok(new)
    }

    /// The exam with pending objects due at `now_ns` that has waited longest, and those objects'
    /// UIDs in the exam's order.
    pub fn next_due(&self, now_ns: i64) -> Result<Option<(String, Vec<String>)>, OutboxError> {
        let exam: Option<String> = self
            .conn
            .query_row(
                "SELECT exam_id FROM dicom_outbox WHERE delivery = 'pending' AND next_attempt_ns <= ?1
                 ORDER BY next_attempt_ns, queued_ns LIMIT 1",
                [now_ns],
                |r| r.get(0),
            )
            .optional()
            .map_err(sql("due"))?;
        let Some(exam) = exam else { return Ok(None) };
        let mut q = self
            .conn
            .prepare(
                "SELECT sop_instance_uid FROM dicom_outbox WHERE exam_id = ?1 AND delivery = 'pending'
                 AND next_attempt_ns <= ?2 ORDER BY ordinal",
            )
            .map_err(sql("due"))?;
        let uids = q
            .query_map(params![exam, now_ns], |r| r.get::<_, String>(0))
            .map_err(sql("due"))?
            .collect::<Result<Vec<_>, _>>()
            .map_err(sql("due"))?;
        Ok(Some((exam, uids)))
    }

    /// When the next pending object is due, ns (`None`: nothing pending).
    pub fn next_attempt_ns(&self) -> Result<Option<i64>, OutboxError> {
        self.conn
            .query_row("SELECT MIN(next_attempt_ns) FROM dicom_outbox WHERE delivery = 'pending'", [], |r| r.get(0))
            .map_err(sql("next attempt"))
    }

    /// The object `uid` as a DICOM file.
    pub fn object(&self, uid: &str) -> Result<DicomFile, OutboxError> {
        let bytes: Vec<u8> = self
            .conn
            .query_row("SELECT object FROM dicom_outbox WHERE sop_instance_uid = ?1", [uid], |r| r.get(0))
            .map_err(sql("read object"))?;
        let bad = |message: String| OutboxError::Object { uid: uid.to_owned(), message };
        let meta_and_data = bytes.get(128..).ok_or_else(|| bad("shorter than a DICOM preamble".into()))?;
        dicom_object::from_reader(meta_and_data).map_err(|e| bad(e.to_string()))
    }

    /// The PACS answered for `uid` with `status` (`None`: the object could not be sent at all):
    /// stored or rejected, with what it said.
    pub fn answered(
        &mut self,
        uid: &str,
        status: Option<u16>,
        stored: bool,
        detail: &str,
        now_ns: i64,
    ) -> Result<(), OutboxError> {
        let delivery = if stored { Delivery::Stored } else { Delivery::Rejected };
        self.conn
            .execute(
                "UPDATE dicom_outbox SET delivery = ?2, attempts = attempts + 1, answered_ns = ?3, status = ?4,
                 detail = ?5 WHERE sop_instance_uid = ?1",
                params![uid, delivery.as_str(), now_ns, status, detail],
            )
            .map_err(sql("answered"))?;
        Ok(())
    }

    /// An attempt for `uids` failed without an answer (`why`); they are due again after the
    /// backoff. Returns the wait, s.
    pub fn failed(&mut self, uids: &[String], why: &str, now_ns: i64) -> Result<f64, OutboxError> {
        let tx = self.conn.transaction().map_err(sql("failed"))?;
        let mut wait_s: f64 = 0.0;
        for uid in uids {
            let attempts: u32 = tx
                .query_row("SELECT attempts FROM dicom_outbox WHERE sop_instance_uid = ?1", [uid], |r| r.get(0))
                .map_err(sql("failed"))?;
            let wait = self.retry.backoff_s(attempts + 1);
            wait_s = wait_s.max(wait);
            tx.execute(
                "UPDATE dicom_outbox SET attempts = attempts + 1, next_attempt_ns = ?2, detail = ?3
                 WHERE sop_instance_uid = ?1 AND delivery = 'pending'",
                params![uid, now_ns.saturating_add((wait * 1e9) as i64), why],
            )
            .map_err(sql("failed"))?;
        }
        tx.commit().map_err(sql("failed"))?;
        Ok(wait_s)
    }

    /// Puts the rejected objects of `exam_id` back in the queue, due at once; returns how many.
    pub fn requeue(&mut self, exam_id: &str, now_ns: i64) -> Result<usize, OutboxError> {
        self.conn
            .execute(
                "UPDATE dicom_outbox SET delivery = 'pending', next_attempt_ns = ?2 WHERE exam_id = ?1
                 AND delivery = 'rejected'",
                params![exam_id, now_ns],
            )
            .map_err(sql("requeue"))
    }

    /// The objects of `exam_id`, in the exam's order.
    pub fn objects(&self, exam_id: &str) -> Result<Vec<OutboxObject>, OutboxError> {
        let mut q = self
            .conn
            .prepare(
                "SELECT exam_id, sop_instance_uid, sop_class_uid, file_name, delivery, attempts, queued_ns,
                 next_attempt_ns, answered_ns, status, detail, length(object) FROM dicom_outbox WHERE exam_id = ?1
                 ORDER BY ordinal",
            )
            .map_err(sql("objects"))?;
        let rows = q
            .query_map([exam_id], |r| {
                Ok(OutboxObject {
                    exam_id: r.get(0)?,
                    sop_instance_uid: r.get(1)?,
                    sop_class_uid: r.get(2)?,
                    file_name: r.get(3)?,
                    delivery: Delivery::parse(&r.get::<_, String>(4)?),
                    attempts: r.get(5)?,
                    queued_ns: r.get(6)?,
                    next_attempt_ns: r.get(7)?,
                    answered_ns: r.get(8)?,
                    status: r.get(9)?,
                    detail: r.get(10)?,
                    bytes: r.get(11)?,
                })
            })
            .map_err(sql("objects"))?;
        rows.collect::<Result<Vec<_>, _>>().map_err(sql("objects"))
    }

    /// Counts over the outbox.
    pub fn summary(&self) -> Result<OutboxSummary, OutboxError> {
        let mut s = OutboxSummary::default();
        let mut q = self
            .conn
            .prepare("SELECT delivery, COUNT(*), MIN(queued_ns) FROM dicom_outbox GROUP BY delivery")
            .map_err(sql("summary"))?;
        let rows = q
            .query_map([], |r| Ok((r.get::<_, String>(0)?, r.get::<_, u64>(1)?, r.get::<_, i64>(2)?)))
            .map_err(sql("summary"))?;
        for row in rows {
            let (delivery, n, oldest) = row.map_err(sql("summary"))?;
            match Delivery::parse(&delivery) {
                Delivery::Pending => (s.pending, s.oldest_pending_ns) = (n, Some(oldest)),
                Delivery::Stored => s.stored = n,
                Delivery::Rejected => s.rejected = n,
            }
        }
        s.last_failure = self
            .conn
            .query_row(
                "SELECT detail FROM dicom_outbox WHERE delivery != 'stored' AND detail IS NOT NULL
                 ORDER BY COALESCE(answered_ns, next_attempt_ns) DESC LIMIT 1",
                [],
                |r| r.get(0),
            )
            .optional()
            .map_err(sql("summary"))?;
        Ok(s)
    }
}

/// The object as a Part-10 file (preamble, file meta, data set).
fn part10_bytes(object: &DicomFile, uid: &str) -> Result<Vec<u8>, OutboxError> {
    let mut bytes = Vec::new();
    object.write_all(&mut bytes).map_err(|e| OutboxError::Object { uid: uid.to_owned(), message: e.to_string() })?;
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Cine, Device, ExamDocument, Findings, Patient, RgbImage, UidScheme};

    /// An exam with all three objects (a small frame and a three-frame cine).
    fn sample_objects() -> Vec<DicomInstance> {
        let (w, h) = (32u32, 24u32);
        let doc = ExamDocument {
            exam_key: "EX-outbox-test".into(),
            study_id: "EX-outbox".into(),
            started_ns: 1_797_943_726_500_000_000,
            patient: Patient { id: "P017".into(), ..Patient::default() },
            device: Device {
                manufacturer: "aorta project".into(),
                model: "test cell".into(),
                serial_number: "cell0".into(),
                software_version: "aorta test".into(),
                institution: None,
            },
            findings: Findings {
                mec_diameter_mm: 21.4,
                minor_diameter_mm: 20.1,
                classification: "normal".into(),
                recommendation: "Normal aortic diameter: no further screening needed.".into(),
            },
            best_frame: Some(RgbImage { width: w, height: h, mm_per_px: 0.3, rgb: vec![90; (w * h * 3) as usize] }),
            cine: Some(Cine {
                width: w,
                height: h,
                mm_per_px: 0.3,
                frame_time_ms: 33.3,
                frames: (0..3u8).map(|i| vec![i * 40; (w * h) as usize]).collect(),
            }),
        };
        crate::exam_objects(&doc, &UidScheme::new("2.25").unwrap()).unwrap()
    }

    const S: i64 = 1_000_000_000;

    #[test]
    fn objects_are_queued_once_and_come_back_as_they_went_in() {
        let objects = sample_objects();
        let mut outbox = Outbox::in_memory(RetrySettings::default()).unwrap();
        assert_eq!(outbox.enqueue("exam-1", &objects, 10 * S).unwrap(), objects.len());
        assert_eq!(outbox.enqueue("exam-1", &objects, 20 * S).unwrap(), 0, "queued again: nothing new");
        let (exam, uids) = outbox.next_due(10 * S).unwrap().unwrap();
        assert_eq!(exam, "exam-1");
        assert_eq!(uids, objects.iter().map(|o| o.sop_instance_uid.clone()).collect::<Vec<_>>());
        for o in &objects {
            let back = outbox.object(&o.sop_instance_uid).unwrap();
            assert_eq!(back.meta().media_storage_sop_instance_uid(), o.sop_instance_uid);
            let (mut a, mut b) = (Vec::new(), Vec::new());
            back.write_all(&mut a).unwrap();
            o.object.write_all(&mut b).unwrap();
            assert_eq!(a, b, "{}: the same bytes", o.kind.file_name());
        }
        let listed = outbox.objects("exam-1").unwrap();
        assert_eq!(listed.len(), objects.len());
        assert!(listed.iter().all(|o| o.delivery == Delivery::Pending && o.attempts == 0 && o.queued_ns == 10 * S));
    }

    #[test]
    fn failed_attempts_back_off_and_answers_are_final_until_requeued() {
        let objects = sample_objects();
        let retry = RetrySettings { first_retry_s: 1.0, max_retry_s: 5.0 };
        let mut outbox = Outbox::in_memory(retry).unwrap();
        outbox.enqueue("exam-1", &objects, 0).unwrap();
        let uids: Vec<String> = objects.iter().map(|o| o.sop_instance_uid.clone()).collect();
        let mut t = 0;
        for want_s in [1.0, 2.0, 4.0, 5.0, 5.0] {
            assert!(outbox.next_due(t).unwrap().is_some(), "due at {t}");
            assert_eq!(outbox.failed(&uids, "connection refused", t).unwrap(), want_s);
            assert!(outbox.next_due(t + (want_s * 1e9) as i64 - 1).unwrap().is_none(), "not before the backoff");
            t += (want_s * 1e9) as i64;
        }
        assert_eq!(outbox.summary().unwrap().last_failure.as_deref(), Some("connection refused"));
        outbox.answered(&uids[0], Some(0x0000), true, "success", t).unwrap();
        outbox.answered(&uids[1], Some(0xA700), false, "refused: out of resources", t).unwrap();
        let (_, due) = outbox.next_due(t).unwrap().unwrap();
        assert_eq!(due, uids[2..].to_vec(), "only the unanswered one is due");
        outbox.answered(&uids[2], Some(0xB000), true, "warning", t).unwrap();
        assert!(outbox.next_due(i64::MAX).unwrap().is_none());
        let s = outbox.summary().unwrap();
        assert_eq!((s.pending, s.stored, s.rejected), (0, 2, 1));
        assert_eq!(s.last_failure.as_deref(), Some("refused: out of resources"));
        let listed = outbox.objects("exam-1").unwrap();
        assert_eq!(listed[1].status, Some(0xA700));
        assert_eq!(listed[0].attempts, 6, "five failures and the answer");
        assert_eq!(outbox.requeue("exam-1", t).unwrap(), 1);
        assert_eq!(outbox.next_due(t).unwrap().unwrap().1, vec![uids[1].clone()]);
    }

    #[test]
    fn the_outbox_survives_a_restart_and_refuses_bad_settings() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("outbox.sqlite");
        let objects = sample_objects();
        {
            let mut outbox = Outbox::open(&path, RetrySettings::default()).unwrap();
            outbox.enqueue("exam-7", &objects, 5).unwrap();
        }
        let outbox = Outbox::open(&path, RetrySettings::default()).unwrap();
        assert_eq!(outbox.summary().unwrap().pending, objects.len() as u64);
        assert_eq!(outbox.next_attempt_ns().unwrap(), Some(5));
        for bad in [
            RetrySettings { first_retry_s: 0.0, max_retry_s: 10.0 },
            RetrySettings { first_retry_s: f64::NAN, max_retry_s: 10.0 },
            RetrySettings { first_retry_s: 10.0, max_retry_s: 5.0 },
        ] {
            assert!(Outbox::in_memory(bad).is_err(), "{bad:?}");
        }
        assert_eq!(RetrySettings::default().backoff_s(u32::MAX), 300.0);
    }
}
