//! C-STORE of an exam's objects to a PACS (DICOM PS3.4 B, PS3.7 9.1.1; the upper layer of PS3.8
//! by dicom-ul): one association proposing each object's SOP class with Explicit VR Little
//! Endian (the objects' own) and Implicit VR Little Endian (every storage SCP takes it), then one
//! C-STORE-RQ per object in the transfer syntax the PACS accepted for its class, and the status
//! of its C-STORE-RSP.
//!
//! The association (TCP or TLS) and the message framing are [`crate::net`]'s.

use dicom_core::VR;
use dicom_dictionary_std::{tags, uids};
use dicom_encoding::TransferSyntaxIndex;
use dicom_object::{FileDicomObject, InMemDicomObject};
use dicom_transfer_syntax_registry::TransferSyntaxRegistry;
use dicom_ul::pdu::PresentationContextResultReason;

use crate::net::{IMPLICIT_LE, Link, Proposal, command_bytes, command_u16, element, error_comment};
use crate::outbox::{Outbox, OutboxError};

pub use crate::net::{Pacs, Tls, TlsError};

/// What the PACS said about one object.
#[derive(Clone, Debug, PartialEq)]
pub struct StoreStatus {
    /// The object's SOP Instance UID.
    pub sop_instance_uid: String,
    /// The C-STORE-RSP Status (0x0000 success, 0xB000–0xBFFF warning, anything else failure).
    pub status: u16,
    /// The PACS's Error Comment, if it gave one.
    pub comment: Option<String>,
}

impl StoreStatus {
    /// Stored (success or warning: the PACS keeps the object).
    pub fn stored(&self) -> bool {
        self.status == 0 || (0xB000..=0xBFFF).contains(&self.status)
    }

    /// What the status means (PS3.4 B.2.3, PS3.7 C).
    pub fn meaning(&self) -> &'static str {
        match self.status {
            0x0000 => "success",
            0xB000 => "warning: coercion of data elements",
            0xB007 => "warning: data set does not match SOP class",
            0xB006 => "warning: elements discarded",
            0xB001..=0xBFFF => "warning",
            0x0122 => "refused: SOP class not supported",
            0x0124 => "refused: not authorized",
            0x0210 => "refused: duplicate invocation",
            0x0211 => "refused: unrecognized operation",
            0x0212 => "refused: mistyped argument",
            0xA700..=0xA7FF => "refused: out of resources",
            0xA900..=0xA9FF => "error: data set does not match SOP class",
            0xC000..=0xCFFF => "error: cannot understand",
            _ => "failure",
        }
    }
}

/// Why a send failed as a whole (the association, the connection, or a malformed answer).
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// No association: the PACS is down, refused us or does not take these objects.
    #[error("association with {ae}@{address}: {message}")]
    Association {
        /// The called AE title.
        ae: String,
        /// Its address.
        address: String,
        /// What failed.
        message: String,
    },
    /// The PACS accepted no transfer syntax for this SOP class.
    #[error("the PACS accepts no presentation context for SOP class {0}")]
    NotAccepted(String),
    /// The connection broke or timed out mid-send.
    #[error("sending {uid}: {message}")]
    Transfer {
        /// The object being sent.
        uid: String,
        /// What failed.
        message: String,
    },
    /// The PACS's answer was not a C-STORE-RSP.
    #[error("the PACS's answer to {uid}: {message}")]
    Response {
        /// The object being sent.
        uid: String,
        /// What was wrong.
        message: String,
    },
}

/// Sends `objects` to `pacs` in one association; the PACS's status per object, in order. A
/// failed object (a status the PACS refused with) does not stop the others.
pub fn store(pacs: &Pacs, objects: &[&FileDicomObject<InMemDicomObject>]) -> Result<Vec<StoreStatus>, StoreError> {
    let mut statuses = Vec::with_capacity(objects.len());
    store_into(pacs, objects, &mut statuses)?;
    Ok(statuses)
}

