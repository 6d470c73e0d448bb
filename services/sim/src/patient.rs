//! Virtual patients: the `aorta.patient.v1` JSON schema, its validation, and geometry queries.
//!
//! Patient frame, millimetres: origin at the navel on the skin surface at rest; **x** to the
//! patient's left, **y** cranial, **z** anterior (points inside the body have z < 0).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::SimError;

/// The schema tag every patient file carries.
pub const SCHEMA: &str = "aorta.patient.v1";

/// The built-in example patient P017 (`services/sim/examples/P017.json`), the documented example
/// of the schema: what the robot and the scanner image when no patient file is configured.
pub const EXAMPLE_PATIENT: &str = include_str!("../examples/P017.json");

/// Thicknesses of the abdominal wall layers, mm.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Layers {
    /// Epidermis + dermis.
    pub skin: f64,
    /// Subcutaneous fat.
    pub fat: f64,
    /// Rectus abdominis muscle and fascia.
    pub muscle: f64,
}

impl Layers {
    /// Layers derived from BMI when a file gives none: subcutaneous fat grows roughly linearly
    /// with BMI above lean (≈ 8 mm at BMI 18, ≈ 45 mm at BMI 40).
    pub fn from_bmi(bmi: f64) -> Layers {
        Layers { skin: 2.0, fat: (8.0 + (bmi - 18.0) * 1.7).clamp(4.0, 70.0), muscle: 11.0 }
    }

    /// Depth of the bottom of the abdominal wall below the skin, mm.
    pub fn wall_mm(&self) -> f64 {
        self.skin + self.fat + self.muscle
    }
}

/// The aorta: a tube along a centreline with a diameter profile.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Aorta {
    /// Centreline points `[x, y, z]`, strictly increasing y.
    pub centerline_mm: Vec<[f64; 3]>,
    /// Outer-wall-to-outer-wall diameter at each centreline point (linear between points).
    pub diameter_mm: Vec<f64>,
    /// Wall thickness.
    pub wall_mm: f64,
}

/// The inferior vena cava, an elliptic tube beside the aorta.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ivc {
    /// `[x, z]` of the IVC centre relative to the aorta centre at the same y.
    pub offset_mm: [f64; 2],
    /// Lateral size (x), uncompressed.
    pub width_mm: f64,
    /// Antero-posterior size (z), uncompressed.
    pub height_mm: f64,
}

/// A bowel-gas pocket.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gas {
    /// Centre at rest.
    pub center_mm: [f64; 3],
    /// Radius at rest.
    pub radius_mm: f64,
}

/// Breathing motion of the abdominal wall.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Breathing {
    /// Peak anterior excursion of the skin.
    pub amplitude_mm: f64,
    /// Breathing period.
    pub period_s: f64,
}

/// Aortic pulsation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pulse {
    /// Diameter change, ± percent.
    pub amplitude_pct: f64,
    /// Heart rate.
    pub rate_bpm: f64,
}

/// One virtual patient (`aorta.patient.v1`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Patient {
    /// Must be [`SCHEMA`].
    pub schema: String,
    /// Pseudonym.
    pub id: String,
    /// Seed of the patient's tissue scatterers (speckle) and textures.
    pub seed: u64,
    /// Body-mass index, kg/m².
    pub bmi: f64,
    /// Abdominal wall layers; derived from `bmi` when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub layers_mm: Option<Layers>,
    /// The aorta.
    pub aorta: Aorta,
    /// The inferior vena cava.
    pub ivc: Ivc,
    /// Gap between the aorta's posterior wall and the vertebral body.
    pub spine_offset_mm: f64,
    /// Bowel-gas pockets.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub gas: Vec<Gas>,
    /// Breathing.
    pub breathing: Breathing,
    /// Pulsation.
    pub pulse: Pulse,
    /// Abdominal wall stiffness for probe indentation, N/mm (small-indentation slope).
    pub stiffness_n_per_mm: f64,
}

fn invalid(path: impl Into<String>, reason: impl Into<String>) -> SimError {
    SimError::Patient { path: path.into(), reason: reason.into() }
}

