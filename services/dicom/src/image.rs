//! The two image objects: Ultrasound Image Storage (the best frame, overlay burned in) and
//! Ultrasound Multi-frame Image Storage (the measurement's cine). PS3.3 A.6 and A.7: Image
//! Pixel, US Image, US Region Calibration, and for the cine Multi-frame and Cine.

use dicom_core::{DataElement, PrimitiveValue, VR};
use dicom_dictionary_std::{tags, uids};
use dicom_object::InMemDicomObject;

use crate::document::{Cine, DicomError, DicomInstance, ExamDocument, ObjectKind, RgbImage, date_time_utc};
use crate::modules::{common, ds, finish, put, put_seq, put_strs, put_value};
use crate::uid::UidScheme;

/// Series numbers of the exam's objects.
pub const BEST_FRAME_SERIES: u32 = 1;
/// The cine's series.
pub const CINE_SERIES: u32 = 2;
/// The SR's series.
pub const REPORT_SERIES: u32 = 3;

/// Image Pixel and US Image for 8-bit pixels (`samples` 1: MONOCHROME2, 3: RGB, interleaved).
fn pixels(obj: &mut InMemDicomObject, width: u32, height: u32, samples: u16, data: Vec<u8>) {
    put_value(obj, tags::SAMPLES_PER_PIXEL, VR::US, samples);
    put(obj, tags::PHOTOMETRIC_INTERPRETATION, VR::CS, if samples == 3 { "RGB" } else { "MONOCHROME2" });
    if samples == 3 {
        put_value(obj, tags::PLANAR_CONFIGURATION, VR::US, 0_u16);
    }
    put_value(obj, tags::ROWS, VR::US, height as u16);
    put_value(obj, tags::COLUMNS, VR::US, width as u16);
    put_value(obj, tags::BITS_ALLOCATED, VR::US, 8_u16);
    put_value(obj, tags::BITS_STORED, VR::US, 8_u16);
    put_value(obj, tags::HIGH_BIT, VR::US, 7_u16);
    put_value(obj, tags::PIXEL_REPRESENTATION, VR::US, 0_u16);
    put(obj, tags::LOSSY_IMAGE_COMPRESSION, VR::CS, "00");
    obj.put(DataElement::new(tags::PIXEL_DATA, VR::OB, PrimitiveValue::from(data)));
}

/// US Region Calibration: one 2D tissue region over the whole image, its physical size per
/// pixel in cm (PS3.3 C.8.5.5: Physical Units 3 = cm).
fn region(obj: &mut InMemDicomObject, width: u32, height: u32, mm_per_px: f64) {
    let mut r = InMemDicomObject::new_empty();
    put_value(&mut r, tags::REGION_SPATIAL_FORMAT, VR::US, 1_u16);
    put_value(&mut r, tags::REGION_DATA_TYPE, VR::US, 1_u16);
    put_value(&mut r, tags::REGION_FLAGS, VR::UL, 0_u32);
    put_value(&mut r, tags::REGION_LOCATION_MIN_X0, VR::UL, 0_u32);
    put_value(&mut r, tags::REGION_LOCATION_MIN_Y0, VR::UL, 0_u32);
    put_value(&mut r, tags::REGION_LOCATION_MAX_X1, VR::UL, width - 1);
    put_value(&mut r, tags::REGION_LOCATION_MAX_Y1, VR::UL, height - 1);
    put_value(&mut r, tags::PHYSICAL_UNITS_X_DIRECTION, VR::US, 3_u16);
    put_value(&mut r, tags::PHYSICAL_UNITS_Y_DIRECTION, VR::US, 3_u16);
    put_value(&mut r, tags::PHYSICAL_DELTA_X, VR::FD, mm_per_px / 10.0);
    put_value(&mut r, tags::PHYSICAL_DELTA_Y, VR::FD, mm_per_px / 10.0);
    put_seq(obj, tags::SEQUENCE_OF_ULTRASOUND_REGIONS, vec![r]);
}

