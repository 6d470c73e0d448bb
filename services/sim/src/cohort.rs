//! A seeded generator of virtual screening patients (`aorta sim cohort`) and the statistics of
//! a generated cohort.
//!
//! Patient frame as in [`crate::patient`]: origin at the navel on the skin, **x** to the
//! patient's left, **y** cranial, **z** anterior, mm. Every patient `i` of a cohort is drawn from
//! its own generator seeded with `(seed, i)`, so patient `i` is the same for every cohort size.
//!
//! What is drawn, and where the numbers come from (textbook facts are cited; numbers this
//! project chose are marked *assumption*):
//!
//! * **BMI**: log-normal, median 27.4 kg/m², σ(ln) = 0.16, bounded to 16–55 — about 29 % with
//!   BMI ≥ 30 and 6 % with BMI ≥ 35, the shape of the screening population (men aged 65–74;
//!   Health Survey for England reports about a third of them obese). *Assumption*: one patient
//!   in ten ([`OBESE_STRATUM_EVERY`]) is drawn from the BMI ≥ 35 tail, so that every cohort of
//!   ten or more contains the hard-to-image patients the screening targets include.
//! * **Abdominal wall**: subcutaneous fat from BMI ([`Layers::from_bmi`], ×0.8–1.2), rectus
//!   8–15 mm (*assumption*, elderly men).
//! * **Intra-abdominal (visceral) depth**: the distance from the inner face of the rectus to the
//!   aorta's anterior wall — the sonographic "intra-abdominal fat thickness" of Armellini et al.
//!   (Int J Obes 1990; Stolk et al., Int J Obes 2001, use it in older adults) — grows with BMI:
//!   `30 + 2.5·(BMI − 22)` mm × log-normal(σ 0.2) (*assumption* fitted to the 3–10 cm those
//!   studies report), so the anterior wall lies ≈ 6 cm deep at BMI 22 and ≈ 13 cm at BMI 40.
//! * **Lumbar lordosis** (supine L1–S1 angle): normal, mean 42°, SD 10°, 20–70° (standing
//!   values 40–60° in Roussouly et al., Spine 2005; supine is flatter — *assumption*). The aorta
//!   lies on the lumbar spine, so its centreline follows the lordotic arc (radius
//!   `180 mm / angle`, apex at L3–L4 just above the bifurcation): more lordosis brings the apex
//!   forward by 0.5 mm per degree (*assumption*) and bends the aorta deeper cranially.
//! * **Landmarks** (Gray's Anatomy, 42nd ed.; Moore & Dalley, Clinically Oriented Anatomy): the
//!   bifurcation at L4, at or just below the navel (y ~ N(−10, 12) mm); the renal arteries at
//!   L1–L2, the infrarenal aorta ~ N(100, 12) mm long (two lumbar levels); the SMA ≈ 15 mm and
//!   the coeliac trunk ≈ 30 mm above the renal arteries (T12–L1).
//! * **Lateral position**: every infrarenal centreline point lies −5 to +25 mm left of the
//!   midline (the range; the aorta descends "slightly to the left" of the vertebral
//!   bodies, Gray's); the baseline is normal (mean 8 mm, SD 7 mm) within what the shape allows.
//! * **Tortuosity** (a lateral meander, amplitude |N(0, 3)| mm + 3 mm for aneurysms, ≤ 9 mm,
//!   wavelength 90–160 mm) and **neck angulation** (the angle between the infrarenal neck's axis
//!   and the sac's axis: N(25°, 12°) within 0–70° for fusiform aneurysms, where > 60° is the
//!   usual EVAR limit and is graded in the SVS reporting standards, Chaikof et al., J Vasc Surg
//!   2002; N(8°, 5°) within 0–25° otherwise — *assumption*). The bend points anterior and to the
//!   left (−20°–110° from +x in the x–z plane), the way aneurysm sacs grow.
//! * **Diameters and aneurysms**: normal infrarenal aortas of older men N(18.5, 2.0) mm,
//!   14–22 mm at the bifurcation, widening 1.5 mm per 100 mm cranially (so < 25 mm up to the
//!   coeliac trunk). Kinds: normal 50 %, ectatic (25–27 mm at the bifurcation, diffuse) 15 %, fusiform 20 %, localised 15 % — a deliberately enriched test world
//!   (*assumption*; screening prevalence is 1–5 %, e.g. 4.9 % in the MASS trial, Ashton et al.,
//!   Lancet 2002;360:1531–9). Aneurysm peak diameters 30 mm + exponential (mean 10 mm fusiform,
//!   8 mm localised; ≤ 75 / 60 mm), so about three in four are small (30–44 mm) as in screening.
//!   Fusiform sacs start below a 5–40 mm neck and reach towards the bifurcation; localised bulges
//!   (σ 6–12 mm) are centred anywhere between the bifurcation and the renal arteries.
//! * **Bowel gas** ([`GasBurden`]): none 55 %, moderate 35 %, severe 10 % (*assumption*,
//!   calibrated so that the severe class — the patients a sonographer needs graded compression
//!   and patience for (Puylaert, Radiology 1986;158:355–60) — is a few times the 1–3 % of first
//!   scans that screening programmes record as "aorta not visualised", mostly from bowel gas and
//!   obesity (the NHS AAA Screening Programme reports non-visualisation as a quality standard;
//!   MASS re-invited inadequate scans)).
//! * **Exam start** ([`ExamStart`]): the operator's placement, nominally
//!   [`NOMINAL_START_CRANIAL_MM`] cranial of the navel on the midline, transverse; position error
//!   N(0, 15 mm) per axis truncated at ±30 mm, orientation error N(0, 4°) per axis (tilt about the
//!   patient's x and y, rotation about the beam) truncated at ±10° (*assumption*: the issue's
//!   bounds at 2 and 2.5 σ).

use std::fmt::Write as _;

use serde::Serialize;

use crate::patient::{
    Aorta, BowelContent, BowelLoop, BowelMotion, Branches, Breathing, Coeliac, Ivc, Layers, Organs, Patient, Plaque,
    Pulse, RenalArteries, SCHEMA, Sma, Thrombus,
};
use crate::rng::SplitMix64;

/// The statistics file `aorta sim cohort` writes beside the patients (not a patient file).
pub const STATS_FILE: &str = "cohort_stats.json";

