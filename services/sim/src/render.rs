//! B-mode image formation.
//!
//! For each of the probe's scan lines (a convex array: lines fan out from a virtual apex one
//! radius behind the face) the renderer marches down the beam and, at each sample:
//! 1. maps the sample back to the tissue's rest position, so **scatterers are fixed in tissue**
//!    and speckle moves coherently with the probe;
//! 2. draws the complex scatterer field there — a unit-variance circular complex Gaussian field on
//!    a lattice fixed in tissue, averaged over a short lateral sub-aperture — scaled by the
//!    tissue's diffuse echogenicity, plus the coherent specular reflection of interfaces;
//! 3. applies the two-way attenuation accumulated so far (`2·α·f·Δz`, dB), reverberation
//!    below gas, and electronic noise.
//!
//! The complex line data is then convolved with the point spread function — axial Gaussian from
//! the pulse length (∝ 1/f), lateral Gaussian narrowest at the transmit focus and growing with
//! depth, plus a broad low side-lobe pedestal — envelope-detected (|·|: fully developed speckle
//! is Rayleigh, SNR 1.91), time-gain compensated, log compressed to the dynamic range and scan
//! converted to the fan.
//!
//! # Artefacts
//! Each comes from the physics of a real scanner and has a [`ScannerSettings`] field:
//! * **reverberation** ([`ScannerSettings::face_reflection`]): echoes of strong interfaces
//!   bounce off the probe face and come back at 2×, 3×… their depth, each time weaker by
//!   `R_face·R·T` (see [`add_reverberation`]);
//! * **side-lobe clutter** ([`ScannerSettings::side_lobe_db`]): the lateral PSF's side lobes
//!   pick up echoes from beside the beam, partly filling anechoic lumens;
//! * **refraction edge shadows** ([`ScannerSettings::vessel_speed_ratio`]): beams that graze a
//!   round vessel beyond the critical angle are reflected away, leaving dark bands below its sides;
//! * **speckle decorrelation** ([`ScannerSettings::speckle_decorrelation_mm`]): deforming tissue
//!   rearranges its scatterers, so its speckle changes with its displacement;
//! * **electronic noise** ([`ScannerSettings::noise_db`]), amplified with gain and TGC;
//! * **mis-set TGC** ([`ScannerSettings::tgc_slope_error_db_cm`],
//!   [`ScannerSettings::tgc_sliders_db`]) and gain;
//! * **motion** ([`Simulator::set_probe_velocity`], [`ScannerSettings::persistence_frames`]):
//!   lines are fired one after another, so a moving probe skews the frame, and persistence
//!   averages frames taken at earlier poses, blurring what moves.

use crate::error::SimError;
use crate::patient::Patient;
use crate::probe::{ProbePose, ScannerSettings, V3, apply};
use crate::rng::{SplitMix64, floor, floor_i32, hash3, mix};
use crate::tissue::{Label, Medium, Scene, TissueSample, TissueState};
use std::sync::Mutex;

/// Correlation lengths of the scatterer field fixed in tissue (patient x, y, z), mm.
///
/// The field stands for scatterers already blurred by the part of the point spread function
/// every frame shares: broad across the beam (lateral and elevation, ≈ 1 mm) and narrow along
/// it (≈ 0.35 mm), as for a probe looking into the abdomen (−z). Sampling it at each scan-line
/// sample is then the physical "PSF ⊛ scatterers" at that point, so the pattern stays coherent
/// under sub-millimetre probe motion; the depth- and frequency-dependent part of the PSF is
/// applied on the line data afterwards.
const SCATTERER_SPACING_MM: [f64; 3] = [1.0, 1.0, 0.35];
/// Echo amplitude shown at 0 dB (the top of the dynamic range) at zero gain.
const REFERENCE_AMPLITUDE: f32 = 12.0;
const GAUSS_TABLE_BITS: u32 = 16;
/// Pressure reflection coefficient per unit of [`TissueSample::specular`](crate::tissue::TissueSample)
/// per mm of interface crossed, for reverberation. Calibrated on the strongest reflector, bowel
/// gas: its 1.5 mm shell of specular amplitude 15 at normal incidence reflects everything
/// (R ≈ 1 for tissue/air). The vertebral cortex (8.5 over ≈ 2 mm) then reflects R ≈ 0.75,
/// close to the 0.65 of the bone/tissue impedances (7.8 vs 1.6 MRayl).
pub const REFLECTION_PER_SPECULAR_MM: f64 = 1.0 / 22.5;
/// Strongest reflectors per line kept for the higher reverberation orders.
const REVERB_TOP: usize = 16;
/// Highest reverberation order (echo at `n ×` the interface depth).
const REVERB_MAX_ORDER: usize = 4;

/// One rendered frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// Isotropic pixel spacing.
    pub mm_per_px: f64,
    /// Pixel (column, row) of the probe face centre (probe x = 0, z = 0).
    pub origin_px: (f64, f64),
    /// 8-bit B-mode image, row-major.
    pub pixels: Vec<u8>,
    /// Ground-truth [`Label`] per pixel, row-major.
    pub labels: Vec<u8>,
    /// Whether the echoes of the aorta's wall rise above the electronic noise.
    pub aorta_echo: AortaEcho,
}

/// How much of the aorta's wall a frame shows above the electronic noise: the ground truth for
/// "could a sonographer see it". The label image marks the aorta wherever it is, also under a
/// gas shadow or deeper than the probe's penetration at its frequency; a frame whose wall echoes
/// are buried in the noise shows nothing to outline, whatever its labels say.
///
/// Per scan line crossing the wall, the wall's echo-to-noise amplitude ratio is
/// `√(σ_d² + r_s²)·A(d) / σ_n`: the scattering (`σ_d`) and specular (`r_s`) amplitudes times the
/// two-way transmission `A(d)` to the wall (attenuation, gas, bone, coupling), over the noise
/// amplitude `σ_n`. Gain and TGC scale echo and noise alike and do not enter.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct AortaEcho {
    /// Scan lines that cross the aortic wall.
    pub lines_crossing: u32,
    /// Of those, lines whose strongest wall echo is at least [`AortaEcho::MIN_SNR_DB`] above the noise.
    pub lines_above_noise: u32,
}

