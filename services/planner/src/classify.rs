//! Screening classification of the measured aortic diameter and the surveillance
//! recommendation, in one table (the thresholds of DESIGN §7; the wording follows the
//! usual AAA screening-programme intervals, e.g. the UK NHS AAA Screening Programme and the 2024
//! ESVS guideline; the clinic's own protocol overrides it).

use serde::Serialize;

/// A screening class.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Classification {
    /// < 25 mm.
    Normal,
    /// 25–29.9 mm.
    Ectatic,
    /// 30–39.9 mm.
    AneurysmSmall,
    /// 40–54.9 mm.
    AneurysmMedium,
    /// ≥ 55 mm.
    AneurysmLarge,
}

/// One row of the table: lower bound (inclusive), class, recommendation.
pub struct ClassRow {
    /// Lower bound of the diameter, mm (inclusive).
    pub from_mm: f64,
    /// The class.
    pub class: Classification,
    /// What the report recommends.
    pub recommendation: &'static str,
}

/// The classification table, ascending.
pub const TABLE: [ClassRow; 5] = [
    ClassRow {
        from_mm: 0.0,
        class: Classification::Normal,
        recommendation: "Normal aortic diameter: no further screening needed.",
    },
    ClassRow {
        from_mm: 25.0,
        class: Classification::Ectatic,
        recommendation: "Ectatic aorta (25–29 mm): rescreen in 5 years; address cardiovascular risk factors.",
    },
    ClassRow {
        from_mm: 30.0,
        class: Classification::AneurysmSmall,
        recommendation: "Small AAA (30–39 mm): ultrasound surveillance every 12 months; refer to vascular services.",
    },
    ClassRow {
        from_mm: 40.0,
        class: Classification::AneurysmMedium,
        recommendation: "Medium AAA (40–54 mm): ultrasound surveillance every 3 months; refer to vascular services.",
    },
    ClassRow {
        from_mm: 55.0,
        class: Classification::AneurysmLarge,
        recommendation: "Large AAA (≥ 55 mm): urgent referral to a vascular surgeon (seen within 2 weeks).",
    },
];

impl Classification {
    /// The class of a measured diameter (mm); `None` for a non-finite or non-positive value.
    pub fn of(diameter_mm: f64) -> Option<Classification> {
        if !(diameter_mm.is_finite() && diameter_mm > 0.0) {
            return None;
        }
        TABLE.iter().rev().find(|r| diameter_mm >= r.from_mm).map(|r| r.class)
    }

    /// The report's wording.
    pub fn recommendation(self) -> &'static str {
        TABLE.iter().find(|r| r.class == self).map_or("", |r| r.recommendation)
    }

    /// The name used in reports and `report.json`.
    pub fn name(self) -> &'static str {
        match self {
            Classification::Normal => "normal",
            Classification::Ectatic => "ectatic",
            Classification::AneurysmSmall => "aneurysm-small",
            Classification::AneurysmMedium => "aneurysm-medium",
            Classification::AneurysmLarge => "aneurysm-large",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thresholds_follow_the_table_and_match_the_cohort_generator() {
        let cases = [
            (18.0, Classification::Normal),
            (24.99, Classification::Normal),
            (25.0, Classification::Ectatic),
            (29.9, Classification::Ectatic),
            (30.0, Classification::AneurysmSmall),
            (39.9, Classification::AneurysmSmall),
            (40.0, Classification::AneurysmMedium),
            (54.9, Classification::AneurysmMedium),
            (55.0, Classification::AneurysmLarge),
            (80.0, Classification::AneurysmLarge),
        ];
        for (d, c) in cases {
            assert_eq!(Classification::of(d), Some(c), "{d} mm");
            assert!(!c.recommendation().is_empty());
        }
        assert_eq!(Classification::of(f64::NAN), None);
        assert_eq!(Classification::of(0.0), None);
    }
}
