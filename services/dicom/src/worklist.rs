//! The clinic's worklist: a Modality Worklist C-FIND SCU (DICOM PS3.4 K, the Modality Worklist
//! Information Model – FIND SOP class 1.2.840.10008.5.1.4.31; C-FIND in PS3.7 9.1.2 and 9.3.2;
//! the upper layer of PS3.8 by dicom-ul).
//!
//! One association proposing the worklist SOP class with Explicit and Implicit VR Little Endian,
//! one C-FIND-RQ whose identifier carries the matching keys (Modality, Scheduled Station AE
//! Title and Scheduled Procedure Step Start Date inside the Scheduled Procedure Step Sequence,
//! PS3.4 K.6.1.2.2) and the return keys the dashboard lists, then the C-FIND-RSPs: each pending
//! one (0xFF00, 0xFF01) with one worklist entry, the final one (0x0000) ending the query, any
//! other status failing it with the PACS's Error Comment (PS3.4 K.4.1.1.4). Everything the PACS
//! sends is checked (command field, message id, status, the identifier's encoding, sizes, at
//! most [`MAX_ITEMS`] items): a malformed answer is an error naming what is wrong.
//!
//! The association is opened by `associate` (TCP) or `associate_tls` (TLS, PS3.15 B.1); the
//! query itself (`find`) works over any stream dicom-ul associates on.

use std::collections::VecDeque;
use std::io::{Read, Write};
use std::net::TcpStream;

use dicom_core::{Tag, VR};
use dicom_dictionary_std::{tags, uids};
use dicom_encoding::{TransferSyntax, TransferSyntaxIndex};
use dicom_object::InMemDicomObject;
use dicom_transfer_syntax_registry::TransferSyntaxRegistry;
use dicom_transfer_syntax_registry::entries::IMPLICIT_VR_LITTLE_ENDIAN;
use dicom_ul::association::CloseSocket;
use dicom_ul::association::client::TlsStream;
use dicom_ul::pdu::{PDataValue, PDataValueType, PresentationContextNegotiated, PresentationContextResultReason};
use dicom_ul::{ClientAssociation, ClientAssociationOptions, Pdu};

use crate::modules::{put, put_seq, put_value};
use crate::net::{IMPLICIT_LE, Pacs, Tls, causes, check_lengths, command_bytes};

/// The Modality Worklist Information Model – FIND SOP class UID (PS3.4 K.6.1, PS3.6 Annex A).
pub const MODALITY_WORKLIST_FIND: &str = "1.2.840.10008.5.1.4.31";

/// The most worklist items one query accepts: a PACS answering more fails the query with
/// [`WorklistError::Response`] (narrow it by modality, date or station).
pub const MAX_ITEMS: usize = 1000;

/// Implicit VR Little Endian: every command set is in it (PS3.7 6.3.1), every SCP takes it.
/// The message id of our one C-FIND-RQ.
const MESSAGE_ID: u16 = 1;
/// The largest command set accepted from the PACS (a C-FIND-RSP's is some 100 bytes).
const MAX_COMMAND_BYTES: usize = 64 * 1024;
/// The largest identifier accepted in one C-FIND-RSP: one worklist entry is some hundred bytes
/// of return keys (a few KiB where a PACS adds keys we did not ask for); with [`MAX_ITEMS`] this
/// bounds an answer to 64 MiB.
const MAX_IDENTIFIER_BYTES: usize = 64 * 1024;
/// C-FIND-RQ and C-FIND-RSP command fields (PS3.7 9.3.2.1, 9.3.2.2).
const C_FIND_RQ: u16 = 0x0020;
const C_FIND_RSP: u16 = 0x8020;
/// Command Data Set Type "no data set" (PS3.7 E.1).
const NO_DATA_SET: u16 = 0x0101;

/// One scheduled procedure step of the worklist, as the dashboard lists it (the return keys of
/// PS3.4 Table K.6-1). Strings are as the PACS sent them, without their padding; a key the PACS
/// did not return is empty.
#[derive(Clone, Debug, PartialEq)]
pub struct WorklistItem {
    /// Patient's Name (0010,0010), as DICOM writes it (`Family^Given^Middle^Prefix^Suffix`).
    pub patient_name: String,
    /// Patient ID (0010,0020).
    pub patient_id: String,
    /// Issuer of Patient ID (0010,0021); may be empty.
    pub issuer_of_patient_id: String,
    /// Patient's Birth Date (0010,0030): `YYYYMMDD`, or empty.
    pub birth_date: String,
    /// Patient's Sex (0010,0040): `M`, `F`, `O` or empty.
    pub sex: String,
    /// Accession Number (0008,0050).
    pub accession_number: String,
    /// Requested Procedure ID (0040,1001).
    pub requested_procedure_id: String,
    /// Requested Procedure Description (0032,1060).
    pub requested_procedure_description: String,
    /// Study Instance UID (0020,000D) the exam is to use; may be empty.
    pub study_instance_uid: String,
    /// Scheduled Station AE Title (0040,0001), in the Scheduled Procedure Step Sequence
    /// (0040,0100).
    pub scheduled_station_ae_title: String,
    /// Scheduled Procedure Step Start Date (0040,0002): `YYYYMMDD`.
    pub scheduled_start_date: String,
    /// Scheduled Procedure Step Start Time (0040,0003): `HHMMSS[.FFFFFF]` (or a prefix of it).
    pub scheduled_start_time: String,
    /// Modality (0008,0060), in the Scheduled Procedure Step Sequence.
    pub modality: String,
    /// Scheduled Procedure Step ID (0040,0009).
    pub scheduled_procedure_step_id: String,
    /// Scheduled Procedure Step Description (0040,0007).
    pub scheduled_procedure_step_description: String,
}

/// What to ask for: the matching keys (PS3.4 K.6.1.2.2, matched as PS3.4 C.2.2.2 says); an
/// empty field matches everything (universal matching).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct WorklistQuery {
    /// Modality (0008,0060) of the scheduled step, e.g. `US` (a Code String: upper-case letters,
    /// digits, space, underscore; at most 16 characters).
    pub modality: String,
    /// Scheduled Procedure Step Start Date (0040,0002): `YYYYMMDD`, or a range
    /// `YYYYMMDD-YYYYMMDD` (both days included, PS3.4 C.2.2.2.5).
    pub scheduled_date: String,
    /// Scheduled Station AE Title (0040,0001): at most 16 characters of the default repertoire,
    /// no backslash, no wildcard (leading and trailing spaces are not significant, PS3.5 6.2).
    pub station_ae_title: String,
}

/// Why a worklist query failed.
#[derive(Debug, thiserror::Error)]
pub enum WorklistError {
    /// No association, or it broke: the PACS is down, refused us, or the connection failed.
    #[error("association with {ae}@{address}: {message}")]
    Association {
        /// The called AE title.
        ae: String,
        /// Its address.
        address: String,
        /// What failed.
        message: String,
    },
    /// The PACS accepted the association but not the Modality Worklist SOP class.
    #[error("the PACS does not offer the Modality Worklist (C-FIND SOP class {MODALITY_WORKLIST_FIND})")]
    NotAccepted,
    /// The query itself is not valid (nothing was sent).
    #[error("worklist query: {0}")]
    Query(String),
    /// The PACS's answer is malformed (or too large).
    #[error("the PACS's worklist answer: {0}")]
    Response(String),
    /// The PACS refused or failed the query (a C-FIND-RSP failure status, PS3.4 K.4.1.1.4).
    #[error("the PACS failed the worklist query: status 0x{status:04X} ({}){}", status_meaning(*.status),
        .comment.as_deref().map(|c| format!(": {c}")).unwrap_or_default())]
    Failed {
        /// The C-FIND-RSP Status.
        status: u16,
        /// The PACS's Error Comment (0000,0902), if it gave one.
        comment: Option<String>,
    },
}