impl AortaEcho {
    /// Echo-to-noise ratio a wall echo needs to count as seen, dB (twice the noise amplitude).
    pub const MIN_SNR_DB: f64 = 6.0;
    /// Fraction of the crossing lines that must show the wall for the aorta to be visible.
    pub const MIN_FRACTION: f64 = 0.5;

    /// Fraction of the wall-crossing lines whose wall echo rises above the noise (0 with none).
    pub fn fraction_above_noise(&self) -> f64 {
        if self.lines_crossing == 0 { 0.0 } else { f64::from(self.lines_above_noise) / f64::from(self.lines_crossing) }
    }

    /// The aorta is in the frame and enough of its wall rises above the noise to outline it.
    pub fn visible(&self) -> bool {
        self.lines_crossing > 0 && self.fraction_above_noise() >= Self::MIN_FRACTION
    }
}

impl Frame {
    /// The aorta mask (lumen, wall, mural thrombus and plaque; not the iliacs, SMA or IVC): 255
    /// inside, 0 outside.
    pub fn aorta_mask(&self) -> Vec<u8> {
        self.labels.iter().map(|&l| if Label::is_aorta_value(l) { 255 } else { 0 }).collect()
    }
}

/// The true aorta section in a frame's image plane.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Section {
    /// Whether the aorta's centreline crosses the image plane inside the fan at or above the
    /// bifurcation (below it there is no aorta, only the iliacs).
    pub visible: bool,
    /// Centre, px (x = column, y = row).
    pub center_px: [f64; 2],
    /// Centre in probe coordinates (lateral x, depth z), mm.
    pub center_mm: [f64; 2],
    /// Outer diameter (pulse included): the ellipse's minor axis, mm.
    pub diameter_mm: f64,
    /// Ellipse major axis (outer), mm: `diameter / |cos φ|`, φ between plane normal and vessel axis.
    pub ellipse_major_mm: f64,
    /// Ellipse minor axis (outer), mm.
    pub minor_diameter_mm: f64,
    /// Angle of the major axis from the image x axis, rad.
    pub ellipse_angle_rad: f64,
    /// Pixel spacing, mm.
    pub mm_per_px: f64,
    /// Height y of the centreline point cut by the plane, mm (patient frame).
    pub centerline_y_mm: f64,
}

struct Geometry {
    lines: usize,
    samples: usize,
    step_mm: f64,
    dtheta: f64,
    theta0: f64,
    radius: f64,
    width: usize,
    height: usize,
    mm_per_px: f64,
    origin_px: (f64, f64),
    /// Per output pixel: polar sample (line, sample) top-left index and bilinear weights, or
    /// `u32::MAX` outside the fan.
    lut_index: Vec<u32>,
    lut_weight: Vec<[u8; 2]>,
    axial_kernel: Vec<f32>,
    lateral_kernels: Vec<Vec<f32>>,
    /// Side lobes: half-width in lines of the box across lines, and its amplitude per sample.
    side_lobe_half: usize,
    side_lobe_weight: Vec<f32>,
    tgc_db: Vec<f32>,
}

fn gaussian_kernel(sigma: f64) -> Vec<f32> {
    let sigma = sigma.max(0.35);
    let half = (2.5 * sigma).ceil() as i32;
    let mut k: Vec<f32> =
        (-half..=half).map(|i| (-(f64::from(i) * f64::from(i)) / (2.0 * sigma * sigma)).exp() as f32).collect();
    // Amplitude PSF normalised to unit energy so speckle brightness does not depend on width.
    let e: f32 = k.iter().map(|v| v * v).sum::<f32>().sqrt();
    k.iter_mut().for_each(|v| *v /= e);
    k
}

/// Autocorrelation of the linearly interpolated lattice field along one axis at a lag of `u`
/// lattice spacings (the cubic B-spline, normalised to 1 at 0).
fn field_correlation(u: f64) -> f64 {
    let u = u.abs();
    let b = if u < 1.0 {
        2.0 / 3.0 - u * u + u * u * u / 2.0
    } else if u < 2.0 {
        (2.0 - u).powi(3) / 6.0
    } else {
        0.0
    };
    b * 1.5
}

impl Geometry {
    fn new(s: &ScannerSettings) -> Geometry {
        let radius = s.radius_mm;
        let half = s.sector_deg.to_radians() / 2.0;
        let dtheta = 2.0 * half / s.lines as f64;
        let width_mm = 2.0 * (radius + s.depth_mm) * half.sin();
        let z_top = radius * half.cos() - radius;
        let height_mm = s.depth_mm - z_top;
        let mm_per_px = (width_mm / s.width_px as f64).max(height_mm / s.height_px as f64);
        let origin_px = ((s.width_px as f64 - 1.0) / 2.0, -z_top / mm_per_px);
        let step_mm = (0.75 * mm_per_px).min(1.6 * s.axial_sigma_mm()).max(0.05);
        let samples = (s.depth_mm / step_mm).ceil() as usize;
        let mut lut_index = vec![u32::MAX; s.width_px * s.height_px];
        let mut lut_weight = vec![[0u8; 2]; s.width_px * s.height_px];
        for i in 0..s.height_px {
            for j in 0..s.width_px {
                let x = (j as f64 - origin_px.0) * mm_per_px;
                let z = (i as f64 - origin_px.1) * mm_per_px;
                let r = (x * x + (z + radius) * (z + radius)).sqrt();
                let theta = x.atan2(z + radius);
                let d = r - radius;
                if theta.abs() > half || d < 0.0 || d > s.depth_mm {
                    continue;
                }
                let lf = ((theta + half) / dtheta - 0.5).clamp(0.0, (s.lines - 1) as f64);
                let sf = (d / step_mm - 0.5).clamp(0.0, (samples - 1) as f64);
                let (l0, s0) = ((lf.floor() as usize).min(s.lines - 2), (sf.floor() as usize).min(samples - 2));
                lut_index[i * s.width_px + j] = (l0 * samples + s0) as u32;
                lut_weight[i * s.width_px + j] =
                    [((lf - l0 as f64) * 255.0).round() as u8, ((sf - s0 as f64) * 255.0).round() as u8];
            }
        }
        let axial_kernel = gaussian_kernel(s.axial_sigma_mm() / step_mm);
        let lateral_kernels = (0..samples)
            .map(|k| {
                let d = (k as f64 + 0.5) * step_mm;
                let spacing = (radius + d) * dtheta;
                let mut kernel = gaussian_kernel(s.lateral_sigma_mm(d) / spacing);
                // Neighbouring lines see correlated scatterers where they are closer than the
                // field's lateral correlation length; divide by the resulting power gain so the
                // mean echo does not depend on line density (i.e. on depth).
                let rho = |lag: usize| field_correlation(lag as f64 * spacing / SCATTERER_SPACING_MM[0]);
                let n = kernel.len();
                let gain: f64 = (0..n)
                    .flat_map(|i| (0..n).map(move |j| (i, j)))
                    .map(|(i, j)| f64::from(kernel[i]) * f64::from(kernel[j]) * rho(i.abs_diff(j)))
                    .sum();
                let norm = (1.0 / gain.sqrt()) as f32;
                kernel.iter_mut().for_each(|v| *v *= norm);
                kernel
            })
            .collect();
        // The side lobes as a box of ±W lines (a constant angle), scaled per depth so that in
        // uniform speckle the power it adds is `side_lobe_db` below the main lobe's (the box sums
        // scatterers that correlate across closely spaced lines: divide by that power gain too).
        let side_lobe_half = (s.side_lobe_half_width_rad() / dtheta).round().max(1.0) as usize;
        let side_lobe_ratio = 10f64.powf(s.side_lobe_db / 10.0);
        let side_lobe_weight = (0..samples)
            .map(|k| {
                let d = (k as f64 + 0.5) * step_mm;
                let spacing = (radius + d) * dtheta;
                let n = 2 * side_lobe_half + 1;
                let gain: f64 = (0..n)
                    .map(|lag| {
                        let rho = field_correlation(lag as f64 * spacing / SCATTERER_SPACING_MM[0]);
                        if lag == 0 { n as f64 * rho } else { 2.0 * (n - lag) as f64 * rho }
                    })
                    .sum();
                (side_lobe_ratio / gain).sqrt() as f32
            })
            .collect();
        let tgc_db = (0..samples).map(|k| s.tgc_db((k as f64 + 0.5) * step_mm) as f32).collect();
        Geometry {
            lines: s.lines,
            samples,
            step_mm,
            dtheta,
            theta0: -half,
            radius,
            width: s.width_px,
            height: s.height_px,
            mm_per_px,
            origin_px,
            lut_index,
            lut_weight,
            axial_kernel,
            lateral_kernels,
            side_lobe_half,
            side_lobe_weight,
            tgc_db,
        }
    }