/// The patient files (`*.json` but [`STATS_FILE`]) of a cohort directory, sorted by name.
pub fn patient_files(dir: &std::path::Path) -> std::io::Result<Vec<std::path::PathBuf>> {
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir)? {
        let path = entry?.path();
        if path.extension().is_some_and(|x| x == "json") && path.file_name().is_some_and(|n| n != STATS_FILE) {
            files.push(path);
        }
    }
    files.sort();
    Ok(files)
}

/// Every this many patients, one (patient index ≡ 9 modulo this) comes from the BMI ≥ 35 tail.
pub const OBESE_STRATUM_EVERY: usize = 10;

/// The operator's nominal start: this far cranial of the navel, on the midline, mm.
pub const NOMINAL_START_CRANIAL_MM: f64 = 30.0;

/// Bound of the operator's start position error per axis, mm.
pub const START_POSITION_ERROR_MAX_MM: f64 = 30.0;

/// Bound of the operator's start orientation error per axis, degrees.
pub const START_ANGLE_ERROR_MAX_DEG: f64 = 10.0;

/// Share of each [`GasBurden`] class (none, moderate, severe).
pub const GAS_BURDEN_SHARES: [f64; 3] = [0.55, 0.35, 0.10];

/// Share of each [`AneurysmKind`] (normal, ectatic, fusiform, localised).
pub const ANEURYSM_SHARES: [f64; 4] = [0.50, 0.15, 0.20, 0.15];

/// Aneurysm shape of a generated patient.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum AneurysmKind {
    /// A normal aorta (< 25 mm everywhere).
    Normal,
    /// A diffusely widened aorta, 25–29.9 mm.
    Ectatic,
    /// A long, spindle-shaped dilatation below an infrarenal neck.
    Fusiform,
    /// A short, localised bulge anywhere along the infrarenal aorta.
    Localised,
}

impl AneurysmKind {
    /// All kinds, in [`ANEURYSM_SHARES`] order.
    pub const ALL: [AneurysmKind; 4] =
        [AneurysmKind::Normal, AneurysmKind::Ectatic, AneurysmKind::Fusiform, AneurysmKind::Localised];

    /// The name in `cohort.csv`.
    pub fn as_str(self) -> &'static str {
        match self {
            AneurysmKind::Normal => "normal",
            AneurysmKind::Ectatic => "ectatic",
            AneurysmKind::Fusiform => "fusiform",
            AneurysmKind::Localised => "localised",
        }
    }
}

/// Bowel-gas burden class of a generated patient.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum GasBurden {
    /// No gas over the aorta's course.
    None,
    /// One to three small pockets (4–9 mm) somewhere over the infrarenal aorta.
    Moderate,
    /// Four to six large pockets (7–14 mm), at least two over the aorta near the start.
    Severe,
}

impl GasBurden {
    /// All classes, in [`GAS_BURDEN_SHARES`] order.
    pub const ALL: [GasBurden; 3] = [GasBurden::None, GasBurden::Moderate, GasBurden::Severe];

    /// The name in `cohort.csv`.
    pub fn as_str(self) -> &'static str {
        match self {
            GasBurden::None => "none",
            GasBurden::Moderate => "moderate",
            GasBurden::Severe => "severe",
        }
    }
}

/// Where the operator put the probe to start the exam.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ExamStart {
    /// Probe face centre on the resting skin `[x, y]`, mm (patient frame).
    pub position_mm: [f64; 2],
    /// Orientation relative to the transverse reference: extrinsic rotations about the patient's
    /// x, y and z axes, degrees (as `aorta sim frame --probe`'s `rx, ry, rz`).
    pub rotation_deg: [f64; 3],
}

impl ExamStart {
    /// Position error from the nominal start `[0, NOMINAL_START_CRANIAL_MM]`, mm.
    pub fn position_error_mm(&self) -> [f64; 2] {
        [self.position_mm[0], self.position_mm[1] - NOMINAL_START_CRANIAL_MM]
    }
}

/// What was drawn for one patient besides the patient file itself (the cohort's statistics).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Draws {
    /// Aneurysm kind.
    pub aneurysm: AneurysmKind,
    /// Patient `y` of the largest diameter, mm.
    pub peak_y_mm: f64,
    /// Where the peak lies between the bifurcation (0) and the lowest renal artery (1).
    pub peak_fraction: f64,
    /// Patient `y` of the aortic bifurcation, mm.
    pub bifurcation_y_mm: f64,
    /// Patient `y` of the renal arteries' origin, mm.
    pub renal_y_mm: f64,
    /// Intra-abdominal depth (rectus to the aorta's anterior wall at the lordosis apex), mm.
    pub visceral_mm: f64,
    /// Supine lumbar lordosis, degrees.
    pub lordosis_deg: f64,
    /// Depth of the aorta's anterior wall below the skin at the nominal start level, mm.
    pub depth_mm: f64,
    /// Centreline `x` at the nominal start level, mm (left of the midline positive).
    pub lateral_mm: f64,
    /// Infrarenal centreline length over its end-to-end distance.
    pub tortuosity_index: f64,
    /// Neck angulation, degrees.
    pub neck_angle_deg: f64,
    /// Bowel-gas class.
    pub gas: GasBurden,
    /// The operator's start.
    pub start: ExamStart,
}

/// One generated patient and what was drawn for it.
#[derive(Clone, Debug)]
pub struct CohortMember {
    /// The patient.
    pub patient: Patient,
    /// What was drawn.
    pub draws: Draws,
    /// IVC variant name.
    pub ivc_variant: &'static str,
}

/// Generates `n` valid patients from `seed` (patient `i` is the same for every `n`).
pub fn generate(seed: u64, n: usize) -> Vec<CohortMember> {
    (0..n).map(|i| member(seed, i)).collect()
}

/// Normal with mean `mean` and SD `sd`, redrawn until within `[lo, hi]` (clamped after 64 draws).
fn truncated_normal(rng: &mut SplitMix64, mean: f64, sd: f64, lo: f64, hi: f64) -> f64 {
    let mut v = mean + sd * rng.normal();
    for _ in 0..64 {
        if (lo..=hi).contains(&v) {
            return v;
        }
        v = mean + sd * rng.normal();
    }
    v.clamp(lo, hi)
}

