//! Virtual patients: the `aorta.patient.v2` JSON schema, its validation, the upgrade of
//! `aorta.patient.v1` files, and geometry queries.
//!
//! Patient frame, millimetres: origin at the navel on the skin surface at rest; **x** to the
//! patient's left, **y** cranial, **z** anterior (points inside the body have z < 0).
//!
//! v2 adds the anatomy that bounds the infrarenal aorta and the look-alikes beside it: the
//! bifurcation into the common iliac arteries, the renal arteries, the superior mesenteric
//! artery (SMA) and coeliac trunk, the left renal vein (LRV), the liver's left lobe, psoas
//! muscles, diaphragmatic crura, mesenteric fat, bowel loops with walls and contents, calcified
//! plaque, explicit mural thrombus and the wall's echogenicity. Branch levels are given relative
//! to each other (renal arteries above the bifurcation, SMA above the renal arteries, coeliac
//! above the SMA) so a patient stays anatomically ordered whatever its numbers.
//!
//! A v1 file loads through [`Patient::from_json`] and is upgraded with the defaults documented
//! on each new field (and in `services/sim/README.md`); saving always writes v2.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::SimError;

/// The schema tag every patient file written today carries.
pub const SCHEMA: &str = "aorta.patient.v2";

/// The previous schema tag: still read, upgraded by [`Patient::from_json`].
pub const SCHEMA_V1: &str = "aorta.patient.v1";

/// The built-in example patient P017 (`services/sim/examples/P017.json`, a v1 file kept as the
/// upgrade's reference): what the robot and the scanner image when no patient file is
/// configured.
pub const EXAMPLE_PATIENT: &str = include_str!("../examples/P017.json");

/// The v1 upgrade's bifurcation height, mm: the caudal end of the navel band (L4, y ≈ −20..+20)
/// where v1 centrelines (which ran to y ≈ −80) keep most of their length.
pub const V1_BIFURCATION_Y_MM: f64 = -20.0;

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

/// Eccentric mural thrombus in a dilated aorta (made explicit in v2; v1 applied the same rule
/// implicitly): where the inner radius `r_in` exceeds `onset_lumen_radius_mm`, a thrombus of
/// thickness `growth · (r_in − onset)` lines the sac and the residual blood channel hugs the
/// posterior wall.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Thrombus {
    /// Inner radius above which thrombus forms, mm (v1 default 11, i.e. a ≈ 26 mm aorta).
    pub onset_lumen_radius_mm: f64,
    /// Thrombus thickness per mm of inner radius beyond the onset (v1 default 0.55).
    pub growth: f64,
}

impl Default for Thrombus {
    fn default() -> Self {
        Thrombus { onset_lumen_radius_mm: 11.0, growth: 0.55 }
    }
}

/// A calcified plaque in the aortic wall: bright, and shadowing what lies behind it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Plaque {
    /// Height of the plaque's centre, mm (at or above the bifurcation).
    pub y_mm: f64,
    /// Position around the vessel axis, degrees: 0 anterior, +90 the patient's left, ±180
    /// posterior.
    pub angle_deg: f64,
    /// Angular extent around the wall, degrees (0, 360].
    pub arc_deg: f64,
    /// Extent along the vessel, mm.
    pub length_mm: f64,
    /// Thickness from the outer wall inwards, mm (may exceed the wall: it protrudes into the
    /// lumen).
    pub thickness_mm: f64,
}

/// The aorta: a tube along a centreline with a diameter profile, ending at the bifurcation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Aorta {
    /// Centreline points `[x, y, z]`, strictly increasing y. Points below the bifurcation only
    /// place the iliacs' origin and the IVC; the aorta does not exist there.
    pub centerline_mm: Vec<[f64; 3]>,
    /// Outer-wall-to-outer-wall diameter at each centreline point (linear between points).
    pub diameter_mm: Vec<f64>,
    /// Wall thickness.
    pub wall_mm: f64,
    /// Height of the aortic bifurcation into the common iliac arteries (L4, normally at the
    /// navel, y ≈ −20..+20), mm. v1 default: [`V1_BIFURCATION_Y_MM`], or the centreline's
    /// lowest point when that is higher.
    pub bifurcation_y_mm: f64,
    /// Echogenicity of the aortic wall relative to a typical adult wall (1 = v1's look;
    /// ≈ 0.5 for a thin, faint wall, ≈ 2 for a thick, fibrotic one). v1 default 1.
    pub wall_echogenicity: f64,
    /// Mural thrombus rule. v1 default: [`Thrombus::default`].
    pub thrombus: Thrombus,
    /// Calcified plaques. v1 default: none.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub plaque: Vec<Plaque>,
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