/// What a C-FIND failure status means (PS3.4 K.4.1.1.4, PS3.7 C).
fn status_meaning(status: u16) -> &'static str {
    match status {
        0xA700..=0xA7FF => "refused: out of resources",
        0xA900..=0xA9FF => "identifier does not match SOP class",
        0xC000..=0xCFFF => "unable to process",
        0xFE00 => "cancelled",
        0x0122 => "SOP class not supported",
        0x0124 => "not authorized",
        0x0210 => "duplicate invocation",
        0x0211 => "unrecognized operation",
        0x0212 => "mistyped argument",
        _ => "failure",
    }
}

/// Asks `peer`'s worklist for the scheduled procedure steps matching `q`, over TLS when the
/// PACS has it: one item per Scheduled Procedure Step, in the order the PACS answered.
pub fn query(peer: &Pacs, q: &WorklistQuery) -> Result<Vec<WorklistItem>, WorklistError> {
    check(q)?;
    let identifier = identifier(q);
    match &peer.tls {
        None => find(peer, associate(peer)?, &identifier),
        Some(tls) => find(peer, associate_tls(peer, tls)?, &identifier),
    }
}

/// The association options: our AE titles, the timeouts, and the worklist SOP class with
/// Explicit VR Little Endian (preferred) and Implicit VR Little Endian.
fn options(peer: &Pacs) -> ClientAssociationOptions<'_> {
    ClientAssociationOptions::new()
        .calling_ae_title(peer.calling_ae_title.as_str())
        .called_ae_title(peer.called_ae_title.as_str())
        .connection_timeout(peer.timeout)
        .read_timeout(peer.timeout)
        .write_timeout(peer.timeout)
        .with_presentation_context(MODALITY_WORKLIST_FIND, vec![uids::EXPLICIT_VR_LITTLE_ENDIAN, IMPLICIT_LE])
}

/// Opens the association with `peer` over plain TCP. Without Nagle's algorithm: the C-FIND-RQ
/// is two small writes (command, identifier), which would otherwise wait for a delayed ACK.
fn associate(peer: &Pacs) -> Result<ClientAssociation<TcpStream>, WorklistError> {
    let mut association = options(peer).establish(peer.address.as_str()).map_err(|e| association_error(peer, e))?;
    let _ = association.inner_stream().set_nodelay(true);
    Ok(association)
}

/// Opens the association with `peer` over TLS (PS3.15 B.1).
fn associate_tls(peer: &Pacs, tls: &Tls) -> Result<ClientAssociation<TlsStream>, WorklistError> {
    let mut association = options(peer)
        .tls_config(tls.config.clone())
        .server_name(&tls.server_name)
        .establish_tls(peer.address.as_str())
        .map_err(|e| association_error(peer, e))?;
    let _ = association.inner_stream().get_ref().set_nodelay(true);
    Ok(association)
}

/// Why the association failed: the PACS accepting none of our presentation contexts is
/// [`WorklistError::NotAccepted`].
fn association_error(peer: &Pacs, e: dicom_ul::association::Error) -> WorklistError {
    if matches!(e, dicom_ul::association::Error::NoAcceptedPresentationContexts { .. }) {
        return WorklistError::NotAccepted;
    }
    WorklistError::Association { ae: peer.called_ae_title.clone(), address: peer.address.clone(), message: causes(&e) }
}

/// Runs the query on an established association, then releases it (or aborts it when the
/// answers went wrong: the association's state is then unknown).
fn find<S>(
    peer: &Pacs,
    mut association: ClientAssociation<S>,
    identifier: &InMemDicomObject,
) -> Result<Vec<WorklistItem>, WorklistError>
where
    S: Read + Write + CloseSocket,
{
    let result = exchange(peer, &mut association, identifier);
    match &result {
        // The answer is complete: a release the PACS fumbles does not change it.
        Ok(_) | Err(WorklistError::Failed { .. }) => {
            let _ = association.release();
        }
        Err(_) => {
            let _ = association.abort();
        }
    }
    result
}

/// Sends the C-FIND-RQ and collects the items of its C-FIND-RSPs (PS3.7 9.3.2, PS3.4 K.4.1.2).
fn exchange<S>(
    peer: &Pacs,
    association: &mut ClientAssociation<S>,
    identifier: &InMemDicomObject,
) -> Result<Vec<WorklistItem>, WorklistError>
where
    S: Read + Write + CloseSocket,
{
    let broken = |what: String| WorklistError::Association {
        ae: peer.called_ae_title.clone(),
        address: peer.address.clone(),
        message: what,
    };
    let context = association
        .presentation_contexts()
        .iter()
        .find(|c| {
            c.abstract_syntax == MODALITY_WORKLIST_FIND && c.reason == PresentationContextResultReason::Acceptance
        })
        .cloned()
        .ok_or(WorklistError::NotAccepted)?;
    let ts = accepted_syntax(&context)?;
    let mut data = Vec::new();
    identifier
        .write_dataset_with_ts(&mut data, ts)
        .map_err(|e| WorklistError::Query(format!("encoding the identifier: {e}")))?;
    association
        .send(&Pdu::PData {
            data: vec![PDataValue {
                presentation_context_id: context.id,
                value_type: PDataValueType::Command,
                is_last: true,
                data: find_rq()?,
            }],
        })
        .map_err(|e| broken(format!("sending the C-FIND-RQ: {}", causes(&e))))?;
    {
        let mut writer = association.send_pdata(context.id);
        writer
            .write_all(&data)
            .and_then(|()| writer.finish())
            .map_err(|e| broken(format!("sending the C-FIND-RQ's identifier: {e}")))?;
    }
    let mut fragments = Fragments { pending: VecDeque::new(), context: context.id };
    let mut items = Vec::new();
    let mut n = 0;
    loop {
        n += 1;
        let command = fragments.message(association, PDataValueType::Command, n, &broken)?;
        let answer = find_rsp(&command).map_err(|e| WorklistError::Response(format!("C-FIND-RSP {n}: {e}")))?;
        let identifier = match answer.has_identifier {
            true => Some(fragments.message(association, PDataValueType::Data, n, &broken)?),
            false => None,
        };
        match answer.status {
            0xFF00 | 0xFF01 => {
                let bytes = identifier.ok_or_else(|| {
                    WorklistError::Response(format!(
                        "C-FIND-RSP {n} is pending (0x{:04X}) but carries no identifier",
                        answer.status
                    ))
                })?;
                let found =
                    items_of(&bytes, ts).map_err(|e| WorklistError::Response(format!("C-FIND-RSP {n}: {e}")))?;
                if items.len() + found.len() > MAX_ITEMS {
                    return Err(WorklistError::Response(format!(
                        "more than {MAX_ITEMS} worklist items, the most one query accepts: narrow it (modality, date, station)"
                    )));
                }
                items.extend(found);
            }
            0x0000 => return Ok(items),
            status => return Err(WorklistError::Failed { status, comment: answer.comment }),
        }
    }
}

/// The transfer syntax the PACS accepted for the worklist (one of the two we proposed).
fn accepted_syntax(context: &PresentationContextNegotiated) -> Result<&'static TransferSyntax, WorklistError> {
    let uid = context.transfer_syntax.trim_end_matches(['\0', ' ']);
    match TransferSyntaxRegistry.get(uid) {
        Some(ts) if uid == uids::EXPLICIT_VR_LITTLE_ENDIAN || uid == IMPLICIT_LE => Ok(ts),
        _ => Err(WorklistError::Response(format!("the PACS chose transfer syntax {uid:?}, which we did not propose"))),
    }
}