    fn line_angle(&self, l: usize) -> f64 {
        self.theta0 + (l as f64 + 0.5) * self.dtheta
    }

    /// Probe-frame (lateral x, depth z) of sample `s` of line `l`, mm.
    fn position_mm(&self, l: usize, s: usize) -> (f64, f64) {
        let theta = self.line_angle(l);
        let r = self.radius + (s as f64 + 0.5) * self.step_mm;
        (r * theta.sin(), r * theta.cos() - self.radius)
    }

    /// Fractional (line, sample) of probe-frame point (x, z), if inside the polar grid.
    fn polar_index(&self, x: f64, z: f64) -> Option<(f64, f64)> {
        let r = (x * x + (z + self.radius) * (z + self.radius)).sqrt();
        let lf = (x.atan2(z + self.radius) - self.theta0) / self.dtheta - 0.5;
        let sf = (r - self.radius) / self.step_mm - 0.5;
        let inside = lf >= 0.0 && lf <= (self.lines - 1) as f64 && sf >= 0.0 && sf <= (self.samples - 1) as f64;
        inside.then_some((lf, sf))
    }
}

/// Adds to `line` the multiple reflections between the probe face and the line's interfaces
/// (reverberation).
///
/// An echo of amplitude `a_j` (reflection coefficient × two-way attenuation, from depth `z_j`)
/// meets the probe face, a fraction `R_face` of it goes back into the body, reflects again at
/// depth `z_k` and returns after the round trip of depth `z_j + z_k`: the second order is
/// `R_face · (a ⊛ a)`, the n-th `R_face^(n−1) · a^⊛n`. A strong reflector at depth `d` thus
/// repeats at `2d, 3d…`, each repeat weaker by `R_face·a`. `specular` holds the line's specular
/// echoes (model units, attenuated); `to_reflection` turns them into reflection coefficients
/// (`REFLECTION_PER_SPECULAR_MM × step`). Only the [`REVERB_TOP`] strongest reflectors seed the
/// higher orders (the others' products are below the noise). `cur` and `next` are scratch.
fn add_reverberation(
    line: &mut [[f32; 2]],
    specular: &[f32],
    to_reflection: f32,
    face: f32,
    cur: &mut Vec<f32>,
    next: &mut Vec<f32>,
) {
    let n = line.len();
    let mut top = [(0usize, 0.0f32); REVERB_TOP];
    let mut count = 0;
    for (j, &v) in specular.iter().enumerate() {
        let a = v * to_reflection;
        if a < 1e-4 {
            continue;
        }
        if count < REVERB_TOP {
            top[count] = (j, a);
            count += 1;
        } else if let Some(weakest) = top.iter_mut().min_by(|x, y| x.1.total_cmp(&y.1))
            && weakest.1 < a
        {
            *weakest = (j, a);
        }
    }
    if count == 0 || face <= 0.0 {
        return;
    }
    let top = &top[..count];
    let strongest = top.iter().map(|t| t.1).fold(0.0, f32::max);
    cur.clear();
    cur.extend(specular.iter().map(|v| v * to_reflection));
    for _order in 2..=REVERB_MAX_ORDER {
        next.clear();
        next.resize(n, 0.0);
        let mut peak = 0.0f32;
        for &(j, a) in top {
            for (m, out) in next.iter_mut().enumerate().skip(j + 1) {
                *out += face * a * cur[m - j - 1];
            }
        }
        for (sample, r) in line.iter_mut().zip(next.iter()) {
            sample[0] += r / to_reflection;
            peak = peak.max(r.abs());
        }
        if peak * face * strongest < 1e-7 {
            break;
        }
        std::mem::swap(cur, next);
    }
}