/// Index of the first share whose cumulative sum exceeds a uniform draw.
fn pick(rng: &mut SplitMix64, shares: &[f64]) -> usize {
    let u = rng.uniform();
    let mut acc = 0.0;
    for (k, s) in shares.iter().enumerate() {
        acc += s;
        if u < acc {
            return k;
        }
    }
    shares.len() - 1
}

/// BMI: log-normal (median 27.4, σ(ln) 0.16) in 16–55, or its ≥ 35 tail for the obese stratum.
fn draw_bmi(rng: &mut SplitMix64, obese_stratum: bool) -> f64 {
    let lo = if obese_stratum { 35.0_f64.ln() } else { 16.0_f64.ln() };
    truncated_normal(rng, 27.4_f64.ln(), 0.16, lo, 55.0_f64.ln()).exp()
}

/// The aorta's diameter profile (outer diameter at each `y`).
struct Profile {
    kind: AneurysmKind,
    base_mm: f64,
    peak_mm: f64,
    center_y: f64,
    half_len_mm: f64,
    y_bif: f64,
}

impl Profile {
    fn diameter(&self, y: f64) -> f64 {
        let taper = self.base_mm + 0.015 * (y - self.y_bif);
        let rel = (y - self.center_y) / self.half_len_mm;
        let bulge = match self.kind {
            AneurysmKind::Normal | AneurysmKind::Ectatic => 0.0,
            // A flat-topped sac (super-Gaussian of order 4).
            AneurysmKind::Fusiform => (-0.5 * rel.powi(4)).exp(),
            AneurysmKind::Localised => (-0.5 * rel * rel).exp(),
        };
        taper + (self.peak_mm - taper).max(0.0) * bulge
    }
}