/// The PDVs of the P-DATA-TF PDUs, in order, on the worklist's presentation context (a PDU may
/// carry several PDVs, a message may span PDUs: PS3.8 9.3.5, E.2).
struct Fragments {
    pending: VecDeque<PDataValue>,
    context: u8,
}

impl Fragments {
    /// The bytes of the `kind` part (command set or data set) of the `n`th response: its
    /// fragments up to the one flagged last.
    fn message<S>(
        &mut self,
        association: &mut ClientAssociation<S>,
        kind: PDataValueType,
        n: u32,
        broken: &dyn Fn(String) -> WorklistError,
    ) -> Result<Vec<u8>, WorklistError>
    where
        S: Read + Write + CloseSocket,
    {
        let (what, limit) = match kind {
            PDataValueType::Command => ("command set", MAX_COMMAND_BYTES),
            PDataValueType::Data => ("identifier", MAX_IDENTIFIER_BYTES),
        };
        let bad = |message: String| WorklistError::Response(format!("C-FIND-RSP {n}: {message}"));
        let mut bytes = Vec::new();
        loop {
            let v = match self.pending.pop_front() {
                Some(v) => v,
                None => {
                    match association
                        .receive()
                        .map_err(|e| broken(format!("reading C-FIND-RSP {n}: {}", causes(&e))))?
                    {
                        Pdu::PData { data } => self.pending.extend(data),
                        Pdu::AbortRQ { source } => {
                            return Err(bad(format!("the PACS aborted the association ({source:?})")));
                        }
                        Pdu::ReleaseRQ => {
                            return Err(bad("the PACS released the association before its final answer".into()));
                        }
                        other => return Err(bad(format!("an unexpected {} PDU", pdu_name(&other)))),
                    }
                    continue;
                }
            };
            if v.presentation_context_id != self.context {
                return Err(bad(format!(
                    "a fragment on presentation context {}, not the worklist's ({})",
                    v.presentation_context_id, self.context
                )));
            }
            if v.value_type != kind {
                let got = match v.value_type {
                    PDataValueType::Command => "command",
                    PDataValueType::Data => "data set",
                };
                return Err(bad(format!("a {got} fragment where its {what} was expected")));
            }
            if bytes.len() + v.data.len() > limit {
                return Err(bad(format!("its {what} is over {limit} bytes")));
            }
            bytes.extend_from_slice(&v.data);
            if v.is_last {
                return Ok(bytes);
            }
        }
    }
}

/// A PDU's name, for errors (not its contents, which may be large).
fn pdu_name(pdu: &Pdu) -> &'static str {
    match pdu {
        Pdu::Unknown { .. } => "unknown",
        Pdu::AssociationRQ(_) => "A-ASSOCIATE-RQ",
        Pdu::AssociationAC(_) => "A-ASSOCIATE-AC",
        Pdu::AssociationRJ(_) => "A-ASSOCIATE-RJ",
        Pdu::PData { .. } => "P-DATA-TF",
        Pdu::ReleaseRQ => "A-RELEASE-RQ",
        Pdu::ReleaseRP => "A-RELEASE-RP",
        Pdu::AbortRQ { .. } => "A-ABORT",
    }
}

/// The C-FIND-RQ command set (PS3.7 Table 9.3-3): medium priority, an identifier follows.
fn find_rq() -> Result<Vec<u8>, WorklistError> {
    let mut cmd = InMemDicomObject::new_empty();
    put_value(&mut cmd, tags::AFFECTED_SOP_CLASS_UID, VR::UI, MODALITY_WORKLIST_FIND);
    put_value(&mut cmd, tags::COMMAND_FIELD, VR::US, C_FIND_RQ);
    put_value(&mut cmd, tags::MESSAGE_ID, VR::US, MESSAGE_ID);
    put_value(&mut cmd, tags::PRIORITY, VR::US, 0x0000_u16);
    put_value(&mut cmd, tags::COMMAND_DATA_SET_TYPE, VR::US, 0x0000_u16);
    command_bytes(cmd).map_err(|e| WorklistError::Query(format!("encoding the C-FIND-RQ: {e}")))
}

/// What one C-FIND-RSP's command set says.
#[derive(Debug, PartialEq)]
struct Answer {
    /// Its Status (0000,0900).
    status: u16,
    /// Whether an identifier (data set) follows.
    has_identifier: bool,
    /// Its Error Comment (0000,0902).
    comment: Option<String>,
}

/// Reads a C-FIND-RSP command set (PS3.7 Table 9.3-4), checking that it answers our C-FIND-RQ.
fn find_rsp(bytes: &[u8]) -> Result<Answer, String> {
    check_lengths(bytes, false).map_err(|e| format!("the command set does not parse: {e}"))?;
    let ts = IMPLICIT_VR_LITTLE_ENDIAN.erased();
    let cmd = InMemDicomObject::read_dataset_with_ts(bytes, &ts)
        .map_err(|e| format!("the command set does not parse: {}", causes(&e)))?;
    let u16_of = |tag| cmd.element(tag).ok().and_then(|e| e.to_int::<u16>().ok());
    match u16_of(tags::COMMAND_FIELD) {
        Some(C_FIND_RSP) => {}
        Some(other) => return Err(format!("command field 0x{other:04X}, not C-FIND-RSP (0x8020)")),
        None => return Err("no Command Field (0000,0100)".into()),
    }
    match u16_of(tags::MESSAGE_ID_BEING_RESPONDED_TO) {
        Some(MESSAGE_ID) => {}
        Some(other) => return Err(format!("answers message {other}, not our C-FIND-RQ ({MESSAGE_ID})")),
        None => return Err("no Message ID Being Responded To (0000,0120)".into()),
    }
    if let Ok(e) = cmd.element(tags::AFFECTED_SOP_CLASS_UID) {
        let class = e.to_str().map(|s| s.trim_end_matches(['\0', ' ']).to_owned()).unwrap_or_default();
        if class != MODALITY_WORKLIST_FIND {
            return Err(format!("Affected SOP Class {class:?}, not the Modality Worklist ({MODALITY_WORKLIST_FIND})"));
        }
    }
    let status = u16_of(tags::STATUS).ok_or("no Status (0000,0900)")?;
    let data_set_type = u16_of(tags::COMMAND_DATA_SET_TYPE).ok_or("no Command Data Set Type (0000,0800)")?;
    let comment = cmd
        .element(tags::ERROR_COMMENT)
        .ok()
        .and_then(|e| e.to_str().ok())
        .map(|s| s.trim_matches(['\0', ' ']).to_owned())
        .filter(|s| !s.is_empty());
    Ok(Answer { status, has_identifier: data_set_type != NO_DATA_SET, comment })
}

