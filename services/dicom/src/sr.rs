//! The Enhanced SR (PS3.3 A.35.2): the exam's measurements as a content tree.
//!
//! ```text
//! CONTAINER  Vascular Ultrasound Procedure Report (SEPARATE)
//! ├─ HAS OBS CONTEXT  Observer Type = Device; Device Observer UID, Name, Manufacturer, Model, Serial
//! ├─ CONTAINS NUM  Diameter = d mm
//! │   ├─ HAS CONCEPT MOD  Finding Site = Abdominal aorta
//! │   ├─ HAS CONCEPT MOD  Measurement Method = Minimum enclosing circle diameter
//! │   └─ INFERRED FROM  IMAGE (Source of Measurement) the best frame, the cine
//! ├─ CONTAINS NUM  Diameter = d mm … Method = Ellipse minor axis (obliquity-corrected)
//! ├─ CONTAINS CODE  Finding = Normal | Ectatic abdominal aorta | Abdominal aortic aneurysm
//! ├─ CONTAINS CODE  Screening classification = the class
//! └─ CONTAINS TEXT  Recommendation
//! ```

use dicom_core::VR;
use dicom_dictionary_std::{tags, uids};
use dicom_object::InMemDicomObject;

use crate::codes::{self, Code};
use crate::document::{DicomError, DicomInstance, ExamDocument, ObjectKind, date_time_utc};
use crate::image::{BEST_FRAME_SERIES, CINE_SERIES, REPORT_SERIES};
use crate::modules::{code_item, common, ds, finish, put, put_seq};
use crate::uid::UidScheme;

/// A content item with its relationship, value type and concept name.
fn item(relationship: &str, value_type: &str, concept: Code) -> InMemDicomObject {
    let mut i = InMemDicomObject::new_empty();
    put(&mut i, tags::RELATIONSHIP_TYPE, VR::CS, relationship);
    put(&mut i, tags::VALUE_TYPE, VR::CS, value_type);
    put_seq(&mut i, tags::CONCEPT_NAME_CODE_SEQUENCE, vec![code_item(concept)]);
    i
}

fn code_value(relationship: &str, concept: Code, value: Code) -> InMemDicomObject {
    let mut i = item(relationship, "CODE", concept);
    put_seq(&mut i, tags::CONCEPT_CODE_SEQUENCE, vec![code_item(value)]);
    i
}

fn text(relationship: &str, concept: Code, value: &str) -> InMemDicomObject {
    let mut i = item(relationship, "TEXT", concept);
    put(&mut i, tags::TEXT_VALUE, VR::UT, value);
    i
}

fn image_ref(class: &str, instance: &str) -> InMemDicomObject {
    let mut i = item("INFERRED FROM", "IMAGE", codes::SOURCE_OF_MEASUREMENT);
    let mut r = InMemDicomObject::new_empty();
    put(&mut r, tags::REFERENCED_SOP_CLASS_UID, VR::UI, class);
    put(&mut r, tags::REFERENCED_SOP_INSTANCE_UID, VR::UI, instance);
    put_seq(&mut i, tags::REFERENCED_SOP_SEQUENCE, vec![r]);
    i
}

/// A diameter in mm, at the abdominal aorta, by `method`, measured on `images`.
fn diameter(mm: f64, method: Code, images: &[Referenced]) -> InMemDicomObject {
    let mut i = item("CONTAINS", "NUM", codes::DIAMETER);
    let mut value = InMemDicomObject::new_empty();
    put(&mut value, tags::NUMERIC_VALUE, VR::DS, &ds(mm));
    put_seq(&mut value, tags::MEASUREMENT_UNITS_CODE_SEQUENCE, vec![code_item(codes::MM)]);
    put_seq(&mut i, tags::MEASURED_VALUE_SEQUENCE, vec![value]);
    let mut children = vec![
        code_value("HAS CONCEPT MOD", codes::FINDING_SITE, codes::ABDOMINAL_AORTA),
        code_value("HAS CONCEPT MOD", codes::MEASUREMENT_METHOD, method),
    ];
    children.extend(images.iter().map(|r| image_ref(r.class, &r.instance)));
    put_seq(&mut i, tags::CONTENT_SEQUENCE, children);
    i
}

/// An image object of the exam the report refers to.
pub struct Referenced {
    /// Which.
    pub kind: ObjectKind,
    /// Its SOP Class UID.
    pub class: &'static str,
    /// Its SOP Instance UID.
    pub instance: String,
}