/// The common iliac arteries below the bifurcation (left and right alike).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Iliacs {
    /// Outer diameter, mm (adults ≈ 8–12). v1 default 10.
    pub diameter_mm: f64,
    /// Angle of each iliac from the midline, degrees (≈ 20–35). v1 default 27.
    pub divergence_deg: f64,
}

/// The renal arteries (left and right, at one level).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RenalArteries {
    /// Height of their origin above the bifurcation, mm (≈ 100: the infrarenal aorta). v1
    /// default 100.
    pub above_bifurcation_mm: f64,
    /// Outer diameter, mm (≈ 5–7). v1 default 6.
    pub diameter_mm: f64,
    /// Angle below the lateral direction as they leave the aorta's sides, degrees (they run
    /// laterally and posteriorly to the kidneys). v1 default 25.
    pub posterior_deg: f64,
}

/// The superior mesenteric artery: leaves the aorta's anterior wall and runs caudally in front
/// of it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sma {
    /// Height of its origin above the renal arteries, mm (≈ 10–20). v1 default 15.
    pub above_renal_mm: f64,
    /// Outer diameter, mm (≈ 6–8). v1 default 7.
    pub diameter_mm: f64,
    /// Aorto-mesenteric gap: from the aorta's anterior outer wall to the SMA's posterior outer
    /// wall below its origin, mm (the LRV passes through it). v1 default 12.
    pub gap_mm: f64,
}

/// The coeliac trunk: a short anterior branch that splits into the hepatic and splenic arteries
/// (the "seagull").
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Coeliac {
    /// Height of its origin above the SMA's origin, mm (≈ 10–15). v1 default 12.
    pub above_sma_mm: f64,
    /// Outer diameter, mm. v1 default 7.
    pub diameter_mm: f64,
    /// Length of the trunk before it splits, mm. v1 default 18.
    pub length_mm: f64,
}

/// The left renal vein: from the left kidney it crosses **between the SMA and the aorta** into
/// the IVC at the renal arteries' level.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RenalVein {
    /// Outer diameter where it is not squeezed, mm (between SMA and aorta it is flattened to
    /// the gap). v1 default 9.
    pub diameter_mm: f64,
}

/// The aorta's branches and the vessels that mark its levels.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Branches {
    /// Common iliac arteries.
    pub iliac: Iliacs,
    /// Renal arteries.
    pub renal: RenalArteries,
    /// Superior mesenteric artery.
    pub sma: Sma,
    /// Coeliac trunk.
    pub coeliac: Coeliac,
    /// Left renal vein.
    pub left_renal_vein: RenalVein,
}

impl Default for Iliacs {
    fn default() -> Self {
        Iliacs { diameter_mm: 10.0, divergence_deg: 27.0 }
    }
}

impl Default for RenalArteries {
    fn default() -> Self {
        RenalArteries { above_bifurcation_mm: 100.0, diameter_mm: 6.0, posterior_deg: 25.0 }
    }
}

impl Default for Sma {
    fn default() -> Self {
        Sma { above_renal_mm: 15.0, diameter_mm: 7.0, gap_mm: 12.0 }
    }
}

impl Default for Coeliac {
    fn default() -> Self {
        Coeliac { above_sma_mm: 12.0, diameter_mm: 7.0, length_mm: 18.0 }
    }
}

impl Default for RenalVein {
    fn default() -> Self {
        RenalVein { diameter_mm: 9.0 }
    }
}

/// The liver's left lobe: anterior, under the abdominal wall, cranially.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Liver {
    /// Height of its caudal edge above the SMA's origin, mm. v1 default 10.
    pub edge_above_sma_mm: f64,
    /// Antero-posterior thickness where it is full (≈ 30 mm above the edge), mm. v1 default 40.
    pub thickness_mm: f64,
}

/// The psoas muscles beside the spine; they grow caudally from their origin at T12.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Psoas {
    /// Width of each muscle at the bifurcation, mm. v1 default 35.
    pub width_mm: f64,
}

/// The diaphragmatic crura around the aorta at the aortic hiatus, cranially.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Crura {
    /// Thickness of the muscular bands, mm. v1 default 6.
    pub thickness_mm: f64,
}