fn member(seed: u64, i: usize) -> CohortMember {
    let mut rng = SplitMix64::new(crate::rng::mix(seed ^ (i as u64).wrapping_mul(0x9E37_79B9)));
    let bmi = draw_bmi(&mut rng, i % OBESE_STRATUM_EVERY == OBESE_STRATUM_EVERY - 1);
    let base = Layers::from_bmi(bmi);
    let layers = Layers {
        skin: round1(rng.range(1.5, 2.8)),
        fat: round1((base.fat * rng.range(0.8, 1.2)).max(4.0)),
        muscle: round1(rng.range(8.0, 15.0)),
    };
    let wall = layers.wall_mm();
    let visceral = ((30.0 + 2.5 * (bmi - 22.0)) * (0.2 * rng.normal()).exp()).clamp(15.0, 160.0);
    let lordosis_deg = truncated_normal(&mut rng, 42.0, 10.0, 20.0, 70.0);

    // Landmarks along y.
    let y_bif = truncated_normal(&mut rng, -10.0, 12.0, -40.0, 20.0);
    let infrarenal = truncated_normal(&mut rng, 100.0, 12.0, 75.0, 130.0);
    let y_renal = y_bif + infrarenal;

    // Diameter profile.
    let aneurysm = AneurysmKind::ALL[pick(&mut rng, &ANEURYSM_SHARES)];
    let normal_d = truncated_normal(&mut rng, 18.5, 2.0, 14.0, 22.0);
    let profile = match aneurysm {
        AneurysmKind::Normal => {
            Profile { kind: aneurysm, base_mm: normal_d, peak_mm: 0.0, center_y: y_bif, half_len_mm: 1.0, y_bif }
        }
        AneurysmKind::Ectatic => Profile {
            kind: aneurysm,
            base_mm: rng.range(25.0, 27.0),
            peak_mm: 0.0,
            center_y: y_bif,
            half_len_mm: 1.0,
            y_bif,
        },
        AneurysmKind::Fusiform => {
            let neck = truncated_normal(&mut rng, 20.0, 10.0, 5.0, 40.0);
            let top = y_renal - neck;
            let bottom = y_bif + rng.range(0.0, 20.0);
            Profile {
                kind: aneurysm,
                base_mm: normal_d,
                peak_mm: (30.0 - 10.0 * (1.0 - rng.uniform()).ln()).min(75.0),
                center_y: 0.5 * (top + bottom),
                half_len_mm: (0.5 * (top - bottom)).max(15.0),
                y_bif,
            }
        }
        AneurysmKind::Localised => {
            let sigma = rng.range(6.0, 12.0);
            Profile {
                kind: aneurysm,
                base_mm: normal_d,
                peak_mm: (30.0 - 8.0 * (1.0 - rng.uniform()).ln()).min(60.0),
                center_y: rng.range(y_bif + sigma, y_renal - sigma),
                half_len_mm: sigma,
                y_bif,
            }
        }
    };

    // Centreline shape: lordotic arc (z), tortuous meander (x), neck bend (x and z).
    let arc_radius = 180.0 / lordosis_deg.to_radians();
    let y_apex = y_bif + 15.0;
    let tort_amp = (3.0 * rng.normal().abs() + if profile.peak_mm > 0.0 { 3.0 } else { 0.0 }).min(9.0);
    let tort_wavelength = rng.range(90.0, 160.0);
    let tort_phase = rng.range(0.0, std::f64::consts::TAU);
    let neck_angle_deg = if aneurysm == AneurysmKind::Fusiform {
        truncated_normal(&mut rng, 25.0, 12.0, 0.0, 70.0)
    } else {
        truncated_normal(&mut rng, 8.0, 5.0, 0.0, 25.0)
    };
    let bend_dir = rng.range(-20.0_f64, 110.0).to_radians();
    let y_neck = match aneurysm {
        AneurysmKind::Fusiform => profile.center_y + profile.half_len_mm,
        _ => y_renal - 20.0,
    };
    let bend_len = (y_neck - y_bif).max(20.0);
    let bend_amp = (neck_angle_deg.to_radians().tan() * bend_len / std::f64::consts::PI).min(30.0);
    let bend = |y: f64| -> f64 {
        if y <= y_bif || y >= y_neck { 0.0 } else { bend_amp * (std::f64::consts::PI * (y_neck - y) / bend_len).sin() }
    };
    let dev_x =
        |y: f64| tort_amp * (std::f64::consts::TAU * y / tort_wavelength + tort_phase).sin() + bend(y) * bend_dir.cos();
    let dev_z = |y: f64| bend(y) * bend_dir.sin() - (y - y_apex).powi(2) / (2.0 * arc_radius);

    // Sample at 5 mm from 40 mm below the bifurcation (the iliac level) to 50 mm above the
    // renal arteries (past the SMA and coeliac trunk).
    let ys: Vec<f64> = {
        let (y0, y1) = ((y_bif - 40.0).round(), (y_renal + 50.0).round());
        let mut ys: Vec<f64> = (0..).map(|k| y0 + 5.0 * f64::from(k)).take_while(|y| *y <= y1).collect();
        // A sample at the sac's centre, so a short bulge keeps its peak diameter.
        if profile.peak_mm > 0.0 {
            let c = round1(profile.center_y);
            match ys.iter_mut().find(|y| (**y - c).abs() < 1.0) {
                Some(near) => *near = c,
                None => {
                    ys.push(c);
                    ys.sort_by(f64::total_cmp);
                }
            }
        }
        ys
    };
    let infra: Vec<f64> = ys.iter().copied().filter(|y| (y_bif..=y_renal).contains(y)).collect();
    let (dmin, dmax) = infra.iter().map(|y| dev_x(*y)).fold((f64::MAX, f64::MIN), |(a, b), d| (a.min(d), b.max(d)));
    // A meander and bend wider than the 30 mm band is narrowed to fit it (with 1 mm to spare).
    let lateral_scale = (29.0 / (dmax - dmin).max(1e-9)).min(1.0);
    let (dmin, dmax) = (lateral_scale * dmin, lateral_scale * dmax);
    // The lateral baseline keeps every infrarenal point within −5..25 mm of the midline.
    let x0 = truncated_normal(&mut rng, 8.0, 7.0, -5.0 - dmin, 25.0 - dmax);
    let apex_shift = 0.5 * (lordosis_deg - 42.0);
    let z_apex_top = -(wall + visceral - apex_shift).max(wall + 8.0);
    let mut centerline = Vec::with_capacity(ys.len());
    let mut diameters = Vec::with_capacity(ys.len());
    for &y in &ys {
        let d = profile.diameter(y);
        let x = (x0 + lateral_scale * dev_x(y)).clamp(-5.0, 25.0);
        let z = z_apex_top + dev_z(y) - d / 2.0;
        centerline.push([round1(x), y, round1(z)]);
        diameters.push(round1(d));
    }
    let plaque = draw_plaque(&mut rng, profile.peak_mm > 0.0, y_bif, y_renal);
    let aorta = Aorta {
        centerline_mm: centerline,
        diameter_mm: diameters,
        wall_mm: round1(rng.range(1.5, 2.5)),
        bifurcation_y_mm: round1(y_bif),
        wall_echogenicity: round1(rng.range(0.6, 1.8)),
        thrombus: Thrombus::default(),
        plaque,
    };
    let branches = Branches {
        renal: RenalArteries { above_bifurcation_mm: round1(infrarenal), ..RenalArteries::default() },
        sma: Sma {
            above_renal_mm: round1(rng.range(10.0, 20.0)),
            diameter_mm: round1(rng.range(6.0, 8.0)),
            gap_mm: round1(rng.range(8.0, 16.0)),
        },
        coeliac: Coeliac { above_sma_mm: round1(rng.range(10.0, 15.0)), ..Coeliac::default() },
        ..Branches::default()
    };

    let r_mid = normal_d / 2.0;
    let (ivc_variant, ivc) = draw_ivc(&mut rng, r_mid);
    let gas_class = GasBurden::ALL[pick(&mut rng, &GAS_BURDEN_SHARES)];
    let tmp = Patient {
        schema: SCHEMA.to_owned(),
        id: format!("P{:04}", i + 1),
        seed: crate::rng::mix(seed.wrapping_add(i as u64)) >> 11,
        bmi: round1(bmi),
        layers_mm: Some(layers),
        aorta,
        ivc,
        spine_offset_mm: round1(rng.range(4.0, 20.0)),
        branches,
        organs: Organs::default(),
        bowel: Vec::new(),
        bowel_motion: BowelMotion::default(),
        breathing: Breathing { amplitude_mm: round1(rng.range(3.0, 10.0)), period_s: round1(rng.range(3.0, 6.0)) },
        pulse: Pulse { amplitude_pct: round1(rng.range(2.0, 6.0)), rate_bpm: round1(rng.range(55.0, 95.0)) },
        stiffness_n_per_mm: (rng.range(0.25, 0.9) * 100.0).round() / 100.0,
    };
    let mut bowel = draw_gas(&mut rng, gas_class, &tmp, y_bif, y_renal);
    bowel.extend(draw_fluid_loops(&mut rng, &tmp, y_bif, y_renal));
    let start = ExamStart {
        position_mm: [
            round1(truncated_normal(&mut rng, 0.0, 15.0, -START_POSITION_ERROR_MAX_MM, START_POSITION_ERROR_MAX_MM)),
            round1(
                NOMINAL_START_CRANIAL_MM
                    + truncated_normal(&mut rng, 0.0, 15.0, -START_POSITION_ERROR_MAX_MM, START_POSITION_ERROR_MAX_MM),
            ),
        ],
        rotation_deg: [0; 3].map(|_| {
            round1(truncated_normal(&mut rng, 0.0, 4.0, -START_ANGLE_ERROR_MAX_DEG, START_ANGLE_ERROR_MAX_DEG))
        }),
    };
    let patient = Patient { bowel, ..tmp };
    let (peak_y, peak_d) = peak(&patient);
    let c = patient.aorta_center(NOMINAL_START_CRANIAL_MM);
    let draws = Draws {
        aneurysm,
        peak_y_mm: if peak_d >= 30.0 { peak_y } else { f64::NAN },
        peak_fraction: if peak_d >= 30.0 { (peak_y - y_bif) / (y_renal - y_bif) } else { f64::NAN },
        bifurcation_y_mm: round1(y_bif),
        renal_y_mm: round1(y_renal),
        visceral_mm: round1(visceral),
        lordosis_deg: round1(lordosis_deg),
        depth_mm: round1(-(c[2] + patient.aorta_diameter(NOMINAL_START_CRANIAL_MM) / 2.0)),
        lateral_mm: round1(c[0]),
        tortuosity_index: tortuosity_index(&patient, y_bif, y_renal),
        neck_angle_deg: round1(neck_angle_deg),
        gas: gas_class,
        start,
    };
    CohortMember { patient, draws, ivc_variant }
}

