//! The modules every object of an exam shares (PS3.3): SOP Common, Patient, General Study,
//! General Series (its Modality), General Equipment; and the element helpers.

use dicom_core::value::DataSetSequence;
use dicom_core::{DataElement, PrimitiveValue, Tag, VR};
use dicom_dictionary_std::{tags, uids};
use dicom_object::{FileDicomObject, FileMetaTableBuilder, InMemDicomObject};

use crate::codes::Code;
use crate::document::{DicomError, DicomInstance, ExamDocument, ObjectKind, date_time_utc};
use crate::uid::UidScheme;

/// Puts a string-valued element (empty string: a present, empty Type 2 element).
pub fn put(obj: &mut InMemDicomObject, tag: Tag, vr: VR, value: &str) {
    let value = if value.is_empty() { PrimitiveValue::Empty } else { PrimitiveValue::from(value) };
    obj.put(DataElement::new(tag, vr, value));
}

/// Puts a multi-valued string element (`A\B\C`).
pub fn put_strs(obj: &mut InMemDicomObject, tag: Tag, vr: VR, values: &[&str]) {
    let strs = values.iter().map(|s| (*s).to_owned()).collect();
    obj.put(DataElement::new(tag, vr, PrimitiveValue::Strs(strs)));
}

/// Puts a value of a binary VR (US, UL, SL, FD, …).
pub fn put_value(obj: &mut InMemDicomObject, tag: Tag, vr: VR, value: impl Into<PrimitiveValue>) {
    obj.put(DataElement::new(tag, vr, value.into()));
}

/// Puts a sequence of `items` (none: a present, empty Type 2 sequence).
pub fn put_seq(obj: &mut InMemDicomObject, tag: Tag, items: Vec<InMemDicomObject>) {
    obj.put(DataElement::new(tag, VR::SQ, DataSetSequence::from(items)));
}

/// A Code Sequence Macro item.
pub fn code_item(c: Code) -> InMemDicomObject {
    let mut item = InMemDicomObject::new_empty();
    put(&mut item, tags::CODE_VALUE, VR::SH, c.value);
    put(&mut item, tags::CODING_SCHEME_DESIGNATOR, VR::SH, c.scheme);
    put(&mut item, tags::CODE_MEANING, VR::LO, c.meaning);
    item
}

/// Formats a decimal string (DS: at most 16 characters).
pub fn ds(v: f64) -> String {
    let mut s = format!("{v:.6}");
    while s.len() > 16 || (s.contains('.') && (s.ends_with('0') || s.ends_with('.'))) {
        s.pop();
    }
    s
}

/// The object's identity and the modules every object of the exam carries: SOP Common (UTF-8,
/// UTC), Patient, General Study, General Series (`modality`, series `series`), General
/// Equipment. Returns the SOP Instance UID.
pub fn common(
    obj: &mut InMemDicomObject,
    doc: &ExamDocument,
    uids: &UidScheme,
    sop_class_uid: &str,
    modality: &str,
    series: u32,
) -> String {
    let (date, time) = date_time_utc(doc.started_ns);
    let sop_instance_uid = uids.instance(&doc.exam_key, series, 1);
    // SOP Common.
    put(obj, tags::SPECIFIC_CHARACTER_SET, VR::CS, "ISO_IR 192");
    put(obj, tags::SOP_CLASS_UID, VR::UI, sop_class_uid);
    put(obj, tags::SOP_INSTANCE_UID, VR::UI, &sop_instance_uid);
    put(obj, tags::INSTANCE_CREATION_DATE, VR::DA, &date);
    put(obj, tags::INSTANCE_CREATION_TIME, VR::TM, &time);
    put(obj, tags::TIMEZONE_OFFSET_FROM_UTC, VR::SH, "+0000");
    // Patient.
    let p = &doc.patient;
    // Without a worklist name the pseudonym is the family name, in PN form (`P017^`).
    let name = p.name.clone().unwrap_or_else(|| format!("{}^", p.id));
    put(obj, tags::PATIENT_NAME, VR::PN, &name);
    put(obj, tags::PATIENT_ID, VR::LO, &p.id);
    put(obj, tags::PATIENT_BIRTH_DATE, VR::DA, p.birth_date.as_deref().unwrap_or_default());
    put(obj, tags::PATIENT_SEX, VR::CS, p.sex.as_deref().unwrap_or_default());
    // General Study.
    put(obj, tags::STUDY_INSTANCE_UID, VR::UI, &study_uid(doc, uids));
    put(obj, tags::STUDY_DATE, VR::DA, &date);
    put(obj, tags::STUDY_TIME, VR::TM, &time);
    put(obj, tags::REFERRING_PHYSICIAN_NAME, VR::PN, "");
    put(obj, tags::STUDY_ID, VR::SH, &doc.study_id);
    put(obj, tags::ACCESSION_NUMBER, VR::SH, p.accession_number.as_deref().unwrap_or_default());
    put(obj, tags::STUDY_DESCRIPTION, VR::LO, "Abdominal aortic aneurysm screening (robotic ultrasound)");
    // General Series.
    put(obj, tags::MODALITY, VR::CS, modality);
    put(obj, tags::SERIES_INSTANCE_UID, VR::UI, &uids.series(&doc.exam_key, series));
    put(obj, tags::SERIES_NUMBER, VR::IS, &series.to_string());
    put(obj, tags::SERIES_DATE, VR::DA, &date);
    put(obj, tags::SERIES_TIME, VR::TM, &time);
    // General Equipment.
    let d = &doc.device;
    put(obj, tags::MANUFACTURER, VR::LO, &d.manufacturer);
    put(obj, tags::MANUFACTURER_MODEL_NAME, VR::LO, &d.model);
    put(obj, tags::DEVICE_SERIAL_NUMBER, VR::LO, &d.serial_number);
    put(obj, tags::SOFTWARE_VERSIONS, VR::LO, &d.software_version);
    if let Some(i) = &d.institution {
        put(obj, tags::INSTITUTION_NAME, VR::LO, i);
    }
    sop_instance_uid
}

