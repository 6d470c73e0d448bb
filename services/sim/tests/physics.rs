//! Tests that check the physics of the simulator. Each compares a measured quantity with what
//! acoustics predicts, with a tolerance that a wrong model would break.

#![allow(clippy::unwrap_used)]

use aorta_sim::probe::REFERENCE;
use aorta_sim::tissue::Phantom;
use aorta_sim::{EXAMPLE_PATIENT, Label, Patient, ProbePose, ScannerSettings, Simulator};

/// The documented example patient P017.
fn patient() -> Patient {
    Patient::from_json(EXAMPLE_PATIENT).unwrap()
}

/// The example with a straight aorta of constant diameter along y (for geometric checks).
fn straight_patient() -> Patient {
    let mut p = patient();
    p.aorta.centerline_mm = vec![[0.0, -150.0, -70.0], [0.0, 150.0, -70.0]];
    p.aorta.diameter_mm = vec![20.0, 20.0];
    p.pulse.amplitude_pct = 0.0;
    p.bowel.clear();
    p
}

fn pose(v: [f64; 6]) -> ProbePose {
    ProbePose::from_xyz_rxyz_deg(v).unwrap()
}

fn phantom(seed: u64, attenuation: f32) -> Phantom {
    Phantom { seed, diffuse: 0.3, attenuation_db_cm_mhz: attenuation }
}

fn at(x: f64) -> ProbePose {
    ProbePose { position_mm: [x, 0.0, 0.0], rotation: REFERENCE }
}

fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    (m, (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n).sqrt())
}

fn db(power_ratio: f64) -> f64 {
    10.0 * power_ratio.log10()
}

#[test]
fn homogeneous_speckle_envelope_is_rayleigh() {
    let mut sim = Simulator::new(ScannerSettings::default()).unwrap();
    sim.render(&phantom(3, 0.0), &at(0.0), 0.0);
    let d = sim.line_data();
    let (s0, s1) = (d.samples * 3 / 10, d.samples * 5 / 10);
    let v: Vec<f64> = (8..d.lines - 8)
        .flat_map(|l| (s0..s1).map(move |s| (l, s)))
        .map(|(l, s)| f64::from(d.envelope[l * d.samples + s]))
        .collect();
    let (m, sd) = mean_std(&v);
    let snr = m / sd;
    eprintln!("envelope SNR {snr:.3}");
    assert!((snr - 1.91).abs() <= 0.15, "envelope SNR {snr:.3}, Rayleigh predicts 1.91");
}

#[test]
fn aortic_lumen_is_at_least_20_db_darker_than_surrounding_tissue() {
    // The tissue model's contrast (no side-lobe clutter or electronic noise), and what the
    // default scanner's clutter leaves of it.
    let quiet = lumen_contrast_db(ScannerSettings { side_lobe_db: -80.0, noise_db: -140.0, ..Default::default() });
    let cluttered = lumen_contrast_db(ScannerSettings::default());
    eprintln!("lumen contrast {quiet:.1} dB; {cluttered:.1} dB with the default side lobes and noise");
    assert!(quiet >= 20.0, "lumen contrast {quiet:.1} dB");
    assert!(cluttered >= 15.0 && cluttered < quiet, "clutter fills the lumen only partly: {cluttered:.1} dB");
}

fn lumen_contrast_db(settings: ScannerSettings) -> f64 {
    let mut sim = Simulator::new(settings).unwrap();
    let p = patient();
    sim.render_patient(&p, &pose([0.0, 0.0, 0.0, 0.0, 0.0, 0.0]), 10.0, 0.0, &aorta_sim::TissueState::default());
    let d = sim.line_data();
    let (mut lumen, mut tissue) = (Vec::new(), Vec::new());
    for l in 0..d.lines {
        for s in 2..d.samples - 2 {
            let i = l * d.samples + s;
            let lab = d.labels[i];
            // Interior only: axial and lateral neighbours share the label (no PSF spill from walls).
            let interior = (s - 2..=s + 2).all(|k| d.labels[l * d.samples + k] == lab)
                && (l.saturating_sub(3)..(l + 4).min(d.lines)).all(|k| d.labels[k * d.samples + s] == lab);
            let power = f64::from(d.envelope[i]).powi(2);
            if lab == Label::AortaLumen as u8 && interior {
                lumen.push(power);
            } else if lab == Label::Cavity as u8 && interior {
                let (x, z) = d.position_mm(l, s);
                if (40.0..70.0).contains(&z) && x.abs() < 40.0 {
                    tissue.push(power);
                }
            }
        }
    }
    assert!(lumen.len() > 100 && tissue.len() > 1000, "{} lumen, {} tissue samples", lumen.len(), tissue.len());
    db(mean_std(&tissue).0 / mean_std(&lumen).0)
}

/// Mean power at depths `z0..z1` (mm) over lines whose lateral position at that depth is in `xs`.
#[allow(dead_code)]
fn band_power(d: &aorta_sim::LineData<'_>, xs: std::ops::Range<f64>, z0: f64, z1: f64) -> f64 {
    let mut v = Vec::new();
    for l in 0..d.lines {
        for s in 0..d.samples {
            let (x, z) = d.position_mm(l, s);
            if xs.contains(&x) && (z0..z1).contains(&z) {
                v.push(f64::from(d.envelope[l * d.samples + s]).powi(2));
            }
        }
    }
    assert!(v.len() > 50, "band x {xs:?} z {z0}..{z1} has {} samples", v.len());
    mean_std(&v).0
}