/// The IVC to the aorta's right: normal, flat (dehydrated), distended, or left-sided (≈ 0.2–0.5 %
/// of people; over-represented here, *assumption*, so the test world contains it).
fn draw_ivc(rng: &mut SplitMix64, r_mid: f64) -> (&'static str, Ivc) {
    match rng.uniform() {
        u if u < 0.7 => (
            "normal",
            Ivc {
                offset_mm: [round1(-(r_mid + rng.range(10.0, 16.0))), round1(rng.range(-2.0, 6.0))],
                width_mm: round1(rng.range(18.0, 26.0)),
                height_mm: round1(rng.range(10.0, 16.0)),
            },
        ),
        u if u < 0.85 => (
            "flat",
            Ivc {
                offset_mm: [round1(-(r_mid + rng.range(10.0, 16.0))), round1(rng.range(0.0, 6.0))],
                width_mm: round1(rng.range(20.0, 28.0)),
                height_mm: round1(rng.range(4.0, 7.0)),
            },
        ),
        u if u < 0.97 => (
            "distended",
            Ivc {
                offset_mm: [round1(-(r_mid + rng.range(12.0, 18.0))), round1(rng.range(-2.0, 4.0))],
                width_mm: round1(rng.range(24.0, 30.0)),
                height_mm: round1(rng.range(18.0, 24.0)),
            },
        ),
        _ => (
            "left-sided",
            Ivc {
                offset_mm: [round1(r_mid + rng.range(10.0, 16.0)), round1(rng.range(-2.0, 6.0))],
                width_mm: round1(rng.range(18.0, 24.0)),
                height_mm: round1(rng.range(10.0, 15.0)),
            },
        ),
    }
}

/// Gas pockets of a burden class, in the peritoneal space between the abdominal wall and the
/// aorta's anterior wall, over the infrarenal aorta (`y_bif..y_renal`).
fn draw_gas(rng: &mut SplitMix64, class: GasBurden, p: &Patient, y_bif: f64, y_renal: f64) -> Vec<BowelLoop> {
    let (count, r_lo, r_hi, over_aorta) = match class {
        GasBurden::None => return Vec::new(),
        GasBurden::Moderate => (1 + (rng.uniform() * 3.0) as usize, 4.0, 9.0, 0),
        GasBurden::Severe => (4 + (rng.uniform() * 3.0) as usize, 7.0, 14.0, 2),
    };
    let wall = p.layers().wall_mm();
    (0..count)
        .map(|k| {
            let near_start = k < over_aorta;
            let y = if near_start {
                NOMINAL_START_CRANIAL_MM + rng.range(-25.0, 25.0)
            } else {
                rng.range(y_bif - 20.0, y_renal)
            };
            let c = p.aorta_center(y);
            let x = if near_start { c[0] + rng.range(-15.0, 15.0) } else { c[0] + rng.range(-45.0, 45.0) };
            let aorta_top = c[2] + p.aorta_diameter(y) / 2.0;
            // The pocket fits between the wall and the aorta with 2 mm to spare on either side.
            let room = (-wall - aorta_top - 4.0).max(2.0);
            let radius = round1(rng.range(r_lo, r_hi).min(room / 2.0).max(2.0));
            let top = -(wall + radius + 2.0);
            let bottom = (aorta_top + radius + 2.0).min(top);
            BowelLoop {
                center_mm: [round1(x), round1(y), round1(rng.range(bottom, top))],
                radius_mm: round1(radius),
                length_mm: round1(rng.range(0.0, 30.0)),
                direction_deg: round1(rng.range(-180.0, 180.0)),
                wall_mm: floor1(rng.range(1.0, 2.5).min(0.5 * radius)),
                content: BowelContent::Gas,
            }
        })
        .collect()
}

/// Fluid-filled small-bowel loops (none 50 %, one 35 %, two 15 %; *assumption*): anechoic,
/// round, walled — a look-alike of a vessel in cross-section — placed beside the aorta
/// (30–70 mm from its centreline), never over it.
fn draw_fluid_loops(rng: &mut SplitMix64, p: &Patient, y_bif: f64, y_renal: f64) -> Vec<BowelLoop> {
    let count = pick(rng, &[0.5, 0.35, 0.15]);
    let wall = p.layers().wall_mm();
    (0..count)
        .map(|_| {
            let y = rng.range(y_bif, y_renal);
            let c = p.aorta_center(y);
            let side = if rng.uniform() < 0.5 { -1.0 } else { 1.0 };
            let radius = round1(rng.range(8.0, 14.0));
            let top = -(wall + radius + 2.0);
            BowelLoop {
                center_mm: [round1(c[0] + side * rng.range(30.0, 70.0)), round1(y), round1(top.min(c[2] + 10.0))],
                radius_mm: round1(radius),
                length_mm: round1(rng.range(10.0, 40.0)),
                direction_deg: round1(rng.range(-180.0, 180.0)),
                wall_mm: round1(rng.range(1.5, 3.0)),
                content: BowelContent::Fluid,
            }
        })
        .collect()
}

/// Calcified plaques (*assumption*: 35 % of normal aortas and 60 % of dilated ones carry one to
/// three), along the infrarenal aorta.
fn draw_plaque(rng: &mut SplitMix64, dilated: bool, y_bif: f64, y_renal: f64) -> Vec<Plaque> {
    let p_any = if dilated { 0.6 } else { 0.35 };
    if rng.uniform() >= p_any {
        return Vec::new();
    }
    let count = 1 + pick(rng, &[0.5, 0.3, 0.2]);
    (0..count)
        .map(|_| Plaque {
            y_mm: round1(rng.range(y_bif + 5.0, y_renal)),
            angle_deg: round1(rng.range(-180.0, 180.0)),
            arc_deg: round1(rng.range(20.0, 90.0)),
            length_mm: round1(rng.range(3.0, 15.0)),
            thickness_mm: round1(rng.range(0.8, 2.5)),
        })
        .collect()
}

