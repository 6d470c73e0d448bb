//! The PACS sender: one thread that owns the write side of the DICOM outbox. It makes each
//! exam's objects when its report arrives ([`Job::Export`]), queues them durably, sends what is
//! due (C-STORE, `aorta_dicom::store::send_due`) and writes every export, send, failure and
//! refusal to the audit log. Blocking DICOM I/O stays off the async runtime; the clock comes
//! in from the service.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::Duration;

use aorta_dicom::outbox::Outbox;
use aorta_dicom::store::{Delivered, Pacs, Tls};
use aorta_dicom::{Cine, Patient, UidScheme};
use serde_json::Value;

use crate::pacs::{PacsSettings, best_frame_rgb, exam_document};
use crate::users::{AuditEntry, UserStore};

/// The audit log's user for what the sender does on its own (retries, deliveries).
const SYSTEM_USER: &str = "pacs-sender";
/// The longest the thread sleeps before it looks at the outbox and the stop flag again.
const MAX_IDLE: Duration = Duration::from_millis(500);

/// Work for the sender.
pub enum Job {
    /// An exam's report is in: make its objects and queue them.
    Export(Box<ExportJob>),
    /// Look at the outbox now (objects were queued again).
    Wake,
}

/// What an exam's objects are made from.
pub struct ExportJob {
    /// The gateway's report view.
    pub report: Value,
    /// The best frame (the preview JPEG with its overlay).
    pub best_jpeg: Option<Vec<u8>>,
    /// The measurement's frames.
    pub cine: Option<Cine>,
    /// The width of the frames, mm (the best frame's pixel spacing follows from it).
    pub width_mm: Option<f64>,
    /// Who (the worklist's patient, or the pseudonym).
    pub patient: Patient,
    /// Who started the exam.
    pub user: String,
}

/// The association settings of `s` (TLS files read now: a broken one stops the start).
pub fn peer(s: &PacsSettings) -> Result<Pacs, String> {
    let tls = if s.tls_ca.is_empty() {
        None
    } else {
        let read = |key: &str, path: &str| std::fs::read(path).map_err(|e| format!("service.pacs.{key} = {path}: {e}"));
        let ca = read("tls_ca", &s.tls_ca)?;
        let identity = if s.tls_certificate.is_empty() {
            None
        } else {
            Some((read("tls_certificate", &s.tls_certificate)?, read("tls_private_key", &s.tls_private_key)?))
        };
        let identity = identity.as_ref().map(|(c, k)| (c.as_slice(), k.as_slice()));
        Some(Tls::from_pem(&ca, identity, s.tls_server_name()).map_err(|e| format!("service.pacs: {e}"))?)
    };
    Ok(Pacs {
        address: s.address.clone(),
        called_ae_title: s.called_ae_title.clone(),
        calling_ae_title: s.calling_ae_title.clone(),
        timeout: Duration::from_secs_f64(s.timeout_s),
        tls,
    })
}

/// The sender thread's state.
struct Sender {
    outbox: Outbox,
    audit: UserStore,
    settings: PacsSettings,
    peer: Pacs,
    uids: UidScheme,
    now_ns: fn() -> i64,
}

/// Starts the sender on its own thread, with its own connections to the outbox at `outbox`
/// and to the audit log in `database`. It runs until `stop` is set or every [`Job`] sender is
/// dropped.
pub fn spawn(
    settings: &PacsSettings,
    outbox: &Path,
    database: &Path,
    now_ns: fn() -> i64,
    stop: Arc<AtomicBool>,
) -> Result<(mpsc::Sender<Job>, std::thread::JoinHandle<()>), String> {
    let sender = Sender {
        outbox: Outbox::open(outbox, settings.retry()).map_err(|e| format!("service.pacs.outbox: {e}"))?,
        audit: UserStore::open(database).map_err(|e| format!("service.database: {e}"))?,
        settings: settings.clone(),
        peer: peer(settings)?,
        uids: UidScheme::new(&settings.uid_root).map_err(|e| format!("service.pacs.uid_root: {e}"))?,
        now_ns,
    };
    let (tx, rx) = mpsc::channel();
    let thread = std::thread::Builder::new()
        .name("pacs-sender".into())
        .spawn(move || sender.run(&rx, &stop))
        .map_err(|e| format!("PACS sender thread: {e}"))?;
    Ok((tx, thread))
}

