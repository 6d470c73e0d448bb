//! Clinic integration in the gateway (DESIGN §10): each exam's DICOM objects (`aorta_dicom`)
//! made from the report the gateway keeps, with the best frame it keeps and the measurement's
//! frames it records ([`CineRecorder`]); the settings of the PACS it sends them to and of the
//! worklist it asks ([`PacsSettings`], `[service.pacs]`).
//!
//! Why the gateway: it already holds what the objects and the audit need — every exam's
//! report and best frame, the users who started them, the audit log and the dashboard that
//! shows the status. A separate exporter would have to keep all of that a second time.
//!
//! Pure: no sockets, no clock; the service's sender thread drives the outbox.

use std::collections::VecDeque;

use aorta_dicom::{Cine, Device, ExamDocument, Findings, Patient, RgbImage};
use serde_json::Value;

/// Frames the cine keeps at most (the latest): 3 s at 30 Hz, about one pulse cycle and more.
pub const CINE_MAX_FRAMES: usize = 90;
/// A gap between frames longer than this starts a new cine (the probe moved on), s.
const CINE_GAP_S: f64 = 0.5;

/// `[service.pacs]`: where the exams' objects go, how they are made, and the worklist.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PacsSettings {
    /// Send every exam's objects after its report (`false`: they are still made and kept,
    /// for `aorta dicom export --exam`).
    pub enabled: bool,
    /// The outbox: the objects not yet stored in the PACS, and every object's status (SQLite).
    pub outbox: String,
    /// The PACS's DICOM address, `host:port`.
    pub address: String,
    /// Its AE title.
    pub called_ae_title: String,
    /// Ours.
    pub calling_ae_title: String,
    /// Connection, read and write timeout of an association, s.
    pub timeout_s: f64,
    /// Wait after the first failed send, s (doubled after each further failure).
    pub first_retry_s: f64,
    /// Longest wait between sends, s.
    pub max_retry_s: f64,
    /// The UID root: `2.25` (UUID-derived UIDs) or the site's registered root (≤ 30 characters).
    pub uid_root: String,
    /// Institution Name in every object; empty: none.
    pub institution: String,
    /// Device Serial Number: which robot cell.
    pub device_serial: String,
    /// Ask the PACS's modality worklist (C-FIND) for the dashboard's patient list.
    pub worklist: bool,
    /// The worklist's Modality to match (`US`); empty: any.
    pub worklist_modality: String,
    /// The worklist's Scheduled Station AE Title to match; empty: any.
    pub worklist_station: String,
    /// TLS for the associations (PS3.15 B.1): the CA that signed the PACS's certificate (PEM);
    /// empty: plain TCP.
    pub tls_ca: String,
    /// Our certificate (PEM) when the PACS asks for one; empty: none.
    pub tls_certificate: String,
    /// Its private key (PEM).
    pub tls_private_key: String,
    /// The name the PACS's certificate carries; empty: the host of `address`.
    pub tls_server_name: String,
}

impl Default for PacsSettings {
    fn default() -> Self {
        Self {
            enabled: false,
            outbox: ".aorta/dicom-outbox.sqlite".into(),
            address: "127.0.0.1:4242".into(),
            called_ae_title: "ORTHANC".into(),
            calling_ae_title: "AORTA".into(),
            timeout_s: 10.0,
            first_retry_s: 2.0,
            max_retry_s: 300.0,
            uid_root: "2.25".into(),
            institution: String::new(),
            device_serial: "cell0".into(),
            worklist: false,
            worklist_modality: "US".into(),
            worklist_station: String::new(),
            tls_ca: String::new(),
            tls_certificate: String::new(),
            tls_private_key: String::new(),
            tls_server_name: String::new(),
        }
    }
}

fn ae_title(key: &str, ae: &str) -> Result<(), String> {
    if ae.trim().is_empty() || ae.len() > 16 || !ae.is_ascii() || ae.contains('\\') || ae.chars().any(char::is_control)
    {
        return Err(format!("pacs.{key} = {ae:?}: an AE title is 1 to 16 ASCII characters without a backslash"));
    }
    Ok(())
}

