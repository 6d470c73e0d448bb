//! The UID scheme: every study, series and instance UID of an exam follows from the exam's key,
//! so exporting an exam again gives the same UIDs (a PACS keeps one copy).
//!
//! * Root `2.25` (the default, for a site without its own root): UUID-derived UIDs (ISO/IEC
//!   9834-8, DICOM PS3.5 B.2): `2.25.<the decimal value of a 128-bit UUID>`, the UUID a version-8
//!   (name-based, custom hash) one of `(what, exam key, series, instance)` under FNV-1a 128.
//! * Any other root (the site's registered one, e.g. `1.2.826.0.1.3680043.10.1234`):
//!   `<root>.1.<h>` for the study, `<root>.2.<h>.<series>` for a series,
//!   `<root>.3.<h>.<series>.<instance>` for an instance, `<root>.4.<h>` for a device, with `h`
//!   the exam key's (device serial's) 64-bit FNV-1a hash in decimal. The root is at most 30
//!   characters so every UID stays within 64.

use crate::document::DicomError;

/// How the exam's UIDs are made (see the module text).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UidScheme {
    root: String,
}

impl Default for UidScheme {
    fn default() -> Self {
        UidScheme { root: "2.25".into() }
    }
}

const FNV128_OFFSET: u128 = 0x6c62_272e_07bb_0142_62b8_2175_6295_c58d;
const FNV128_PRIME: u128 = 0x0000_0000_0100_0000_0000_0000_0000_013b;
const FNV64_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
const FNV64_PRIME: u64 = 0x0000_0100_0000_01b3;

fn fnv128(parts: &[&str]) -> u128 {
    let mut h = FNV128_OFFSET;
    for p in parts {
        // A separator no part contains, so ("a", "bc") and ("ab", "c") differ.
        for b in p.bytes().chain([0xff]) {
            h ^= u128::from(b);
            h = h.wrapping_mul(FNV128_PRIME);
        }
    }
    h
}

fn fnv64(text: &str) -> u64 {
    text.bytes().fold(FNV64_OFFSET, |h, b| (h ^ u64::from(b)).wrapping_mul(FNV64_PRIME))
}

impl UidScheme {
    /// A scheme under `root`: digits and dots, no empty component, no leading zero, ≤ 30
    /// characters.
    pub fn new(root: &str) -> Result<UidScheme, DicomError> {
        let bad = |why: &str| Err(DicomError::UidRoot { root: root.to_owned(), why: why.to_owned() });
        if root.is_empty() || root.len() > 30 {
            return bad("must be 1 to 30 characters (a UID is at most 64)");
        }
        for c in root.split('.') {
            if c.is_empty() || !c.bytes().all(|b| b.is_ascii_digit()) {
                return bad("must be numbers separated by dots");
            }
            if c.len() > 1 && c.starts_with('0') {
                return bad("a component may not start with 0");
            }
        }
        Ok(UidScheme { root: root.to_owned() })
    }

    /// The root.
    pub fn root(&self) -> &str {
        &self.root
    }

    fn uuid_derived(&self, parts: &[&str]) -> String {
        // Version 8 (custom) and the RFC 9562 variant, so the integer is a UUID's.
        let h = fnv128(parts);
        let uuid = (h & !(0xf_u128 << 76) & !(0x3_u128 << 62)) | (0x8_u128 << 76) | (0x2_u128 << 62);
        format!("2.25.{uuid}")
    }

    /// The study's UID.
    pub fn study(&self, exam_key: &str) -> String {
        if self.root == "2.25" {
            self.uuid_derived(&["study", exam_key])
        } else {
            format!("{}.1.{}", self.root, fnv64(exam_key))
        }
    }

    /// Series `series` (1, 2, …) of the exam.
    pub fn series(&self, exam_key: &str, series: u32) -> String {
        if self.root == "2.25" {
            self.uuid_derived(&["series", exam_key, &series.to_string()])
        } else {
            format!("{}.2.{}.{series}", self.root, fnv64(exam_key))
        }
    }

    /// Instance `instance` (1, 2, …) of series `series`.
    pub fn instance(&self, exam_key: &str, series: u32, instance: u32) -> String {
        if self.root == "2.25" {
            self.uuid_derived(&["instance", exam_key, &series.to_string(), &instance.to_string()])
        } else {
            format!("{}.3.{}.{series}.{instance}", self.root, fnv64(exam_key))
        }
    }

    /// The robot as the SR's observer device.
    pub fn device(&self, serial_number: &str) -> String {
        if self.root == "2.25" {
            self.uuid_derived(&["device", serial_number])
        } else {
            format!("{}.4.{}", self.root, fnv64(serial_number))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn valid_uid(uid: &str) -> bool {
        uid.len() <= 64
            && uid
                .split('.')
                .all(|c| !c.is_empty() && c.bytes().all(|b| b.is_ascii_digit()) && (c == "0" || !c.starts_with('0')))
    }

    #[test]
    fn roots_are_checked() {
        for bad in ["", "1..2", "1.02", "1.2a", &"1.".repeat(21)] {
            assert!(UidScheme::new(bad).is_err(), "{bad:?}");
        }
        assert!(UidScheme::new("1.2.826.0.1.3680043.10.1234").is_ok());
    }

    proptest! {
        #[test]
        fn uids_are_valid_stable_and_distinct(key in "[ -~]{1,40}", series in 1u32..100, instance in 1u32..10_000) {
            for scheme in [UidScheme::default(), UidScheme::new("1.2.826.0.1.3680043.10.1234").unwrap()] {
                let all = [
                    scheme.study(&key),
                    scheme.series(&key, series),
                    scheme.instance(&key, series, instance),
                    scheme.instance(&key, series, instance + 1),
                    scheme.device(&key),
                ];
                for uid in &all {
                    prop_assert!(valid_uid(uid), "{uid}");
                }
                let distinct: std::collections::BTreeSet<_> = all.iter().collect();
                prop_assert_eq!(distinct.len(), all.len());
                prop_assert_eq!(scheme.study(&key), scheme.study(&key));
            }
        }
    }
}