/// Hyperechoic mesenteric fat sheathing the SMA.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MesentericFat {
    /// Thickness of the sheath around the SMA, mm. v1 default 6.
    pub thickness_mm: f64,
}

/// Organs and soft-tissue landmarks around the aorta.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Organs {
    /// Liver, left lobe.
    pub liver: Liver,
    /// Psoas muscles.
    pub psoas: Psoas,
    /// Diaphragmatic crura.
    pub crura: Crura,
    /// Mesenteric fat.
    pub mesenteric_fat: MesentericFat,
}

impl Default for Liver {
    fn default() -> Self {
        Liver { edge_above_sma_mm: 10.0, thickness_mm: 40.0 }
    }
}

impl Default for Psoas {
    fn default() -> Self {
        Psoas { width_mm: 35.0 }
    }
}

impl Default for Crura {
    fn default() -> Self {
        Crura { thickness_mm: 6.0 }
    }
}

impl Default for MesentericFat {
    fn default() -> Self {
        MesentericFat { thickness_mm: 6.0 }
    }
}

/// What a bowel loop holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BowelContent {
    /// Gas: a bright interface with a dirty shadow behind it.
    Gas,
    /// Fluid: anechoic, behind an echogenic wall (with posterior enhancement).
    Fluid,
}

/// A bowel loop: a tube segment (a capsule) with a wall and contents.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BowelLoop {
    /// Centre at rest, mm.
    pub center_mm: [f64; 3],
    /// Outer radius (wall included) at rest, mm.
    pub radius_mm: f64,
    /// Length of the straight part between the rounded ends, mm (0: a sphere).
    pub length_mm: f64,
    /// Direction of its axis in the coronal (x–y) plane from the patient's left (x), degrees.
    pub direction_deg: f64,
    /// Wall thickness, mm.
    pub wall_mm: f64,
    /// Contents.
    pub content: BowelContent,
}

/// How the bowel moves: peristalsis, and graded compression by the probe (a first-order lag:
/// sonographers press for seconds to push gas aside).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BowelMotion {
    /// Peristaltic excursion of each loop along its axis, mm. v1 default 2.
    pub peristalsis_mm: f64,
    /// Period of the peristaltic wave, s (small bowel ≈ 5–15 s per contraction). v1 default 12.
    pub peristalsis_period_s: f64,
    /// Sideways push of a loop under the probe per mm of (settled) wall indentation. v1
    /// default 0.8 (v1's gas rule).
    pub push_per_indentation: f64,
    /// Time constant with which the bowel follows a change of probe force, s. v1 default 3.
    pub compression_tau_s: f64,
}

impl Default for BowelMotion {
    fn default() -> Self {
        BowelMotion {
            peristalsis_mm: 2.0,
            peristalsis_period_s: 12.0,
            push_per_indentation: 0.8,
            compression_tau_s: 3.0,
        }
    }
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

/// One virtual patient (`aorta.patient.v2`).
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
    /// Branches and the vessels at their levels. v1 default: [`Branches::default`].
    pub branches: Branches,
    /// Organs and landmarks. v1 default: [`Organs::default`].
    pub organs: Organs,
    /// Bowel loops. v1: each `gas` pocket becomes a gas-filled sphere (`length_mm` 0,
    /// `direction_deg` 0, `wall_mm` 2) of the same centre and radius.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub bowel: Vec<BowelLoop>,
    /// Bowel motion. v1 default: [`BowelMotion::default`].
    pub bowel_motion: BowelMotion,
    /// Breathing.
    pub breathing: Breathing,
    /// Pulsation.
    pub pulse: Pulse,
    /// Abdominal wall stiffness for probe indentation, N/mm (small-indentation slope).
    pub stiffness_n_per_mm: f64,
}

/// The `aorta.patient.v1` file, read only to upgrade it.
mod v1 {
    use serde::Deserialize;

    use super::{Breathing, Ivc, Layers, Pulse};

    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    pub(super) struct Aorta {
        pub centerline_mm: Vec<[f64; 3]>,
        pub diameter_mm: Vec<f64>,
        pub wall_mm: f64,
    }

    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    pub(super) struct Gas {
        pub center_mm: [f64; 3],
        pub radius_mm: f64,
    }

    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    pub(super) struct Patient {
        /// Checked before this is parsed; declared so `deny_unknown_fields` accepts it.
        #[serde(rename = "schema")]
        pub _schema: serde::de::IgnoredAny,
        pub id: String,
        pub seed: u64,
        pub bmi: f64,
        #[serde(default)]
        pub layers_mm: Option<Layers>,
        pub aorta: Aorta,
        pub ivc: Ivc,
        pub spine_offset_mm: f64,
        #[serde(default)]
        pub gas: Vec<Gas>,
        pub breathing: Breathing,
        pub pulse: Pulse,
        pub stiffness_n_per_mm: f64,
    }
}