impl PacsSettings {
    /// Checks every key; the error names it.
    pub fn validate(&self) -> Result<(), String> {
        if self.outbox.trim().is_empty() {
            return Err("pacs.outbox must name a file".into());
        }
        let (host, port) = self
            .address
            .rsplit_once(':')
            .ok_or_else(|| format!("pacs.address = {:?}: want host:port", self.address))?;
        if host.is_empty() || port.parse::<u16>().map_or(true, |p| p == 0) {
            return Err(format!("pacs.address = {:?}: want host:port with a port 1–65535", self.address));
        }
        ae_title("called_ae_title", &self.called_ae_title)?;
        ae_title("calling_ae_title", &self.calling_ae_title)?;
        if !(self.timeout_s.is_finite() && (0.5..=120.0).contains(&self.timeout_s)) {
            return Err(format!("pacs.timeout_s = {} must be within [0.5, 120]", self.timeout_s));
        }
        self.retry().validate().map_err(|e| e.to_string().replace("DICOM outbox: ", "pacs."))?;
        aorta_dicom::UidScheme::new(&self.uid_root).map_err(|e| format!("pacs.uid_root: {e}"))?;
        if self.device_serial.trim().is_empty() || self.device_serial.len() > 64 {
            return Err(format!("pacs.device_serial = {:?}: 1 to 64 characters", self.device_serial));
        }
        if self.institution.len() > 64 {
            return Err("pacs.institution: at most 64 characters (DICOM LO)".into());
        }
        if self.worklist_modality.len() > 16 || self.worklist_station.len() > 16 {
            return Err("pacs.worklist_modality and pacs.worklist_station: at most 16 characters".into());
        }
        if self.tls_ca.is_empty() && !(self.tls_certificate.is_empty() && self.tls_private_key.is_empty()) {
            return Err("pacs.tls_certificate and pacs.tls_private_key need pacs.tls_ca (TLS is off without it)".into());
        }
        if self.tls_certificate.is_empty() != self.tls_private_key.is_empty() {
            return Err("pacs.tls_certificate and pacs.tls_private_key go together".into());
        }
        Ok(())
    }

    /// The outbox's retry settings.
    pub fn retry(&self) -> aorta_dicom::outbox::RetrySettings {
        aorta_dicom::outbox::RetrySettings { first_retry_s: self.first_retry_s, max_retry_s: self.max_retry_s }
    }

    /// The name the PACS's certificate must carry.
    pub fn tls_server_name(&self) -> &str {
        if self.tls_server_name.is_empty() {
            self.address.rsplit_once(':').map_or(self.address.as_str(), |(h, _)| h)
        } else {
            &self.tls_server_name
        }
    }

    /// The robot cell as the objects' equipment and the SR's observer device.
    pub fn device(&self) -> Device {
        Device {
            manufacturer: "aorta project".into(),
            model: "aorta robotic ultrasound screening".into(),
            serial_number: self.device_serial.clone(),
            software_version: format!("aorta {}", env!("CARGO_PKG_VERSION")),
            institution: (!self.institution.is_empty()).then(|| self.institution.clone()),
        }
    }
}

/// The frames of the measuring phase, for the exam's cine: kept while the planner says
/// `measuring`, the latest continuous run (a gap over 0.5 s starts again), at most
/// [`CINE_MAX_FRAMES`].
#[derive(Debug, Default)]
pub struct CineRecorder {
    exam_id: String,
    measuring: bool,
    frames: VecDeque<(f64, Vec<u8>)>,
    size: (u32, u32),
    mm_per_px: f64,
    /// The width of the latest frame, mm: the preview's pixel spacing follows from it.
    width_mm: Option<f64>,
}

impl CineRecorder {
    /// The planner's status; a new exam starts an empty cine.
    pub fn status(&mut self, exam_id: &str, state: &str) {
        if exam_id != self.exam_id {
            *self = CineRecorder { exam_id: exam_id.to_owned(), ..CineRecorder::default() };
        }
        self.measuring = state == "measuring";
    }

    /// Whether frames are wanted now (the service subscribes `us/frame` only then).
    pub fn wants_frames(&self) -> bool {
        self.measuring && !self.exam_id.is_empty()
    }

    /// A frame (acquired at `t_s`): kept while measuring when its geometry is sane.
    pub fn frame(&mut self, t_s: f64, width: u32, height: u32, mm_per_px: f64, pixels: &[u8]) {
        let sane = mm_per_px.is_finite() && mm_per_px > 0.0;
        if !(self.wants_frames() && sane) || width == 0 || pixels.len() != width as usize * height as usize {
            return;
        }
        self.width_mm = Some(mm_per_px * f64::from(width));
        let broken = self.frames.back().is_some_and(|(t, _)| t_s <= *t || t_s.is_nan() || t_s - t > CINE_GAP_S);
        if broken || self.size != (width, height) || (mm_per_px - self.mm_per_px).abs() > 1e-9 {
            self.frames.clear();
            (self.size, self.mm_per_px) = ((width, height), mm_per_px);
        }
        if self.frames.len() == CINE_MAX_FRAMES {
            self.frames.pop_front();
        }
        self.frames.push_back((t_s, pixels.to_vec()));
    }