/// The identifier of the C-FIND-RQ (PS3.4 K.6.1.2.2, Table K.6-1): the return keys of
/// [`WorklistItem`] at the top level, and one Scheduled Procedure Step Sequence item with the
/// matching keys of `q` (empty: universal) and the step's return keys.
fn identifier(q: &WorklistQuery) -> InMemDicomObject {
    let mut step = InMemDicomObject::new_empty();
    put(&mut step, tags::SCHEDULED_STATION_AE_TITLE, VR::AE, q.station_ae_title.trim());
    put(&mut step, tags::SCHEDULED_PROCEDURE_STEP_START_DATE, VR::DA, &q.scheduled_date);
    put(&mut step, tags::SCHEDULED_PROCEDURE_STEP_START_TIME, VR::TM, "");
    put(&mut step, tags::MODALITY, VR::CS, &q.modality);
    put(&mut step, tags::SCHEDULED_PROCEDURE_STEP_DESCRIPTION, VR::LO, "");
    put(&mut step, tags::SCHEDULED_PROCEDURE_STEP_ID, VR::SH, "");
    let mut obj = InMemDicomObject::new_empty();
    put(&mut obj, tags::ACCESSION_NUMBER, VR::SH, "");
    put(&mut obj, tags::PATIENT_NAME, VR::PN, "");
    put(&mut obj, tags::PATIENT_ID, VR::LO, "");
    put(&mut obj, tags::ISSUER_OF_PATIENT_ID, VR::LO, "");
    put(&mut obj, tags::PATIENT_BIRTH_DATE, VR::DA, "");
    put(&mut obj, tags::PATIENT_SEX, VR::CS, "");
    put(&mut obj, tags::STUDY_INSTANCE_UID, VR::UI, "");
    put(&mut obj, tags::REQUESTED_PROCEDURE_DESCRIPTION, VR::LO, "");
    put_seq(&mut obj, tags::SCHEDULED_PROCEDURE_STEP_SEQUENCE, vec![step]);
    put(&mut obj, tags::REQUESTED_PROCEDURE_ID, VR::SH, "");
    obj
}

/// The items of one response identifier: one per item of its Scheduled Procedure Step
/// Sequence, each with the identifier's patient and request keys.
fn items_of(bytes: &[u8], ts: &TransferSyntax) -> Result<Vec<WorklistItem>, String> {
    check_lengths(bytes, ts.uid() == uids::EXPLICIT_VR_LITTLE_ENDIAN)
        .map_err(|e| format!("the identifier does not parse: {e}"))?;
    let obj = InMemDicomObject::read_dataset_with_ts(bytes, ts)
        .map_err(|e| format!("the identifier does not parse: {}", causes(&e)))?;
    let steps = match obj.element(tags::SCHEDULED_PROCEDURE_STEP_SEQUENCE) {
        Ok(e) => e.items().ok_or("Scheduled Procedure Step Sequence (0040,0100) is not a sequence")?,
        Err(_) => return Err("the identifier has no Scheduled Procedure Step Sequence (0040,0100)".into()),
    };
    if steps.is_empty() {
        return Err("the identifier's Scheduled Procedure Step Sequence (0040,0100) has no item".into());
    }
    steps
        .iter()
        .map(|step| {
            Ok(WorklistItem {
                patient_name: text(&obj, tags::PATIENT_NAME, "Patient's Name")?,
                patient_id: text(&obj, tags::PATIENT_ID, "Patient ID")?,
                issuer_of_patient_id: text(&obj, tags::ISSUER_OF_PATIENT_ID, "Issuer of Patient ID")?,
                birth_date: text(&obj, tags::PATIENT_BIRTH_DATE, "Patient's Birth Date")?,
                sex: text(&obj, tags::PATIENT_SEX, "Patient's Sex")?,
                accession_number: text(&obj, tags::ACCESSION_NUMBER, "Accession Number")?,
                requested_procedure_id: text(&obj, tags::REQUESTED_PROCEDURE_ID, "Requested Procedure ID")?,
                requested_procedure_description: text(
                    &obj,
                    tags::REQUESTED_PROCEDURE_DESCRIPTION,
                    "Requested Procedure Description",
                )?,
                study_instance_uid: text(&obj, tags::STUDY_INSTANCE_UID, "Study Instance UID")?,
                scheduled_station_ae_title: text(step, tags::SCHEDULED_STATION_AE_TITLE, "Scheduled Station AE Title")?,
                scheduled_start_date: text(
                    step,
                    tags::SCHEDULED_PROCEDURE_STEP_START_DATE,
                    "Scheduled Procedure Step Start Date",
                )?,
                scheduled_start_time: text(
                    step,
                    tags::SCHEDULED_PROCEDURE_STEP_START_TIME,
                    "Scheduled Procedure Step Start Time",
                )?,
                modality: text(step, tags::MODALITY, "Modality")?,
                scheduled_procedure_step_id: text(
                    step,
                    tags::SCHEDULED_PROCEDURE_STEP_ID,
                    "Scheduled Procedure Step ID",
                )?,
                scheduled_procedure_step_description: text(
                    step,
                    tags::SCHEDULED_PROCEDURE_STEP_DESCRIPTION,
                    "Scheduled Procedure Step Description",
                )?,
            })
        })
        .collect()
}

/// A text element without its padding (absent: empty); a sequence where text belongs is an error.
fn text(obj: &InMemDicomObject, tag: Tag, name: &str) -> Result<String, String> {
    match obj.element(tag) {
        Err(_) => Ok(String::new()),
        Ok(e) => e
            .to_str()
            .map(|s| s.trim_matches(['\0', ' ']).to_owned())
            .map_err(|_| format!("{name} ({:04X},{:04X}) is not text", tag.group(), tag.element())),
    }
}

/// Checks the query's matching keys: the repertoire and length of their VRs (PS3.5 6.2), the
/// date or date range; nothing that a PACS would read as a wildcard (PS3.4 C.2.2.2.4).
fn check(q: &WorklistQuery) -> Result<(), WorklistError> {
    let bad = |m: String| Err(WorklistError::Query(m));
    let m = &q.modality;
    if m.len() > 16 {
        return bad(format!("modality {m:?} is longer than 16 characters"));
    }
    if !m.chars().all(|c| c.is_ascii_uppercase() || c.is_ascii_digit() || c == ' ' || c == '_') {
        return bad(format!("modality {m:?}: a Code String has only upper-case letters, digits, space and underscore"));
    }
    if m.starts_with(' ') || m.ends_with(' ') {
        return bad(format!("modality {m:?} has leading or trailing spaces"));
    }
    let ae = &q.station_ae_title;
    if ae.len() > 16 {
        return bad(format!("station AE title {ae:?} is longer than 16 characters"));
    }
    if !ae.chars().all(|c| c.is_ascii() && !c.is_ascii_control() && c != '\\') {
        return bad(format!("station AE title {ae:?}: an AE title has only printable ASCII characters, no backslash"));
    }
    if ae.contains(['*', '?']) {
        return bad(format!("station AE title {ae:?}: wildcards (* ?) are not supported"));
    }
    if !ae.is_empty() && ae.trim().is_empty() {
        return bad("station AE title is only spaces".into());
    }
    let d = &q.scheduled_date;
    if !d.is_empty() {
        let (from, to) = d.split_once('-').unwrap_or((d, d));
        let day = |s: &str| {
            valid_date(s).then_some(()).ok_or_else(|| {
                WorklistError::Query(format!(
                    "scheduled date {d:?}: not YYYYMMDD or YYYYMMDD-YYYYMMDD ({s:?} is no date)"
                ))
            })
        };
        day(from)?;
        day(to)?;
        if from > to {
            return bad(format!("scheduled date range {d:?} ends before it starts"));
        }
    }
    Ok(())
}

/// A `YYYYMMDD` date of the Gregorian calendar (PS3.5 6.2, DA).
fn valid_date(s: &str) -> bool {
    if s.len() != 8 || !s.bytes().all(|b| b.is_ascii_digit()) {
        return false;
    }
    let num = |r: std::ops::Range<usize>| s[r].parse::<u32>().unwrap_or(0);
    let (year, month, day) = (num(0..4), num(4..6), num(6..8));
    let leap = (year % 4 == 0 && year % 100 != 0) || year % 400 == 0;
    let days = match month {
        1 | 3 | 5 | 7 | 8 | 10 | 12 => 31,
        4 | 6 | 9 | 11 => 30,
        2 if leap => 29,
        2 => 28,
        _ => return false,
    };
    year > 0 && (1..=days).contains(&day)
}

