//! The DICOM objects of one screening exam (DESIGN §10, "Clinic integration"), so that the
//! result reaches a clinic's PACS and any DICOM viewer:
//!
//! * **Ultrasound Image Storage** of the best frame, with the segmentation overlay (the aorta's
//!   outline, its enclosing circle, ellipse and the image-centre cross) **burned in** — RGB, and
//!   flagged `BurnedInAnnotation = YES`, Image Type `DERIVED` — so every viewer shows what the
//!   robot measured; the pixel spacing is in the US Region Calibration module (physical delta
//!   per pixel in cm, as ultrasound images carry it).
//! * **Ultrasound Multi-frame Image Storage** of the measurement's pulse cycle (cine): the raw
//!   grayscale frames the measurement used, with their frame time.
//! * **Enhanced SR** with the measurements: the enclosing-circle and obliquity-corrected
//!   diameters (`NUM`, mm in UCUM), the screening class and the recommendation, the robot and
//!   its software as the observer device, and references to both images. The codes are listed
//!   in [`codes`].
//!
//! One UID scheme ([`UidScheme`]) gives the study, series and instances of an exam stable UIDs,
//! so exporting the same exam twice yields the same objects (a PACS stores it once). The patient
//! is the exam's pseudonym unless a worklist supplied real identifiers ([`Patient`]).
//!
//! [`store`] sends them to a PACS (C-STORE), [`worklist`] asks its modality worklist (C-FIND),
//! both over [`net`]'s associations (TCP or TLS); [`outbox`] keeps what is still to be sent.
//! The rest is pure: no sockets, no clock — the exam's time comes in with the exam.

pub mod codes;
mod document;
mod image;
mod modules;
pub mod net;
pub mod outbox;
mod sr;
pub mod store;
pub mod uid;
pub mod worklist;

pub use document::{
    Cine, Device, DicomError, DicomFile, DicomInstance, ExamDocument, Findings, ObjectKind, Patient, RgbImage,
    date_time_utc,
};
pub use uid::UidScheme;

/// Reads a DICOM file (Part 10, with its file meta information).
pub fn open_file(path: &std::path::Path) -> Result<DicomFile, DicomError> {
    dicom_object::open_file(path).map_err(|e| DicomError::Input(format!("{}: {e}", path.display())))
}

/// The exam's objects: the best frame and the cine where the exam has them, and the SR (which
/// references them).
pub fn exam_objects(doc: &ExamDocument, uids: &UidScheme) -> Result<Vec<DicomInstance>, DicomError> {
    document::check(doc)?;
    let mut out = Vec::new();
    if let Some(frame) = &doc.best_frame {
        out.push(image::best_frame(doc, uids, frame)?);
    }
    if let Some(cine) = &doc.cine {
        out.push(image::cine(doc, uids, cine)?);
    }
    let referenced: Vec<sr::Referenced> = out
        .iter()
        .map(|i| sr::Referenced { kind: i.kind, class: i.sop_class_uid, instance: i.sop_instance_uid.clone() })
        .collect();
    out.push(sr::report(doc, uids, &referenced)?);
    Ok(out)
}
