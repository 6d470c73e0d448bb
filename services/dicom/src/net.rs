//! The association with a PACS (the upper layer of PS3.8, by dicom-ul), over plain TCP or over
//! TLS (PS3.15 B.1, the Basic TLS Secure Transport Connection Profile: TLS 1.2 or 1.3, the
//! PACS's certificate checked against the clinic's CA, our own certificate when the PACS asks
//! for one), and the DIMSE message framing that C-STORE ([`crate::store`]) and C-FIND
//! ([`crate::worklist`]) share: command sets in Implicit VR Little Endian with their group
//! length (PS3.7 6.3.1, E.1), data sets in the negotiated transfer syntax.
//!
//! With `store` and `worklist`, this is the crate's network code (blocking sockets with
//! timeouts, like a service module); the rest of the crate is pure.

use std::io::Write;
use std::net::TcpStream;
use std::sync::Arc;
use std::time::Duration;

use dicom_core::dictionary::{DataDictionary, DataDictionaryEntry};
use dicom_core::{DataElement, PrimitiveValue, Tag, VR};
use dicom_dictionary_std::StandardDataDictionary;
use dicom_dictionary_std::tags;
use dicom_object::InMemDicomObject;
use dicom_transfer_syntax_registry::entries::IMPLICIT_VR_LITTLE_ENDIAN;
use dicom_ul::association::client::TlsStream;
use dicom_ul::pdu::{PDataValue, PDataValueType, PresentationContextNegotiated};
use dicom_ul::{ClientAssociation, ClientAssociationOptions, Pdu};

/// Implicit VR Little Endian: every command set is in it (PS3.7 6.3.1), every SCP takes it.
pub const IMPLICIT_LE: &str = "1.2.840.10008.1.2";

/// Where to send or ask: the PACS's DICOM address, the AE titles, and TLS when the PACS has it.
#[derive(Clone, Debug)]
pub struct Pacs {
    /// `host:port` of its SCP.
    pub address: String,
    /// Its AE title (the called AE).
    pub called_ae_title: String,
    /// Ours (the calling AE).
    pub calling_ae_title: String,
    /// Connection, read and write timeout.
    pub timeout: Duration,
    /// TLS for the association; `None`: plain TCP.
    pub tls: Option<Tls>,
}

/// A TLS client configuration for DICOM associations.
#[derive(Clone, Debug)]
pub struct Tls {
    /// rustls' configuration (the CA to trust, our certificate if any).
    pub config: Arc<rustls::ClientConfig>,
    /// The name the PACS's certificate must carry (a DNS name or an IP address).
    pub server_name: String,
}

/// Why a TLS configuration could not be made.
#[derive(Debug, thiserror::Error)]
#[error("DICOM TLS: {0}")]
pub struct TlsError(String);

impl Tls {
    /// A configuration trusting the CA certificates of `ca_pem`, presenting `identity`
    /// (certificate chain PEM, private key PEM) when given, checking that the PACS's
    /// certificate names `server_name`.
    pub fn from_pem(ca_pem: &[u8], identity: Option<(&[u8], &[u8])>, server_name: &str) -> Result<Tls, TlsError> {
        use rustls::pki_types::pem::PemObject;
        use rustls::pki_types::{CertificateDer, PrivateKeyDer, ServerName};
        ServerName::try_from(server_name.to_owned())
            .map_err(|e| TlsError(format!("server name {server_name:?}: {e}")))?;
        let mut roots = rustls::RootCertStore::empty();
        let mut n = 0;
        for cert in CertificateDer::pem_slice_iter(ca_pem) {
            let cert = cert.map_err(|e| TlsError(format!("CA certificates: {e}")))?;
            roots.add(cert).map_err(|e| TlsError(format!("CA certificate {}: {e}", n + 1)))?;
            n += 1;
        }
        if n == 0 {
            return Err(TlsError("the CA file holds no PEM certificate".into()));
        }
        // ring: the provider zenoh's TLS already builds (aws-lc-rs, with post-quantum key
        // exchange, would be a second C crypto library; DCMTK-based PACS offer no PQ groups).
        #[allow(deprecated)]
        let provider = Arc::new(rustls::crypto::ring::default_provider());
        let builder = rustls::ClientConfig::builder_with_provider(provider)
            .with_safe_default_protocol_versions()
            .map_err(|e| TlsError(e.to_string()))?
            .with_root_certificates(roots);
        let config = match identity {
            None => builder.with_no_client_auth(),
            Some((chain, key)) => {
                let chain = CertificateDer::pem_slice_iter(chain)
                    .collect::<Result<Vec<_>, _>>()
                    .map_err(|e| TlsError(format!("our certificate: {e}")))?;
                if chain.is_empty() {
                    return Err(TlsError("our certificate file holds no PEM certificate".into()));
                }
                let key = PrivateKeyDer::from_pem_slice(key).map_err(|e| TlsError(format!("our private key: {e}")))?;
                builder.with_client_auth_cert(chain, key).map_err(|e| TlsError(format!("our certificate: {e}")))?
            }
        };
        Ok(Tls { config: Arc::new(config), server_name: server_name.to_owned() })
    }
}