/// The SR of `doc`, referring to `images` (the best frame, the cine).
pub fn report(doc: &ExamDocument, uids: &UidScheme, images: &[Referenced]) -> Result<DicomInstance, DicomError> {
    let class = uids::ENHANCED_SR_STORAGE;
    let f = &doc.findings;
    let (class_code, finding) = codes::class(&f.classification)
        .ok_or_else(|| DicomError::Input(format!("findings.classification {:?} is unknown", f.classification)))?;
    let mut obj = InMemDicomObject::new_empty();
    let uid = common(&mut obj, doc, uids, class, "SR", REPORT_SERIES);
    put(&mut obj, tags::SERIES_DESCRIPTION, VR::LO, "Aortic diameter report");
    // SR Document Series.
    put_seq(&mut obj, tags::REFERENCED_PERFORMED_PROCEDURE_STEP_SEQUENCE, Vec::new());
    // SR Document General.
    let (date, time) = date_time_utc(doc.started_ns);
    put(&mut obj, tags::INSTANCE_NUMBER, VR::IS, "1");
    put(&mut obj, tags::CONTENT_DATE, VR::DA, &date);
    put(&mut obj, tags::CONTENT_TIME, VR::TM, &time);
    put(&mut obj, tags::COMPLETION_FLAG, VR::CS, "COMPLETE");
    put(&mut obj, tags::VERIFICATION_FLAG, VR::CS, "UNVERIFIED");
    put_seq(&mut obj, tags::PERFORMED_PROCEDURE_CODE_SEQUENCE, Vec::new());
    if !images.is_empty() {
        let series = images
            .iter()
            .map(|r| {
                let number = if r.kind == ObjectKind::Cine { CINE_SERIES } else { BEST_FRAME_SERIES };
                let mut s = InMemDicomObject::new_empty();
                put(&mut s, tags::SERIES_INSTANCE_UID, VR::UI, &uids.series(&doc.exam_key, number));
                let mut sop = InMemDicomObject::new_empty();
                put(&mut sop, tags::REFERENCED_SOP_CLASS_UID, VR::UI, r.class);
                put(&mut sop, tags::REFERENCED_SOP_INSTANCE_UID, VR::UI, &r.instance);
                put_seq(&mut s, tags::REFERENCED_SOP_SEQUENCE, vec![sop]);
                s
            })
            .collect();
        let mut study = InMemDicomObject::new_empty();
        put(&mut study, tags::STUDY_INSTANCE_UID, VR::UI, &crate::modules::study_uid(doc, uids));
        put_seq(&mut study, tags::REFERENCED_SERIES_SEQUENCE, series);
        put_seq(&mut obj, tags::PERTINENT_OTHER_EVIDENCE_SEQUENCE, vec![study]);
    }
    // The private coding scheme, declared.
    let mut scheme = InMemDicomObject::new_empty();
    put(&mut scheme, tags::CODING_SCHEME_DESIGNATOR, VR::SH, codes::PRIVATE_SCHEME);
    put(&mut scheme, tags::CODING_SCHEME_NAME, VR::ST, codes::PRIVATE_SCHEME_NAME);
    put(&mut scheme, tags::CODING_SCHEME_RESPONSIBLE_ORGANIZATION, VR::ST, &doc.device.manufacturer);
    put_seq(&mut obj, tags::CODING_SCHEME_IDENTIFICATION_SEQUENCE, vec![scheme]);
    // SR Document Content: the root container and its tree.
    put(&mut obj, tags::VALUE_TYPE, VR::CS, "CONTAINER");
    put_seq(&mut obj, tags::CONCEPT_NAME_CODE_SEQUENCE, vec![code_item(codes::TITLE)]);
    put(&mut obj, tags::CONTINUITY_OF_CONTENT, VR::CS, "SEPARATE");
    let d = &doc.device;
    let mut observer_uid = item("HAS OBS CONTEXT", "UIDREF", codes::DEVICE_OBSERVER_UID);
    put(&mut observer_uid, tags::UID, VR::UI, &uids.device(&d.serial_number));
    let content = vec![
        code_value("HAS OBS CONTEXT", codes::OBSERVER_TYPE, codes::DEVICE),
        observer_uid,
        text("HAS OBS CONTEXT", codes::DEVICE_OBSERVER_NAME, &format!("{} {}", d.model, d.serial_number)),
        text("HAS OBS CONTEXT", codes::DEVICE_OBSERVER_MANUFACTURER, &d.manufacturer),
        text("HAS OBS CONTEXT", codes::DEVICE_OBSERVER_MODEL, &d.model),
        text("HAS OBS CONTEXT", codes::DEVICE_OBSERVER_SERIAL, &d.serial_number),
        diameter(f.mec_diameter_mm, codes::ENCLOSING_CIRCLE, images),
        diameter(f.minor_diameter_mm, codes::ELLIPSE_MINOR_AXIS, images),
        code_value("CONTAINS", codes::FINDING, finding),
        code_value("CONTAINS", codes::SCREENING_CLASS, class_code),
        text("CONTAINS", codes::RECOMMENDATION, &f.recommendation),
    ];
    put_seq(&mut obj, tags::CONTENT_SEQUENCE, content);
    finish(obj, ObjectKind::Report, class, uid, uids)
}