    /// The cine of `exam_id` (taken: once per report), and the width of its frames in mm.
    pub fn take(&mut self, exam_id: &str) -> (Option<Cine>, Option<f64>) {
        if exam_id != self.exam_id {
            return (None, None);
        }
        let width_mm = self.width_mm;
        let frames: Vec<(f64, Vec<u8>)> = std::mem::take(&mut self.frames).into();
        if frames.len() < 2 {
            return (None, width_mm);
        }
        let span_s = frames[frames.len() - 1].0 - frames[0].0;
        let cine = Cine {
            width: self.size.0,
            height: self.size.1,
            mm_per_px: self.mm_per_px,
            frame_time_ms: span_s / (frames.len() - 1) as f64 * 1000.0,
            frames: frames.into_iter().map(|(_, p)| p).collect(),
        };
        (Some(cine), width_mm)
    }
}

/// The best frame's JPEG (the preview with its overlay) as RGB, its spacing from the frame
/// width in mm.
pub fn best_frame_rgb(jpeg: &[u8], width_mm: f64) -> Result<RgbImage, String> {
    use zune_jpeg::zune_core::colorspace::ColorSpace;
    use zune_jpeg::zune_core::options::DecoderOptions;
    let options = DecoderOptions::default().jpeg_set_out_colorspace(ColorSpace::RGB);
    let mut decoder = zune_jpeg::JpegDecoder::new_with_options(std::io::Cursor::new(jpeg), options);
    let rgb = decoder.decode().map_err(|e| format!("the best frame's JPEG: {e}"))?;
    let (width, height) = decoder.dimensions().ok_or("the best frame's JPEG has no size")?;
    if rgb.len() != width * height * 3 || width == 0 {
        return Err(format!("the best frame's JPEG decoded to {} bytes for {width} × {height} px", rgb.len()));
    }
    Ok(RgbImage { width: width as u32, height: height as u32, mm_per_px: width_mm / width as f64, rgb })
}

/// The exam document of a gateway report (`aorta_proto::json::exam_report`'s view), for an
/// exam that measured; `None` for one that did not (there is nothing to file).
pub fn exam_document(
    report: &Value,
    patient: Patient,
    device: Device,
    best_frame: Option<RgbImage>,
    cine: Option<Cine>,
) -> Result<Option<ExamDocument>, String> {
    let exam_id = report["exam_id"].as_str().filter(|s| !s.is_empty()).ok_or("the report has no exam_id")?;
    if report["outcome"] != "measured" {
        return Ok(None);
    }
    let number = |key: &str| report[key].as_f64().filter(|v| v.is_finite() && *v > 0.0);
    let (Some(mec), Some(minor)) = (number("mec_diameter_mm"), number("minor_diameter_mm")) else {
        return Ok(None);
    };
    let text = |key: &str| report[key].as_str().map(str::to_owned).ok_or(format!("the report has no {key}"));
    let started_ns = report["started_ns"].as_u64().ok_or("the report has no started_ns")?;
    let classification = text("classification")?;
    Ok(Some(ExamDocument {
        exam_key: exam_id.to_owned(),
        // Study ID is SH (≤ 16 characters): the exam ID's tail is unique enough within a site.
        study_id: exam_id.chars().rev().take(16).collect::<Vec<_>>().into_iter().rev().collect(),
        started_ns,
        patient,
        device,
        findings: Findings {
            mec_diameter_mm: mec,
            minor_diameter_mm: minor,
            classification: dicom_class(&classification),
            recommendation: text("recommendation")?,
        },
        best_frame,
        cine,
    }))
}

/// An outbox object as the API shows it.
pub fn object_json(o: &aorta_dicom::outbox::OutboxObject) -> Value {
    serde_json::json!({
        "object": o.file_name,
        "sop_class_uid": o.sop_class_uid,
        "sop_instance_uid": o.sop_instance_uid,
        "state": o.delivery.as_str(),
        "attempts": o.attempts,
        "queued_ns": o.queued_ns,
        "next_attempt_ns": (o.delivery == aorta_dicom::outbox::Delivery::Pending).then_some(o.next_attempt_ns),
        "answered_ns": o.answered_ns,
        "status": o.status,
        "detail": o.detail,
        "bytes": o.bytes,
    })
}

