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
    let mut sim = Simulator::new(ScannerSettings::default()).unwrap();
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
    let contrast = db(mean_std(&tissue).0 / mean_std(&lumen).0);
    eprintln!("lumen contrast {contrast:.1} dB");
    assert!(contrast >= 20.0, "lumen contrast {contrast:.1} dB");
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
    let a = Simulator::new(ScannerSettings::default()).unwrap().render_patient(&p, &probe, 8.0, 1.3, &aorta_sim::TissueState::default());
    let b = Simulator::new(ScannerSettings::default()).unwrap().with_threads(1).render_patient(&p, &probe, 8.0, 1.3, &aorta_sim::TissueState::default());
    assert_eq!(a, b);
    let c = Simulator::new(ScannerSettings::default()).unwrap().render_patient(&p, &probe, 8.0, 1.4, &aorta_sim::TissueState::default());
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
        /// a minor axis equal to the true diameter, wherever the probe sits along the aorta.
        #[test]
        fn analytic_section_follows_1_over_cos(theta in -60.0f64..60.0, y in -60.0f64..60.0, force in 1.0f64..25.0) {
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