fn positive(path: &str, v: f64) -> Result<(), SimError> {
    if v.is_finite() && v > 0.0 { Ok(()) } else { Err(invalid(path, format!("must be a positive number, got {v}"))) }
}

fn finite(path: &str, v: f64) -> Result<(), SimError> {
    if v.is_finite() { Ok(()) } else { Err(invalid(path, format!("must be finite, got {v}"))) }
}

fn in_range(path: &str, v: f64, min: f64, max: f64) -> Result<(), SimError> {
    if v.is_finite() && (min..=max).contains(&v) {
        Ok(())
    } else {
        Err(invalid(path, format!("must be within [{min}, {max}], got {v}")))
    }
}

impl Patient {
    /// Parses and validates a patient file's text. Errors name the JSON path.
    pub fn from_json(text: &str) -> Result<Patient, SimError> {
        let de = &mut serde_json::Deserializer::from_str(text);
        let p: Patient = serde_path_to_error::deserialize(de).map_err(|e| {
            let path = e.path().to_string();
            invalid(if path == "." { "$".to_owned() } else { format!("$.{path}") }, e.into_inner().to_string())
        })?;
        p.validate()?;
        Ok(p)
    }

    /// Loads and validates a patient file.
    pub fn load(path: &Path) -> Result<Patient, SimError> {
        let text = std::fs::read_to_string(path).map_err(|e| SimError::Io { path: path.to_owned(), source: e })?;
        Patient::from_json(&text).map_err(|e| match e {
            SimError::Patient { path: json, reason } => {
                SimError::Patient { path: format!("{}: {json}", path.display()), reason }
            }
            other => other,
        })
    }

    /// Writes the patient as pretty JSON.
    pub fn save(&self, path: &Path) -> Result<(), SimError> {
        self.validate()?;
        let text = serde_json::to_string_pretty(self).map_err(|e| invalid("$", e.to_string()))?;
        std::fs::write(path, text + "\n").map_err(|e| SimError::Io { path: path.to_owned(), source: e })
    }

    /// Checks every rule of the schema; errors name the JSON path (`$.aorta.diameter_mm[2]`).
    pub fn validate(&self) -> Result<(), SimError> {
        if self.schema != SCHEMA {
            return Err(invalid("$.schema", format!("unknown schema {:?}, expected {SCHEMA:?}", self.schema)));
        }
        if self.id.is_empty()
            || self.id.len() > 64
            || !self.id.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
        {
            return Err(invalid("$.id", "a pseudonym of 1–64 characters from [A-Za-z0-9_-]"));
        }
        in_range("$.bmi", self.bmi, 10.0, 80.0)?;
        if let Some(l) = &self.layers_mm {
            positive("$.layers_mm.skin", l.skin)?;
            positive("$.layers_mm.fat", l.fat)?;
            positive("$.layers_mm.muscle", l.muscle)?;
        }
        let a = &self.aorta;
        if a.centerline_mm.len() < 2 {
            return Err(invalid(
                "$.aorta.centerline_mm",
                format!("needs at least 2 points, got {}", a.centerline_mm.len()),
            ));
        }
        if a.diameter_mm.len() != a.centerline_mm.len() {
            return Err(invalid(
                "$.aorta.diameter_mm",
                format!("{} diameters for {} centreline points", a.diameter_mm.len(), a.centerline_mm.len()),
            ));
        }
        for (i, p) in a.centerline_mm.iter().enumerate() {
            for (k, v) in p.iter().enumerate() {
                finite(&format!("$.aorta.centerline_mm[{i}][{k}]"), *v)?;
            }
            if i > 0 && p[1] <= a.centerline_mm[i - 1][1] {
                return Err(invalid(format!("$.aorta.centerline_mm[{i}][1]"), "y must be strictly increasing"));
            }
        }
        for (i, d) in a.diameter_mm.iter().enumerate() {
            in_range(&format!("$.aorta.diameter_mm[{i}]"), *d, 1.0, 120.0)?;
        }
        positive("$.aorta.wall_mm", a.wall_mm)?;
        let layers = self.layers();
        for (i, (p, d)) in a.centerline_mm.iter().zip(&a.diameter_mm).enumerate() {
            let top = p[2] + d / 2.0;
            if top >= -layers.skin {
                return Err(invalid(
                    format!("$.aorta.centerline_mm[{i}][2]"),
                    format!("aorta top at z = {top:.1} mm is not under the skin (z < {:.1} mm)", -layers.skin),
                ));
            }
            if 2.0 * a.wall_mm >= *d {
                return Err(invalid(
                    format!("$.aorta.diameter_mm[{i}]"),
                    "diameter must exceed twice the wall thickness",
                ));
            }
        }
        finite("$.ivc.offset_mm[0]", self.ivc.offset_mm[0])?;
        finite("$.ivc.offset_mm[1]", self.ivc.offset_mm[1])?;
        positive("$.ivc.width_mm", self.ivc.width_mm)?;
        positive("$.ivc.height_mm", self.ivc.height_mm)?;
        in_range("$.spine_offset_mm", self.spine_offset_mm, 0.0, 80.0)?;
        for (i, g) in self.gas.iter().enumerate() {
            for (k, v) in g.center_mm.iter().enumerate() {
                finite(&format!("$.gas[{i}].center_mm[{k}]"), *v)?;
            }
            positive(&format!("$.gas[{i}].radius_mm"), g.radius_mm)?;
        }
        in_range("$.breathing.amplitude_mm", self.breathing.amplitude_mm, 0.0, 40.0)?;
        positive("$.breathing.period_s", self.breathing.period_s)?;
        in_range("$.pulse.amplitude_pct", self.pulse.amplitude_pct, 0.0, 30.0)?;
        in_range("$.pulse.rate_bpm", self.pulse.rate_bpm, 20.0, 250.0)?;
        positive("$.stiffness_n_per_mm", self.stiffness_n_per_mm)?;
        Ok(())
    }