#[cfg(test)]
mod tests {
    use std::net::TcpListener;
    use std::time::{Duration, Instant};

    use dicom_core::header::HasLength;
    use dicom_transfer_syntax_registry::entries::EXPLICIT_VR_LITTLE_ENDIAN;
    use dicom_ul::ServerAssociationOptions;

    use super::*;

    fn explicit() -> TransferSyntax {
        EXPLICIT_VR_LITTLE_ENDIAN.erased()
    }

    fn implicit() -> TransferSyntax {
        IMPLICIT_VR_LITTLE_ENDIAN.erased()
    }

    fn us(date: &str) -> WorklistQuery {
        WorklistQuery { modality: "US".into(), scheduled_date: date.into(), station_ae_title: String::new() }
    }

    /// A fully populated scheduled step (a non-ASCII name, so the character set matters).
    fn mueller(date: &str) -> WorklistItem {
        WorklistItem {
            patient_name: "Müller^Jürgen".into(),
            patient_id: "P-0042".into(),
            issuer_of_patient_id: "HOSP-A".into(),
            birth_date: "19510317".into(),
            sex: "M".into(),
            accession_number: "ACC-1001".into(),
            requested_procedure_id: "RP-1001".into(),
            requested_procedure_description: "AAA screening".into(),
            study_instance_uid: "2.25.314159265358979323846264338327950288".into(),
            scheduled_station_ae_title: "AORTA_ROBOT1".into(),
            scheduled_start_date: date.into(),
            scheduled_start_time: "093000".into(),
            modality: "US".into(),
            scheduled_procedure_step_id: "SPS-1001".into(),
            scheduled_procedure_step_description: "Abdominal aorta, robotic ultrasound".into(),
        }
    }

    /// Another step: `n` distinguishes its identifiers; issuer and study UID are empty.
    fn other(n: u32, modality: &str, date: &str, station: &str) -> WorklistItem {
        WorklistItem {
            patient_name: format!("Patient{n}^Test"),
            patient_id: format!("P-{n:04}"),
            issuer_of_patient_id: String::new(),
            birth_date: String::new(),
            sex: "F".into(),
            accession_number: format!("ACC-{n}"),
            requested_procedure_id: format!("RP-{n}"),
            requested_procedure_description: format!("procedure {n}"),
            study_instance_uid: String::new(),
            scheduled_station_ae_title: station.into(),
            scheduled_start_date: date.into(),
            scheduled_start_time: "140000".into(),
            modality: modality.into(),
            scheduled_procedure_step_id: format!("SPS-{n}"),
            scheduled_procedure_step_description: format!("step {n}"),
        }
    }

    /// A worklist entry as a worklist SCP holds it (and answers it): UTF-8, the step in its
    /// sequence. (integration/dicom/worklist.py writes the same with pydicom.)
    fn entry(item: &WorklistItem) -> InMemDicomObject {
        let mut step = InMemDicomObject::new_empty();
        put(&mut step, tags::MODALITY, VR::CS, &item.modality);
        put(&mut step, tags::SCHEDULED_STATION_AE_TITLE, VR::AE, &item.scheduled_station_ae_title);
        put(&mut step, tags::SCHEDULED_PROCEDURE_STEP_START_DATE, VR::DA, &item.scheduled_start_date);
        put(&mut step, tags::SCHEDULED_PROCEDURE_STEP_START_TIME, VR::TM, &item.scheduled_start_time);
        put(&mut step, tags::SCHEDULED_PROCEDURE_STEP_DESCRIPTION, VR::LO, &item.scheduled_procedure_step_description);
        put(&mut step, tags::SCHEDULED_PROCEDURE_STEP_ID, VR::SH, &item.scheduled_procedure_step_id);
        let mut obj = InMemDicomObject::new_empty();
        put(&mut obj, tags::SPECIFIC_CHARACTER_SET, VR::CS, "ISO_IR 192");
        put(&mut obj, tags::ACCESSION_NUMBER, VR::SH, &item.accession_number);
        put(&mut obj, tags::PATIENT_NAME, VR::PN, &item.patient_name);
        put(&mut obj, tags::PATIENT_ID, VR::LO, &item.patient_id);
        put(&mut obj, tags::ISSUER_OF_PATIENT_ID, VR::LO, &item.issuer_of_patient_id);
        put(&mut obj, tags::PATIENT_BIRTH_DATE, VR::DA, &item.birth_date);
        put(&mut obj, tags::PATIENT_SEX, VR::CS, &item.sex);
        put(&mut obj, tags::STUDY_INSTANCE_UID, VR::UI, &item.study_instance_uid);
        put(&mut obj, tags::REQUESTED_PROCEDURE_DESCRIPTION, VR::LO, &item.requested_procedure_description);
        put_seq(&mut obj, tags::SCHEDULED_PROCEDURE_STEP_SEQUENCE, vec![step]);
        put(&mut obj, tags::REQUESTED_PROCEDURE_ID, VR::SH, &item.requested_procedure_id);
        obj
    }

    fn encode(obj: &InMemDicomObject, ts: &TransferSyntax) -> Vec<u8> {
        let mut out = Vec::new();
        obj.write_dataset_with_ts(&mut out, ts).expect("encode");
        out
    }

    fn str_of(obj: &InMemDicomObject, tag: Tag) -> String {
        obj.element(tag).expect("element").to_str().expect("text").into_owned()
    }

    #[test]
    fn the_identifier_carries_the_return_keys_and_the_matching_keys_in_one_step_item() {
        let q = WorklistQuery {
            modality: "US".into(),
            scheduled_date: "20261223-20261224".into(),
            station_ae_title: "AORTA_ROBOT1".into(),
        };
        for ts in [explicit(), implicit()] {
            let back = InMemDicomObject::read_dataset_with_ts(encode(&identifier(&q), &ts).as_slice(), &ts)
                .expect("the identifier reads back");
            for tag in [
                tags::PATIENT_NAME,
                tags::PATIENT_ID,
                tags::ISSUER_OF_PATIENT_ID,
                tags::PATIENT_BIRTH_DATE,
                tags::PATIENT_SEX,
                tags::ACCESSION_NUMBER,
                tags::REQUESTED_PROCEDURE_ID,
                tags::REQUESTED_PROCEDURE_DESCRIPTION,
                tags::STUDY_INSTANCE_UID,
            ] {
                let e = back.element(tag).unwrap_or_else(|_| panic!("return key {tag} is present"));
                assert!(e.is_empty(), "return key {tag} is empty (universal)");
            }
            let steps = back.element(tags::SCHEDULED_PROCEDURE_STEP_SEQUENCE).expect("the SPS sequence").items();
            let [step] = steps.expect("a sequence") else { panic!("one step item") };
            assert_eq!(str_of(step, tags::MODALITY), "US");
            assert_eq!(str_of(step, tags::SCHEDULED_STATION_AE_TITLE), "AORTA_ROBOT1");
            assert_eq!(str_of(step, tags::SCHEDULED_PROCEDURE_STEP_START_DATE), "20261223-20261224");
            for tag in [
                tags::SCHEDULED_PROCEDURE_STEP_START_TIME,
                tags::SCHEDULED_PROCEDURE_STEP_ID,
                tags::SCHEDULED_PROCEDURE_STEP_DESCRIPTION,
            ] {
                assert!(step.element(tag).expect("step return key").is_empty());
            }
            assert_eq!(step.iter().count(), 6);
            assert_eq!(back.iter().count(), 10);
        }
        // Universal matching: the matching keys are present and empty.
        let universal = identifier(&WorklistQuery::default());
        let steps = universal.element(tags::SCHEDULED_PROCEDURE_STEP_SEQUENCE).expect("sequence").items();
        let [step] = steps.expect("a sequence") else { panic!("one step item") };
        assert!(step.element(tags::MODALITY).expect("Modality").is_empty());
        assert!(step.element(tags::SCHEDULED_PROCEDURE_STEP_START_DATE).expect("date").is_empty());
    }

