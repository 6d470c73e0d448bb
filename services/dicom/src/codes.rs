//! The coded concepts of the structured report.
//!
//! | what | code | scheme | meaning |
//! |---|---|---|---|
//! | document title | 125100 | DCM | Vascular Ultrasound Procedure Report (the title of TID 5100) |
//! | a diameter | 81827009 | SCT | Diameter |
//! | where | 363698007 \| 7832008 | SCT | Finding Site \| Abdominal aorta |
//! | how | 370129005 | SCT | Measurement Method |
//! | — the thesis' measurement | MEC | 99AORTA | Minimum enclosing circle diameter |
//! | — the obliquity-corrected one | ELLMIN | 99AORTA | Ellipse minor axis (obliquity-corrected) |
//! | units | mm | UCUM | mm |
//! | the finding | 121071 | DCM | Finding: 17621005 SCT Normal; 233985008 SCT Abdominal aortic aneurysm; ECTATIC 99AORTA Ectatic abdominal aorta |
//! | the screening class | CLASS | 99AORTA | Screening classification: one 99AORTA code per class |
//! | the recommendation | 121075 | DCM | Recommendation (TEXT) |
//! | observer context | 121005 → 121007 | DCM | Observer Type → Device; 121012–121016 the device's UID, name, manufacturer, model, serial |
//! | the images | 121112 | DCM | Source of Measurement |
//!
//! `99AORTA` is this project's private coding scheme (the `99` prefix DICOM reserves for private
//! schemes), declared in each SR's Coding Scheme Identification Sequence: there is no standard
//! code for "minimum enclosing circle" or for the screening programme's size classes.

/// A coded concept: (code value, coding scheme designator, code meaning).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Code {
    /// Code Value (0008,0100).
    pub value: &'static str,
    /// Coding Scheme Designator (0008,0102).
    pub scheme: &'static str,
    /// Code Meaning (0008,0104).
    pub meaning: &'static str,
}

const fn code(value: &'static str, scheme: &'static str, meaning: &'static str) -> Code {
    Code { value, scheme, meaning }
}

/// The project's private coding scheme.
pub const PRIVATE_SCHEME: &str = "99AORTA";
/// What the private scheme is, for the Coding Scheme Identification Sequence.
pub const PRIVATE_SCHEME_NAME: &str = "aorta robotic ultrasound screening codes";

/// The SR's title.
pub const TITLE: Code = code("125100", "DCM", "Vascular Ultrasound Procedure Report");
/// A diameter measurement.
pub const DIAMETER: Code = code("81827009", "SCT", "Diameter");
/// Finding site (a concept modifier).
pub const FINDING_SITE: Code = code("363698007", "SCT", "Finding Site");
/// The abdominal aorta.
pub const ABDOMINAL_AORTA: Code = code("7832008", "SCT", "Abdominal aorta");
/// Measurement method (a concept modifier).
pub const MEASUREMENT_METHOD: Code = code("370129005", "SCT", "Measurement Method");
/// The thesis' diameter: the minimum enclosing circle of the segmented lumen.
pub const ENCLOSING_CIRCLE: Code = code("MEC", PRIVATE_SCHEME, "Minimum enclosing circle diameter");
/// The obliquity-corrected diameter: the fitted ellipse's minor axis.
pub const ELLIPSE_MINOR_AXIS: Code = code("ELLMIN", PRIVATE_SCHEME, "Ellipse minor axis (obliquity-corrected)");
/// Millimetres (UCUM).
pub const MM: Code = code("mm", "UCUM", "mm");
/// A finding.
pub const FINDING: Code = code("121071", "DCM", "Finding");
/// A normal finding.
pub const NORMAL: Code = code("17621005", "SCT", "Normal");
/// An abdominal aortic aneurysm.
pub const AAA: Code = code("233985008", "SCT", "Abdominal aortic aneurysm");
/// An ectatic aorta (25–29 mm: no standard code).
pub const ECTATIC: Code = code("ECTATIC", PRIVATE_SCHEME, "Ectatic abdominal aorta");
/// The screening programme's size class.
pub const SCREENING_CLASS: Code = code("CLASS", PRIVATE_SCHEME, "Screening classification");
/// The recommendation.
pub const RECOMMENDATION: Code = code("121075", "DCM", "Recommendation");
/// Observer type.
pub const OBSERVER_TYPE: Code = code("121005", "DCM", "Observer Type");
/// A device observer.
pub const DEVICE: Code = code("121007", "DCM", "Device");
/// The device observer's UID.
pub const DEVICE_OBSERVER_UID: Code = code("121012", "DCM", "Device Observer UID");
/// The device observer's name.
pub const DEVICE_OBSERVER_NAME: Code = code("121013", "DCM", "Device Observer Name");
/// The device observer's manufacturer.
pub const DEVICE_OBSERVER_MANUFACTURER: Code = code("121014", "DCM", "Device Observer Manufacturer");
/// The device observer's model.
pub const DEVICE_OBSERVER_MODEL: Code = code("121015", "DCM", "Device Observer Model Name");
/// The device observer's serial number.
pub const DEVICE_OBSERVER_SERIAL: Code = code("121016", "DCM", "Device Observer Serial Number");
/// The images a measurement was made on.
pub const SOURCE_OF_MEASUREMENT: Code = code("121112", "DCM", "Source of Measurement");

/// A screening class's own code and the finding it implies, by its name in the report.
pub fn class(name: &str) -> Option<(Code, Code)> {
    Some(match name {
        "normal" => (code("NORMAL", PRIVATE_SCHEME, "Normal aortic diameter (< 25 mm)"), NORMAL),
        "ectatic" => (code("ECTATIC", PRIVATE_SCHEME, "Ectatic aorta (25-29 mm)"), ECTATIC),
        "aneurysm-small" => (code("AAA-S", PRIVATE_SCHEME, "Small AAA (30-39 mm)"), AAA),
        "aneurysm-medium" => (code("AAA-M", PRIVATE_SCHEME, "Medium AAA (40-54 mm)"), AAA),
        "aneurysm-large" => (code("AAA-L", PRIVATE_SCHEME, "Large AAA (55 mm or more)"), AAA),
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_class_of_the_planner_has_a_code() {
        for name in ["normal", "ectatic", "aneurysm-small", "aneurysm-medium", "aneurysm-large"] {
            let (own, finding) = class(name).unwrap_or_else(|| panic!("{name}"));
            assert_eq!(own.scheme, PRIVATE_SCHEME);
            assert!(own.value.len() <= 16 && finding.meaning.len() <= 64, "{own:?} {finding:?}");
        }
        assert!(class("Normal").is_none(), "names are the report's, lower case");
    }
}