/// [`store`], the statuses pushed as they come: after an error, those of the objects the PACS
/// answered before it.
fn store_into(
    pacs: &Pacs,
    objects: &[&FileDicomObject<InMemDicomObject>],
    statuses: &mut Vec<StoreStatus>,
) -> Result<(), StoreError> {
    let association_error = |message: String| StoreError::Association {
        ae: pacs.called_ae_title.clone(),
        address: pacs.address.clone(),
        message,
    };
    let mut classes: Vec<String> = objects.iter().map(|o| o.meta().media_storage_sop_class_uid().to_owned()).collect();
    classes.sort();
    classes.dedup();
    let syntaxes = [uids::EXPLICIT_VR_LITTLE_ENDIAN, IMPLICIT_LE];
    let proposals: Vec<Proposal<'_>> = classes.iter().map(|c| (c.as_str(), &syntaxes[..])).collect();
    let mut link = Link::open(pacs, &proposals).map_err(association_error)?;
    for (n, object) in objects.iter().enumerate() {
        let class = object.meta().media_storage_sop_class_uid().to_owned();
        let uid = object.meta().media_storage_sop_instance_uid().to_owned();
        let transfer = |message: String| StoreError::Transfer { uid: uid.clone(), message };
        let context = link
            .contexts()
            .iter()
            .find(|c| c.abstract_syntax == class && c.reason == PresentationContextResultReason::Acceptance)
            .cloned()
            .ok_or_else(|| StoreError::NotAccepted(class.clone()))?;
        let ts = TransferSyntaxRegistry.get(&context.transfer_syntax).ok_or_else(|| {
            transfer(format!(
                "the PACS chose transfer syntax {} that this writer does not know",
                context.transfer_syntax
            ))
        })?;
        let message_id = (n + 1) as u16;
        let mut cmd = InMemDicomObject::new_empty();
        element(&mut cmd, tags::AFFECTED_SOP_CLASS_UID, VR::UI, class.as_str());
        element(&mut cmd, tags::COMMAND_FIELD, VR::US, 0x0001_u16);
        element(&mut cmd, tags::MESSAGE_ID, VR::US, message_id);
        element(&mut cmd, tags::PRIORITY, VR::US, 0x0000_u16);
        element(&mut cmd, tags::COMMAND_DATA_SET_TYPE, VR::US, 0x0000_u16);
        element(&mut cmd, tags::AFFECTED_SOP_INSTANCE_UID, VR::UI, uid.as_str());
        let command = command_bytes(cmd).map_err(transfer)?;
        let mut data = Vec::new();
        object.write_dataset_with_ts(&mut data, ts).map_err(|e| transfer(e.to_string()))?;
        link.send_message(context.id, command, Some(&data)).map_err(transfer)?;
        statuses.push(response(&mut link, &uid, message_id)?);
    }
    link.release().map_err(|e| association_error(format!("release: {e}")))
}

/// What one delivery from the outbox did (for the log and the audit).
#[derive(Clone, Debug, PartialEq)]
pub enum Delivered {
    /// The PACS stored the object (success or warning).
    Stored {
        /// The exam.
        exam_id: String,
        /// The object's file name (which object).
        file_name: String,
        /// Its SOP Instance UID.
        uid: String,
        /// What the PACS said (`success`, or the warning).
        detail: String,
        /// Attempts it took.
        attempts: u32,
    },
    /// The PACS refused the object; it stays refused until requeued.
    Rejected {
        /// The exam.
        exam_id: String,
        /// The object's file name.
        file_name: String,
        /// Its SOP Instance UID.
        uid: String,
        /// The status, its meaning and the PACS's Error Comment.
        detail: String,
    },
    /// No answer (no association, a broken connection): tried again later.
    Failed {
        /// The exam.
        exam_id: String,
        /// The objects still pending.
        uids: Vec<String>,
        /// Why.
        why: String,
        /// When they are tried again, s from now.
        retry_in_s: f64,
    },
}