#[test]
fn spine_and_gas_cast_shadows_at_least_15_db_deep() {
    let settings = ScannerSettings { tgc: false, ..Default::default() };
    let mut sim = Simulator::new(settings).unwrap();
    let p = straight_patient();
    let probe = pose([0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    sim.render_patient(&p, &probe, 10.0, 0.0, &aorta_sim::TissueState::default());
    let d = sim.line_data();
    let drop = shadow_drop(&d, Label::Spine, 8.0, 25.0);
    eprintln!("spine shadow {drop:.1} dB");
    assert!(drop >= 15.0, "spine shadow only {drop:.1} dB");

    let mut g = straight_patient();
    g.bowel = vec![aorta_sim::patient::BowelLoop {
        center_mm: [-30.0, 0.0, -55.0],
        radius_mm: 8.0,
        length_mm: 0.0,
        direction_deg: 0.0,
        wall_mm: 2.0,
        content: aorta_sim::patient::BowelContent::Gas,
    }];
    sim.render_patient(&g, &probe, 2.0, 0.0, &aorta_sim::TissueState::default());
    let drop = shadow_drop(&sim.line_data(), Label::Gas, 10.0, 30.0);
    eprintln!("gas shadow {drop:.1} dB");
    assert!(drop >= 15.0, "gas shadow only {drop:.1} dB");
}

/// Power drop (dB) from lines that do not meet `label` to lines that do, at depths `below0` to
/// `below1` mm under the deepest point where the shadowing lines meet it.
fn shadow_drop(d: &aorta_sim::LineData<'_>, label: Label, below0: f64, below1: f64) -> f64 {
    let hits: Vec<Option<usize>> =
        (0..d.lines).map(|l| (0..d.samples).filter(|&s| d.labels[l * d.samples + s] == label as u8).max()).collect();
    let bottom = hits.iter().flatten().map(|&s| d.depth_mm(s)).fold(0.0, f64::max);
    assert!(bottom > 0.0, "no line meets {label:?}");
    let (z0, z1) = (bottom + below0, bottom + below1);
    let power = |lines: &mut dyn Iterator<Item = usize>| {
        let v: Vec<f64> = lines
            .flat_map(|l| (0..d.samples).filter(|&s| (z0..z1).contains(&d.depth_mm(s))).map(move |s| (l, s)))
            .map(|(l, s)| f64::from(d.envelope[l * d.samples + s]).powi(2))
            .collect();
        assert!(v.len() > 50);
        mean_std(&v).0
    };
    // Shadowed: lines that cross the structure through its middle (at least half its largest
    // thickness along a line).
    let count = |l: usize| (0..d.samples).filter(|&s| d.labels[l * d.samples + s] == label as u8).count();
    let thickest = (0..d.lines).map(count).max().unwrap_or(0);
    let shadow = power(&mut (0..d.lines).filter(|&l| count(l) * 2 >= thickest));
    // Beside: lines at least 6 lines from any line that meets it.
    let near = |l: usize| (l.saturating_sub(6)..(l + 7).min(d.lines)).any(|k| hits[k].is_some());
    let beside = power(&mut (0..d.lines).filter(|&l| !near(l)));
    db(beside / shadow)
}

#[test]
fn without_tgc_the_mean_decays_with_the_attenuation_setting() {
    for (alpha, f) in [(0.5, 3.5), (0.7, 2.0)] {
        let settings =
            ScannerSettings { tgc: false, attenuation_db_cm_mhz: alpha, frequency_mhz: f, ..Default::default() };
        let mut sim = Simulator::new(settings).unwrap();
        sim.render(&phantom(5, alpha as f32), &at(0.0), 0.0);
        let d = sim.line_data();
        let (mut xs, mut ys) = (Vec::new(), Vec::new());
        for s in (0..d.samples).step_by(4) {
            let z_cm = d.depth_mm(s) / 10.0;
            if !(2.0..12.0).contains(&z_cm) {
                continue;
            }
            let mean_power =
                (0..d.lines).map(|l| f64::from(d.envelope[l * d.samples + s]).powi(2)).sum::<f64>() / d.lines as f64;
            xs.push(z_cm);
            ys.push(db(mean_power));
        }
        let (mx, my) = (mean_std(&xs).0, mean_std(&ys).0);
        let slope = xs.iter().zip(&ys).map(|(x, y)| (x - mx) * (y - my)).sum::<f64>()
            / xs.iter().map(|x| (x - mx).powi(2)).sum::<f64>();
        let expected = -2.0 * alpha * f;
        eprintln!("attenuation slope {slope:.3} dB/cm, expected {expected:.3}");
        assert!((slope - expected).abs() <= 0.1 * expected.abs(), "slope {slope:.2} dB/cm, expected {expected:.2}");
    }
}

fn ncc(a: &[u8], b: &[u8], w: usize, rows: std::ops::Range<usize>, cols: std::ops::Range<usize>) -> f64 {
    let pick = |img: &[u8]| -> Vec<f64> {
        rows.clone().flat_map(|r| cols.clone().map(move |c| (r, c))).map(|(r, c)| f64::from(img[r * w + c])).collect()
    };
    let (x, y) = (pick(a), pick(b));
    let ((mx, sx), (my, sy)) = (mean_std(&x), mean_std(&y));
    x.iter().zip(&y).map(|(a, b)| (a - mx) * (b - my)).sum::<f64>() / (x.len() as f64 * sx * sy)
}

#[test]
fn speckle_moves_coherently_with_the_probe() {
    let settings = ScannerSettings { width_px: 1050, height_px: 830, ..Default::default() };
    let mut sim = Simulator::new(settings).unwrap();
    let mm = sim.mm_per_px();
    assert!((mm - 0.2).abs() < 0.01, "test assumes 0.2 mm pixels, got {mm}");
    let a = sim.render(&phantom(9, 0.5), &at(0.0), 0.0);
    let b = sim.render(&phantom(9, 0.5), &at(0.2), 0.0);
    let other = sim.render(&phantom(10, 0.5), &at(0.0), 0.0);
    let (cx, cy) = (a.origin_px.0 as usize, a.origin_px.1 as usize);
    let rows = cy + 150..cy + 450; // 30–90 mm deep
    // The probe moved +0.2 mm along its x: tissue seen at column c is now at column c − 1.
    let w = a.width;
    let shifted: Vec<u8> = (0..a.height)
        .flat_map(|r| (0..w).map(move |c| (r, c)))
        .map(|(r, c)| if c >= 1 { b.pixels[r * w + c - 1] } else { 0 })
        .collect();
    let same = ncc(&a.pixels, &shifted, w, rows.clone(), cx - 100..cx + 100);
    let unshifted = ncc(&a.pixels, &b.pixels, w, rows.clone(), cx - 100..cx + 100);
    let diff = ncc(&a.pixels, &other.pixels, w, rows.clone(), cx - 100..cx + 100);
    eprintln!("NCC moved {same:.3}, uncompensated {unshifted:.3}, other seed {diff:.3}");
    assert!(same > 0.8, "NCC after a 0.2 mm move {same:.3}");
    assert!(unshifted > 0.6, "NCC without compensation {unshifted:.3}");
    assert!(diff.abs() < 0.1, "different scatterers still correlate: {diff:.3}");
}

/// Half-width (px) where the mean lateral autocorrelation of image rows drops below 0.5.
fn lateral_correlation_px(img: &[u8], w: usize, rows: std::ops::Range<usize>, cols: std::ops::Range<usize>) -> f64 {
    let mut acf = [0.0; 16];
    for r in rows.clone() {
        let v: Vec<f64> = cols.clone().map(|c| f64::from(img[r * w + c])).collect();
        let (m, sd) = mean_std(&v);
        for (lag, a) in acf.iter_mut().enumerate() {
            let n = v.len() - lag;
            *a += (0..n).map(|i| (v[i] - m) * (v[i + lag] - m)).sum::<f64>() / (n as f64 * sd * sd);
        }
    }
    let n = rows.len() as f64;
    acf.iter_mut().for_each(|a| *a /= n);
    let k = acf.iter().position(|&a| a < 0.5).unwrap_or(acf.len() - 1);
    // Linear interpolation between lag k−1 and k.
    (k - 1) as f64 + (acf[k - 1] - 0.5) / (acf[k - 1] - acf[k])
}

#[test]
fn lateral_speckle_grows_with_depth() {
    let mut sim = Simulator::new(ScannerSettings::default()).unwrap();
    let f = sim.render(&phantom(11, 0.5), &at(0.0), 0.0);
    let mm = f.mm_per_px;
    let row = |z: f64| (f.origin_px.1 + z / mm) as usize;
    let (cx, half) = (f.origin_px.0 as usize, (15.0 / mm) as usize);
    let shallow = lateral_correlation_px(&f.pixels, f.width, row(20.0)..row(35.0), cx - half..cx + half);
    let deep = lateral_correlation_px(&f.pixels, f.width, row(110.0)..row(130.0), cx - half..cx + half);
    eprintln!("lateral speckle {shallow:.2} px shallow, {deep:.2} px deep");
    assert!(deep > 1.5 * shallow, "lateral speckle {shallow:.2} px at 20–35 mm, {deep:.2} px at 110–130 mm");
}

/// Major and minor axes (px) of a mask from its second moments (4·√eigenvalue).
fn mask_axes(mask: &[u8], w: usize) -> (f64, f64, f64, f64) {
    let pts: Vec<(f64, f64)> =
        mask.iter().enumerate().filter(|(_, m)| **m > 0).map(|(i, _)| ((i % w) as f64, (i / w) as f64)).collect();
    let n = pts.len() as f64;
    let (mx, my) = (pts.iter().map(|p| p.0).sum::<f64>() / n, pts.iter().map(|p| p.1).sum::<f64>() / n);
    let sxx = pts.iter().map(|p| (p.0 - mx).powi(2)).sum::<f64>() / n;
    let syy = pts.iter().map(|p| (p.1 - my).powi(2)).sum::<f64>() / n;
    let sxy = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum::<f64>() / n;
    let tr = sxx + syy;
    let det = sxx * syy - sxy * sxy;
    let disc = (tr * tr / 4.0 - det).max(0.0).sqrt();
    (4.0 * (tr / 2.0 + disc).sqrt(), 4.0 * (tr / 2.0 - disc).sqrt(), mx, my)
}

#[test]
fn a_plane_rotated_about_the_beam_cuts_an_ellipse_of_ratio_1_over_cos() {
    let mut sim = Simulator::new(ScannerSettings::default()).unwrap();
    let p = straight_patient();
    for theta in [0.0f64, 25.0, 40.0] {
        let probe = pose([0.0, 0.0, 0.0, 0.0, 0.0, theta]);
        let f = sim.render_patient(&p, &probe, 10.0, 0.0, &aorta_sim::TissueState::default());
        let (major, minor, _, _) = mask_axes(&f.aorta_mask(), f.width);
        let ratio = major / minor;
        let expected = 1.0 / theta.to_radians().cos();
        eprintln!("θ = {theta}°: major/minor {ratio:.3}, expected {expected:.3}");
        assert!((ratio / expected - 1.0).abs() < 0.05, "θ = {theta}°: ratio {ratio:.3}, expected {expected:.3}");
        let s = sim.section(&p, &probe, 10.0, 0.0);
        assert!((s.ellipse_major_mm / s.minor_diameter_mm / expected - 1.0).abs() < 1e-6);
        assert!(
            (minor * f.mm_per_px / s.diameter_mm - 1.0).abs() < 0.06,
            "minor {:.1} mm vs {:.1}",
            minor * f.mm_per_px,
            s.diameter_mm
        );
    }
}

fn label_rows(f: &aorta_sim::Frame, label: Label) -> usize {
    // Tallest run of `label` in any column (the structure's antero-posterior size in px).
    (0..f.width).map(|c| (0..f.height).filter(|&r| f.labels[r * f.width + c] == label as u8).count()).max().unwrap_or(0)
}

#[test]
fn the_ivc_flattens_under_force_the_aorta_does_not() {
    let mut sim = Simulator::new(ScannerSettings::default()).unwrap();
    let p = straight_patient();
    let probe = pose([-10.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    let light = sim.render_patient(&p, &probe, 2.0, 0.0, &aorta_sim::TissueState::default());
    let hard = sim.render_patient(&p, &probe, 15.0, 0.0, &aorta_sim::TissueState::default());
    let (ivc_light, ivc_hard) = (label_rows(&light, Label::Ivc), label_rows(&hard, Label::Ivc));
    eprintln!("IVC {ivc_light} px → {ivc_hard} px");
    assert!(ivc_light > 20 && (ivc_hard as f64) < 0.7 * ivc_light as f64, "IVC {ivc_light} px → {ivc_hard} px");
    let (a_light, b_light, _, y_light) = mask_axes(&light.aorta_mask(), light.width);
    let (a_hard, b_hard, _, y_hard) = mask_axes(&hard.aorta_mask(), hard.width);
    assert!(
        (a_hard / a_light - 1.0).abs() < 0.03 && (b_hard / b_light - 1.0).abs() < 0.03,
        "aorta {a_light:.1}×{b_light:.1} → {a_hard:.1}×{b_hard:.1} px"
    );
    assert!(y_hard < y_light, "more force brings the aorta closer to the probe ({y_light:.1} → {y_hard:.1} px)");
}

#[test]
fn same_inputs_give_byte_identical_images() {
    let p = patient();
    let probe = pose([5.0, 10.0, 0.0, 5.0, -3.0, 10.0]);
    let a = Simulator::new(ScannerSettings::default()).unwrap().render_patient(
        &p,
        &probe,
        8.0,
        1.3,
        &aorta_sim::TissueState::default(),
    );
    let b = Simulator::new(ScannerSettings::default()).unwrap().with_threads(1).render_patient(
        &p,
        &probe,
        8.0,
        1.3,
        &aorta_sim::TissueState::default(),
    );
    assert_eq!(a, b);
    let c = Simulator::new(ScannerSettings::default()).unwrap().render_patient(
        &p,
        &probe,
        8.0,
        1.4,
        &aorta_sim::TissueState::default(),
    );
    assert_ne!(a.pixels, c.pixels, "time moves breathing, pulse and noise");
}

#[test]
fn breathing_moves_the_wall_and_the_aorta_pulses() {
    let sim = Simulator::new(ScannerSettings::default()).unwrap();
    let p = straight_patient();
    let probe = pose([0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    let mut pulsing = p.clone();
    pulsing.pulse.amplitude_pct = 5.0;
    let period = 60.0 / pulsing.pulse.rate_bpm;
    let systole = sim.section(&pulsing, &probe, 10.0, period / 4.0).diameter_mm;
    let diastole = sim.section(&pulsing, &probe, 10.0, 3.0 * period / 4.0).diameter_mm;
    assert!((systole / diastole - 1.05 / 0.95).abs() < 1e-9);
    // The probe rides the wall; the retroperitoneal aorta stays, so its depth below the probe changes.
    let exhale = sim.section(&p, &probe, 10.0, 0.0).center_mm[1];
    let inhale = sim.section(&p, &probe, 10.0, p.breathing.period_s / 2.0).center_mm[1];
    assert!(inhale - exhale > 0.5 * p.breathing.amplitude_mm, "aorta depth {exhale:.1} → {inhale:.1} mm");
}

mod properties {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]

        /// The analytic section of any rotation about the beam has major/minor = 1/cos θ and
        /// a minor axis equal to the true diameter, wherever the probe sits along the aorta (at
        /// and above its bifurcation, 20 mm below the navel in the example).
        #[test]
        fn analytic_section_follows_1_over_cos(theta in -60.0f64..60.0, y in -15.0f64..60.0, force in 1.0f64..25.0) {
            let sim = Simulator::new(ScannerSettings::default()).unwrap();
            let p = straight_patient();
            let probe = pose([0.0, y, 0.0, 0.0, 0.0, theta]);
            let s = sim.section(&p, &probe, force, 0.0);
            prop_assert!(s.visible);
            prop_assert!((s.ellipse_major_mm / s.minor_diameter_mm * theta.to_radians().cos() - 1.0).abs() < 1e-6);
            prop_assert!((s.diameter_mm - 20.0).abs() < 1e-9);
        }

        /// Indentation is monotone in force and the aorta only ever comes closer.
        #[test]
        fn more_force_never_moves_the_aorta_away(f1 in 0.5f64..30.0, df in 0.1f64..20.0) {
            let sim = Simulator::new(ScannerSettings::default()).unwrap();
            let p = straight_patient();
            let probe = pose([0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
            let near = sim.section(&p, &probe, f1 + df, 0.0).center_mm[1];
            let far = sim.section(&p, &probe, f1, 0.0).center_mm[1];
            prop_assert!(near < far);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Artefacts (issue 20): each check prints what it measures.
// ---------------------------------------------------------------------------------------------

use aorta_sim::probe::V3;
use aorta_sim::render::REFLECTION_PER_SPECULAR_MM;
use aorta_sim::tissue::{Medium, TissueSample};

/// A medium given by a function of the probe-frame position (lateral x, depth z, elevation y):
/// scatterers fixed (`rest` is the identity) unless `shift_mm` moves the tissue radially away
/// from the array's virtual apex (each line's echoes then arrive `shift_mm` later).
struct Custom<F: Fn(f64, f64, f64) -> TissueSample + Sync> {
    seed: u64,
    shift_mm: f64,
    apex_z: f64,
    sample: F,
}

impl<F: Fn(f64, f64, f64) -> TissueSample + Sync> Medium for Custom<F> {
    fn seed(&self) -> u64 {
        self.seed
    }
    fn rest(&self, p: V3) -> V3 {
        if self.shift_mm == 0.0 {
            return p;
        }
        let rel = [p[0], p[1], p[2] - self.apex_z];
        let r = (rel[0] * rel[0] + rel[1] * rel[1] + rel[2] * rel[2]).sqrt();
        let k = (r - self.shift_mm) / r;
        [rel[0] * k, rel[1] * k, rel[2] * k + self.apex_z]
    }
    fn eval(&self, p: V3, _q: V3, _beam: V3) -> TissueSample {
        // REFERENCE pose at the origin: probe x = patient x, depth = −patient z.
        (self.sample)(p[0], -p[2], p[1])
    }
    fn coupling(&self) -> f32 {
        1.0
    }
}

fn custom<F: Fn(f64, f64, f64) -> TissueSample + Sync>(seed: u64, sample: F) -> Custom<F> {
    Custom { seed, shift_mm: 0.0, apex_z: 0.0, sample }
}

fn soft(diffuse: f32, attenuation: f32) -> TissueSample {
    TissueSample { diffuse, attenuation, label: Label::Phantom, ..TissueSample::default() }
}

/// Sum of the envelope of lines `lines` over depths `z0..z1` mm.
fn envelope_sum(d: &aorta_sim::LineData<'_>, lines: std::ops::Range<usize>, z0: f64, z1: f64) -> f64 {
    lines
        .flat_map(|l| (0..d.samples).map(move |s| (l, s)))
        .filter(|&(_, s)| (z0..z1).contains(&d.depth_mm(s)))
        .map(|(l, s)| f64::from(d.envelope[l * d.samples + s]))
        .sum()
}

/// Quiet settings for artefact checks: no TGC, no side lobes, no noise, a wide aperture (a
/// lateral PSF at its one-wavelength floor at every depth), a strongly reflecting face.
fn quiet() -> ScannerSettings {
    ScannerSettings {
        tgc: false,
        side_lobe_db: -80.0,
        noise_db: -140.0,
        aperture_mm: 100.0,
        face_reflection: 0.4,
        ..Default::default()
    }
}

#[test]
fn reverberation_repeats_a_strong_reflector_at_twice_and_three_times_its_depth() {
    let settings = quiet();
    let mut sim = Simulator::new(settings.clone()).unwrap();
    sim.render(&phantom(1, 0.0), &at(0.0), 0.0);
    let step = sim.line_data().depth_mm(1) - sim.line_data().depth_mm(0);
    // A flat reflector of exactly four samples, reflection coefficient R = 0.5, 25 mm deep, in
    // an echo-free medium attenuating 0.5 dB/cm/MHz.
    let (top, thick, r_total, alpha) = ((83.25) * step, 4.0 * step, 0.5, 0.5f32);
    let specular = (r_total / (REFLECTION_PER_SPECULAR_MM * thick)) as f32;
    let medium = custom(1, move |_, z, _| TissueSample {
        specular: if (top..top + thick).contains(&z) { specular } else { 0.0 },
        ..soft(0.0, alpha)
    });
    sim.render(&medium, &at(0.0), 0.0);
    let d = sim.line_data();
    let central = d.lines / 2 - 1..d.lines / 2 + 1;
    let (z0, z1) = (top, top + thick);
    let echo = |n: f64| envelope_sum(&d, central.clone(), n * z0 - 3.0, n * z1 + 3.0);
    let (a1, a2, a3) = (echo(1.0), echo(2.0), echo(3.0));
    // Each order is weaker by R_face · Σ a: the layer's reflection times the two-way loss to it.
    let loss = |z: f64| 10f64.powf(-2.0 * f64::from(alpha) * settings.frequency_mhz * z / 10.0 / 20.0);
    let sum_a: f64 = (0..4).map(|j| r_total / 4.0 * loss(z0 + j as f64 * step)).sum();
    let expected = 20.0 * (settings.face_reflection * sum_a).log10();
    let (r21, r32) = (20.0 * (a2 / a1).log10(), 20.0 * (a3 / a2).log10());
    let between = envelope_sum(&d, central.clone(), 1.5 * z1 + 2.0, 2.0 * z0 - 4.0);
    eprintln!(
        "reverberation of a R = 0.5 reflector at {z0:.1} mm: 2× depth {r21:.1} dB, 3× depth {r32:.1} dB per order \
         (R_face·R·T predicts {expected:.1} dB); between the echoes {:.1e} of the primary",
        between / a1
    );
    assert!((r21 - expected).abs() < 1.0 && (r32 - expected).abs() < 1.0, "{r21:.1} / {r32:.1} vs {expected:.1} dB");
    assert!(between < 1e-3 * a1, "nothing between the repeats: {between:.3e}");
    let mut none = Simulator::new(ScannerSettings { face_reflection: 0.0, ..settings }).unwrap();
    none.render(&medium, &at(0.0), 0.0);
    let d0 = none.line_data();
    let off = envelope_sum(&d0, central.clone(), 2.0 * z0 - 3.0, 2.0 * z1 + 3.0);
    assert!(off < 1e-3 * a2, "without face reflection there is no repeat ({off:.2e} vs {a2:.2e})");
}

#[test]
fn side_lobes_fill_an_anechoic_cyst_beside_a_bright_reflector() {
    // Speckle, a 5 mm-radius anechoic cyst 50 mm deep and a bright scatterer block beside it.
    let medium = custom(21, |x, z, _| {
        let cyst = x * x + (z - 50.0) * (z - 50.0) < 25.0;
        let bright = (8.0..20.0).contains(&x) && (44.0..56.0).contains(&z);
        soft(
            if cyst {
                0.0
            } else if bright {
                3.0
            } else {
                0.3
            },
            0.0,
        )
    });
    let base = ScannerSettings { tgc: false, ..Default::default() };
    let render = |s: &ScannerSettings, m: &dyn Medium| {
        let mut sim = Simulator::new(s.clone()).unwrap();
        sim.render(m, &at(0.0), 0.0);
        let d = sim.line_data();
        let power: Vec<f64> = d.envelope.iter().map(|&e| f64::from(e).powi(2)).collect();
        let pos: Vec<(f64, f64)> =
            (0..d.lines).flat_map(|l| (0..d.samples).map(move |s| (l, s))).map(|(l, s)| d.position_mm(l, s)).collect();
        (power, pos, d.lines, d.samples)
    };
    let mean_where = |power: &[f64], pos: &[(f64, f64)], f: &dyn Fn(f64, f64) -> bool| {
        let v: Vec<f64> = power.iter().zip(pos).filter(|(_, p)| f(p.0, p.1)).map(|(w, _)| *w).collect();
        assert!(v.len() > 20);
        mean_std(&v).0
    };
    let in_cyst = |x: f64, z: f64| x * x + (z - 50.0) * (z - 50.0) < 2.0 * 2.0;
    let tissue = |x: f64, z: f64| (-30.0..-15.0).contains(&x) && (45.0..55.0).contains(&z);
    let (on, pos, lines, samples) = render(&base, &medium);
    let (off, _, _, _) = render(&ScannerSettings { side_lobe_db: -80.0, ..base.clone() }, &medium);
    let (floor, _, _, _) = render(&base, &custom(21, |_, _, _| soft(0.0, 0.0)));
    let (cyst_on, cyst_off) = (mean_where(&on, &pos, &in_cyst), mean_where(&off, &pos, &in_cyst));
    let (tissue_on, noise) = (mean_where(&on, &pos, &tissue), mean_where(&floor, &pos, &in_cyst));
    // Prediction: the side-lobe ratio times the mean power (without side lobes) over the lines of
    // the side-lobe box, at the cyst's samples.
    let half = (base.side_lobe_half_width_rad() / (base.sector_deg.to_radians() / lines as f64)).round() as usize;
    let mut predicted = Vec::new();
    for (i, &(x, z)) in pos.iter().enumerate() {
        if in_cyst(x, z) {
            let (l, s) = (i / samples, i % samples);
            let box_lines = l.saturating_sub(half)..(l + half + 1).min(lines);
            let n = box_lines.len() as f64;
            predicted
                .push(box_lines.map(|k| off[k * samples + s]).sum::<f64>() / n * 10f64.powf(base.side_lobe_db / 10.0));
        }
    }
    let predicted = mean_std(&predicted).0;
    let clutter = cyst_on - cyst_off;
    eprintln!(
        "side lobes {} dB: cyst {:.1} dB below tissue ({:.1} dB without side lobes), {:.1} dB above the noise floor; \
         clutter {:.1} dB vs predicted {:.1} dB",
        base.side_lobe_db,
        db(tissue_on / cyst_on),
        db(tissue_on / cyst_off),
        db(cyst_on / noise),
        db(clutter),
        db(predicted)
    );
    // The prediction averages the side-lobe box uniformly; the renderer weights it, so the two
    // agree to a few dB, not exactly.
    assert!(
        (db(clutter) - db(predicted)).abs() < 4.0,
        "clutter {:.1} dB, predicted {:.1} dB",
        db(clutter),
        db(predicted)
    );
    assert!(db(cyst_on / noise) > 6.0, "clutter is above the noise floor");
    let below = db(tissue_on / cyst_on);
    assert!(below > 20.0 && below < -base.side_lobe_db, "cyst {below:.1} dB below tissue");
}

#[test]
fn refraction_casts_edge_shadows_below_the_sides_of_the_aorta() {
    let p = straight_patient();
    let probe = pose([0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    let base = ScannerSettings { tgc: false, ..Default::default() };
    let power = |ratio: f64| {
        let mut sim = Simulator::new(ScannerSettings { vessel_speed_ratio: ratio, ..base.clone() }).unwrap();
        sim.render_patient(&p, &probe, 10.0, 0.0, &aorta_sim::TissueState::default());
        let section = sim.section(&p, &probe, 10.0, 0.0);
        let d = sim.line_data();
        let v: Vec<(f64, f64, f64)> = (0..d.lines)
            .flat_map(|l| (0..d.samples).map(move |s| (l, s)))
            .map(|(l, s)| {
                let (x, z) = d.position_mm(l, s);
                (x, z, f64::from(d.envelope[l * d.samples + s]).powi(2))
            })
            .collect();
        (v, section)
    };
    let (on, section) = power(1.09);
    let (off, _) = power(1.0);
    let (xc, zc, r) = (section.center_mm[0], section.center_mm[1], section.diameter_mm / 2.0);
    let band = |lo: f64, hi: f64| {
        let pick = |v: &[(f64, f64, f64)]| {
            let w: Vec<f64> = v
                .iter()
                .filter(|(x, z, _)| (lo..hi).contains(&(x - xc).abs()) && (zc + 3.0..zc + 15.0).contains(z))
                .map(|t| t.2)
                .collect();
            assert!(w.len() > 50, "{} samples", w.len());
            w.iter().sum::<f64>() / w.len() as f64
        };
        db(pick(&on) / pick(&off))
    };
    let (edge, centre, beside) = (band(r - 1.5, r + 1.0), band(0.0, r - 4.0), band(r + 4.0, r + 10.0));
    eprintln!(
        "edge shadows (c_blood/c_fat 1.09, aorta {:.0} mm): {edge:.1} dB below its sides, {centre:.1} dB below its middle, \
         {beside:.1} dB beside it",
        2.0 * r
    );
    assert!(edge < -3.0, "edge shadow only {edge:.1} dB");
    assert!(centre.abs() < 0.5 && beside.abs() < 0.5, "no shadow away from the edges ({centre:.2}, {beside:.2} dB)");
}

/// Pearson correlation of two sample sets.
fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let ((ma, sa), (mb, sb)) = (mean_std(a), mean_std(b));
    a.iter().zip(b).map(|(x, y)| (x - ma) * (y - mb)).sum::<f64>() / (a.len() as f64 * sa * sb)
}

#[test]
fn speckle_decorrelates_as_tissue_deforms() {
    let settings = ScannerSettings { noise_db: -140.0, ..Default::default() };
    let curve = |decorrelation_mm: f64| {
        let s = ScannerSettings { speckle_decorrelation_mm: decorrelation_mm, ..settings.clone() };
        let mut sim = Simulator::new(s.clone()).unwrap();
        let medium =
            |shift_mm: f64| Custom { seed: 33, shift_mm, apex_z: s.radius_mm, sample: |_, _, _| soft(0.3, 0.0) };
        sim.render(&medium(0.0), &at(0.0), 0.0);
        let step = sim.line_data().depth_mm(1) - sim.line_data().depth_mm(0);
        let reference = sim.line_data().envelope.to_vec();
        let samples = sim.line_data().samples;
        let lines = sim.line_data().lines;
        [0usize, 2, 4, 7, 10, 14, 20]
            .iter()
            .map(|&k| {
                sim.render(&medium(k as f64 * step), &at(0.0), 0.0);
                let d = sim.line_data();
                // Tissue moved k samples down every line: compare sample s with s + k.
                let (mut a, mut b) = (Vec::new(), Vec::new());
                for l in 16..lines - 16 {
                    for s in 100..400 {
                        a.push(f64::from(reference[l * samples + s]));
                        b.push(f64::from(d.envelope[l * samples + s + k]));
                    }
                }
                (k as f64 * step, correlation(&a, &b))
            })
            .collect::<Vec<_>>()
    };
    let moving = curve(settings.speckle_decorrelation_mm);
    let rigid = curve(1000.0);
    let show = |c: &[(f64, f64)]| c.iter().map(|(d, r)| format!("{d:.1} mm {r:.3}")).collect::<Vec<_>>().join(", ");
    eprintln!(
        "speckle correlation vs displacement (decorrelation {} mm): {}",
        settings.speckle_decorrelation_mm,
        show(&moving)
    );
    eprintln!("  with decorrelation off (1000 mm): {}", show(&rigid));
    assert!(moving[0].1 > 0.99, "a frame correlates with itself: {:.3}", moving[0].1);
    assert!(moving.windows(2).all(|w| w[1].1 <= w[0].1 + 0.02), "monotone fall: {}", show(&moving));
    let far = moving.iter().filter(|(d, _)| *d >= 2.0 * settings.speckle_decorrelation_mm).map(|t| t.1.abs());
    assert!(far.fold(0.0, f64::max) < 0.1, "two decorrelation lengths apart nothing is left: {}", show(&moving));
    assert!(rigid.iter().all(|(_, r)| *r > 0.95), "without decorrelation the speckle only moves: {}", show(&rigid));
}

#[test]
fn electronic_noise_sets_the_floor_at_depth() {
    let band = |noise_db: f64, z0: f64, z1: f64| {
        let mut sim = Simulator::new(ScannerSettings { noise_db, gain_db: 20.0, ..Default::default() }).unwrap();
        sim.render(&phantom(41, 0.5), &at(0.0), 0.0);
        band_power(&sim.line_data(), -10.0..10.0, z0, z1)
    };
    let (deep, shallow) = ((140.0, 155.0), (30.0, 40.0));
    let deep_step = db(band(-50.0, deep.0, deep.1) / band(-60.0, deep.0, deep.1));
    let shallow_step = db(band(-50.0, shallow.0, shallow.1) / band(-60.0, shallow.0, shallow.1));
    // Echo (diffuse 0.3: −10.5 dB) against noise (before TGC) at depth, default −90 dB noise.
    let snr_default = db(band(-140.0, deep.0, deep.1) / band(-90.0, deep.0, deep.1).max(1e-30));
    let echo_deep = band(-140.0, deep.0, deep.1);
    let noise_only = db(band(-50.0, deep.0, deep.1) / echo_deep);
    eprintln!(
        "noise +10 dB: deep band +{deep_step:.2} dB, shallow band +{shallow_step:.3} dB; at 140–155 mm a −50 dB noise is \
         {noise_only:.1} dB above the echo (default −90 dB: echo+noise / echo {:.2} dB)",
        -snr_default
    );
    // Where the noise alone dominates, +10 dB of noise is +10 dB of band power; at −60 dB the
    // echo still adds to it, so the step is smaller than 10 but far above the shallow band's.
    assert!(deep_step > 6.0 && deep_step <= 10.0, "the deep band is the noise: {deep_step:.2} dB");
    assert!(shallow_step.abs() < 0.2, "shallow echoes are above it: {shallow_step:.3} dB");
    assert!(noise_only > 6.0, "noise dominates at depth: {noise_only:.1} dB");
}

/// Mean displayed level (dB below the top of the dynamic range) per depth of the central
/// columns, and the least-squares slope over `z0..z1` cm.
fn displayed_slope(f: &aorta_sim::Frame, dr: f64, z0: f64, z1: f64) -> (f64, Vec<(f64, f64)>) {
    let (cx, half) = (f.origin_px.0 as usize, (15.0 / f.mm_per_px) as usize);
    let mut pts = Vec::new();
    for r in 0..f.height {
        let z_cm = (r as f64 - f.origin_px.1) * f.mm_per_px / 10.0;
        if !(z0..z1).contains(&z_cm) {
            continue;
        }
        let v: Vec<f64> =
            (cx - half..cx + half).map(|c| f64::from(f.pixels[r * f.width + c]) / 255.0 * dr - dr).collect();
        pts.push((z_cm, mean_std(&v).0));
    }
    let (xs, ys): (Vec<f64>, Vec<f64>) = pts.iter().copied().unzip();
    let (mx, my) = (mean_std(&xs).0, mean_std(&ys).0);
    let slope = xs.iter().zip(&ys).map(|(x, y)| (x - mx) * (y - my)).sum::<f64>()
        / xs.iter().map(|x| (x - mx).powi(2)).sum::<f64>();
    (slope, pts)
}

#[test]
fn brightness_follows_a_mis_set_tgc() {
    for error in [0.0, -1.0, 1.5] {
        let s = ScannerSettings { tgc_slope_error_db_cm: error, noise_db: -140.0, ..Default::default() };
        let dr = s.dynamic_range_db;
        let f = Simulator::new(s).unwrap().render(&phantom(51, 0.5), &at(0.0), 0.0);
        let (slope, _) = displayed_slope(&f, dr, 2.0, 12.0);
        eprintln!("TGC slope error {error:+.1} dB/cm: brightness slope {slope:+.3} dB/cm");
        assert!((slope - error).abs() < 0.15, "slope {slope:.3} dB/cm for a TGC error of {error} dB/cm");
    }
    // One console slider up 10 dB brightens its depth by 10 dB, falling linearly to 0 at the
    // neighbouring sliders (D/8 = 20 mm away): over ±3 mm that averages 10·(1 − 1.5/20) dB.
    let mut sliders = [0.0; 8];
    sliders[4] = 10.0;
    let level = |sliders: [f64; 8]| {
        let s = ScannerSettings { tgc_sliders_db: sliders, noise_db: -140.0, ..Default::default() };
        let dr = s.dynamic_range_db;
        let at_depth = 4.5 / 8.0 * s.depth_mm / 10.0;
        let f = Simulator::new(s).unwrap().render(&phantom(51, 0.5), &at(0.0), 0.0);
        let (_, pts) = displayed_slope(&f, dr, at_depth - 0.3, at_depth + 0.3);
        mean_std(&pts.iter().map(|p| p.1).collect::<Vec<_>>()).0
    };
    let lift = level(sliders) - level([0.0; 8]);
    eprintln!("TGC slider 5 of 8 at +10 dB: its depth {lift:+.2} dB brighter");
    assert!((lift - 9.25).abs() < 0.3, "slider lift {lift:.2} dB");
}

/// 20–80 % width of a falling edge in a lateral power profile `(x mm, power)`, mm.
fn edge_width_mm(profile: &[(f64, f64)]) -> f64 {
    let hi = profile.iter().take(10).map(|p| p.1).sum::<f64>() / 10.0;
    let lo = profile.iter().rev().take(10).map(|p| p.1).sum::<f64>() / 10.0;
    let cross = |frac: f64| {
        let level = lo + frac * (hi - lo);
        let i = profile.iter().position(|p| p.1 < level).unwrap();
        let (a, b) = (profile[i - 1], profile[i]);
        a.0 + (a.1 - level) / (a.1 - b.1) * (b.0 - a.0)
    };
    cross(0.2) - cross(0.8)
}

#[test]
fn a_moving_probe_blurs_an_edge_with_speed() {
    // A coherent bright half-space (x < 0) beside an echo-free one: the edge is the lateral PSF.
    let medium = custom(61, |x, _, _| TissueSample { specular: if x < 0.0 { 1.0 } else { 0.0 }, ..soft(0.0, 0.0) });
    let width = |speed: f64, persistence_frames: usize| {
        let s = ScannerSettings { persistence_frames, noise_db: -140.0, side_lobe_db: -80.0, ..Default::default() };
        let dr = s.dynamic_range_db;
        let mut sim = Simulator::new(s).unwrap();
        sim.set_probe_velocity([speed, 0.0, 0.0], [0.0; 3]);
        let f = sim.render(&medium, &at(0.0), 0.0);
        let (cx, mm) = (f.origin_px.0, f.mm_per_px);
        let rows: Vec<usize> =
            (0..f.height).filter(|&r| ((r as f64 - f.origin_px.1) * mm - 60.0).abs() < 5.0).collect();
        let profile: Vec<(f64, f64)> = (0..f.width)
            .filter(|&c| ((c as f64 - cx) * mm).abs() < 20.0)
            .map(|c| {
                let p =
                    rows.iter().map(|&r| 10f64.powf((f64::from(f.pixels[r * f.width + c]) / 255.0 * dr - dr) / 10.0));
                ((c as f64 - cx) * mm, p.sum::<f64>() / rows.len() as f64)
            })
            .collect();
        edge_width_mm(&profile)
    };
    let speeds = [0.0, 20.0, 50.0, 100.0];
    let blurred: Vec<f64> = speeds.iter().map(|&v| width(v, 4)).collect();
    let fired: Vec<f64> = speeds.iter().map(|&v| width(v, 1)).collect();
    eprintln!(
        "edge 20–80 % width at 0/20/50/100 mm/s: persistence 4 frames {:.2}/{:.2}/{:.2}/{:.2} mm; sequential firing alone {:.2}/{:.2}/{:.2}/{:.2} mm",
        blurred[0], blurred[1], blurred[2], blurred[3], fired[0], fired[1], fired[2], fired[3]
    );
    assert!(blurred.windows(2).all(|w| w[1] > w[0]), "sharpness falls with speed: {blurred:?}");
    // Persistence averages frames taken at earlier probe poses: at 100 mm/s the edge is several
    // times wider than at rest.
    assert!(blurred[3] > 3.0 * blurred[0], "{blurred:?}");
    assert!((fired[3] - fired[0]).abs() < 0.3, "firing alone only skews: {fired:?}");
}

#[test]
fn lateral_speckle_is_finest_at_the_focal_depth() {
    let focal = [40.0, 60.0, 80.0, 100.0, 130.0, 180.0, 250.0];
    let sizes: Vec<f64> = focal
        .iter()
        .map(|&f| {
            let s = ScannerSettings {
                focal_depth_mm: f,
                width_px: 1050,
                height_px: 830,
                lines: 512,
                noise_db: -140.0,
                ..Default::default()
            };
            let img = Simulator::new(s).unwrap().render(&phantom(71, 0.5), &at(0.0), 0.0);
            let mm = img.mm_per_px;
            let row = |z: f64| (img.origin_px.1 + z / mm) as usize;
            let (cx, half) = (img.origin_px.0 as usize, (15.0 / mm) as usize);
            lateral_correlation_px(&img.pixels, img.width, row(90.0)..row(110.0), cx - half..cx + half) * mm
        })
        .collect();
    let show = focal.iter().zip(&sizes).map(|(f, s)| format!("F {f:.0} mm: {s:.3}")).collect::<Vec<_>>().join(", ");
    eprintln!("lateral speckle half-width at 90–110 mm (mm): {show}");
    let best = focal[sizes.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1)).unwrap().0];
    assert!((80.0..=130.0).contains(&best), "finest speckle with the focus at {best} mm: {show}");
    assert!(
        sizes.iter().fold(0.0f64, |m, &s| m.max(s)) > 1.08 * sizes.iter().fold(f64::MAX, |m, &s| m.min(s)),
        "{show}"
    );
}

/// `AortaEcho` of the straight test patient (aorta 70 mm below the navel) rendered with
/// `settings`, with `bowel` over it.
fn aorta_echo(settings: ScannerSettings, bowel: Vec<aorta_sim::patient::BowelLoop>) -> aorta_sim::AortaEcho {
    let mut p = straight_patient();
    p.bowel = bowel;
    let mut sim = Simulator::new(settings).unwrap();
    let probe = pose([0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    sim.render_patient(&p, &probe, 4.0, 0.0, &aorta_sim::TissueState::default()).aorta_echo
}

#[test]
fn the_aortic_wall_sinks_into_the_noise_with_depth_frequency_and_gas() {
    // Two-way loss to the wall ≈ 2·α·f·d: ≈ 25 dB at 3.5 MHz, 0.5 dB/cm/MHz and 7 cm; the
    // default noise (−90 dB) leaves the wall's echo tens of dB above it. The noisiest setting
    // (−40 dB) at 6 MHz (+18 dB loss), or 8 MHz with 0.8 dB/cm/MHz (+65 dB loss), buries it;
    // gain, which scales echo and noise alike, changes nothing.
    let base = ScannerSettings::default();
    let seen = aorta_echo(base.clone(), Vec::new());
    let noisy = aorta_echo(ScannerSettings { noise_db: -40.0, frequency_mhz: 6.0, ..base.clone() }, Vec::new());
    let high =
        aorta_echo(ScannerSettings { frequency_mhz: 8.0, attenuation_db_cm_mhz: 0.8, ..base.clone() }, Vec::new());
    let gained = aorta_echo(ScannerSettings { gain_db: base.gain_db + 20.0, ..base.clone() }, Vec::new());
    let gas = aorta_echo(
        base.clone(),
        vec![aorta_sim::patient::BowelLoop {
            center_mm: [0.0, 0.0, -40.0],
            radius_mm: 14.0,
            length_mm: 0.0,
            direction_deg: 0.0,
            wall_mm: 2.0,
            content: aorta_sim::patient::BowelContent::Gas,
        }],
    );
    let show = |e: &aorta_sim::AortaEcho| format!("{}/{}", e.lines_above_noise, e.lines_crossing);
    eprintln!(
        "wall lines above the noise: default {}, noise −40 dB at 6 MHz {}, 8 MHz {}, gain +20 dB {}, gas over the aorta {}",
        show(&seen),
        show(&noisy),
        show(&high),
        show(&gained),
        show(&gas)
    );
    assert!(seen.lines_crossing >= 8 && seen.fraction_above_noise() == 1.0 && seen.visible(), "{seen:?}");
    assert!(!noisy.visible() && !high.visible(), "{noisy:?} {high:?}");
    assert_eq!(gained, seen, "gain scales echo and noise alike");
    assert!(gas.lines_crossing >= 8 && !gas.visible(), "a 28 mm gas loop over the aorta hides it: {gas:?}");
}