/// Gas-filled bowel loops of a patient.
fn gas_loops(p: &Patient) -> usize {
    p.bowel.iter().filter(|b| b.content == BowelContent::Gas).count()
}

/// The largest outer diameter and its `y` (on the 5 mm samples).
fn peak(p: &Patient) -> (f64, f64) {
    p.aorta
        .centerline_mm
        .iter()
        .zip(&p.aorta.diameter_mm)
        .fold((f64::NAN, 0.0), |best, (c, d)| if *d > best.1 { (c[1], *d) } else { best })
}

/// Centreline length between `y0` and `y1` over the straight distance between its ends.
fn tortuosity_index(p: &Patient, y0: f64, y1: f64) -> f64 {
    let n = 200;
    let pts: Vec<[f64; 3]> = (0..=n).map(|k| p.aorta_center(y0 + (y1 - y0) * f64::from(k) / f64::from(n))).collect();
    let dist =
        |a: &[f64; 3], b: &[f64; 3]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
    let length: f64 = pts.windows(2).map(|w| dist(&w[0], &w[1])).sum();
    (length / dist(&pts[0], &pts[n as usize]) * 1000.0).round() / 1000.0
}

/// Rounded down to 0.1 (a bound that must still hold after rounding).
fn floor1(v: f64) -> f64 {
    (v * 10.0).floor() / 10.0
}

fn round1(v: f64) -> f64 {
    (v * 10.0).round() / 10.0
}

/// Screening classification of a maximum diameter (DESIGN §7 thresholds).
pub fn classify(diameter_mm: f64) -> &'static str {
    match diameter_mm {
        d if d < 25.0 => "normal",
        d if d < 30.0 => "ectatic",
        d if d < 40.0 => "aneurysm-small",
        d if d < 55.0 => "aneurysm-medium",
        _ => "aneurysm-large",
    }
}

/// `cohort.csv`: one row per patient.
pub fn summary_csv(members: &[CohortMember]) -> String {
    let mut s = String::from(
        "id,seed,bmi,fat_mm,visceral_mm,lordosis_deg,aorta_depth_mm,lateral_mm,max_diameter_mm,classification,\
         aneurysm,peak_y_mm,peak_fraction,bifurcation_y_mm,renal_y_mm,tortuosity_index,neck_angle_deg,gas_class,\
         gas_pockets,ivc_variant,start_x_mm,start_y_mm,start_rx_deg,start_ry_deg,start_rz_deg\n",
    );
    let opt = |v: f64| if v.is_finite() { format!("{v:.2}") } else { String::new() };
    for m in members {
        let (p, d) = (&m.patient, &m.draws);
        let _ = writeln!(
            s,
            "{},{},{:.1},{:.1},{:.1},{:.1},{:.1},{:.1},{:.1},{},{},{},{},{:.1},{:.1},{:.3},{:.1},{},{},{},{:.1},{:.1},{:.1},{:.1},{:.1}",
            p.id,
            p.seed,
            p.bmi,
            p.layers().fat,
            d.visceral_mm,
            d.lordosis_deg,
            d.depth_mm,
            d.lateral_mm,
            p.max_diameter(),
            classify(p.max_diameter()),
            d.aneurysm.as_str(),
            opt(d.peak_y_mm),
            opt(d.peak_fraction),
            d.bifurcation_y_mm,
            d.renal_y_mm,
            d.tortuosity_index,
            d.neck_angle_deg,
            d.gas.as_str(),
            gas_loops(p),
            m.ivc_variant,
            d.start.position_mm[0],
            d.start.position_mm[1],
            d.start.rotation_deg[0],
            d.start.rotation_deg[1],
            d.start.rotation_deg[2],
        );
    }
    s
}

/// Minimum, median and maximum of a quantity over a cohort.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Spread {
    /// How many patients have the quantity.
    pub n: usize,
    /// Smallest value.
    pub min: f64,
    /// Median (mean of the two middle values for an even count).
    pub median: f64,
    /// Largest value.
    pub max: f64,
}

impl Spread {
    /// The spread of the finite values of `values` (`None` when there are none).
    pub fn of(values: impl IntoIterator<Item = f64>) -> Option<Spread> {
        let mut v: Vec<f64> = values.into_iter().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        let n = v.len();
        let median = if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) };
        Some(Spread { n, min: v[0], median, max: v[n - 1] })
    }
}

/// Count and share of a class.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Share {
    /// Patients in the class.
    pub count: usize,
    /// Their share of the cohort, 0–1.
    pub share: f64,
}

/// `cohort_stats.json`: the cohort's statistics.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CohortStats {
    /// Cohort seed.
    pub seed: u64,
    /// Patients.
    pub n: usize,
    /// BMI, kg/m².
    pub bmi: Option<Spread>,
    /// Patients with BMI ≥ 30.
    pub bmi_ge_30: Share,
    /// Patients with BMI ≥ 35.
    pub bmi_ge_35: Share,
    /// Subcutaneous fat, mm.
    pub fat_mm: Option<Spread>,
    /// Intra-abdominal depth (rectus to aorta), mm.
    pub visceral_mm: Option<Spread>,
    /// Supine lumbar lordosis, degrees.
    pub lordosis_deg: Option<Spread>,
    /// Anterior-wall depth below the skin at the nominal start level, mm.
    pub depth_mm: Option<Spread>,
    /// Centreline `x` at the nominal start level, mm.
    pub lateral_mm: Option<Spread>,
    /// Smallest and largest infrarenal centreline `x` over the cohort, mm.
    pub infrarenal_x_range_mm: [f64; 2],
    /// Bifurcation `y`, mm.
    pub bifurcation_y_mm: Option<Spread>,
    /// Infrarenal length (bifurcation to renal arteries), mm.
    pub infrarenal_length_mm: Option<Spread>,
    /// Infrarenal tortuosity index.
    pub tortuosity_index: Option<Spread>,
    /// Neck angulation, degrees.
    pub neck_angle_deg: Option<Spread>,
    /// Maximum outer diameter, mm.
    pub max_diameter_mm: Option<Spread>,
    /// Per kind: how many, and their maximum diameters (mm).
    pub aneurysm_kinds: Vec<(AneurysmKind, Share, Option<Spread>)>,
    /// Peaks of the aneurysms (≥ 30 mm) between the bifurcation (0) and the renal arteries (1).
    pub aneurysm_peak_fraction: Option<Spread>,
    /// Per class: how many, and their gas pockets.
    pub gas_classes: Vec<(GasBurden, Share, Option<Spread>)>,
    /// Start position error, lateral (x), mm.
    pub start_error_x_mm: Option<Spread>,
    /// Start position error, cranio-caudal (y), mm.
    pub start_error_y_mm: Option<Spread>,
    /// Start position error, distance, mm.
    pub start_error_mm: Option<Spread>,
    /// Start orientation error, largest of the three axes, degrees.
    pub start_angle_error_deg: Option<Spread>,
}

