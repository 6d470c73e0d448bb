//! C-STORE of an exam's objects to a PACS (DICOM PS3.4 B, PS3.7 9.1.1; the upper layer of PS3.8
//! by dicom-ul): one association proposing each object's SOP class with Explicit VR Little
//! Endian (the objects' own) and Implicit VR Little Endian (every storage SCP takes it), then one
//! C-STORE-RQ per object in the transfer syntax the PACS accepted for its class, and the status
//! of its C-STORE-RSP.
//!
//! This is the crate's network module (blocking TCP with timeouts, like a service module): the
//! rest of the crate is pure.

use std::time::Duration;

use dicom_core::{DataElement, PrimitiveValue, VR};
use dicom_dictionary_std::{tags, uids};
use dicom_encoding::TransferSyntaxIndex;
use dicom_object::{FileDicomObject, InMemDicomObject};
use dicom_transfer_syntax_registry::TransferSyntaxRegistry;
use dicom_transfer_syntax_registry::entries::IMPLICIT_VR_LITTLE_ENDIAN;
use dicom_ul::pdu::{PDataValue, PDataValueType, PresentationContextResultReason};
use dicom_ul::{ClientAssociationOptions, Pdu};

/// Where to send: the PACS's DICOM address and AE titles.
#[derive(Clone, Debug, PartialEq)]
pub struct Pacs {
    /// `host:port` of its storage SCP.
    pub address: String,
    /// Its AE title (the called AE).
    pub called_ae_title: String,
    /// Ours (the calling AE).
    pub calling_ae_title: String,
    /// Connection, read and write timeout.
    pub timeout: Duration,
}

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

/// Implicit VR Little Endian: every command set is in it (PS3.7 6.3.1).
const IMPLICIT_LE: &str = "1.2.840.10008.1.2";

fn element(obj: &mut InMemDicomObject, tag: dicom_core::Tag, vr: VR, value: impl Into<PrimitiveValue>) {
    obj.put(DataElement::new(tag, vr, value.into()));
}

/// The command set bytes with its group length (PS3.7 E.1).
fn command_bytes(mut cmd: InMemDicomObject, uid: &str) -> Result<Vec<u8>, StoreError> {
    let ts = IMPLICIT_VR_LITTLE_ENDIAN.erased();
    let err = |e: dicom_object::WriteError| StoreError::Transfer { uid: uid.to_owned(), message: e.to_string() };
    let mut body = Vec::new();
    cmd.write_dataset_with_ts(&mut body, &ts).map_err(err)?;
    element(&mut cmd, tags::COMMAND_GROUP_LENGTH, VR::UL, body.len() as u32);
    let mut out = Vec::new();
    cmd.write_dataset_with_ts(&mut out, &ts).map_err(err)?;
    Ok(out)
}