    /// Abdominal wall layers (given, or derived from BMI).
    pub fn layers(&self) -> Layers {
        self.layers_mm.unwrap_or_else(|| Layers::from_bmi(self.bmi))
    }

    /// Segment index and interpolation parameter of height `y` along the centreline (clamped).
    fn segment(&self, y: f64) -> (usize, f64) {
        let c = &self.aorta.centerline_mm;
        let last = c.len() - 2;
        let mut i = 0;
        while i < last && y > c[i + 1][1] {
            i += 1;
        }
        let t = ((y - c[i][1]) / (c[i + 1][1] - c[i][1])).clamp(0.0, 1.0);
        (i, t)
    }

    /// Aorta centre at height `y` (rest, no pulse), mm.
    pub fn aorta_center(&self, y: f64) -> [f64; 3] {
        let (i, t) = self.segment(y);
        let (a, b) = (self.aorta.centerline_mm[i], self.aorta.centerline_mm[i + 1]);
        [a[0] + t * (b[0] - a[0]), y, a[2] + t * (b[2] - a[2])]
    }

    /// Unit tangent of the centreline at height `y`.
    pub fn aorta_tangent(&self, y: f64) -> [f64; 3] {
        let (i, _) = self.segment(y);
        let (a, b) = (self.aorta.centerline_mm[i], self.aorta.centerline_mm[i + 1]);
        let d = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        [d[0] / n, d[1] / n, d[2] / n]
    }

    /// Ground-truth outer diameter at height `y` at rest (no pulse), mm.
    pub fn aorta_diameter(&self, y: f64) -> f64 {
        let (i, t) = self.segment(y);
        let d = &self.aorta.diameter_mm;
        d[i] + t * (d[i + 1] - d[i])
    }

    /// Pulse factor on the diameter at time `t_s`: `1 + amplitude·sin(2π·rate·t)`.
    pub fn pulse_factor(&self, t_s: f64) -> f64 {
        1.0 + self.pulse.amplitude_pct / 100.0 * (std::f64::consts::TAU * self.pulse.rate_bpm / 60.0 * t_s).sin()
    }