/// Wall thickness of a bowel loop upgraded from a v1 gas pocket, mm.
const V1_BOWEL_WALL_MM: f64 = 2.0;

impl From<v1::Patient> for Patient {
    /// The v1 → v2 upgrade with the documented defaults.
    fn from(p: v1::Patient) -> Patient {
        let lowest = p.aorta.centerline_mm.first().map_or(V1_BIFURCATION_Y_MM, |c| c[1]);
        let bowel = p
            .gas
            .iter()
            .map(|g| BowelLoop {
                center_mm: g.center_mm,
                radius_mm: g.radius_mm,
                length_mm: 0.0,
                direction_deg: 0.0,
                wall_mm: V1_BOWEL_WALL_MM.min(0.5 * g.radius_mm),
                content: BowelContent::Gas,
            })
            .collect();
        Patient {
            schema: SCHEMA.to_owned(),
            id: p.id,
            seed: p.seed,
            bmi: p.bmi,
            layers_mm: p.layers_mm,
            aorta: Aorta {
                centerline_mm: p.aorta.centerline_mm,
                diameter_mm: p.aorta.diameter_mm,
                wall_mm: p.aorta.wall_mm,
                bifurcation_y_mm: V1_BIFURCATION_Y_MM.max(lowest),
                wall_echogenicity: 1.0,
                thrombus: Thrombus::default(),
                plaque: Vec::new(),
            },
            ivc: p.ivc,
            spine_offset_mm: p.spine_offset_mm,
            branches: Branches::default(),
            organs: Organs::default(),
            bowel,
            bowel_motion: BowelMotion::default(),
            breathing: p.breathing,
            pulse: p.pulse,
            stiffness_n_per_mm: p.stiffness_n_per_mm,
        }
    }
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

/// Deserialises `text` as `T`, naming the JSON path of the first error.
fn parse<T: serde::de::DeserializeOwned>(text: &str) -> Result<T, SimError> {
    let de = &mut serde_json::Deserializer::from_str(text);
    serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        invalid(if path == "." { "$".to_owned() } else { format!("$.{path}") }, e.into_inner().to_string())
    })
}

impl Patient {
    /// Parses and validates a patient file's text, `aorta.patient.v2` or `aorta.patient.v1`
    /// (upgraded with the documented defaults). Errors name the JSON path.
    pub fn from_json(text: &str) -> Result<Patient, SimError> {
        #[derive(Deserialize)]
        struct Tag {
            schema: Option<String>,
        }
        let tag: Tag = parse(text)?;
        let p = match tag.schema.as_deref() {
            Some(SCHEMA_V1) => Patient::from(parse::<v1::Patient>(text)?),
            Some(SCHEMA) => parse::<Patient>(text)?,
            Some(other) => {
                return Err(invalid(
                    "$.schema",
                    format!("unknown schema {other:?}, expected {SCHEMA:?} or {SCHEMA_V1:?}"),
                ));
            }
            None => return Err(invalid("$.schema", "missing field `schema`")),
        };
        p.validate()?;
        Ok(p)
    }

    /// Loads and validates a patient file (v2, or v1 upgraded).
    pub fn load(path: &Path) -> Result<Patient, SimError> {
        let text = std::fs::read_to_string(path).map_err(|e| SimError::Io { path: path.to_owned(), source: e })?;
        Patient::from_json(&text).map_err(|e| match e {
            SimError::Patient { path: json, reason } => {
                SimError::Patient { path: format!("{}: {json}", path.display()), reason }
            }
            other => other,
        })
    }

    /// The patient as pretty `aorta.patient.v2` JSON (validated first).
    pub fn to_json(&self) -> Result<String, SimError> {
        self.validate()?;
        serde_json::to_string_pretty(self).map(|t| t + "\n").map_err(|e| invalid("$", e.to_string()))
    }

    /// Writes the patient as pretty `aorta.patient.v2` JSON.
    pub fn save(&self, path: &Path) -> Result<(), SimError> {
        let text = self.to_json()?;
        std::fs::write(path, text).map_err(|e| SimError::Io { path: path.to_owned(), source: e })
    }