impl CohortStats {
    /// The statistics of `members`, generated with `seed`.
    pub fn of(seed: u64, members: &[CohortMember]) -> CohortStats {
        let n = members.len();
        let share = |count: usize| Share { count, share: if n == 0 { 0.0 } else { count as f64 / n as f64 } };
        let spread = |f: &dyn Fn(&CohortMember) -> f64| Spread::of(members.iter().map(f));
        let (mut xlo, mut xhi) = (f64::INFINITY, f64::NEG_INFINITY);
        for m in members {
            for c in &m.patient.aorta.centerline_mm {
                if (m.draws.bifurcation_y_mm..=m.draws.renal_y_mm).contains(&c[1]) {
                    xlo = xlo.min(c[0]);
                    xhi = xhi.max(c[0]);
                }
            }
        }
        CohortStats {
            seed,
            n,
            bmi: spread(&|m| m.patient.bmi),
            bmi_ge_30: share(members.iter().filter(|m| m.patient.bmi >= 30.0).count()),
            bmi_ge_35: share(members.iter().filter(|m| m.patient.bmi >= 35.0).count()),
            fat_mm: spread(&|m| m.patient.layers().fat),
            visceral_mm: spread(&|m| m.draws.visceral_mm),
            lordosis_deg: spread(&|m| m.draws.lordosis_deg),
            depth_mm: spread(&|m| m.draws.depth_mm),
            lateral_mm: spread(&|m| m.draws.lateral_mm),
            infrarenal_x_range_mm: [xlo, xhi],
            bifurcation_y_mm: spread(&|m| m.draws.bifurcation_y_mm),
            infrarenal_length_mm: spread(&|m| m.draws.renal_y_mm - m.draws.bifurcation_y_mm),
            tortuosity_index: spread(&|m| m.draws.tortuosity_index),
            neck_angle_deg: spread(&|m| m.draws.neck_angle_deg),
            max_diameter_mm: spread(&|m| m.patient.max_diameter()),
            aneurysm_kinds: AneurysmKind::ALL
                .iter()
                .map(|&k| {
                    let of_kind: Vec<&CohortMember> = members.iter().filter(|m| m.draws.aneurysm == k).collect();
                    (k, share(of_kind.len()), Spread::of(of_kind.iter().map(|m| m.patient.max_diameter())))
                })
                .collect(),
            aneurysm_peak_fraction: spread(&|m| m.draws.peak_fraction),
            gas_classes: GasBurden::ALL
                .iter()
                .map(|&g| {
                    let of_class: Vec<&CohortMember> = members.iter().filter(|m| m.draws.gas == g).collect();
                    (g, share(of_class.len()), Spread::of(of_class.iter().map(|m| gas_loops(&m.patient) as f64)))
                })
                .collect(),
            start_error_x_mm: spread(&|m| m.draws.start.position_error_mm()[0]),
            start_error_y_mm: spread(&|m| m.draws.start.position_error_mm()[1]),
            start_error_mm: spread(&|m| {
                let e = m.draws.start.position_error_mm();
                e[0].hypot(e[1])
            }),
            start_angle_error_deg: spread(&|m| m.draws.start.rotation_deg.iter().fold(0.0, |a: f64, r| a.max(r.abs()))),
        }
    }