/// A worklist item as the API shows it (and as the exam keeps its patient).
pub fn worklist_json(i: &aorta_dicom::worklist::WorklistItem) -> Value {
    serde_json::json!({
        "source": "worklist",
        "patient_name": i.patient_name,
        "patient_id": i.patient_id,
        "issuer_of_patient_id": i.issuer_of_patient_id,
        "birth_date": i.birth_date,
        "sex": i.sex,
        "accession_number": i.accession_number,
        "requested_procedure_id": i.requested_procedure_id,
        "requested_procedure_description": i.requested_procedure_description,
        "study_instance_uid": i.study_instance_uid,
        "scheduled_station_ae_title": i.scheduled_station_ae_title,
        "scheduled_start_date": i.scheduled_start_date,
        "scheduled_start_time": i.scheduled_start_time,
        "modality": i.modality,
        "scheduled_procedure_step_id": i.scheduled_procedure_step_id,
        "scheduled_procedure_step_description": i.scheduled_procedure_step_description,
    })
}

/// The patient of an exam: the worklist's identifiers when the exam came from it, else the
/// pseudonym (DESIGN §9: no personal data without a worklist).
pub fn patient(worklist_item: Option<&Value>, pseudonym: &str) -> Patient {
    let Some(i) = worklist_item else {
        return Patient { id: pseudonym.to_owned(), ..Patient::default() };
    };
    let field = |k: &str| i[k].as_str().map(str::trim).filter(|s| !s.is_empty()).map(str::to_owned);
    Patient {
        id: field("patient_id").unwrap_or_else(|| pseudonym.to_owned()),
        name: field("patient_name"),
        birth_date: field("birth_date"),
        sex: field("sex"),
        accession_number: field("accession_number"),
        study_instance_uid: field("study_instance_uid"),
    }
}

/// `YYYY-MM-DD hh:mm:ss UTC` of a time in ns since the Unix epoch.
pub fn utc_text(ns: u64) -> String {
    let (d, (h, m, s, _)) = aorta_proto::calendar::utc_from_unix_ns(ns);
    format!("{:04}-{:02}-{:02} {h:02}:{m:02}:{s:02} UTC", d.year, d.month, d.day)
}

/// The guideline the recommendation follows, as the printed report names it.
pub const GUIDELINE: &str = "Classes of DESIGN \u{a7}7 (normal < 25 mm, ectatic 25\u{2013}29.9 mm, aneurysm \u{2265} 30 mm); \
     intervals as the UK NHS AAA Screening Programme and the 2024 ESVS guideline.";

/// The printable report (one A4 PDF page) of a gateway report with its `patient` and
/// `pacs` status (the device), printed as `printed`.
pub fn printable_report(
    report: &Value,
    best_jpeg: Option<&[u8]>,
    pacs: &Value,
    printed: &str,
) -> Result<Vec<u8>, String> {
    let text = |v: &Value| v.as_str().unwrap_or_default().to_owned();
    let patient = &report["patient"];
    let exam_id = text(&report["exam_id"]);
    if exam_id.is_empty() {
        return Err("the report has no exam_id".into());
    }
    let started = report["started_ns"].as_u64().map(utc_text).unwrap_or_else(|| "unknown".into());
    let patient_id = patient["patient_id"].as_str().map_or_else(|| text(&report["patient_pseudonym"]), str::to_owned);
    let name = patient["patient_name"].as_str().filter(|s| !s.is_empty()).map(|n| n.replace('^', ", "));
    let accession = patient["accession_number"].as_str().filter(|s| !s.is_empty());
    let number = |key: &str| report[key].as_f64().filter(|v| v.is_finite() && *v > 0.0);
    let device =
        format!("aorta robotic ultrasound screening, cell {}", pacs["device_serial"].as_str().unwrap_or("(unnamed)"));
    let institution = pacs["institution"].as_str().filter(|s| !s.is_empty());
    let (outcome, reason) = (text(&report["outcome"]), text(&report["reason"]));
    let (classification, recommendation) = (text(&report["classification"]), text(&report["recommendation"]));
    let software = format!("aorta {}", env!("CARGO_PKG_VERSION"));
    let r = crate::report_pdf::ReportPdf {
        title: "Abdominal aortic aneurysm screening",
        institution,
        patient_name: name.as_deref(),
        patient_id: &patient_id,
        accession_number: accession,
        exam_id: &exam_id,
        exam_time: &started,
        outcome: &outcome,
        reason: &reason,
        best_frame_jpeg: best_jpeg,
        mec_diameter_mm: number("mec_diameter_mm"),
        minor_diameter_mm: number("minor_diameter_mm"),
        classification: &classification,
        recommendation: &recommendation,
        guideline: GUIDELINE,
        device: &device,
        software_version: &software,
        generated: printed,
    };
    crate::report_pdf::render(&r).map_err(|e| e.to_string())
}