    #[test]
    fn a_response_identifier_gives_one_item_per_scheduled_step() {
        let item = mueller("20261223");
        for ts in [explicit(), implicit()] {
            assert_eq!(items_of(&encode(&entry(&item), &ts), &ts), Ok(vec![item.clone()]));
        }
        // Two steps of one request: two items sharing the patient.
        let mut obj = entry(&item);
        let mut second = entry(&other(2, "US", "20261224", "AORTA_ROBOT2"));
        let steps = |o: &mut InMemDicomObject| {
            o.take_element(tags::SCHEDULED_PROCEDURE_STEP_SEQUENCE).expect("sequence").items().expect("items").to_vec()
        };
        let mut both = steps(&mut obj);
        both.extend(steps(&mut second));
        put_seq(&mut obj, tags::SCHEDULED_PROCEDURE_STEP_SEQUENCE, both);
        let items = items_of(&encode(&obj, &explicit()), &explicit()).expect("items");
        assert_eq!(items.len(), 2);
        assert_eq!(items[0], item);
        assert_eq!((items[1].patient_id.as_str(), items[1].modality.as_str()), ("P-0042", "US"));
        assert_eq!(items[1].scheduled_station_ae_title, "AORTA_ROBOT2");
        // Latin-1 names decode by their Specific Character Set; absent keys are empty.
        let mut latin = Vec::new();
        latin.extend_from_slice(b"\x08\x00\x05\x00CS\x0a\x00ISO_IR 100");
        latin.extend_from_slice(b"\x10\x00\x10\x00PN\x0e\x00M\xfcller^J\xfcrgen ");
        latin.extend_from_slice(b"\x40\x00\x00\x01SQ\x00\x00\x08\x00\x00\x00\xfe\xff\x00\xe0\x00\x00\x00\x00");
        let items = items_of(&latin, &explicit()).expect("latin-1 items");
        assert_eq!(items[0].patient_name, "Müller^Jürgen");
        assert_eq!((items[0].patient_id.as_str(), items[0].modality.as_str()), ("", ""));
        // Malformed identifiers are errors that say what is wrong.
        let error = |bytes: &[u8]| items_of(bytes, &explicit()).expect_err("malformed");
        assert!(error(&[0x10, 0x00, 0x10, 0x00, b'P', b'N', 0xff, 0xff]).contains("does not parse"));
        let mut no_steps = entry(&item);
        no_steps.take_element(tags::SCHEDULED_PROCEDURE_STEP_SEQUENCE).expect("sequence");
        assert!(error(&encode(&no_steps, &explicit())).contains("no Scheduled Procedure Step Sequence"));
        put_seq(&mut no_steps, tags::SCHEDULED_PROCEDURE_STEP_SEQUENCE, vec![]);
        assert!(error(&encode(&no_steps, &explicit())).contains("has no item"));
        let mut nested = entry(&item);
        put_seq(&mut nested, tags::PATIENT_ID, vec![InMemDicomObject::new_empty()]);
        assert!(error(&encode(&nested, &explicit())).contains("Patient ID (0010,0020) is not text"));
        // Cut short, or a declared length far beyond the data.
        let whole = encode(&entry(&item), &explicit());
        assert!(error(&whole[..whole.len() / 2]).contains("does not parse"));
        let e = error(b"\x32\x00\x60\x10UT\x00\x00\xf0\xff\xff\xffAAA");
        assert_eq!(e, "the identifier does not parse: (0032,1060) declares 4294967280 bytes, 3 are left");
    }

    #[test]
    fn declared_lengths_beyond_the_data_are_refused_before_parsing() {
        let item = mueller("20261223");
        for ts in [explicit(), implicit()] {
            let whole = encode(&entry(&item), &ts);
            assert_eq!(check_lengths(&whole, ts.uid() == uids::EXPLICIT_VR_LITTLE_ENDIAN), Ok(()));
            // The length of the step's Modality, inside the sequence's item, made huge.
            let at = whole.windows(4).position(|w| w == b"\x08\x00\x60\x00").expect("Modality");
            let mut bad = whole.clone();
            match ts.uid() == uids::EXPLICIT_VR_LITTLE_ENDIAN {
                true => bad[at + 6..at + 8].copy_from_slice(&[0xff, 0x7f]),
                false => bad[at + 4..at + 8].copy_from_slice(&[0xf0, 0xff, 0xff, 0x7f]),
            }
            let e = items_of(&bad, &ts).expect_err("a huge length");
            assert!(e.contains("(0008,0060) declares"), "{e}");
            assert!(check_lengths(&whole[..whole.len() - 3], ts.uid() == uids::EXPLICIT_VR_LITTLE_ENDIAN).is_err());
        }
        assert_eq!(check_lengths(&rsp(0xFF00, 1, true, Some("comment")), false), Ok(()));
        let mut command = rsp(0xFF00, 1, true, None);
        command[4..8].copy_from_slice(&[0xff, 0xff, 0xff, 0x7f]);
        let e = find_rsp(&command).expect_err("a huge group length");
        assert!(e.starts_with("the command set does not parse: (0000,0000) declares"), "{e}");
    }

    fn query_error(q: WorklistQuery) -> String {
        match check(&q) {
            Err(WorklistError::Query(m)) => m,
            other => panic!("{q:?}: {other:?}"),
        }
    }

    #[test]
    fn queries_with_malformed_keys_are_refused_before_anything_is_sent() {
        let ok = |q: WorklistQuery| assert!(check(&q).is_ok(), "{q:?}");
        ok(WorklistQuery::default());
        ok(us("20261223"));
        ok(us("20240229"));
        ok(us("20261223-20261223"));
        ok(us("20261231-20270101"));
        ok(WorklistQuery { modality: "SR_X 2".into(), station_ae_title: " ROBOT-1 ".into(), ..Default::default() });
        let date = |d: &str| query_error(us(d));
        for d in ["2026122", "2026-12-23", "20261323", "20261200", "20230229", "00000101", "2026122x"] {
            assert!(date(d).contains("not YYYYMMDD or YYYYMMDD-YYYYMMDD"), "{d}: {}", date(d));
        }
        assert!(date("20261223-").contains("\"\" is no date"), "{}", date("20261223-"));
        assert!(date("20261223-2026122").contains("\"2026122\" is no date"));
        assert!(date("20261224-20261223").contains("ends before it starts"));
        let modality = |m: &str| query_error(WorklistQuery { modality: m.into(), ..Default::default() });
        assert!(modality("us").contains("upper-case letters"));
        assert!(modality("U*").contains("upper-case letters"));
        assert!(modality("US\\CT").contains("upper-case letters"));
        assert!(modality(" US").contains("leading or trailing spaces"));
        assert!(modality("ABCDEFGHIJKLMNOPQ").contains("longer than 16"));
        let station = |a: &str| query_error(WorklistQuery { station_ae_title: a.into(), ..Default::default() });
        assert!(station("ROBOT*").contains("wildcards"));
        assert!(station("ROB?T").contains("wildcards"));
        assert!(station("A\\B").contains("no backslash"));
        assert!(station("ROBÖT").contains("printable ASCII"));
        assert!(station("ROBOT\n").contains("printable ASCII"));
        assert!(station("   ").contains("only spaces"));
        assert!(station("ROBOT_0123456789X").contains("longer than 16"));
        // `query` checks first: nothing is sent to the (unreachable) PACS.
        let nowhere = Pacs {
            address: "192.0.2.1:104".into(),
            called_ae_title: "PACS".into(),
            calling_ae_title: "AORTA".into(),
            timeout: Duration::from_secs(30),
            tls: None,
        };
        let t0 = Instant::now();
        let e = query(&nowhere, &us("2026")).expect_err("a bad date");
        assert!(matches!(e, WorklistError::Query(_)) && t0.elapsed() < Duration::from_secs(1), "{e}");
        assert!(e.to_string().starts_with("worklist query: scheduled date \"2026\""), "{e}");
    }

