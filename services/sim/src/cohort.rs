//! A seeded generator of realistic virtual patients (`aorta sim cohort`).
//!
//! Spread: BMI 17–42; retroperitoneal aorta depth; diameters 12–75 mm with about 30 %
//! aneurysms, some fusiform (long bulges), some localised (short, saccular-like); tortuosity;
//! 0–3 bowel-gas pockets; IVC variants (normal, flat, distended, left-sided).

use std::fmt::Write as _;

use crate::patient::{
    Aorta, BowelContent, BowelLoop, BowelMotion, Branches, Breathing, Ivc, Layers, Organs, Patient, Pulse, SCHEMA,
    Thrombus, V1_BIFURCATION_Y_MM,
};
use crate::rng::SplitMix64;

/// Aneurysm shape of a generated patient.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AneurysmKind {
    /// No aneurysm.
    None,
    /// A long, spindle-shaped dilatation.
    Fusiform,
    /// A short, localised bulge.
    Localised,
}

impl AneurysmKind {
    fn as_str(self) -> &'static str {
        match self {
            AneurysmKind::None => "none",
            AneurysmKind::Fusiform => "fusiform",
            AneurysmKind::Localised => "localised",
        }
    }
}

/// One generated patient and what was drawn for it.
#[derive(Clone, Debug)]
pub struct CohortMember {
    /// The patient.
    pub patient: Patient,
    /// Aneurysm shape.
    pub aneurysm: AneurysmKind,
    /// IVC variant name.
    pub ivc_variant: &'static str,
}

/// Generates `n` valid patients from `seed` (patient `i` is the same for every `n`).
pub fn generate(seed: u64, n: usize) -> Vec<CohortMember> {
    (0..n).map(|i| member(seed, i)).collect()
}