/// The report's class name (`AneurysmSmall`, the protocol's enum) as the objects write it
/// (`aneurysm-small`).
fn dicom_class(class: &str) -> String {
    let mut out = String::new();
    for (i, c) in class.chars().enumerate() {
        if c.is_ascii_uppercase() && i > 0 {
            out.push('-');
        }
        out.push(c.to_ascii_lowercase());
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn settings_name_the_key_at_fault() {
        PacsSettings::default().validate().unwrap();
        let cases = [
            (PacsSettings { address: "pacs".into(), ..PacsSettings::default() }, "pacs.address"),
            (PacsSettings { address: "pacs:0".into(), ..PacsSettings::default() }, "pacs.address"),
            (PacsSettings { called_ae_title: "A".repeat(17), ..PacsSettings::default() }, "called_ae_title"),
            (PacsSettings { timeout_s: f64::NAN, ..PacsSettings::default() }, "pacs.timeout_s"),
            (PacsSettings { first_retry_s: 0.0, ..PacsSettings::default() }, "first_retry_s"),
            (PacsSettings { uid_root: "1.2.x".into(), ..PacsSettings::default() }, "pacs.uid_root"),
            (PacsSettings { tls_certificate: "c.pem".into(), ..PacsSettings::default() }, "need pacs.tls_ca"),
        ];
        for (s, key) in cases {
            let e = s.validate().unwrap_err();
            assert!(e.contains(key), "{key}: {e}");
        }
        let s = PacsSettings { address: "pacs.clinic:2762".into(), ..PacsSettings::default() };
        assert_eq!(s.tls_server_name(), "pacs.clinic");
    }

    #[test]
    fn the_cine_is_the_latest_run_of_measuring_frames() {
        let mut c = CineRecorder::default();
        c.status("EX-1", "refining");
        c.frame(0.0, 4, 2, 0.5, &[1; 8]);
        assert!(!c.wants_frames());
        c.status("EX-1", "measuring");
        for i in 0..5 {
            c.frame(1.0 + f64::from(i) / 30.0, 4, 2, 0.5, &[i as u8; 8]);
        }
        // A gap: the probe moved; the cine starts again.
        for i in 0..(CINE_MAX_FRAMES + 10) {
            c.frame(3.0 + i as f64 / 30.0, 4, 2, 0.5, &[7; 8]);
        }
        c.frame(9.0, 4, 2, 0.5, &[1; 7]);
        assert_eq!(c.take("EX-2"), (None, None), "another exam's");
        let (cine, width_mm) = c.take("EX-1");
        let cine = cine.unwrap();
        assert_eq!(cine.frames.len(), CINE_MAX_FRAMES);
        assert!((cine.frame_time_ms - 1000.0 / 30.0).abs() < 1e-6, "{}", cine.frame_time_ms);
        assert_eq!((cine.width, cine.height, cine.mm_per_px, width_mm), (4, 2, 0.5, Some(2.0)));
        assert_eq!(c.take("EX-1").0, None, "taken once");
    }

    #[test]
    fn a_completed_report_makes_a_document_and_an_aborted_one_none() {
        let report = json!({
            "exam_id": "EX-20261223-0001", "outcome": "measured", "mec_diameter_mm": 31.2,
            "minor_diameter_mm": 29.8, "classification": "AneurysmSmall",
            "recommendation": "Small AAA: ultrasound every 12 months.", "started_ns": 1_797_943_726_500_000_000u64,
        });
        let patient = Patient { id: "P017".into(), ..Patient::default() };
        let doc =
            exam_document(&report, patient.clone(), PacsSettings::default().device(), None, None).unwrap().unwrap();
        assert_eq!(doc.findings.classification, "aneurysm-small");
        assert_eq!(doc.study_id, "EX-20261223-0001");
        assert!(aorta_dicom::exam_objects(&doc, &aorta_dicom::UidScheme::new("2.25").unwrap()).is_ok());
        let mut aborted = report.clone();
        aborted["outcome"] = json!("aborted");
        assert_eq!(exam_document(&aborted, patient.clone(), PacsSettings::default().device(), None, None), Ok(None));
        let mut broken = report;
        broken["started_ns"] = json!("soon");
        let e = exam_document(&broken, patient, PacsSettings::default().device(), None, None).unwrap_err();
        assert!(e.contains("started_ns"), "{e}");
        assert!(best_frame_rgb(b"not a jpeg", 100.0).unwrap_err().contains("JPEG"));
    }
}