/// Sends the objects of the exam that has waited longest among those due (one association),
/// records each answer in the outbox, and says what happened; nothing due: an empty list.
/// `now_ns` is the clock (answers are stamped when they arrive).
pub fn send_due(outbox: &mut Outbox, pacs: &Pacs, now_ns: &dyn Fn() -> i64) -> Result<Vec<Delivered>, OutboxError> {
    let Some((exam_id, uids)) = outbox.next_due(now_ns())? else { return Ok(Vec::new()) };
    let names: std::collections::HashMap<String, (String, u32)> =
        outbox.objects(&exam_id)?.into_iter().map(|o| (o.sop_instance_uid, (o.file_name, o.attempts))).collect();
    let mut events = Vec::new();
    let mut objects = Vec::with_capacity(uids.len());
    let mut sendable = Vec::with_capacity(uids.len());
    for uid in &uids {
        match outbox.object(uid) {
            Ok(o) => {
                objects.push(o);
                sendable.push(uid.clone());
            }
            Err(e) => {
                // A stored object that no longer parses cannot get better by waiting.
                let detail = format!("cannot be read back from the outbox: {e}");
                outbox.answered(uid, None, false, &detail, now_ns())?;
                let file_name = names.get(uid).map(|n| n.0.clone()).unwrap_or_default();
                events.push(Delivered::Rejected { exam_id: exam_id.clone(), file_name, uid: uid.clone(), detail });
            }
        }
    }
    if objects.is_empty() {
        return Ok(events);
    }
    let refs: Vec<&FileDicomObject<InMemDicomObject>> = objects.iter().collect();
    let mut statuses = Vec::with_capacity(refs.len());
    let result = store_into(pacs, &refs, &mut statuses);
    for s in &statuses {
        let (file_name, attempts) = names.get(&s.sop_instance_uid).cloned().unwrap_or_default();
        let comment = s.comment.as_deref().filter(|c| !c.is_empty()).map(|c| format!(": {c}")).unwrap_or_default();
        let detail = format!("{} (0x{:04X}){comment}", s.meaning(), s.status);
        outbox.answered(&s.sop_instance_uid, Some(s.status), s.stored(), &detail, now_ns())?;
        let (exam_id, uid) = (exam_id.clone(), s.sop_instance_uid.clone());
        events.push(if s.stored() {
            Delivered::Stored { exam_id, file_name, uid, detail, attempts: attempts + 1 }
        } else {
            Delivered::Rejected { exam_id, file_name, uid, detail }
        });
    }
    // An error after the last answer (the release) leaves nothing pending.
    let unanswered: Vec<String> = sendable.into_iter().skip(statuses.len()).collect();
    if let (Err(e), false) = (result, unanswered.is_empty()) {
        let why = e.to_string();
        let retry_in_s = outbox.failed(&unanswered, &why, now_ns())?;
        events.push(Delivered::Failed { exam_id, uids: unanswered, why, retry_in_s });
    }
    Ok(events)
}

/// Reads the C-STORE-RSP to message `message_id`.
fn response(link: &mut Link, uid: &str, message_id: u16) -> Result<StoreStatus, StoreError> {
    let bad = |message: String| StoreError::Response { uid: uid.to_owned(), message };
    // A C-STORE-RSP has no data set; anything the PACS attaches is refused beyond a few KiB.
    let (rsp, _) = link.receive_message(64 * 1024).map_err(bad)?;
    let field = command_u16(&rsp, tags::COMMAND_FIELD);
    if field != Some(0x8001) {
        return Err(bad(format!("command field {field:?}, not C-STORE-RSP (0x8001)")));
    }
    let answered = command_u16(&rsp, tags::MESSAGE_ID_BEING_RESPONDED_TO);
    if answered != Some(message_id) {
        return Err(bad(format!("answers message {answered:?}, not {message_id}")));
    }
    let status = command_u16(&rsp, tags::STATUS).ok_or_else(|| bad("no Status".into()))?;
    Ok(StoreStatus { sop_instance_uid: uid.to_owned(), status, comment: error_comment(&rsp) })
}