fn member(seed: u64, i: usize) -> CohortMember {
    let mut rng = SplitMix64::new(crate::rng::mix(seed ^ (i as u64).wrapping_mul(0x9E37_79B9)));
    let bmi = (26.5 + 5.5 * rng.normal()).clamp(17.0, 42.0);
    let base = Layers::from_bmi(bmi);
    let layers = Layers {
        skin: rng.range(1.5, 2.8),
        fat: (base.fat * rng.range(0.8, 1.2)).max(4.0),
        muscle: rng.range(8.0, 15.0),
    };
    let wall = layers.wall_mm();
    let normal_d = rng.range(14.0, 23.0);
    let aneurysm = if rng.chance(0.3) {
        if rng.chance(0.6) { AneurysmKind::Fusiform } else { AneurysmKind::Localised }
    } else {
        AneurysmKind::None
    };
    let (peak_d, peak_y, half_len) = match aneurysm {
        AneurysmKind::None => (normal_d, 0.0, 1.0),
        AneurysmKind::Fusiform => (rng.range(30.0, 75.0), rng.range(-60.0, 20.0), rng.range(25.0, 45.0)),
        AneurysmKind::Localised => (rng.range(30.0, 60.0), rng.range(-60.0, 40.0), rng.range(8.0, 14.0)),
    };
    let ectatic = aneurysm == AneurysmKind::None && rng.chance(0.15);
    let normal_d = if ectatic { rng.range(25.0, 29.0) } else { normal_d };
    let depth_below_wall = rng.range(18.0, 55.0) + 0.2 * (bmi - 25.0).max(0.0);
    let x0 = rng.range(2.0, 14.0);
    let tort = rng.range(0.0, 12.0);
    let tort_phase = rng.range(0.0, std::f64::consts::TAU);
    let slope = rng.range(-0.06, 0.06);
    let mut centerline = Vec::new();
    let mut diameters = Vec::new();
    let mut y = -110.0;
    while y <= 130.0 {
        let d = if aneurysm == AneurysmKind::None {
            normal_d * (1.0 - 0.0008 * y)
        } else {
            let bulge = (-(y - peak_y).powi(2) / (2.0 * half_len * half_len)).exp();
            normal_d + (peak_d - normal_d) * bulge
        };
        let x = x0 + tort * (y / 70.0 + tort_phase).sin();
        let z = -(wall + depth_below_wall + d / 2.0) + slope * y;
        centerline.push([round1(x), y, round1(z)]);
        diameters.push(round1(d));
        y += 10.0;
    }
    let max_d = diameters.iter().copied().fold(0.0, f64::max);
    let r_mid = normal_d / 2.0;
    let (ivc_variant, ivc) = match rng.uniform() {
        u if u < 0.7 => (
            "normal",
            Ivc {
                offset_mm: [-(r_mid + rng.range(10.0, 16.0)), rng.range(-2.0, 6.0)],
                width_mm: rng.range(18.0, 26.0),
                height_mm: rng.range(10.0, 16.0),
            },
        ),
        u if u < 0.85 => (
            "flat",
            Ivc {
                offset_mm: [-(r_mid + rng.range(10.0, 16.0)), rng.range(0.0, 6.0)],
                width_mm: rng.range(20.0, 28.0),
                height_mm: rng.range(4.0, 7.0),
            },
        ),
        u if u < 0.97 => (
            "distended",
            Ivc {
                offset_mm: [-(r_mid + rng.range(12.0, 18.0)), rng.range(-2.0, 4.0)],
                width_mm: rng.range(24.0, 30.0),
                height_mm: rng.range(18.0, 24.0),
            },
        ),
        _ => (
            "left-sided",
            Ivc {
                offset_mm: [r_mid + rng.range(10.0, 16.0), rng.range(-2.0, 6.0)],
                width_mm: rng.range(18.0, 24.0),
                height_mm: rng.range(10.0, 15.0),
            },
        ),
    };
    let n_gas = (rng.uniform() * 3.5) as usize;
    let aorta_top_z = -(wall + depth_below_wall);
    let gas = (0..n_gas)
        .map(|_| {
            let radius = rng.range(4.0, 13.0);
            let top = -(wall + radius + 2.0);
            let bottom = (aorta_top_z + radius + 4.0).min(top);
            BowelLoop {
                center_mm: [
                    round1(rng.range(-45.0, 45.0)),
                    round1(rng.range(-70.0, 90.0)),
                    round1(rng.range(bottom, top)),
                ],
                radius_mm: round1(radius),
                length_mm: 0.0,
                direction_deg: 0.0,
                wall_mm: 2.0,
                content: BowelContent::Gas,
            }
        })
        .collect();
    let patient = Patient {
        schema: SCHEMA.to_owned(),
        id: format!("P{:04}", i + 1),
        seed: crate::rng::mix(seed.wrapping_add(i as u64)) >> 11,
        bmi: round1(bmi),
        layers_mm: Some(Layers { skin: round1(layers.skin), fat: round1(layers.fat), muscle: round1(layers.muscle) }),
        aorta: Aorta {
            centerline_mm: centerline,
            diameter_mm: diameters,
            wall_mm: round1(rng.range(1.5, 2.5)),
            // Below any sac this generator places, so its aneurysms stay on the aorta.
            bifurcation_y_mm: V1_BIFURCATION_Y_MM.min(peak_y - half_len).max(-60.0),
            wall_echogenicity: 1.0,
            thrombus: Thrombus::default(),
            plaque: Vec::new(),
        },
        ivc,
        spine_offset_mm: round1(rng.range(4.0, 20.0)),
        branches: Branches::default(),
        organs: Organs::default(),
        bowel: gas,
        bowel_motion: BowelMotion::default(),
        breathing: Breathing { amplitude_mm: round1(rng.range(3.0, 10.0)), period_s: round1(rng.range(3.0, 6.0)) },
        pulse: Pulse { amplitude_pct: round1(rng.range(2.0, 6.0)), rate_bpm: round1(rng.range(55.0, 95.0)) },
        stiffness_n_per_mm: (rng.range(0.25, 0.9) * 100.0).round() / 100.0,
    };
    debug_assert!(max_d > 0.0);
    CohortMember { patient, aneurysm, ivc_variant }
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
        "id,seed,bmi,fat_mm,aorta_depth_mm,max_diameter_mm,classification,aneurysm,tortuosity_mm,gas_pockets,ivc_variant\n",
    );
    for m in members {
        let p = &m.patient;
        let l = p.layers();
        let c0 = p.aorta_center(0.0);
        let depth = -(c0[2] + p.aorta_diameter(0.0) / 2.0);
        let xs: Vec<f64> = p.aorta.centerline_mm.iter().map(|c| c[0]).collect();
        let tort = xs.iter().copied().fold(f64::MIN, f64::max) - xs.iter().copied().fold(f64::MAX, f64::min);
        let _ = writeln!(
            s,
            "{},{},{:.1},{:.1},{:.1},{:.1},{},{},{:.1},{},{}",
            p.id,
            p.seed,
            p.bmi,
            l.fat,
            depth,
            p.max_diameter(),
            classify(p.max_diameter()),
            m.aneurysm.as_str(),
            tort,
            p.bowel.len(),
            m.ivc_variant
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cohort_is_valid_deterministic_and_spread() {
        let a = generate(7, 200);
        let b = generate(7, 200);
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x.patient, y.patient);
            x.patient.validate().unwrap_or_else(|e| panic!("{}: {e}", x.patient.id));
        }
        let aneurysms = a.iter().filter(|m| m.patient.max_diameter() >= 30.0).count();
        assert!((40..=80).contains(&aneurysms), "{aneurysms} aneurysms in 200");
        let bmis: Vec<f64> = a.iter().map(|m| m.patient.bmi).collect();
        assert!(bmis.iter().any(|&b| b < 21.0) && bmis.iter().any(|&b| b > 35.0));
        assert!(bmis.iter().all(|&b| (17.0..=42.0).contains(&b)));
        let d: Vec<f64> = a.iter().map(|m| m.patient.max_diameter()).collect();
        assert!(d.iter().all(|&d| (12.0..=75.5).contains(&d)), "{d:?}");
        assert!(
            a.iter().any(|m| m.aneurysm == AneurysmKind::Fusiform)
                && a.iter().any(|m| m.aneurysm == AneurysmKind::Localised)
        );
        assert_ne!(generate(8, 1)[0].patient, a[0].patient);
        let csv = summary_csv(&a);
        assert_eq!(csv.lines().count(), 201);
    }
}
