//! What an exam's objects are made from, what comes out, and what can go wrong.

use dicom_object::{FileDicomObject, InMemDicomObject};

/// What can go wrong building an exam's objects; each names the input at fault.
#[derive(Debug, thiserror::Error)]
pub enum DicomError {
    /// An input value is missing, not finite or out of range.
    #[error("{0}")]
    Input(String),
    /// The configured UID root is not a valid DICOM UID prefix.
    #[error("UID root {root:?}: {why}")]
    UidRoot {
        /// The root as configured.
        root: String,
        /// What is wrong with it.
        why: String,
    },
    /// dicom-rs refused to build the object.
    #[error("building the {what}: {message}")]
    Build {
        /// Which object.
        what: &'static str,
        /// dicom-rs' message.
        message: String,
    },
}

/// Who the exam was of. Without a worklist, the pseudonym is both the patient ID and the name
/// (no personal data leaves the system, DESIGN §9).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Patient {
    /// Patient ID (0010,0020): the pseudonym, or the worklist's ID.
    pub id: String,
    /// Patient's Name (0010,0010) in DICOM PN form (`Family^Given`); `None`: the pseudonym as
    /// the family name (`P017^`).
    pub name: Option<String>,
    /// Patient's Birth Date (0010,0030), `YYYYMMDD`; `None`: empty (unknown).
    pub birth_date: Option<String>,
    /// Patient's Sex (0010,0040): `M`, `F` or `O`; `None`: empty (unknown).
    pub sex: Option<String>,
    /// Accession Number (0008,0050) from the worklist; `None`: empty.
    pub accession_number: Option<String>,
    /// The order's Study Instance UID (0020,000D) from the worklist: the exam's objects join the
    /// study the order made; `None`: the UID scheme's.
    pub study_instance_uid: Option<String>,
}

/// The robot and its software: the SR's observer device and every object's equipment.
#[derive(Clone, Debug, PartialEq)]
pub struct Device {
    /// Manufacturer (0008,0070).
    pub manufacturer: String,
    /// Manufacturer's Model Name (0008,1090).
    pub model: String,
    /// Device Serial Number (0018,1000): which robot cell.
    pub serial_number: String,
    /// Software Versions (0018,1020).
    pub software_version: String,
    /// Institution Name (0008,0080), when configured.
    pub institution: Option<String>,
}

/// What the exam found (the planner's report).
#[derive(Clone, Debug, PartialEq)]
pub struct Findings {
    /// Minimum-enclosing-circle diameter (the thesis' measurement), mm.
    pub mec_diameter_mm: f64,
    /// Obliquity-corrected diameter (ellipse minor axis), mm.
    pub minor_diameter_mm: f64,
    /// The screening class (`normal`, `ectatic`, `aneurysm-small`, `aneurysm-medium`,
    /// `aneurysm-large`).
    pub classification: String,
    /// The recommendation the report gives.
    pub recommendation: String,
}

/// An 8-bit RGB picture (the best frame with its overlay), row-major, 3 bytes per pixel.
#[derive(Clone, Debug, PartialEq)]
pub struct RgbImage {
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// Isotropic pixel spacing, mm.
    pub mm_per_px: f64,
    /// `width × height × 3` bytes.
    pub rgb: Vec<u8>,
}

/// The measurement's frames: 8-bit grayscale B-mode, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Cine {
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// Isotropic pixel spacing, mm.
    pub mm_per_px: f64,
    /// Time between frames, ms.
    pub frame_time_ms: f64,
    /// Each `width × height` bytes.
    pub frames: Vec<Vec<u8>>,
}

/// One exam, everything its objects need.
#[derive(Clone, Debug, PartialEq)]
pub struct ExamDocument {
    /// What makes the exam's UIDs: its exam ID (`EX-…`), or for a simulated exam
    /// `sim:<patient>:<seed>`.
    pub exam_key: String,
    /// The exam's ID as the study's Study ID (0020,0010), at most 16 characters.
    pub study_id: String,
    /// When the exam started, ns since the Unix epoch (UTC).
    pub started_ns: u64,
    /// Who.
    pub patient: Patient,
    /// The robot.
    pub device: Device,
    /// What it found.
    pub findings: Findings,
    /// The best frame with its overlay, when the exam kept one.
    pub best_frame: Option<RgbImage>,
    /// The measurement's pulse cycle, when the exam kept it.
    pub cine: Option<Cine>,
}

/// Which object of an exam.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ObjectKind {
    /// Ultrasound Image Storage: the best frame with the overlay burned in.
    BestFrame,
    /// Ultrasound Multi-frame Image Storage: the measurement's cine.
    Cine,
    /// Enhanced SR: the measurements.
    Report,
}