/// An established association, over TCP or TLS.
pub(crate) enum Link {
    Tcp(ClientAssociation<TcpStream>),
    Tls(Box<ClientAssociation<TlsStream>>),
}

/// One abstract syntax and the transfer syntaxes proposed for it.
pub(crate) type Proposal<'a> = (&'a str, &'a [&'a str]);

impl Link {
    /// Opens an association with `pacs` proposing `proposals`; the error says why not.
    pub(crate) fn open(pacs: &Pacs, proposals: &[Proposal<'_>]) -> Result<Link, String> {
        let mut options = ClientAssociationOptions::new()
            .calling_ae_title(pacs.calling_ae_title.as_str())
            .called_ae_title(pacs.called_ae_title.as_str())
            .connection_timeout(pacs.timeout)
            .read_timeout(pacs.timeout)
            .write_timeout(pacs.timeout);
        for (abstract_syntax, syntaxes) in proposals {
            options = options.with_presentation_context(*abstract_syntax, syntaxes.to_vec());
        }
        // No Nagle: a command set and a small response are single short writes.
        let link = match &pacs.tls {
            None => options.establish(pacs.address.as_str()).map(|mut a| {
                let _ = a.inner_stream().set_nodelay(true);
                Link::Tcp(a)
            }),
            Some(tls) => options
                .tls_config(tls.config.clone())
                .server_name(&tls.server_name)
                .establish_tls(pacs.address.as_str())
                .map(|mut a| {
                    let _ = a.inner_stream().get_ref().set_nodelay(true);
                    Link::Tls(Box::new(a))
                }),
        };
        link.map_err(|e| causes(&e))
    }

    /// The presentation contexts the PACS answered.
    pub(crate) fn contexts(&self) -> &[PresentationContextNegotiated] {
        match self {
            Link::Tcp(a) => a.presentation_contexts(),
            Link::Tls(a) => a.presentation_contexts(),
        }
    }

    fn send(&mut self, pdu: &Pdu) -> Result<(), String> {
        match self {
            Link::Tcp(a) => a.send(pdu),
            Link::Tls(a) => a.send(pdu),
        }
        .map_err(|e| e.to_string())
    }

    fn receive(&mut self) -> Result<Pdu, String> {
        match self {
            Link::Tcp(a) => a.receive(),
            Link::Tls(a) => a.receive(),
        }
        .map_err(|e| e.to_string())
    }

    /// Sends a command set (one PDV) and, when given, its data set (split into PDUs).
    pub(crate) fn send_message(&mut self, context: u8, command: Vec<u8>, data: Option<&[u8]>) -> Result<(), String> {
        self.send(&Pdu::PData {
            data: vec![PDataValue {
                presentation_context_id: context,
                value_type: PDataValueType::Command,
                is_last: true,
                data: command,
            }],
        })?;
        let Some(data) = data else { return Ok(()) };
        let written = match self {
            Link::Tcp(a) => {
                let mut w = a.send_pdata(context);
                w.write_all(data).and_then(|()| w.finish())
            }
            Link::Tls(a) => {
                let mut w = a.send_pdata(context);
                w.write_all(data).and_then(|()| w.finish())
            }
        };
        written.map_err(|e| e.to_string())
    }

    /// Reads one DIMSE message: its command set and, when the command says one follows, its
    /// data set's bytes (at most `max_data_bytes`).
    pub(crate) fn receive_message(
        &mut self,
        max_data_bytes: usize,
    ) -> Result<(InMemDicomObject, Option<Vec<u8>>), String> {
        let (mut command, mut data) = (Vec::new(), Vec::new());
        let (mut command_done, mut data_done) = (false, false);
        let mut parsed: Option<InMemDicomObject> = None;
        loop {
            if let Some(cmd) = parsed.take() {
                let has_data = command_u16(&cmd, tags::COMMAND_DATA_SET_TYPE) != Some(0x0101);
                if !has_data {
                    return Ok((cmd, None));
                }
                if data_done {
                    return Ok((cmd, Some(data)));
                }
                parsed = Some(cmd);
            }
            match self.receive()? {
                Pdu::PData { data: values } => {
                    for v in values {
                        match v.value_type {
                            PDataValueType::Command if !command_done => {
                                command.extend_from_slice(&v.data);
                                command_done = v.is_last;
                            }
                            PDataValueType::Data if command_done => {
                                if data.len() + v.data.len() > max_data_bytes {
                                    return Err(format!("a data set over {max_data_bytes} bytes"));
                                }
                                data.extend_from_slice(&v.data);
                                data_done = v.is_last;
                            }
                            kind => return Err(format!("an unexpected {kind:?} fragment")),
                        }
                    }
                    if command_done && parsed.is_none() {
                        check_lengths(&command, false)
                            .map_err(|e| format!("a command set that does not parse: {e}"))?;
                        let ts = IMPLICIT_VR_LITTLE_ENDIAN.erased();
                        let cmd = InMemDicomObject::read_dataset_with_ts(command.as_slice(), &ts)
                            .map_err(|e| format!("a command set that does not parse: {e}"))?;
                        parsed = Some(cmd);
                    }
                }
                Pdu::AbortRQ { source } => return Err(format!("the PACS aborted the association ({source:?})")),
                other => return Err(format!("unexpected {other:?}")),
            }
        }
    }

    /// Releases the association.
    pub(crate) fn release(self) -> Result<(), String> {
        match self {
            Link::Tcp(a) => a.release(),
            Link::Tls(a) => a.release(),
        }
        .map_err(|e| e.to_string())
    }
}

/// An error with its causes (dicom-ul's errors say "could not connect" and keep the why in
/// their source).
pub(crate) fn causes(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut source = e.source();
    while let Some(cause) = source {
        s.push_str(": ");
        s.push_str(&cause.to_string());
        source = cause.source();
    }
    s
}

/// Puts one element into `obj`.
pub(crate) fn element(obj: &mut InMemDicomObject, tag: Tag, vr: VR, value: impl Into<PrimitiveValue>) {
    obj.put(DataElement::new(tag, vr, value.into()));
}

/// The command set's bytes with its group length (PS3.7 E.1).
pub(crate) fn command_bytes(mut cmd: InMemDicomObject) -> Result<Vec<u8>, String> {
    let ts = IMPLICIT_VR_LITTLE_ENDIAN.erased();
    let mut body = Vec::new();
    cmd.write_dataset_with_ts(&mut body, &ts).map_err(|e| e.to_string())?;
    element(&mut cmd, tags::COMMAND_GROUP_LENGTH, VR::UL, body.len() as u32);
    let mut out = Vec::new();
    cmd.write_dataset_with_ts(&mut out, &ts).map_err(|e| e.to_string())?;
    Ok(out)
}

/// Checks that no element of a Little Endian data set declares more bytes than the data set
/// holds (PS3.5 7.1): dicom-parser allocates what a header declares before reading it, up to
/// 4 GiB. Sequences and items are walked into; Implicit VR tells a sequence by the dictionary,
/// as the parser does.
pub(crate) fn check_lengths(bytes: &[u8], explicit_vr: bool) -> Result<(), String> {
    let u16_at = |p: usize| bytes.get(p..p + 2).map(|b| u16::from_le_bytes([b[0], b[1]]));
    let u32_at = |p: usize| bytes.get(p..p + 4).map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]));
    let mut pos = 0;
    while pos < bytes.len() {
        let cut = || format!("it ends inside the element header at byte {pos}");
        let tag = Tag(u16_at(pos).ok_or_else(cut)?, u16_at(pos + 2).ok_or_else(cut)?);
        let (header, length, walk_into) = if tag.group() == 0xFFFE {
            // An item (its data set follows) or a delimiter.
            (8, u32_at(pos + 4).ok_or_else(cut)?, true)
        } else if explicit_vr {
            match bytes.get(pos + 4..pos + 6).ok_or_else(cut)? {
                vr @ (b"OB" | b"OD" | b"OF" | b"OL" | b"OV" | b"OW" | b"SQ" | b"SV" | b"UC" | b"UN" | b"UR" | b"UT"
                | b"UV") => (12, u32_at(pos + 8).ok_or_else(cut)?, vr == b"SQ"),
                _ => (8, u32::from(u16_at(pos + 6).ok_or_else(cut)?), false),
            }
        } else {
            let sequence = StandardDataDictionary.by_tag(tag).map(|e| e.vr().relaxed()) == Some(VR::SQ);
            (8, u32_at(pos + 4).ok_or_else(cut)?, sequence)
        };
        let body = pos + header;
        let left = bytes.len().saturating_sub(body);
        if length != u32::MAX && length as usize > left {
            return Err(format!(
                "({:04X},{:04X}) declares {length} bytes, {left} are left",
                tag.group(),
                tag.element()
            ));
        }
        pos = if walk_into || length == u32::MAX { body } else { body + length as usize };
    }
    Ok(())
}