    /// A C-FIND-RSP command set.
    fn rsp(status: u16, responding_to: u16, has_identifier: bool, comment: Option<&str>) -> Vec<u8> {
        let mut cmd = InMemDicomObject::new_empty();
        put_value(&mut cmd, tags::AFFECTED_SOP_CLASS_UID, VR::UI, MODALITY_WORKLIST_FIND);
        put_value(&mut cmd, tags::COMMAND_FIELD, VR::US, C_FIND_RSP);
        put_value(&mut cmd, tags::MESSAGE_ID_BEING_RESPONDED_TO, VR::US, responding_to);
        put_value(&mut cmd, tags::COMMAND_DATA_SET_TYPE, VR::US, if has_identifier { 0x0000_u16 } else { NO_DATA_SET });
        put_value(&mut cmd, tags::STATUS, VR::US, status);
        if let Some(c) = comment {
            put_value(&mut cmd, tags::ERROR_COMMENT, VR::LO, c);
        }
        command_bytes(cmd).expect("command")
    }

    /// `rsp`, then `change` applied to its command set.
    fn rsp_with(change: impl FnOnce(&mut InMemDicomObject)) -> Vec<u8> {
        let ts = implicit();
        let mut cmd = InMemDicomObject::read_dataset_with_ts(rsp(0xFF00, 1, true, None).as_slice(), &ts).expect("rsp");
        change(&mut cmd);
        cmd.take_element(tags::COMMAND_GROUP_LENGTH).expect("group length");
        command_bytes(cmd).expect("command")
    }

    #[test]
    fn response_command_sets_are_checked() {
        assert_eq!(
            find_rsp(&rsp(0xFF00, 1, true, None)),
            Ok(Answer { status: 0xFF00, has_identifier: true, comment: None })
        );
        assert_eq!(find_rsp(&rsp(0, 1, false, None)), Ok(Answer { status: 0, has_identifier: false, comment: None }));
        assert_eq!(
            find_rsp(&rsp(0xA700, 1, false, Some("disk full "))),
            Ok(Answer { status: 0xA700, has_identifier: false, comment: Some("disk full".into()) })
        );
        let error = |bytes: Vec<u8>| find_rsp(&bytes).expect_err("malformed");
        assert_eq!(error(rsp(0, 2, false, None)), "answers message 2, not our C-FIND-RQ (1)");
        let e = error(rsp_with(|c| put_value(c, tags::COMMAND_FIELD, VR::US, 0x8001_u16)));
        assert_eq!(e, "command field 0x8001, not C-FIND-RSP (0x8020)");
        let e = error(rsp_with(|c| drop(c.take_element(tags::COMMAND_FIELD))));
        assert_eq!(e, "no Command Field (0000,0100)");
        let e = error(rsp_with(|c| drop(c.take_element(tags::MESSAGE_ID_BEING_RESPONDED_TO))));
        assert_eq!(e, "no Message ID Being Responded To (0000,0120)");
        assert_eq!(error(rsp_with(|c| drop(c.take_element(tags::STATUS)))), "no Status (0000,0900)");
        let e = error(rsp_with(|c| drop(c.take_element(tags::COMMAND_DATA_SET_TYPE))));
        assert_eq!(e, "no Command Data Set Type (0000,0800)");
        let e = error(rsp_with(|c| put_value(c, tags::AFFECTED_SOP_CLASS_UID, VR::UI, "1.2.840.10008.5.1.4.1.2.2.1")));
        assert!(e.starts_with("Affected SOP Class \"1.2.840.10008.5.1.4.1.2.2.1\", not the Modality Worklist"), "{e}");
        assert!(error(vec![0, 0, 0, 1, 0xff]).starts_with("the command set does not parse"));
        let e = WorklistError::Failed { status: 0xA700, comment: Some("disk full".into()) }.to_string();
        assert_eq!(e, "the PACS failed the worklist query: status 0xA700 (refused: out of resources): disk full");
        let e = WorklistError::Failed { status: 0xC001, comment: None }.to_string();
        assert_eq!(e, "the PACS failed the worklist query: status 0xC001 (unable to process)");
    }

    /// A PDV on presentation context `id`.
    fn pdv(id: u8, value_type: PDataValueType, is_last: bool, data: &[u8]) -> PDataValue {
        PDataValue { presentation_context_id: id, value_type, is_last, data: data.to_vec() }
    }

    fn pdata(values: Vec<PDataValue>) -> Pdu {
        Pdu::PData { data: values }
    }

    /// A pending C-FIND-RSP with `item`, command and identifier each in its own PDU.
    fn pending(id: u8, ts: &TransferSyntax, item: &WorklistItem) -> Vec<Pdu> {
        vec![
            pdata(vec![pdv(id, PDataValueType::Command, true, &rsp(0xFF00, 1, true, None))]),
            pdata(vec![pdv(id, PDataValueType::Data, true, &encode(&entry(item), ts))]),
        ]
    }

    fn success(id: u8) -> Pdu {
        pdata(vec![pdv(id, PDataValueType::Command, true, &rsp(0, 1, false, None))])
    }

    type Script = Box<dyn FnOnce(&TransferSyntax, u8) -> Vec<Pdu> + Send>;

    /// An SCP for one association, in a thread: offers `offer` (Implicit VR Little Endian only
    /// when `implicit_only`), reads the C-FIND-RQ, answers with what `script` makes for the
    /// accepted transfer syntax and presentation context (nothing: it hangs up), then waits for
    /// the release. The thread returns the request's identifier.
    fn scripted(
        offer: &'static str,
        implicit_only: bool,
        script: Script,
    ) -> (Pacs, std::thread::JoinHandle<Option<InMemDicomObject>>) {
        let listener = TcpListener::bind("127.0.0.1:0").expect("bind");
        let address = listener.local_addr().expect("address").to_string();
        let scp = std::thread::spawn(move || {
            let (stream, _) = listener.accept().ok()?;
            let mut options = ServerAssociationOptions::new()
                .accept_any()
                .with_abstract_syntax(offer)
                .read_timeout(Duration::from_secs(10))
                .write_timeout(Duration::from_secs(10));
            if implicit_only {
                options = options.with_transfer_syntax(IMPLICIT_LE);
            }
            let mut association = options.establish(stream).ok()?;
            let context = association
                .presentation_contexts()
                .iter()
                .find(|c| c.reason == PresentationContextResultReason::Acceptance)?
                .clone();
            let ts = TransferSyntaxRegistry.get(&context.transfer_syntax)?;
            let (mut data, mut data_done) = (Vec::new(), false);
            while !data_done {
                let Ok(Pdu::PData { data: values }) = association.receive() else { return None };
                for v in values.into_iter().filter(|v| v.value_type == PDataValueType::Data) {
                    data.extend_from_slice(&v.data);
                    data_done |= v.is_last;
                }
            }
            let request = InMemDicomObject::read_dataset_with_ts(data.as_slice(), ts).ok()?;
            let pdus = script(ts, context.id);
            if pdus.is_empty() {
                return Some(request);
            }
            for pdu in pdus {
                if association.send(&pdu).is_err() {
                    break;
                }
            }
            if let Ok(Pdu::ReleaseRQ) = association.receive() {
                let _ = association.send(&Pdu::ReleaseRP);
            }
            Some(request)
        });
        let pacs = Pacs {
            address,
            called_ae_title: "MOCK".into(),
            calling_ae_title: "AORTA".into(),
            timeout: Duration::from_secs(10),
            tls: None,
        };
        (pacs, scp)
    }