/// Transmission (amplitude, two-way, through both walls) of a ray that crosses an elliptic
/// vessel of lateral half-width `a` and axial half-height `b` at lateral offset `x`, for a
/// blood/tissue speed ratio `n` (Snell) and impedance ratio `n·m` (`m` the density ratio):
/// each wall passes the intensity `4·Z₂Z₁·cos θi·cos θt / (Z₂ cos θi + Z₁ cos θt)²`, nothing
/// beyond the critical angle `sin θi = 1/n` (Kinsler et al., *Fundamentals of Acoustics*, §6.3).
fn vessel_transmission(x: f64, a: f64, b: f64, n: f64, m: f64) -> f64 {
    let u = x / a;
    if u.abs() >= 1.0 {
        return 1.0;
    }
    let w = 1.0 - u * u;
    // Ellipse normal at the entry point ∝ (x/a², −z/b²); the ray runs along z.
    let cos_i = (w.sqrt() / b) / (u * u / (a * a) + w / (b * b)).sqrt();
    let sin_t = n * (1.0 - cos_i * cos_i).max(0.0).sqrt();
    if sin_t >= 1.0 {
        return 0.0;
    }
    let cos_t = (1.0 - sin_t * sin_t).sqrt();
    let z = n * m;
    let t = 4.0 * z * cos_i * cos_t / (z * cos_i + cos_t).powi(2);
    t * t
}

/// Density of blood over that of the fat around the vessels (1060 / 950 kg/m³, Duck 1990).
const VESSEL_DENSITY_RATIO: f64 = 1060.0 / 950.0;

/// The round vessels whose sides cast refraction edge shadows: each a set of labels forming
/// one tube (wall and lumen).
const REFRACTING_VESSELS: [&[Label]; 2] = [&[Label::AortaWall, Label::AortaLumen], &[Label::Ivc]];

/// The simulator: settings plus every buffer, allocated once and reused frame after frame.
pub struct Simulator {
    settings: ScannerSettings,
    geometry: Geometry,
    gauss: Vec<[f32; 2]>,
    iq: Vec<[f32; 2]>,
    iq_tmp: Vec<[f32; 2]>,
    polar: Vec<u8>,
    envelope: Vec<f32>,
    labels: Vec<u8>,
    /// Per scan line, the strongest aortic-wall echo-to-noise amplitude ratio (−1: no wall).
    wall_snr: Vec<f32>,
    /// Prefix sums across lines of the axially filtered line data (for the side-lobe box).
    iq_cum: Vec<[f32; 2]>,
    threads: usize,
    /// Probe face velocity (mm/s) and angular velocity (rad/s), patient frame.
    velocity: (V3, V3),
    /// Imaging pose of the last frame (its centre line's time).
    pose: ProbePose,
}

/// Read-only view of the last frame's beamformed line data (before log compression).
pub struct LineData<'a> {
    /// Scan lines.
    pub lines: usize,
    /// Samples per line.
    pub samples: usize,
    /// Envelope amplitude, line-major (`[line * samples + sample]`), before TGC and gain.
    pub envelope: &'a [f32],
    /// Ground-truth [`Label`] per sample, line-major.
    pub labels: &'a [u8],
    geometry: &'a Geometry,
}

impl LineData<'_> {
    /// Probe-frame position (lateral x, depth z) of sample `s` of line `l`, mm.
    pub fn position_mm(&self, l: usize, s: usize) -> (f64, f64) {
        self.geometry.position_mm(l, s)
    }

    /// Depth below the probe face along the line of sample `s`, mm.
    pub fn depth_mm(&self, s: usize) -> f64 {
        (s as f64 + 0.5) * self.geometry.step_mm
    }
}

#[inline]
fn cadd(a: [f32; 2], b: [f32; 2]) -> [f32; 2] {
    [a[0] + b[0], a[1] + b[1]]
}

#[inline]
fn cscale(a: [f32; 2], s: f32) -> [f32; 2] {
    [a[0] * s, a[1] * s]
}

fn split_rows<T: Send>(data: &mut [T], row_len: usize, parts: usize) -> Vec<(usize, &mut [T])> {
    let rows = data.len() / row_len;
    let per = rows.div_ceil(parts.max(1)).max(1);
    data.chunks_mut(per * row_len).enumerate().map(|(i, c)| (i * per, c)).collect()
}

/// Where a rest position falls in the scatterer lattice, shared by the fields
/// [`Simulator::tissue_field`] blends: the lower corner of its cell, the eight trilinear weights
/// of the cell's corners (index `4·dz + 2·dy + dx`) and the factor that normalises the
/// interpolated field to unit variance.
struct LatticePoint {
    cell: [i32; 3],
    weights: [f32; 8],
    norm: f32,
}

impl LatticePoint {
    #[inline]
    fn new(q: V3) -> LatticePoint {
        let (x, y, z) =
            (q[0] / SCATTERER_SPACING_MM[0], q[1] / SCATTERER_SPACING_MM[1], q[2] / SCATTERER_SPACING_MM[2]);
        let ((fx, ix), (fy, iy), (fz, iz)) = (floor_i32(x), floor_i32(y), floor_i32(z));
        let (tx, ty, tz) = ((x - fx) as f32, (y - fy) as f32, (z - fz) as f32);
        let mut weights = [0.0f32; 8];
        let mut w2 = 0.0f32;
        for (k, w) in weights.iter_mut().enumerate() {
            let pick = |bit: usize, t: f32| if k & bit == 0 { 1.0 - t } else { t };
            *w = pick(1, tx) * pick(2, ty) * pick(4, tz);
            w2 += *w * *w;
        }
        LatticePoint { cell: [ix, iy, iz], weights, norm: 1.0 / w2.sqrt() }
    }
}