    /// The statistics as a table for the terminal.
    pub fn table(&self) -> String {
        let mut s = format!("cohort seed {}: {} patients\n", self.seed, self.n);
        let row = |s: &mut String, name: &str, v: &Option<Spread>| {
            let _ = match v {
                Some(v) => writeln!(s, "  {name:<34} min {:>7.1}  median {:>7.1}  max {:>7.1}", v.min, v.median, v.max),
                None => writeln!(s, "  {name:<34} —"),
            };
        };
        row(&mut s, "BMI, kg/m²", &self.bmi);
        let _ = writeln!(
            s,
            "  {:<34} {} ({:.1} %); BMI ≥ 30: {} ({:.1} %)",
            "BMI ≥ 35",
            self.bmi_ge_35.count,
            100.0 * self.bmi_ge_35.share,
            self.bmi_ge_30.count,
            100.0 * self.bmi_ge_30.share
        );
        row(&mut s, "subcutaneous fat, mm", &self.fat_mm);
        row(&mut s, "intra-abdominal depth, mm", &self.visceral_mm);
        row(&mut s, "lumbar lordosis (supine), °", &self.lordosis_deg);
        row(&mut s, "aorta depth (anterior wall), mm", &self.depth_mm);
        row(&mut s, "lateral position (x at start), mm", &self.lateral_mm);
        let _ = writeln!(
            s,
            "  {:<34} {:.1} … {:.1}",
            "infrarenal centreline x, mm", self.infrarenal_x_range_mm[0], self.infrarenal_x_range_mm[1]
        );
        row(&mut s, "bifurcation y, mm", &self.bifurcation_y_mm);
        row(&mut s, "infrarenal length, mm", &self.infrarenal_length_mm);
        row(&mut s, "tortuosity index", &self.tortuosity_index);
        row(&mut s, "neck angulation, °", &self.neck_angle_deg);
        row(&mut s, "max diameter, mm", &self.max_diameter_mm);
        for (k, sh, d) in &self.aneurysm_kinds {
            row(&mut s, &format!("{:<10} {:>3} ({:>4.1} %) max d, mm", k.as_str(), sh.count, 100.0 * sh.share), d);
        }
        row(&mut s, "aneurysm peak, bifurcation→renal", &self.aneurysm_peak_fraction);
        for (g, sh, d) in &self.gas_classes {
            row(&mut s, &format!("gas {:<8} {:>3} ({:>4.1} %) pockets", g.as_str(), sh.count, 100.0 * sh.share), d);
        }
        row(&mut s, "start error x, mm", &self.start_error_x_mm);
        row(&mut s, "start error y, mm", &self.start_error_y_mm);
        row(&mut s, "start error distance, mm", &self.start_error_mm);
        row(&mut s, "start error, largest angle, °", &self.start_angle_error_deg);
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cohort_is_valid_deterministic_and_independent_of_its_size() {
        let a = generate(7, 200);
        let b = generate(7, 30);
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x.patient, y.patient);
            assert_eq!(x.draws.start, y.draws.start);
        }
        for m in &a {
            m.patient.validate().unwrap_or_else(|e| panic!("{}: {e}", m.patient.id));
        }
        assert_ne!(generate(8, 1)[0].patient, a[0].patient);
        let csv = summary_csv(&a);
        assert_eq!(csv.lines().count(), 201);
        let columns = csv.lines().next().unwrap().split(',').count();
        assert!(csv.lines().all(|l| l.split(',').count() == columns));
    }

    /// Ranges and frequencies over a large cohort.
    #[test]
    fn a_large_cohort_has_the_stated_distributions() {
        let n = 2000;
        let members = generate(2026, n);
        let stats = CohortStats::of(2026, &members);
        for m in &members {
            m.patient.validate().unwrap_or_else(|e| panic!("{}: {e}", m.patient.id));
            let d = &m.draws;
            for c in &m.patient.aorta.centerline_mm {
                if (d.bifurcation_y_mm..=d.renal_y_mm).contains(&c[1]) {
                    assert!((-5.0..=25.0).contains(&c[0]), "{}: infrarenal x {} mm", m.patient.id, c[0]);
                }
            }
            let e = d.start.position_error_mm();
            assert!(e.iter().all(|e| e.abs() <= START_POSITION_ERROR_MAX_MM), "{e:?}");
            assert!(d.start.rotation_deg.iter().all(|r| r.abs() <= START_ANGLE_ERROR_MAX_DEG));
            let max_d = m.patient.max_diameter();
            match d.aneurysm {
                AneurysmKind::Normal => assert!(max_d < 25.0, "{}: normal {max_d}", m.patient.id),
                AneurysmKind::Ectatic => assert!((25.0..30.0).contains(&max_d), "{}: ectatic {max_d}", m.patient.id),
                AneurysmKind::Fusiform | AneurysmKind::Localised => {
                    assert!((30.0..=75.0).contains(&max_d), "{}: aneurysm {max_d}", m.patient.id);
                    assert!((0.0..=1.0).contains(&d.peak_fraction), "{}: peak {}", m.patient.id, d.peak_fraction);
                }
            }
            assert_eq!(!m.patient.has_gas(), d.gas == GasBurden::None);
        }
        for ((g, share, _), expected) in stats.gas_classes.iter().zip(GAS_BURDEN_SHARES) {
            assert!((share.share - expected).abs() < 0.03, "gas {}: {} vs {expected}", g.as_str(), share.share);
        }
        for ((k, share, _), expected) in stats.aneurysm_kinds.iter().zip(ANEURYSM_SHARES) {
            assert!((share.share - expected).abs() < 0.03, "{}: {} vs {expected}", k.as_str(), share.share);
        }
        // The obese stratum and the natural tail: at least one in ten.
        assert!(stats.bmi_ge_35.share >= 0.1 && stats.bmi_ge_35.share < 0.2, "{:?}", stats.bmi_ge_35);
        assert!(generate(1, 10).iter().any(|m| m.patient.bmi >= 35.0));
        // Localised aneurysms spread along the whole infrarenal aorta: every fifth of it has some.
        let mut fifths = [0usize; 5];
        for m in members.iter().filter(|m| m.draws.aneurysm == AneurysmKind::Localised) {
            fifths[((m.draws.peak_fraction * 5.0) as usize).min(4)] += 1;
        }
        assert!(fifths.iter().all(|&c| c >= 20), "localised peaks per fifth: {fifths:?}");
        // Depth grows with BMI.
        let mean_depth = |lo: f64, hi: f64| {
            let v: Vec<f64> =
                members.iter().filter(|m| (lo..hi).contains(&m.patient.bmi)).map(|m| m.draws.depth_mm).collect();
            v.iter().sum::<f64>() / v.len() as f64
        };
        let (lean, obese) = (mean_depth(16.0, 24.0), mean_depth(35.0, 60.0));
        assert!(obese > lean + 30.0, "depth {lean:.1} mm lean vs {obese:.1} mm obese");
        // Start errors cover the stated bounds.
        let err = stats.start_error_mm.unwrap();
        assert!(err.median > 10.0 && err.max > 30.0, "{err:?}");
        assert!(stats.start_angle_error_deg.unwrap().max > 8.0);
        assert!(stats.table().contains("BMI ≥ 35"));
    }

    #[test]
    fn more_lordosis_means_a_shallower_aorta() {
        let members = generate(11, 2000);
        let depth_per_visceral = |lo: f64, hi: f64| {
            let v: Vec<f64> = members
                .iter()
                .filter(|m| (lo..hi).contains(&m.draws.lordosis_deg))
                .map(|m| {
                    let p = &m.patient;
                    let c = p.aorta_center(m.draws.bifurcation_y_mm + 15.0);
                    -(c[2] + p.aorta_diameter(c[1]) / 2.0) - p.layers().wall_mm() - m.draws.visceral_mm
                })
                .collect();
            v.iter().sum::<f64>() / v.len() as f64
        };
        let (flat, curved) = (depth_per_visceral(20.0, 35.0), depth_per_visceral(50.0, 70.0));
        assert!(curved < flat - 5.0, "apex depth beyond the visceral depth: {flat:.1} flat vs {curved:.1} curved");
    }

    #[test]
    fn spread_is_min_median_max() {
        let s = Spread::of([3.0, f64::NAN, 1.0, 2.0, 10.0]).unwrap();
        assert_eq!((s.n, s.min, s.median, s.max), (4, 1.0, 2.5, 10.0));
        assert!(Spread::of([f64::NAN]).is_none());
    }
}