impl Sender {
    fn run(mut self, jobs: &mpsc::Receiver<Job>, stop: &AtomicBool) {
        while !stop.load(Ordering::Relaxed) {
            let wait = self.idle_time();
            match jobs.recv_timeout(wait) {
                Ok(Job::Export(job)) => self.export(*job),
                Ok(Job::Wake) | Err(mpsc::RecvTimeoutError::Timeout) => {}
                Err(mpsc::RecvTimeoutError::Disconnected) => break,
            }
            if self.settings.enabled {
                self.deliver(stop);
            }
        }
    }

    /// Until the next pending object is due (at most [`MAX_IDLE`]).
    fn idle_time(&self) -> Duration {
        if !self.settings.enabled {
            return MAX_IDLE;
        }
        match self.outbox.next_attempt_ns() {
            Ok(Some(t)) => Duration::from_nanos(t.saturating_sub((self.now_ns)()).max(0) as u64).min(MAX_IDLE),
            _ => MAX_IDLE,
        }
    }

    fn audit(&self, user: &str, action: &str, detail: &str, outcome: &str) {
        let e = AuditEntry {
            t_ns: (self.now_ns)(),
            user: user.into(),
            action: action.into(),
            detail: detail.into(),
            outcome: outcome.into(),
            count: 1,
        };
        if let Err(err) = self.audit.audit(&e) {
            tracing::error!("audit log: {err}");
        }
    }

    fn export(&mut self, job: ExportJob) {
        let exam_id = job.report["exam_id"].as_str().unwrap_or_default().to_owned();
        let best = match (&job.best_jpeg, job.width_mm) {
            (Some(jpeg), Some(width_mm)) => match best_frame_rgb(jpeg, width_mm) {
                Ok(rgb) => Some(rgb),
                Err(e) => {
                    tracing::warn!(exam = %exam_id, "best frame left out of the DICOM export: {e}");
                    None
                }
            },
            _ => None,
        };
        let made = exam_document(&job.report, job.patient, self.settings.device(), best, job.cine).and_then(|doc| {
            doc.map(|d| aorta_dicom::exam_objects(&d, &self.uids).map_err(|e| e.to_string())).transpose()
        });
        let objects = match made {
            Ok(Some(objects)) => objects,
            Ok(None) => return,
            Err(e) => {
                tracing::error!(exam = %exam_id, "DICOM export: {e}");
                self.audit(&job.user, "dicom.export", &exam_id, &format!("failed: {e}"));
                return;
            }
        };
        let names: Vec<&str> = objects.iter().map(|o| o.kind.file_name()).collect();
        match self.outbox.enqueue(&exam_id, &objects, (self.now_ns)()) {
            Ok(n) => {
                tracing::info!(exam = %exam_id, objects = n, "DICOM objects queued for the PACS");
                self.audit(&job.user, "dicom.export", &exam_id, &format!("{n} object(s) queued: {}", names.join(", ")));
            }
            Err(e) => {
                tracing::error!(exam = %exam_id, "DICOM outbox: {e}");
                self.audit(&job.user, "dicom.export", &exam_id, &format!("failed: {e}"));
            }
        }
    }