impl Simulator {
    /// A simulator for `settings` (validated), using every available core.
    pub fn new(settings: ScannerSettings) -> Result<Simulator, SimError> {
        settings.validate()?;
        let geometry = Geometry::new(&settings);
        let mut rng = SplitMix64::new(0xA0_127A_5EED);
        let gauss = (0..1usize << GAUSS_TABLE_BITS)
            .map(|_| {
                // Circular complex Gaussian with E|g|² = 1.
                let s = std::f64::consts::FRAC_1_SQRT_2;
                [(rng.normal() * s) as f32, (rng.normal() * s) as f32]
            })
            .collect();
        let lines = geometry.lines;
        let n = lines * geometry.samples;
        let cum = n + geometry.samples;
        let threads = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1).min(8);
        Ok(Simulator {
            settings,
            geometry,
            gauss,
            iq: vec![[0.0; 2]; n],
            iq_tmp: vec![[0.0; 2]; n],
            polar: vec![0; n],
            envelope: vec![0.0; n],
            labels: vec![0; n],
            wall_snr: vec![-1.0; lines],
            iq_cum: vec![[0.0; 2]; cum],
            threads,
            velocity: ([0.0; 3], [0.0; 3]),
            pose: ProbePose { position_mm: [0.0; 3], rotation: crate::probe::REFERENCE },
        })
    }

    /// Sets the probe's velocity for the next frames: face velocity `linear_mm_s` and angular
    /// velocity `angular_rad_s`, both in the patient frame (zero by default). Lines are fired
    /// one after another over the frame ([`ScannerSettings::line_period_s`] each, the frame's
    /// time at its middle line), each from where the probe is then; and with
    /// [`ScannerSettings::persistence_frames`] > 1 the frames averaged were taken at earlier poses.
    pub fn set_probe_velocity(&mut self, linear_mm_s: V3, angular_rad_s: V3) {
        let finite = |v: V3| if v.iter().all(|x| x.is_finite()) { v } else { [0.0; 3] };
        self.velocity = (finite(linear_mm_s), finite(angular_rad_s));
    }

    fn moving(&self) -> bool {
        self.velocity.0.iter().chain(&self.velocity.1).any(|&v| v != 0.0)
    }

    /// Limits the worker threads (1 = single-threaded; results are identical either way).
    pub fn with_threads(mut self, threads: usize) -> Self {
        self.threads = threads.max(1);
        self
    }

    /// The settings.
    pub fn settings(&self) -> &ScannerSettings {
        &self.settings
    }

    /// Pixel spacing of the output image, mm.
    pub fn mm_per_px(&self) -> f64 {
        self.geometry.mm_per_px
    }

    /// The last frame's line data, for calibration and tests.
    pub fn line_data(&self) -> LineData<'_> {
        LineData {
            lines: self.geometry.lines,
            samples: self.geometry.samples,
            envelope: &self.envelope,
            labels: &self.labels,
            geometry: &self.geometry,
        }
    }

    /// Renders `patient` under the probe at `pose` pressed with `force_n`, at time `t_s`, the
    /// bowel's compression from `tissue` advanced to `t_s` (`TissueState::default()`: no
    /// history, the bowel settled under `force_n`).
    pub fn render_patient(
        &mut self,
        patient: &Patient,
        pose: &ProbePose,
        force_n: f64,
        t_s: f64,
        tissue: &TissueState,
    ) -> Frame {
        let scene = Scene::new(patient, pose, force_n, t_s, &self.settings, tissue);
        let face = scene.face_position();
        let imaging = ProbePose { position_mm: face, rotation: pose.rotation };
        self.render(&scene, &imaging, t_s)
    }

    /// Renders any medium with the probe face at `pose` (already indented), at time `t_s`.
    pub fn render(&mut self, medium: &dyn Medium, pose: &ProbePose, t_s: f64) -> Frame {
        self.pose = *pose;
        self.acquire(medium, pose, t_s);
        self.refraction_shadows();
        self.beamform();
        if self.settings.persistence_frames > 1 && self.moving() {
            self.persist();
        }
        self.scan_convert()
    }

    /// Complex scatterer field `seed` at lattice point `at` (unit variance everywhere).
    #[inline]
    fn field(gauss: &[[f32; 2]], seed: u64, at: &LatticePoint) -> [f32; 2] {
        let [ix, iy, iz] = at.cell;
        let mask = (1u64 << GAUSS_TABLE_BITS) - 1;
        let mut acc = [0.0f32; 2];
        for dz in 0..2 {
            for dy in 0..2 {
                for dx in 0..2 {
                    let g = gauss[(hash3(seed, ix + dx, iy + dy, iz + dz) & mask) as usize];
                    acc = cadd(acc, cscale(g, at.weights[(4 * dz + 2 * dy + dx) as usize]));
                }
            }
        }
        cscale(acc, at.norm)
    }

    /// Scatterer field of tissue at rest position `q` that has deformed by `tau` decorrelation
    /// lengths: a blend of independent fields at the integers around `tau`, normalised to unit
    /// variance, so two deformation states correlate less the further apart they are, and not
    /// at all two lengths apart. At `tau = 0` it is the undeformed field.
    #[inline]
    fn tissue_field(gauss: &[[f32; 2]], seed: u64, q: V3, tau: f64) -> [f32; 2] {
        let k = floor(tau);
        let t = (tau - k) as f32;
        let seed_k = |k: f64| seed ^ (k as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        let at = LatticePoint::new(q);
        let a = Self::field(gauss, seed_k(k), &at);
        if t < 1e-3 {
            return a;
        }
        let b = Self::field(gauss, seed_k(k + 1.0), &at);
        let (wa, wb) = (1.0 - t, t);
        cscale(cadd(cscale(a, wa), cscale(b, wb)), 1.0 / (wa * wa + wb * wb).sqrt())
    }

    fn acquire(&mut self, medium: &dyn Medium, pose: &ProbePose, t_s: f64) {
        let g = &self.geometry;
        let s = &self.settings;
        let gauss = &self.gauss;
        let seed = medium.seed();
        let coupling = medium.coupling();
        let loss_per_db = (2.0 * s.frequency_mhz * g.step_mm / 10.0) as f32; // two-way, per dB/cm/MHz
        let ln10_20 = std::f32::consts::LN_10 / 20.0;
        let noise_seed = mix(t_s.to_bits() ^ 0x0153);
        let noise_amplitude = s.noise_amplitude() as f32;
        let inv_decorrelation = 1.0 / s.speckle_decorrelation_mm;
        let to_reflection = (REFLECTION_PER_SPECULAR_MM * g.step_mm) as f32;
        let face = s.face_reflection as f32;
        let (linear, angular) = self.velocity;
        let moving = self.moving();
        let line_period = s.line_period_s();
        let samples = g.samples;
        // Lines cost unequal time (what they cross, how soon they are attenuated to nothing):
        // the workers take them one at a time from a shared queue rather than in fixed blocks.
        let queue = Mutex::new(
            self.iq.chunks_mut(samples).zip(self.labels.chunks_mut(samples)).zip(self.wall_snr.iter_mut()).enumerate(),
        );
        let inv_noise = if noise_amplitude > 0.0 { 1.0 / noise_amplitude } else { f32::INFINITY };
        let wall = Label::AortaWall as u8;
        std::thread::scope(|scope| {
            for _ in 0..self.threads {
                let queue = &queue;
                scope.spawn(move || {
                    let (mut specular, mut cur, mut next) = (vec![0.0f32; samples], Vec::new(), Vec::new());
                    // Per sample of the line: (position now, rest position); (tissue, amplitude
                    // there, reverberation there).
                    let mut points = vec![([0.0; 3], [0.0; 3]); samples];
                    let mut met = vec![(TissueSample::default(), 0.0f32, 0.0f32); samples];
                    // A poisoned queue means another worker panicked; the scope re-raises that.
                    while let Some((l, ((line, lab), snr))) = queue.lock().ok().and_then(|mut q| q.next()) {
                        *snr = -1.0;
                        let theta = g.line_angle(l);
                        let (st, ct) = theta.sin_cos();
                        // Lines are fired in turn: this one from where the probe is at its time.
                        let line_pose = if moving {
                            pose.advanced(linear, angular, (l as f64 + 0.5 - g.lines as f64 / 2.0) * line_period)
                        } else {
                            *pose
                        };
                        let beam = apply(&line_pose.rotation, [st, 0.0, ct]);
                        // Three passes over the line, each of independent samples except for the
                        // running amplitude, so the processor overlaps consecutive samples' long
                        // chains (the displacement's exponentials, the scatterer lattice's table
                        // reads) instead of waiting on each in turn.
                        // 1. Where each sample is now and where its tissue rests.
                        for (si, point) in points.iter_mut().enumerate() {
                            let r = g.radius + (si as f64 + 0.5) * g.step_mm;
                            let p = line_pose.to_patient([r * st, 0.0, r * ct - g.radius]);
                            *point = (p, medium.rest(p));
                        }
                        // 2. The tissue there, and the two-way amplitude and reverberation
                        // accumulated down to it.
                        let mut amp = coupling;
                        let mut reverb = 0.0f32;
                        let (mut last_alpha, mut last_factor) = (f32::NAN, 1.0f32);
                        for (si, ((&(p, q), met), lb)) in
                            points.iter().zip(met.iter_mut()).zip(lab.iter_mut()).enumerate()
                        {
                            let ts = medium.eval(p, q, beam);
                            *lb = ts.label as u8;
                            if *lb == wall {
                                let echo = (ts.diffuse * ts.diffuse + ts.specular * ts.specular).sqrt();
                                *snr = snr.max(echo * amp * inv_noise);
                            }
                            specular[si] = ts.specular * amp;
                            reverb = reverb * 0.975 + ts.reverb * amp;
                            *met = (ts, amp, reverb);
                            // Attenuation changes only at tissue boundaries: reuse the factor.
                            if ts.attenuation != last_alpha {
                                last_alpha = ts.attenuation;
                                last_factor = (-ln10_20 * loss_per_db * ts.attenuation).exp();
                            }
                            amp *= last_factor;
                        }
                        // 3. The echo: speckle and specular reflection, attenuated, plus noise and
                        // the reverberation below gas.
                        for (si, ((&(p, q), &(ts, amp, reverb)), out)) in
                            points.iter().zip(met.iter()).zip(line.iter_mut()).enumerate()
                        {
                            // Once gas or bone has attenuated the beam to nothing (`amp` underflows
                            // to 0), the speckle would be multiplied by zero: skip drawing it.
                            let speckle = if ts.diffuse > 0.0 && amp > 0.0 {
                                let u = [p[0] - q[0], p[1] - q[1], p[2] - q[2]];
                                let tau = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt() * inv_decorrelation;
                                cscale(Self::tissue_field(gauss, seed, q, tau), ts.diffuse)
                            } else {
                                [0.0; 2]
                            };
                            let echo = [speckle[0] + ts.specular, speckle[1]];
                            let hn = hash3(noise_seed, l as i32, si as i32, 7);
                            let noise = gauss[(hn & ((1 << GAUSS_TABLE_BITS) - 1)) as usize];
                            let mut sample = cadd(cscale(echo, amp), cscale(noise, noise_amplitude));
                            if reverb > 1e-5 {
                                let hr = hash3(seed ^ 0x2EFE, l as i32, si as i32, 3);
                                let rev = gauss[(hr & ((1 << GAUSS_TABLE_BITS) - 1)) as usize];
                                sample = cadd(sample, cscale(rev, 0.05 * reverb));
                            }
                            *out = sample;
                        }
                        add_reverberation(line, &specular, to_reflection, face, &mut cur, &mut next);
                    }
                });
            }
        });
    }

    fn beamform(&mut self) {
        let g = &self.geometry;
        let s = &self.settings;
        let samples = g.samples;
        let lines = g.lines;
        let parts = self.threads;
        // Axial PSF along each line: iq → iq_tmp.
        let k = &g.axial_kernel;
        let half = k.len() / 2;
        {
            let src = &self.iq;
            let dst_parts = split_rows(&mut self.iq_tmp, samples, parts);
            std::thread::scope(|scope| {
                for (first, dst) in dst_parts {
                    scope.spawn(move || {
                        for (j, out_line) in dst.chunks_mut(samples).enumerate() {
                            let line = &src[(first + j) * samples..(first + j + 1) * samples];
                            for (i, out) in out_line.iter_mut().enumerate() {
                                // Taps t over the line's samples i + t − half only (in order).
                                let (t0, t1) = (half.saturating_sub(i), k.len().min(samples + half - i));
                                let mut acc = [0.0f32; 2];
                                for (w, x) in k[t0..t1].iter().zip(&line[i + t0 - half..]) {
                                    acc = cadd(acc, cscale(*x, *w));
                                }
                                *out = acc;
                            }
                        }
                    });
                }
            });
        }
        // Prefix sums across lines for the side-lobe box (one line's worth of running sums).
        {
            let (src, cum) = (&self.iq_tmp, &mut self.iq_cum);
            cum[..samples].fill([0.0; 2]);
            for l in 0..lines {
                let (done, rest) = cum.split_at_mut((l + 1) * samples);
                let prev = &done[l * samples..];
                for ((out, p), x) in rest[..samples].iter_mut().zip(prev).zip(&src[l * samples..(l + 1) * samples]) {
                    *out = cadd(*p, *x);
                }
            }
        }
        // Lateral PSF across lines (main lobe and side lobes), envelope, TGC, gain and log
        // compression: iq_tmp → polar.
        let src = &self.iq_tmp;
        let cum = &self.iq_cum;
        let side = g.side_lobe_half;
        let dr = s.dynamic_range_db as f32;
        let gain = s.gain_db as f32;
        let ref_db = 20.0 * REFERENCE_AMPLITUDE.log10();
        let polar_parts = split_rows(&mut self.polar, samples, parts);
        let mut env_parts = split_rows(&mut self.envelope, samples, parts);
        std::thread::scope(|scope| {
            for ((first, dst), (_, env)) in polar_parts.into_iter().zip(env_parts.iter_mut()) {
                let env: &mut [f32] = env;
                scope.spawn(move || {
                    for (j, (out_line, env_line)) in dst.chunks_mut(samples).zip(env.chunks_mut(samples)).enumerate() {
                        let l = first + j;
                        for (i, (out, e)) in out_line.iter_mut().zip(env_line.iter_mut()).enumerate() {
                            let kl = &g.lateral_kernels[i];
                            let h = kl.len() / 2;
                            // Taps t over the frame's lines l + t − h only (in order).
                            let (t0, t1) = (h.saturating_sub(l), kl.len().min(lines + h - l));
                            let mut acc = [0.0f32; 2];
                            for (t, w) in kl.iter().enumerate().take(t1).skip(t0) {
                                acc = cadd(acc, cscale(src[(l + t - h) * samples + i], *w));
                            }
                            let (lo, hi) = (l.saturating_sub(side), (l + side + 1).min(lines));
                            let (a, b) = (cum[hi * samples + i], cum[lo * samples + i]);
                            acc = cadd(acc, cscale([a[0] - b[0], a[1] - b[1]], g.side_lobe_weight[i]));
                            let power = acc[0] * acc[0] + acc[1] * acc[1];
                            *e = power.sqrt();
                            let db = 10.0 * power.max(1e-20).log10() - ref_db + gain + g.tgc_db[i];
                            *out = ((db + dr) / dr * 255.0).clamp(0.0, 255.0) as u8;
                        }
                    }
                });
            }
        });
    }

    /// Refraction edge shadows: for each round vessel in the frame (from the line labels), the
    /// lines whose beam grazes its sides lose what [`vessel_transmission`] does not pass,
    /// averaged over the beam's lateral profile at the vessel's depth, below the vessel.
    fn refraction_shadows(&mut self) {
        let s = &self.settings;
        if s.vessel_speed_ratio <= 1.0 {
            return;
        }
        let g = &self.geometry;
        let samples = g.samples;
        for vessel in REFRACTING_VESSELS {
            let inside = |lab: u8| vessel.iter().any(|&v| v as u8 == lab);
            // The first run of the vessel along each line: (first sample, length).
            let runs: Vec<Option<(usize, usize)>> = (0..g.lines)
                .map(|l| {
                    let labels = &self.labels[l * samples..(l + 1) * samples];
                    let start = labels.iter().position(|&x| inside(x))?;
                    let len = labels[start..].iter().take_while(|&&x| inside(x)).count();
                    Some((start, len))
                })
                .collect();
            let hit: Vec<usize> = (0..g.lines).filter(|&l| runs[l].is_some()).collect();
            let (Some(&l_first), Some(&l_last)) = (hit.first(), hit.last()) else { continue };
            let Some((start, len)) = runs.iter().flatten().max_by_key(|r| r.1).copied() else { continue };
            // Ellipse across the beam: half-height from the longest chord, half-width from the
            // angular span of the lines that meet it, centre between its first and last lines.
            let b = 0.5 * len as f64 * g.step_mm;
            let depth_c = (start as f64 + 0.5 * len as f64) * g.step_mm;
            let arm = g.radius + depth_c;
            let a = 0.5 * (l_last - l_first + 1) as f64 * g.dtheta * arm;
            let theta_c = 0.5 * (g.line_angle(l_first) + g.line_angle(l_last));
            if a < 0.5 || b < 0.5 {
                continue;
            }
            let sigma = s.lateral_sigma_mm(depth_c);
            const TAPS: usize = 25;
            for l in 0..g.lines {
                let dx = (g.line_angle(l) - theta_c) * arm;
                if dx.abs() > a + 3.0 * sigma {
                    continue;
                }
                // Two-way beam profile: Gaussian of σ across ±3σ.
                let (mut sum, mut wsum) = (0.0, 0.0);
                for k in 0..TAPS {
                    let off = (k as f64 / (TAPS - 1) as f64 - 0.5) * 6.0 * sigma;
                    let w = (-(off * off) / (2.0 * sigma * sigma)).exp();
                    sum += w * vessel_transmission(dx + off, a, b, s.vessel_speed_ratio, VESSEL_DENSITY_RATIO);
                    wsum += w;
                }
                let t = (sum / wsum) as f32;
                if t > 0.999 {
                    continue;
                }
                let u = (dx / a).clamp(-1.0, 1.0);
                let below_mm = depth_c + b * (1.0 - u * u).sqrt();
                let first = ((below_mm / g.step_mm) as usize).min(samples);
                for v in &mut self.iq[l * samples + first..(l + 1) * samples] {
                    *v = cscale(*v, t);
                }
            }
        }
    }

    /// Persistence with a moving probe: the displayed power is the mean of the last
    /// `persistence_frames` frames, each taken one frame period earlier at the pose the probe
    /// had then; the tissue they show at a point is found in this frame where that point of the
    /// earlier image plane lies now (the in-plane part of the motion; out-of-plane motion is
    /// left to the sequential firing).
    fn persist(&mut self) {
        let g = &self.geometry;
        let s = &self.settings;
        let frame_period = s.line_period_s() * g.lines as f64;
        let (linear, angular) = self.velocity;
        let now = self.pose;
        let earlier: Vec<ProbePose> =
            (1..s.persistence_frames).map(|k| now.advanced(linear, angular, -(k as f64) * frame_period)).collect();
        let n = s.persistence_frames as f32;
        let samples = g.samples;
        let env = &self.envelope;
        let power_at = |lf: f64, sf: f64| {
            let (l0, s0) = ((lf.floor() as usize).min(g.lines - 2), (sf.floor() as usize).min(samples - 2));
            let (tl, ts) = ((lf - l0 as f64) as f32, (sf - s0 as f64) as f32);
            let p = |l: usize, s: usize| env[l * samples + s] * env[l * samples + s];
            (p(l0, s0) * (1.0 - ts) + p(l0, s0 + 1) * ts) * (1.0 - tl)
                + (p(l0 + 1, s0) * (1.0 - ts) + p(l0 + 1, s0 + 1) * ts) * tl
        };
        let dr = s.dynamic_range_db as f32;
        let gain = s.gain_db as f32;
        let ref_db = 20.0 * REFERENCE_AMPLITUDE.log10();
        let parts = self.threads;
        let polar_parts = split_rows(&mut self.polar, samples, parts);
        std::thread::scope(|scope| {
            for (first, dst) in polar_parts {
                let earlier = &earlier;
                scope.spawn(move || {
                    for (j, out_line) in dst.chunks_mut(samples).enumerate() {
                        let l = first + j;
                        for (i, out) in out_line.iter_mut().enumerate() {
                            let own = env[l * samples + i] * env[l * samples + i];
                            let (x, z) = g.position_mm(l, i);
                            let mut power = own;
                            for pose in earlier {
                                let c = now.to_probe(pose.to_patient([x, 0.0, z]));
                                power += g.polar_index(c[0], c[2]).map_or(own, |(lf, sf)| power_at(lf, sf));
                            }
                            let db = 10.0 * (power / n).max(1e-20).log10() - ref_db + gain + g.tgc_db[i];
                            *out = ((db + dr) / dr * 255.0).clamp(0.0, 255.0) as u8;
                        }
                    }
                });
            }
        });
    }

    fn scan_convert(&self) -> Frame {
        let g = &self.geometry;
        let (w, h) = (g.width, g.height);
        let mut pixels = vec![0u8; w * h];
        let mut labels = vec![0u8; w * h];
        let samples = g.samples;
        let polar = &self.polar;
        let lab = &self.labels;
        let parts = self.threads;
        let pix_parts = split_rows(&mut pixels, w, parts);
        let mut lab_parts = split_rows(&mut labels, w, parts);
        std::thread::scope(|scope| {
            for ((first, px), (_, lb)) in pix_parts.into_iter().zip(lab_parts.iter_mut()) {
                let lb: &mut [u8] = lb;
                scope.spawn(move || {
                    let start = first * w;
                    for (k, (p, l)) in px.iter_mut().zip(lb.iter_mut()).enumerate() {
                        let idx = g.lut_index[start + k];
                        if idx == u32::MAX {
                            continue;
                        }
                        let i = idx as usize;
                        let [wl, ws] = g.lut_weight[start + k];
                        let (wl, ws) = (u32::from(wl), u32::from(ws));
                        let a = u32::from(polar[i]) * (255 - ws) + u32::from(polar[i + 1]) * ws;
                        let b = u32::from(polar[i + samples]) * (255 - ws) + u32::from(polar[i + samples + 1]) * ws;
                        *p = ((a * (255 - wl) + b * wl + 32512) / 65025) as u8;
                        let ni = i + usize::from(wl >= 128) * samples + usize::from(ws >= 128);
                        *l = lab[ni];
                    }
                });
            }
        });
        let min_snr = 10f32.powf(AortaEcho::MIN_SNR_DB as f32 / 20.0);
        let crossing = self.wall_snr.iter().filter(|&&r| r >= 0.0);
        let aorta_echo = AortaEcho {
            lines_crossing: crossing.clone().count() as u32,
            lines_above_noise: crossing.filter(|&&r| r >= min_snr).count() as u32,
        };
        Frame { width: w, height: h, mm_per_px: g.mm_per_px, origin_px: g.origin_px, pixels, labels, aorta_echo }
    }

    /// The true aorta section cut by the image plane of the probe at `pose` pressed with
    /// `force_n` at time `t_s` (analytic: a locally straight tube cut by a plane).
    pub fn section(&self, patient: &Patient, pose: &ProbePose, force_n: f64, t_s: f64) -> Section {
        let scene = Scene::new(patient, pose, force_n, t_s, &self.settings, &TissueState::default());
        let face = scene.face_position();
        let (ax, ay, az) = (pose.axis(0), pose.axis(1), pose.axis(2));
        let dotv = |a: V3, b: V3| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
        let centre_now = |y: f64| {
            let c = patient.aorta_center(y);
            let u = scene.displacement(c);
            [c[0] + u[0], c[1] + u[1], c[2] + u[2]]
        };
        let side =
            |y: f64| dotv([centre_now(y)[0] - face[0], centre_now(y)[1] - face[1], centre_now(y)[2] - face[2]], ay);
        let cl = &patient.aorta.centerline_mm;
        let (mut lo, mut hi) = (cl[0][1], cl[cl.len() - 1][1]);
        let (slo, shi) = (side(lo), side(hi));
        let crosses = slo.signum() != shi.signum();
        if crosses {
            for _ in 0..60 {
                let mid = 0.5 * (lo + hi);
                if side(mid).signum() == slo.signum() { lo = mid } else { hi = mid }
            }
        }
        let y = 0.5 * (lo + hi);
        let c = centre_now(y);
        let rel = [c[0] - face[0], c[1] - face[1], c[2] - face[2]];
        let (x_mm, z_mm) = (dotv(rel, ax), dotv(rel, az));
        let t = patient.aorta_tangent(y);
        let cos_phi = dotv(t, ay).abs().max(1e-6);
        let d = 2.0 * scene.aorta_radius(y);
        let g = &self.geometry;
        let r = (x_mm * x_mm + (z_mm + g.radius) * (z_mm + g.radius)).sqrt() - g.radius;
        let theta = x_mm.atan2(z_mm + g.radius);
        let in_fan = theta.abs() <= -g.theta0 && r >= 0.0 && r <= self.settings.depth_mm;
        let (tx, tz) = (dotv(t, ax), dotv(t, az));
        Section {
            visible: crosses && in_fan && patient.has_aorta_at(y),
            center_px: [g.origin_px.0 + x_mm / g.mm_per_px, g.origin_px.1 + z_mm / g.mm_per_px],
            center_mm: [x_mm, z_mm],
            diameter_mm: d,
            ellipse_major_mm: d / cos_phi,
            minor_diameter_mm: d,
            ellipse_angle_rad: if tx.abs() + tz.abs() < 1e-9 { 0.0 } else { tz.atan2(tx) },
            mm_per_px: g.mm_per_px,
            centerline_y_mm: y,
        }
    }
}