    #[test]
    fn an_answer_split_across_pdus_gives_its_items_in_either_transfer_syntax() {
        for implicit_only in [false, true] {
            let (a, b) = (mueller("20261223"), other(2, "US", "20261223", "AORTA_ROBOT1"));
            let (a2, b2) = (a.clone(), b.clone());
            let script: Script = Box::new(move |ts, id| {
                let (command, data) = (rsp(0xFF00, 1, true, None), encode(&entry(&a2), ts));
                let (c1, c2) = command.split_at(10);
                let (d1, d2) = data.split_at(data.len() / 2);
                vec![
                    pdata(vec![pdv(id, PDataValueType::Command, false, c1)]),
                    pdata(vec![pdv(id, PDataValueType::Command, true, c2), pdv(id, PDataValueType::Data, false, d1)]),
                    pdata(vec![
                        pdv(id, PDataValueType::Data, true, d2),
                        pdv(id, PDataValueType::Command, true, &rsp(0xFF01, 1, true, None)),
                        pdv(id, PDataValueType::Data, true, &encode(&entry(&b2), ts)),
                    ]),
                    success(id),
                ]
            });
            let (pacs, scp) = scripted(MODALITY_WORKLIST_FIND, implicit_only, script);
            let q = WorklistQuery { station_ae_title: "AORTA_ROBOT1".into(), ..us("20261223") };
            assert_eq!(query(&pacs, &q).expect("the query"), vec![a, b], "implicit only: {implicit_only}");
            let request = scp.join().expect("the SCP").expect("the SCP got the request");
            let steps = request.element(tags::SCHEDULED_PROCEDURE_STEP_SEQUENCE).expect("sequence").items();
            let [step] = steps.expect("items") else { panic!("one step item") };
            assert_eq!(str_of(step, tags::MODALITY), "US");
            assert_eq!(str_of(step, tags::SCHEDULED_PROCEDURE_STEP_START_DATE), "20261223");
            assert_eq!(str_of(step, tags::SCHEDULED_STATION_AE_TITLE), "AORTA_ROBOT1");
        }
    }

    #[test]
    fn malformed_refusing_or_endless_answers_are_errors_that_say_why() {
        let run = |offer: &'static str, script: Script| {
            let (pacs, scp) = scripted(offer, false, script);
            let e = query(&pacs, &us("20261223")).expect_err("an error");
            let _ = scp.join();
            e
        };
        let item = mueller("20261223");
        let e = run(
            MODALITY_WORKLIST_FIND,
            Box::new(|_, id| vec![pdata(vec![pdv(id, PDataValueType::Command, true, &rsp(0, 7, false, None))])]),
        );
        assert!(
            matches!(&e, WorklistError::Response(m) if m == "C-FIND-RSP 1: answers message 7, not our C-FIND-RQ (1)"),
            "{e}"
        );
        let e = run(
            MODALITY_WORKLIST_FIND,
            Box::new(|_, id| vec![pdata(vec![pdv(id, PDataValueType::Command, true, &rsp(0xFF00, 1, false, None))])]),
        );
        assert!(
            matches!(&e, WorklistError::Response(m) if m.contains("pending (0xFF00) but carries no identifier")),
            "{e}"
        );
        let e = run(
            MODALITY_WORKLIST_FIND,
            Box::new(|_, id| {
                vec![pdata(vec![pdv(id, PDataValueType::Command, true, &rsp(0xA700, 1, false, Some("out of memory")))])]
            }),
        );
        assert!(
            matches!(&e, WorklistError::Failed { status: 0xA700, comment: Some(c) } if c == "out of memory"),
            "{e}"
        );
        let e =
            run(MODALITY_WORKLIST_FIND, Box::new(|_, id| vec![pdata(vec![pdv(id, PDataValueType::Data, true, b"x")])]));
        assert!(
            matches!(&e, WorklistError::Response(m) if m.contains("a data set fragment where its command set was expected")),
            "{e}"
        );
        let e = run(
            MODALITY_WORKLIST_FIND,
            Box::new(|_, _| vec![pdata(vec![pdv(9, PDataValueType::Command, true, b"x")])]),
        );
        assert!(matches!(&e, WorklistError::Response(m) if m.contains("presentation context 9")), "{e}");
        let e = run(
            MODALITY_WORKLIST_FIND,
            Box::new(|_, _| {
                let source = dicom_ul::pdu::AbortRQSource::ServiceUser;
                vec![Pdu::AbortRQ { source }]
            }),
        );
        assert!(matches!(&e, WorklistError::Response(m) if m.contains("the PACS aborted the association")), "{e}");
        let garbage = |_: &TransferSyntax, id| {
            vec![
                pdata(vec![pdv(id, PDataValueType::Command, true, &rsp(0xFF00, 1, true, None))]),
                pdata(vec![pdv(id, PDataValueType::Data, true, b"\x10\x00\x10\x00PN\xff")]),
            ]
        };
        let e = run(MODALITY_WORKLIST_FIND, Box::new(garbage));
        assert!(
            matches!(&e, WorklistError::Response(m) if m.starts_with("C-FIND-RSP 1: the identifier does not parse")),
            "{e}"
        );
        let huge = |_: &TransferSyntax, id| {
            let mut pdus = vec![pdata(vec![pdv(id, PDataValueType::Command, true, &rsp(0xFF00, 1, true, None))])];
            pdus.extend((0..5).map(|_| pdata(vec![pdv(id, PDataValueType::Data, false, &[0; 16000])])));
            pdus
        };
        let e = run(MODALITY_WORKLIST_FIND, Box::new(huge));
        assert!(
            matches!(&e, WorklistError::Response(m) if m == "C-FIND-RSP 1: its identifier is over 65536 bytes"),
            "{e}"
        );
        let endless = move |ts: &TransferSyntax, id| {
            let mut pdus: Vec<Pdu> = (0..=MAX_ITEMS).flat_map(|_| pending(id, ts, &item)).collect();
            pdus.push(success(id));
            pdus
        };
        let e = run(MODALITY_WORKLIST_FIND, Box::new(endless));
        assert!(matches!(&e, WorklistError::Response(m) if m.contains("more than 1000 worklist items")), "{e}");
        // Hanging up mid-answer: the association broke.
        let e = run(MODALITY_WORKLIST_FIND, Box::new(|_, _| vec![]));
        assert!(
            matches!(&e, WorklistError::Association { message, .. } if message.starts_with("reading C-FIND-RSP 1")),
            "{e}"
        );
        // An SCP without the worklist.
        let e = run(uids::VERIFICATION, Box::new(|_, _| vec![]));
        assert!(matches!(e, WorklistError::NotAccepted), "{e}");
        // Nobody listening.
        let closed = TcpListener::bind("127.0.0.1:0").expect("bind").local_addr().expect("address");
        let pacs = Pacs {
            address: closed.to_string(),
            called_ae_title: "NOBODY".into(),
            calling_ae_title: "AORTA".into(),
            timeout: Duration::from_secs(5),
            tls: None,
        };
        let e = query(&pacs, &WorklistQuery::default()).expect_err("refused");
        assert!(e.to_string().starts_with(&format!("association with NOBODY@{closed}: ")), "{e}");
    }
}