/// Sends `objects` to `pacs` in one association; the PACS's status per object, in order. A
/// failed object (a status the PACS refused with) does not stop the others.
pub fn store(pacs: &Pacs, objects: &[&FileDicomObject<InMemDicomObject>]) -> Result<Vec<StoreStatus>, StoreError> {
    let association_error = |message: String| StoreError::Association {
        ae: pacs.called_ae_title.clone(),
        address: pacs.address.clone(),
        message,
    };
    let mut classes: Vec<String> = objects.iter().map(|o| o.meta().media_storage_sop_class_uid().to_owned()).collect();
    classes.sort();
    classes.dedup();
    let mut options = ClientAssociationOptions::new()
        .calling_ae_title(pacs.calling_ae_title.as_str())
        .called_ae_title(pacs.called_ae_title.as_str())
        .connection_timeout(pacs.timeout)
        .read_timeout(pacs.timeout)
        .write_timeout(pacs.timeout);
    for class in &classes {
        options = options.with_presentation_context(class.as_str(), vec![uids::EXPLICIT_VR_LITTLE_ENDIAN, IMPLICIT_LE]);
    }
    let mut association = options.establish(pacs.address.as_str()).map_err(|e| association_error(e.to_string()))?;
    let mut statuses = Vec::with_capacity(objects.len());
    for (n, object) in objects.iter().enumerate() {
        let class = object.meta().media_storage_sop_class_uid().to_owned();
        let uid = object.meta().media_storage_sop_instance_uid().to_owned();
        let context = association
            .presentation_contexts()
            .iter()
            .find(|c| c.abstract_syntax == class && c.reason == PresentationContextResultReason::Acceptance)
            .cloned()
            .ok_or_else(|| StoreError::NotAccepted(class.clone()))?;
        let ts = TransferSyntaxRegistry.get(&context.transfer_syntax).ok_or_else(|| StoreError::Transfer {
            uid: uid.clone(),
            message: format!(
                "the PACS chose transfer syntax {} that this writer does not know",
                context.transfer_syntax
            ),
        })?;
        let message_id = (n + 1) as u16;
        let mut cmd = InMemDicomObject::new_empty();
        element(&mut cmd, tags::AFFECTED_SOP_CLASS_UID, VR::UI, class.as_str());
        element(&mut cmd, tags::COMMAND_FIELD, VR::US, 0x0001_u16);
        element(&mut cmd, tags::MESSAGE_ID, VR::US, message_id);
        element(&mut cmd, tags::PRIORITY, VR::US, 0x0000_u16);
        element(&mut cmd, tags::COMMAND_DATA_SET_TYPE, VR::US, 0x0000_u16);
        element(&mut cmd, tags::AFFECTED_SOP_INSTANCE_UID, VR::UI, uid.as_str());
        let command = command_bytes(cmd, &uid)?;
        let mut data = Vec::new();
        object
            .write_dataset_with_ts(&mut data, ts)
            .map_err(|e| StoreError::Transfer { uid: uid.clone(), message: e.to_string() })?;
        let transfer =
            |e: dicom_ul::association::Error| StoreError::Transfer { uid: uid.clone(), message: e.to_string() };
        association
            .send(&Pdu::PData {
                data: vec![PDataValue {
                    presentation_context_id: context.id,
                    value_type: PDataValueType::Command,
                    is_last: true,
                    data: command,
                }],
            })
            .map_err(transfer)?;
        {
            use std::io::Write;
            let mut writer = association.send_pdata(context.id);
            writer
                .write_all(&data)
                .and_then(|()| writer.finish())
                .map_err(|e| StoreError::Transfer { uid: uid.clone(), message: e.to_string() })?;
        }
        statuses.push(response(&mut association, &uid, message_id)?);
    }
    association.release().map_err(|e| association_error(format!("release: {e}")))?;
    Ok(statuses)
}

/// Reads the C-STORE-RSP to message `message_id`.
fn response(
    association: &mut dicom_ul::ClientAssociation<std::net::TcpStream>,
    uid: &str,
    message_id: u16,
) -> Result<StoreStatus, StoreError> {
    let bad = |message: String| StoreError::Response { uid: uid.to_owned(), message };
    let mut command = Vec::new();
    loop {
        match association.receive().map_err(|e| bad(e.to_string()))? {
            Pdu::PData { data } => {
                let mut last = false;
                for v in data {
                    if v.value_type == PDataValueType::Command {
                        command.extend_from_slice(&v.data);
                        last |= v.is_last;
                    }
                }
                if last {
                    break;
                }
            }
            Pdu::AbortRQ { source } => return Err(bad(format!("the PACS aborted the association ({source:?})"))),
            other => return Err(bad(format!("unexpected {other:?}"))),
        }
    }
    let ts = IMPLICIT_VR_LITTLE_ENDIAN.erased();
    let rsp = InMemDicomObject::read_dataset_with_ts(command.as_slice(), &ts).map_err(|e| bad(e.to_string()))?;
    let u16_of = |tag| rsp.element(tag).ok().and_then(|e| e.to_int::<u16>().ok());
    if u16_of(tags::COMMAND_FIELD) != Some(0x8001) {
        return Err(bad(format!("command field {:?}, not C-STORE-RSP (0x8001)", u16_of(tags::COMMAND_FIELD))));
    }
    if u16_of(tags::MESSAGE_ID_BEING_RESPONDED_TO) != Some(message_id) {
        return Err(bad(format!(
            "answers message {:?}, not {message_id}",
            u16_of(tags::MESSAGE_ID_BEING_RESPONDED_TO)
        )));
    }
    let status = u16_of(tags::STATUS).ok_or_else(|| bad("no Status".into()))?;
    let comment = rsp.element(tags::ERROR_COMMENT).ok().and_then(|e| e.to_str().ok()).map(|s| s.trim().to_owned());
    Ok(StoreStatus { sop_instance_uid: uid.to_owned(), status, comment })
}