    fn deliver(&mut self, stop: &AtomicBool) {
        while !stop.load(Ordering::Relaxed) {
            let events = match aorta_dicom::store::send_due(&mut self.outbox, &self.peer, &|| (self.now_ns)()) {
                Ok(events) => events,
                Err(e) => {
                    tracing::error!("DICOM outbox: {e}");
                    return;
                }
            };
            if events.is_empty() {
                return;
            }
            let mut failed = false;
            for e in &events {
                match e {
                    Delivered::Stored { exam_id, file_name, uid, detail, attempts } => {
                        tracing::info!(exam = %exam_id, object = %file_name, "stored in the PACS");
                        let outcome = format!("stored: {detail}, attempt {attempts}");
                        self.audit(SYSTEM_USER, "pacs.send", &format!("{exam_id} {file_name} {uid}"), &outcome);
                    }
                    Delivered::Rejected { exam_id, file_name, uid, detail } => {
                        tracing::warn!(exam = %exam_id, object = %file_name, "the PACS refused it: {detail}");
                        let outcome = format!("rejected: {detail}");
                        self.audit(SYSTEM_USER, "pacs.send", &format!("{exam_id} {file_name} {uid}"), &outcome);
                    }
                    Delivered::Failed { exam_id, uids, why, retry_in_s } => {
                        failed = true;
                        tracing::warn!(exam = %exam_id, "PACS send failed ({why}); retry in {retry_in_s:.0} s");
                        let outcome = format!("failed: {why}; {} object(s) retried in {retry_in_s:.1} s", uids.len());
                        self.audit(SYSTEM_USER, "pacs.failure", exam_id, &outcome);
                    }
                }
            }
            // After a failure the PACS is likely down for the others too: wait for the backoff.
            if failed {
                return;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tls_files_that_cannot_be_used_name_their_key() {
        let s = PacsSettings { tls_ca: "/nonexistent/ca.pem".into(), ..PacsSettings::default() };
        let e = peer(&s).unwrap_err();
        assert!(e.contains("service.pacs.tls_ca = /nonexistent/ca.pem"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let ca = dir.path().join("ca.pem");
        std::fs::write(&ca, "not a certificate").unwrap();
        let s = PacsSettings { tls_ca: ca.display().to_string(), ..PacsSettings::default() };
        let e = peer(&s).unwrap_err();
        assert!(e.contains("no PEM certificate"), "{e}");
        let plain = peer(&PacsSettings::default()).unwrap();
        assert!(plain.tls.is_none() && plain.timeout == Duration::from_secs(10));
    }

    fn now() -> i64 {
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as i64)
    }

    #[test]
    fn an_exam_is_queued_audited_and_retried_while_the_pacs_is_unreachable() {
        let dir = tempfile::tempdir().unwrap();
        let (outbox, database) = (dir.path().join("outbox.sqlite"), dir.path().join("gateway.sqlite"));
        // Nothing listens on port 9 of loopback: every association fails at once.
        let settings = PacsSettings {
            enabled: true,
            address: "127.0.0.1:9".into(),
            timeout_s: 1.0,
            first_retry_s: 0.1,
            max_retry_s: 0.2,
            ..PacsSettings::default()
        };
        let stop = Arc::new(AtomicBool::new(false));
        let (jobs, thread) = spawn(&settings, &outbox, &database, now, stop.clone()).unwrap();
        let report = serde_json::json!({
            "exam_id": "EX-1", "outcome": "measured", "mec_diameter_mm": 21.0, "minor_diameter_mm": 20.0,
            "classification": "Normal", "recommendation": "Normal aortic diameter.", "started_ns": 1_797_943_726_500_000_000u64,
        });
        let patient = Patient { id: "IT-0001".into(), ..Patient::default() };
        let job = ExportJob { report, best_jpeg: None, cine: None, width_mm: None, patient, user: "op".into() };
        jobs.send(Job::Export(Box::new(job))).unwrap();
        let read = Outbox::open(&outbox, settings.retry()).unwrap();
        let deadline = std::time::Instant::now() + Duration::from_secs(20);
        while read.objects("EX-1").unwrap().first().is_none_or(|o| o.attempts < 3) {
            assert!(std::time::Instant::now() < deadline, "{:?}", read.objects("EX-1"));
            std::thread::sleep(Duration::from_millis(50));
        }
        stop.store(true, Ordering::Relaxed);
        thread.join().unwrap();
        let objects = read.objects("EX-1").unwrap();
        assert_eq!(objects.len(), 1, "the SR only: no frame, no cine");
        assert_eq!(objects[0].delivery, aorta_dicom::outbox::Delivery::Pending);
        assert!(objects[0].detail.as_deref().unwrap_or_default().contains("association with ORTHANC@127.0.0.1:9"));
        let audit = UserStore::open(&database).unwrap().audit_log(50).unwrap();
        assert!(
            audit.iter().any(|e| e.action == "dicom.export" && e.user == "op" && e.outcome.contains("1 object(s)"))
        );
        assert!(audit.iter().filter(|e| e.action == "pacs.failure" && e.user == SYSTEM_USER).count() >= 3, "{audit:?}");
    }
}