/// The object with its file meta information (Explicit VR Little Endian, this implementation's
/// class UID under the scheme's root).
pub fn finish(
    obj: InMemDicomObject,
    kind: ObjectKind,
    sop_class_uid: &'static str,
    sop_instance_uid: String,
    uids: &UidScheme,
) -> Result<DicomInstance, DicomError> {
    let meta = FileMetaTableBuilder::new()
        .transfer_syntax(uids::EXPLICIT_VR_LITTLE_ENDIAN)
        .implementation_class_uid(uids.device("aorta implementation"))
        .implementation_version_name(format!("AORTA_{}", env!("CARGO_PKG_VERSION")));
    let object: FileDicomObject<InMemDicomObject> =
        obj.with_meta(meta).map_err(|e| DicomError::Build { what: kind.file_name(), message: e.to_string() })?;
    Ok(DicomInstance { kind, sop_class_uid, sop_instance_uid, object })
}

/// The study's UID: the worklist's when it gave one, else the scheme's for this exam.
pub(crate) fn study_uid(doc: &ExamDocument, uids: &UidScheme) -> String {
    doc.patient.study_instance_uid.clone().unwrap_or_else(|| uids.study(&doc.exam_key))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decimal_strings_fit_sixteen_characters() {
        assert_eq!(ds(21.5), "21.5");
        assert_eq!(ds(20.0), "20");
        assert_eq!(ds(0.0153333333), "0.015333");
        assert_eq!(ds(123456789.123456), "123456789.123456");
        assert!(ds(1.0e15 / 3.0).len() <= 16);
    }

    use crate::{Device, Findings, Patient, exam_objects};

    fn doc(study_instance_uid: Option<&str>) -> ExamDocument {
        ExamDocument {
            exam_key: "EX-study".into(),
            study_id: "EX-study".into(),
            started_ns: 1_797_943_726_500_000_000,
            patient: Patient {
                id: "MRN-4711".into(),
                accession_number: Some("ACC-0001".into()),
                study_instance_uid: study_instance_uid.map(str::to_owned),
                ..Patient::default()
            },
            device: Device {
                manufacturer: "aorta project".into(),
                model: "test".into(),
                serial_number: "cell0".into(),
                software_version: "aorta test".into(),
                institution: None,
            },
            findings: Findings {
                mec_diameter_mm: 21.0,
                minor_diameter_mm: 20.0,
                classification: "normal".into(),
                recommendation: "Normal aortic diameter.".into(),
            },
            best_frame: None,
            cine: None,
        }
    }

    #[test]
    fn the_worklists_study_uid_is_the_studys_and_a_malformed_one_is_refused() {
        let uids = UidScheme::new("2.25").unwrap();
        let study = |d: &ExamDocument| {
            let o = exam_objects(d, &uids).unwrap();
            o[0].object.element(tags::STUDY_INSTANCE_UID).unwrap().to_str().unwrap().trim_end_matches('\0').to_owned()
        };
        assert_eq!(study(&doc(Some("1.2.826.0.1.3680043.10.1234.77"))), "1.2.826.0.1.3680043.10.1234.77");
        assert_eq!(study(&doc(None)), uids.study("EX-study"));
        for bad in ["1.2.03", "1..2", "1.2.x", &format!("1.{}", "2".repeat(64))] {
            let e = exam_objects(&doc(Some(bad)), &uids).err().unwrap().to_string();
            assert!(e.contains("study_instance_uid"), "{bad}: {e}");
        }
    }
}