/// General Image: numbers, content time, orientation (none: a 2D fan), the image type.
fn general_image(obj: &mut InMemDicomObject, doc: &ExamDocument, image_type: &[&str]) {
    let (date, time) = date_time_utc(doc.started_ns);
    put(obj, tags::INSTANCE_NUMBER, VR::IS, "1");
    put(obj, tags::PATIENT_ORIENTATION, VR::CS, "");
    put(obj, tags::CONTENT_DATE, VR::DA, &date);
    put(obj, tags::CONTENT_TIME, VR::TM, &time);
    put_strs(obj, tags::IMAGE_TYPE, VR::CS, image_type);
    put(obj, tags::BODY_PART_EXAMINED, VR::CS, "ABDOMEN");
}

/// The best frame with the overlay burned in.
pub fn best_frame(doc: &ExamDocument, uids: &UidScheme, frame: &RgbImage) -> Result<DicomInstance, DicomError> {
    let class = uids::ULTRASOUND_IMAGE_STORAGE;
    let mut obj = InMemDicomObject::new_empty();
    let uid = common(&mut obj, doc, uids, class, "US", BEST_FRAME_SERIES);
    put(&mut obj, tags::SERIES_DESCRIPTION, VR::LO, "Best frame, segmentation overlay burned in");
    // Value 1 DERIVED: the overlay changed pixels; 3: the body region; 4: 0001 = 2D imaging.
    general_image(&mut obj, doc, &["DERIVED", "PRIMARY", "ABDOMINAL", "0001"]);
    put(&mut obj, tags::BURNED_IN_ANNOTATION, VR::CS, "YES");
    put(
        &mut obj,
        tags::DERIVATION_DESCRIPTION,
        VR::ST,
        "B-mode frame with the segmented aorta, its minimum enclosing circle, the fitted ellipse and the image centre drawn in",
    );
    pixels(&mut obj, frame.width, frame.height, 3, frame.rgb.clone());
    region(&mut obj, frame.width, frame.height, frame.mm_per_px);
    finish(obj, ObjectKind::BestFrame, class, uid, uids)
}

/// The measurement's frames as a cine loop.
pub fn cine(doc: &ExamDocument, uids: &UidScheme, cine: &Cine) -> Result<DicomInstance, DicomError> {
    let class = uids::ULTRASOUND_MULTI_FRAME_IMAGE_STORAGE;
    let mut obj = InMemDicomObject::new_empty();
    let uid = common(&mut obj, doc, uids, class, "US", CINE_SERIES);
    put(&mut obj, tags::SERIES_DESCRIPTION, VR::LO, "Measurement cine (the frames the diameter was measured on)");
    general_image(&mut obj, doc, &["ORIGINAL", "PRIMARY", "ABDOMINAL", "0001"]);
    put(&mut obj, tags::BURNED_IN_ANNOTATION, VR::CS, "NO");
    // Multi-frame and Cine: frames advance by Frame Time.
    put(&mut obj, tags::NUMBER_OF_FRAMES, VR::IS, &cine.frames.len().to_string());
    put_value(&mut obj, tags::FRAME_INCREMENT_POINTER, VR::AT, tags::FRAME_TIME);
    put(&mut obj, tags::FRAME_TIME, VR::DS, &ds(cine.frame_time_ms));
    let rate = (1000.0 / cine.frame_time_ms).round().max(1.0) as u16;
    put(&mut obj, tags::RECOMMENDED_DISPLAY_FRAME_RATE, VR::IS, &rate.to_string());
    put(&mut obj, tags::CINE_RATE, VR::IS, &rate.to_string());
    let data: Vec<u8> = cine.frames.concat();
    pixels(&mut obj, cine.width, cine.height, 1, data);
    region(&mut obj, cine.width, cine.height, cine.mm_per_px);
    finish(obj, ObjectKind::Cine, class, uid, uids)
}