    /// Breathing phase in [0, 1]: 0 at end-expiration, 1 at peak inspiration.
    pub fn breathing_phase(&self, t_s: f64) -> f64 {
        0.5 * (1.0 - (std::f64::consts::TAU * t_s / self.breathing.period_s).cos())
    }

    /// Maximum outer diameter along the whole centreline, mm.
    pub fn max_diameter(&self) -> f64 {
        self.aorta.diameter_mm.iter().copied().fold(0.0, f64::max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with(f: impl FnOnce(&mut serde_json::Value)) -> String {
        let mut v: serde_json::Value = serde_json::from_str(EXAMPLE_PATIENT).unwrap();
        f(&mut v);
        v.to_string()
    }

    fn err(text: &str) -> String {
        Patient::from_json(text).unwrap_err().to_string()
    }

    #[test]
    fn the_documented_example_parses() {
        let p = Patient::from_json(EXAMPLE_PATIENT).unwrap();
        assert_eq!(p.id, "P017");
        assert_eq!(p.aorta_diameter(0.0), 21.0);
        assert!((p.aorta_diameter(60.0) - 20.25).abs() < 1e-12);
        assert_eq!(p.aorta_center(-40.0), [1.0, -40.0, -71.0]);
        assert_eq!(p.aorta_diameter(-500.0), 18.0, "clamped beyond the ends");
    }

    #[test]
    fn layers_are_optional_and_derived_from_bmi() {
        let p = Patient::from_json(&with(|v| {
            v.as_object_mut().unwrap().remove("layers_mm");
        }))
        .unwrap();
        assert!(p.layers_mm.is_none());
        let thin = Layers::from_bmi(18.0).fat;
        let thick = Layers::from_bmi(40.0).fat;
        assert!(thick > 3.0 * thin, "{thin} vs {thick}");
    }

    #[test]
    fn invalid_files_name_the_json_path() {
        assert!(err(&with(|v| v["schema"] = "aorta.patient.v0".into())).contains("$.schema"));
        assert!(err(&with(|v| v["aorta"]["wal_mm"] = 2.0.into())).contains("wal_mm"));
        let e = err(&with(|v| {
            v["aorta"].as_object_mut().unwrap().remove("wall_mm");
        }));
        assert!(e.contains("wall_mm"), "{e}");
        assert!(
            err(&with(|v| v["aorta"]["centerline_mm"] = serde_json::json!([[0, 0, -70]])))
                .contains("$.aorta.centerline_mm")
        );
        let e = err(&with(|v| v["aorta"]["centerline_mm"][2][1] = (-10.0).into()));
        assert!(e.contains("$.aorta.centerline_mm[2][1]") && e.contains("increasing"), "{e}");
        assert!(err(&with(|v| v["aorta"]["diameter_mm"][1] = (-3.0).into())).contains("$.aorta.diameter_mm[1]"));
        assert!(err(&with(|v| v["ivc"]["width_mm"] = 0.0.into())).contains("$.ivc.width_mm"));
        let e = err(&with(|v| v["aorta"]["centerline_mm"][0][2] = 5.0.into()));
        assert!(e.contains("$.aorta.centerline_mm[0][2]") && e.contains("under the skin"), "{e}");
        let e = err(&with(|v| v["bmi"] = "fat".into()));
        assert!(e.contains("$.bmi"), "{e}");
        assert!(err("{ not json").contains('$'));
        // NaN cannot be written in JSON; a huge number is caught by the range checks.
        assert!(err(&with(|v| v["pulse"]["rate_bpm"] = 1e308.into())).contains("$.pulse.rate_bpm"));
    }

    #[test]
    fn save_and_load_round_trip() {
        let p = Patient::from_json(EXAMPLE_PATIENT).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.json");
        p.save(&path).unwrap();
        assert_eq!(Patient::load(&path).unwrap(), p);
        let e = Patient::load(&dir.path().join("missing.json")).unwrap_err().to_string();
        assert!(e.contains("missing.json"), "{e}");
    }
}