    /// Checks every rule of the schema; errors name the JSON path (`$.aorta.diameter_mm[2]`)
    /// and the allowed range.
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
        self.validate_aorta()?;
        finite("$.ivc.offset_mm[0]", self.ivc.offset_mm[0])?;
        finite("$.ivc.offset_mm[1]", self.ivc.offset_mm[1])?;
        positive("$.ivc.width_mm", self.ivc.width_mm)?;
        positive("$.ivc.height_mm", self.ivc.height_mm)?;
        in_range("$.spine_offset_mm", self.spine_offset_mm, 0.0, 80.0)?;
        self.validate_branches()?;
        let o = &self.organs;
        in_range("$.organs.liver.edge_above_sma_mm", o.liver.edge_above_sma_mm, -20.0, 80.0)?;
        in_range("$.organs.liver.thickness_mm", o.liver.thickness_mm, 10.0, 80.0)?;
        in_range("$.organs.psoas.width_mm", o.psoas.width_mm, 10.0, 60.0)?;
        in_range("$.organs.crura.thickness_mm", o.crura.thickness_mm, 2.0, 12.0)?;
        in_range("$.organs.mesenteric_fat.thickness_mm", o.mesenteric_fat.thickness_mm, 0.0, 15.0)?;
        for (i, b) in self.bowel.iter().enumerate() {
            for (k, v) in b.center_mm.iter().enumerate() {
                finite(&format!("$.bowel[{i}].center_mm[{k}]"), *v)?;
            }
            in_range(&format!("$.bowel[{i}].radius_mm"), b.radius_mm, 2.0, 40.0)?;
            in_range(&format!("$.bowel[{i}].length_mm"), b.length_mm, 0.0, 120.0)?;
            in_range(&format!("$.bowel[{i}].direction_deg"), b.direction_deg, -180.0, 180.0)?;
            in_range(&format!("$.bowel[{i}].wall_mm"), b.wall_mm, 0.5, (0.5 * b.radius_mm).min(6.0))?;
        }
        let m = &self.bowel_motion;
        in_range("$.bowel_motion.peristalsis_mm", m.peristalsis_mm, 0.0, 15.0)?;
        in_range("$.bowel_motion.peristalsis_period_s", m.peristalsis_period_s, 2.0, 120.0)?;
        in_range("$.bowel_motion.push_per_indentation", m.push_per_indentation, 0.0, 2.0)?;
        in_range("$.bowel_motion.compression_tau_s", m.compression_tau_s, 0.1, 30.0)?;
        in_range("$.breathing.amplitude_mm", self.breathing.amplitude_mm, 0.0, 40.0)?;
        positive("$.breathing.period_s", self.breathing.period_s)?;
        in_range("$.pulse.amplitude_pct", self.pulse.amplitude_pct, 0.0, 30.0)?;
        in_range("$.pulse.rate_bpm", self.pulse.rate_bpm, 20.0, 250.0)?;
        positive("$.stiffness_n_per_mm", self.stiffness_n_per_mm)?;
        Ok(())
    }

    fn validate_aorta(&self) -> Result<(), SimError> {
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
        let (y_lo, y_hi) = (a.centerline_mm[0][1], a.centerline_mm[a.centerline_mm.len() - 1][1]);
        in_range("$.aorta.bifurcation_y_mm", a.bifurcation_y_mm, (-60.0f64).max(y_lo), 40.0f64.min(y_hi))?;
        in_range("$.aorta.wall_echogenicity", a.wall_echogenicity, 0.3, 3.0)?;
        in_range("$.aorta.thrombus.onset_lumen_radius_mm", a.thrombus.onset_lumen_radius_mm, 5.0, 60.0)?;
        in_range("$.aorta.thrombus.growth", a.thrombus.growth, 0.0, 0.9)?;
        for (i, p) in a.plaque.iter().enumerate() {
            in_range(&format!("$.aorta.plaque[{i}].y_mm"), p.y_mm, a.bifurcation_y_mm, y_hi)?;
            in_range(&format!("$.aorta.plaque[{i}].angle_deg"), p.angle_deg, -180.0, 180.0)?;
            in_range(&format!("$.aorta.plaque[{i}].arc_deg"), p.arc_deg, 1.0, 360.0)?;
            in_range(&format!("$.aorta.plaque[{i}].length_mm"), p.length_mm, 0.5, 60.0)?;
            in_range(&format!("$.aorta.plaque[{i}].thickness_mm"), p.thickness_mm, 0.3, 6.0)?;
        }
        Ok(())
    }

    fn validate_branches(&self) -> Result<(), SimError> {
        let b = &self.branches;
        in_range("$.branches.iliac.diameter_mm", b.iliac.diameter_mm, 4.0, 25.0)?;
        in_range("$.branches.iliac.divergence_deg", b.iliac.divergence_deg, 10.0, 45.0)?;
        in_range("$.branches.renal.above_bifurcation_mm", b.renal.above_bifurcation_mm, 60.0, 160.0)?;
        in_range("$.branches.renal.diameter_mm", b.renal.diameter_mm, 3.0, 10.0)?;
        in_range("$.branches.renal.posterior_deg", b.renal.posterior_deg, 0.0, 60.0)?;
        in_range("$.branches.sma.above_renal_mm", b.sma.above_renal_mm, 5.0, 40.0)?;
        in_range("$.branches.sma.diameter_mm", b.sma.diameter_mm, 4.0, 12.0)?;
        in_range("$.branches.sma.gap_mm", b.sma.gap_mm, 5.0, 30.0)?;
        in_range("$.branches.coeliac.above_sma_mm", b.coeliac.above_sma_mm, 5.0, 30.0)?;
        in_range("$.branches.coeliac.diameter_mm", b.coeliac.diameter_mm, 4.0, 12.0)?;
        in_range("$.branches.coeliac.length_mm", b.coeliac.length_mm, 5.0, 40.0)?;
        in_range("$.branches.left_renal_vein.diameter_mm", b.left_renal_vein.diameter_mm, 4.0, 15.0)?;
        let cl = &self.aorta.centerline_mm;
        let top = cl[cl.len() - 1][1];
        if self.coeliac_y() > top {
            return Err(invalid(
                "$.aorta.centerline_mm",
                format!(
                    "must reach the coeliac trunk's origin at y = {:.1} mm (bifurcation + renal + SMA + coeliac \
                     heights), ends at {top:.1}",
                    self.coeliac_y()
                ),
            ));
        }
        Ok(())
    }

    /// Abdominal wall layers (given, or derived from BMI).
    pub fn layers(&self) -> Layers {
        self.layers_mm.unwrap_or_else(|| Layers::from_bmi(self.bmi))
    }

    /// Height of the aortic bifurcation, mm: the aorta exists at and above it only.
    pub fn bifurcation_y(&self) -> f64 {
        self.aorta.bifurcation_y_mm
    }

    /// Height of the renal arteries' origin (and of the left renal vein), mm.
    pub fn renal_y(&self) -> f64 {
        self.bifurcation_y() + self.branches.renal.above_bifurcation_mm
    }

    /// Height of the SMA's origin, mm.
    pub fn sma_origin_y(&self) -> f64 {
        self.renal_y() + self.branches.sma.above_renal_mm
    }

    /// Height of the coeliac trunk's origin, mm.
    pub fn coeliac_y(&self) -> f64 {
        self.sma_origin_y() + self.branches.coeliac.above_sma_mm
    }

    /// Height of the liver's caudal edge, mm.
    pub fn liver_edge_y(&self) -> f64 {
        self.sma_origin_y() + self.organs.liver.edge_above_sma_mm
    }

    /// Whether the aorta exists at height `y` (at or above the bifurcation).
    pub fn has_aorta_at(&self, y: f64) -> bool {
        y >= self.bifurcation_y()
    }

    /// Whether any bowel loop holds gas.
    pub fn has_gas(&self) -> bool {
        self.bowel.iter().any(|b| b.content == BowelContent::Gas)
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

    /// Aorta centre at height `y` (rest, no pulse), mm. Below the bifurcation this is the
    /// centreline's continuation (the iliacs' and the IVC's reference), not a vessel.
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

    /// Maximum outer diameter of the aorta (at or above the bifurcation), mm.
    pub fn max_diameter(&self) -> f64 {
        let a = &self.aorta;
        let bif = self.bifurcation_y();
        let at_points = a
            .centerline_mm
            .iter()
            .zip(&a.diameter_mm)
            .filter(|(c, _)| c[1] >= bif)
            .map(|(_, d)| *d)
            .fold(0.0, f64::max);
        at_points.max(self.aorta_diameter(bif))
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