impl ObjectKind {
    /// The file name `aorta dicom export` gives it.
    pub fn file_name(self) -> &'static str {
        match self {
            ObjectKind::BestFrame => "best-frame.dcm",
            ObjectKind::Cine => "cine.dcm",
            ObjectKind::Report => "report-sr.dcm",
        }
    }
}

/// A DICOM file as read back (with its file meta information).
pub type DicomFile = FileDicomObject<InMemDicomObject>;

/// One object, ready to write (`object.write_to_file`) or send.
pub struct DicomInstance {
    /// Which.
    pub kind: ObjectKind,
    /// SOP Class UID.
    pub sop_class_uid: &'static str,
    /// SOP Instance UID.
    pub sop_instance_uid: String,
    /// The object with its file meta information (Explicit VR Little Endian).
    pub object: FileDicomObject<InMemDicomObject>,
}

/// Checks what the objects are made from; errors name the field.
pub(crate) fn check(doc: &ExamDocument) -> Result<(), DicomError> {
    let f = &doc.findings;
    for (name, v) in [("mec_diameter_mm", f.mec_diameter_mm), ("minor_diameter_mm", f.minor_diameter_mm)] {
        if !(v.is_finite() && v > 0.0 && v < 200.0) {
            return Err(DicomError::Input(format!("findings.{name} = {v} is not a diameter in (0, 200) mm")));
        }
    }
    if crate::codes::class(&f.classification).is_none() {
        return Err(DicomError::Input(format!(
            "findings.classification {:?} is not one of normal, ectatic, aneurysm-small, aneurysm-medium, aneurysm-large",
            f.classification
        )));
    }
    if doc.patient.id.trim().is_empty() {
        return Err(DicomError::Input("patient.id is empty".into()));
    }
    if let Some(uid) = &doc.patient.study_instance_uid {
        let components_ok = uid
            .split('.')
            .all(|c| !c.is_empty() && c.bytes().all(|b| b.is_ascii_digit()) && (c == "0" || !c.starts_with('0')));
        if uid.len() > 64 || !components_ok {
            return Err(DicomError::Input(format!("patient.study_instance_uid {uid:?} is not a DICOM UID")));
        }
    }
    if doc.study_id.chars().count() > 16 {
        return Err(DicomError::Input(format!("study_id {:?} is longer than 16 characters", doc.study_id)));
    }
    if let Some(b) = &doc.best_frame {
        check_size("best_frame", b.width, b.height, b.mm_per_px, b.rgb.len(), 3)?;
    }
    if let Some(c) = &doc.cine {
        if c.frames.is_empty() {
            return Err(DicomError::Input("cine.frames is empty".into()));
        }
        if !(c.frame_time_ms.is_finite() && c.frame_time_ms > 0.0) {
            return Err(DicomError::Input(format!("cine.frame_time_ms = {} is not positive", c.frame_time_ms)));
        }
        for (i, frame) in c.frames.iter().enumerate() {
            check_size(&format!("cine.frames[{i}]"), c.width, c.height, c.mm_per_px, frame.len(), 1)?;
        }
    }
    Ok(())
}

/// A picture's size and spacing against its bytes.
fn check_size(
    what: &str,
    width: u32,
    height: u32,
    mm_per_px: f64,
    len: usize,
    samples: usize,
) -> Result<(), DicomError> {
    if !(1..=4096).contains(&width) || !(1..=4096).contains(&height) {
        return Err(DicomError::Input(format!("{what}: {width} × {height} px is outside 1..4096")));
    }
    if !(mm_per_px.is_finite() && mm_per_px > 0.0 && mm_per_px < 10.0) {
        return Err(DicomError::Input(format!("{what}: mm_per_px = {mm_per_px} is not in (0, 10)")));
    }
    let want = width as usize * height as usize * samples;
    if len != want {
        return Err(DicomError::Input(format!("{what}: {len} bytes for {width} × {height} × {samples} (want {want})")));
    }
    Ok(())
}

/// DICOM date (`YYYYMMDD`) and time (`HHMMSS.ffffff`) of `ns` since the Unix epoch, UTC.
pub fn date_time_utc(ns: u64) -> (String, String) {
    let (d, (h, m, s, us)) = aorta_proto::calendar::utc_from_unix_ns(ns);
    (format!("{:04}{:02}{:02}", d.year, d.month, d.day), format!("{h:02}{m:02}{s:02}.{us:06}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dates_and_times_are_utc_civil() {
        assert_eq!(date_time_utc(0), ("19700101".into(), "000000.000000".into()));
        // 2026-12-22T12:48:46.5Z
        assert_eq!(date_time_utc(1_797_943_726_500_000_000), ("20261222".into(), "124846.500000".into()));
        // A leap day.
        assert_eq!(date_time_utc(951_782_400_000_000_000).0, "20000229");
    }
}