/// A `u16` element of a command set.
pub(crate) fn command_u16(cmd: &InMemDicomObject, tag: Tag) -> Option<u16> {
    cmd.element(tag).ok().and_then(|e| e.to_int::<u16>().ok())
}

/// The Error Comment of a response, when it has one.
pub(crate) fn error_comment(cmd: &InMemDicomObject) -> Option<String> {
    cmd.element(tags::ERROR_COMMENT).ok().and_then(|e| e.to_str().ok()).map(|s| s.trim().to_owned())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tls_configuration_names_what_is_wrong_with_its_files() {
        let e = Tls::from_pem(b"", None, "pacs.clinic").unwrap_err().to_string();
        assert!(e.contains("no PEM certificate"), "{e}");
        let e = Tls::from_pem(b"-----BEGIN CERTIFICATE-----\nnot base64\n-----END CERTIFICATE-----\n", None, "pacs")
            .unwrap_err()
            .to_string();
        assert!(e.contains("CA certificates"), "{e}");
        let e = Tls::from_pem(b"", None, "not a name!").unwrap_err().to_string();
        assert!(e.contains("server name"), "{e}");
    }

    #[test]
    fn a_command_set_carries_its_group_length() {
        let mut cmd = InMemDicomObject::new_empty();
        element(&mut cmd, tags::COMMAND_FIELD, VR::US, 0x0020_u16);
        element(&mut cmd, tags::MESSAGE_ID, VR::US, 7_u16);
        let bytes = command_bytes(cmd).unwrap();
        let ts = IMPLICIT_VR_LITTLE_ENDIAN.erased();
        let back = InMemDicomObject::read_dataset_with_ts(bytes.as_slice(), &ts).unwrap();
        let length = back.element(tags::COMMAND_GROUP_LENGTH).unwrap().to_int::<u32>().unwrap();
        // Group length (12 bytes) + command field and message id (10 bytes each).
        assert_eq!(length as usize, bytes.len() - 12);
        assert_eq!(command_u16(&back, tags::MESSAGE_ID), Some(7));
    }
}
