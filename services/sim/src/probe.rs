//! Probe pose and scanner settings.
//!
//! Probe frame: **x** along the array (the image's lateral direction, left→right in the image),
//! **y** the elevation direction, **z** the central beam pointing into the body; origin at the
//! centre of the probe face. In the reference orientation the probe's x is the patient's x, its y
//! the patient's −y and its z the patient's −z (a right-handed frame).

use serde::{Deserialize, Serialize};

use crate::error::SimError;

/// 3-vector, mm or unitless.
pub type V3 = [f64; 3];

/// Rotation matrix, row-major (`m[r][c]`); columns are the probe axes in the patient frame.
pub type M3 = [[f64; 3]; 3];

pub(crate) fn mul(a: &M3, b: &M3) -> M3 {
    let mut m = [[0.0; 3]; 3];
    for (r, row) in m.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|k| a[r][k] * b[k][c]).sum();
        }
    }
    m
}

pub(crate) fn apply(m: &M3, v: V3) -> V3 {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

fn rot_x(a: f64) -> M3 {
    let (s, c) = a.sin_cos();
    [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
}

fn rot_y(a: f64) -> M3 {
    let (s, c) = a.sin_cos();
    [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
}

fn rot_z(a: f64) -> M3 {
    let (s, c) = a.sin_cos();
    [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
}

/// Reference orientation: probe x = patient x, probe y = patient −y, probe z = patient −z.
pub const REFERENCE: M3 = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]];

/// Pose of the probe face centre in the patient frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProbePose {
    /// Face centre, mm (patient frame).
    pub position_mm: V3,
    /// Orientation: columns are the probe's x, y, z axes in the patient frame.
    pub rotation: M3,
}

impl ProbePose {
    /// The pose `x,y,z,rx,ry,rz` of `aorta sim frame --probe`: position in mm; rx, ry, rz in
    /// degrees, extrinsic rotations about the patient's x, then y, then z axes applied to the
    /// [`REFERENCE`] orientation: `R = Rz(rz)·Ry(ry)·Rx(rx)·R_ref`.
    pub fn from_xyz_rxyz_deg(v: [f64; 6]) -> Result<ProbePose, SimError> {
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            return Err(SimError::Settings { field: "probe", reason: format!("component {} is not finite", i + 1) });
        }
        if v[..3].iter().any(|x| x.abs() > 1000.0) {
            return Err(SimError::Settings { field: "probe", reason: "position beyond ±1000 mm".into() });
        }
        let r = mul(
            &rot_z(v[5].to_radians()),
            &mul(&rot_y(v[4].to_radians()), &mul(&rot_x(v[3].to_radians()), &REFERENCE)),
        );
        Ok(ProbePose { position_mm: [v[0], v[1], v[2]], rotation: r })
    }

    /// Parses `x,y,z,rx,ry,rz`.
    pub fn parse(s: &str) -> Result<ProbePose, SimError> {
        let parts: Vec<&str> = s.split(',').map(str::trim).collect();
        if parts.len() != 6 {
            return Err(SimError::Settings {
                field: "probe",
                reason: format!("expected x,y,z,rx,ry,rz (6 numbers), got {:?}", s),
            });
        }
        let mut v = [0.0; 6];
        for (i, p) in parts.iter().enumerate() {
            v[i] = p
                .parse()
                .map_err(|_| SimError::Settings { field: "probe", reason: format!("{p:?} is not a number") })?;
        }
        Self::from_xyz_rxyz_deg(v)
    }

    /// Probe axis `k` (0 = x lateral, 1 = y elevation, 2 = z beam) in the patient frame.
    pub fn axis(&self, k: usize) -> V3 {
        [self.rotation[0][k], self.rotation[1][k], self.rotation[2][k]]
    }

    /// A point given in probe coordinates, in the patient frame.
    pub fn to_patient(&self, p: V3) -> V3 {
        let r = apply(&self.rotation, p);
        [r[0] + self.position_mm[0], r[1] + self.position_mm[1], r[2] + self.position_mm[2]]
    }

    /// A point given in the patient frame, in probe coordinates (the inverse of [`Self::to_patient`]).
    pub fn to_probe(&self, p: V3) -> V3 {
        let d = [p[0] - self.position_mm[0], p[1] - self.position_mm[1], p[2] - self.position_mm[2]];
        let m = &self.rotation;
        [
            m[0][0] * d[0] + m[1][0] * d[1] + m[2][0] * d[2],
            m[0][1] * d[0] + m[1][1] * d[1] + m[2][1] * d[2],
            m[0][2] * d[0] + m[1][2] * d[1] + m[2][2] * d[2],
        ]
    }

    /// The pose `dt_s` seconds later for a constant twist: face velocity `linear_mm_s` and angular
    /// velocity `angular_rad_s`, both in the patient frame (Rodrigues' rotation of the axes).
    pub fn advanced(&self, linear_mm_s: V3, angular_rad_s: V3, dt_s: f64) -> ProbePose {
        let position_mm = [
            self.position_mm[0] + linear_mm_s[0] * dt_s,
            self.position_mm[1] + linear_mm_s[1] * dt_s,
            self.position_mm[2] + linear_mm_s[2] * dt_s,
        ];
        let w = [angular_rad_s[0] * dt_s, angular_rad_s[1] * dt_s, angular_rad_s[2] * dt_s];
        let angle = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
        if angle < 1e-12 {
            return ProbePose { position_mm, rotation: self.rotation };
        }
        let k = [w[0] / angle, w[1] / angle, w[2] / angle];
        let (s, c) = angle.sin_cos();
        let kx: M3 = [[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]];
        let kx2 = mul(&kx, &kx);
        let mut r = [[0.0; 3]; 3];
        for (i, row) in r.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = f64::from(u8::from(i == j)) + s * kx[i][j] + (1.0 - c) * kx2[i][j];
            }
        }
        ProbePose { position_mm, rotation: mul(&r, &self.rotation) }
    }

    /// The constant twist that takes this pose to `later` in `dt_s` seconds: (face velocity mm/s,
    /// angular velocity rad/s), both in the patient frame; zero when `dt_s` is not positive.
    pub fn velocity_to(&self, later: &ProbePose, dt_s: f64) -> (V3, V3) {
        if dt_s <= 0.0 || !dt_s.is_finite() {
            return ([0.0; 3], [0.0; 3]);
        }
        let v = [
            (later.position_mm[0] - self.position_mm[0]) / dt_s,
            (later.position_mm[1] - self.position_mm[1]) / dt_s,
            (later.position_mm[2] - self.position_mm[2]) / dt_s,
        ];
        // Relative rotation R_rel = R_later · R_thisᵀ and its axis-angle vector.
        let (a, b) = (&later.rotation, &self.rotation);
        let mut rel = [[0.0; 3]; 3];
        for (i, row) in rel.iter_mut().enumerate() {
            for (j, x) in row.iter_mut().enumerate() {
                *x = (0..3).map(|k| a[i][k] * b[j][k]).sum();
            }
        }
        let cos = ((rel[0][0] + rel[1][1] + rel[2][2] - 1.0) / 2.0).clamp(-1.0, 1.0);
        let angle = cos.acos();
        let axis = [rel[2][1] - rel[1][2], rel[0][2] - rel[2][0], rel[1][0] - rel[0][1]];
        let sin2 = 2.0 * angle.sin();
        let scale = if sin2.abs() < 1e-9 { 0.5 } else { angle / sin2 };
        (v, [axis[0] * scale / dt_s, axis[1] * scale / dt_s, axis[2] * scale / dt_s])
    }
}

/// Scanner and probe settings (convex array).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScannerSettings {
    /// Centre frequency, MHz (1–8).
    pub frequency_mhz: f64,
    /// Imaging depth below the probe face, mm.
    pub depth_mm: f64,
    /// Overall gain, dB.
    pub gain_db: f64,
    /// Displayed dynamic range of the log compression, dB.
    pub dynamic_range_db: f64,
    /// Time-gain compensation of the nominal soft-tissue attenuation.
    pub tgc: bool,
    /// Nominal soft-tissue attenuation, dB/cm/MHz (tissue model and TGC).
    pub attenuation_db_cm_mhz: f64,
    /// Sector angle, degrees.
    pub sector_deg: f64,
    /// Radius of curvature of the array, mm.
    pub radius_mm: f64,
    /// Scan lines.
    pub lines: usize,
    /// Output image width, px.
    pub width_px: usize,
    /// Output image height, px.
    pub height_px: usize,
    /// Effective aperture for the lateral point spread function, mm.
    pub aperture_mm: f64,
    /// Pulse length in cycles (axial point spread function).
    pub pulse_cycles: f64,
    /// Transmit focal depth below the probe face, mm: the lateral point spread function is narrowest here.
    pub focal_depth_mm: f64,
    /// Pressure reflection coefficient of the probe face for echoes coming back from the body
    /// (0–0.9; 0 = no reverberation). Echoes bounce between the face and strong interfaces and
    /// return again at 2×, 3×… the interface depth (reverberation). 0.05 (the default) gives
    /// faint repeat bands of the abdominal wall in the near field and leaves bone shadows clean
    /// (the spine's ≥ 15 dB, `tests/physics.rs`); at 0.4 the wall's repeats fill the spine's
    /// shadow to within 2 dB of the tissue beside it, which clinical images do not show.
    pub face_reflection: f64,
    /// Integrated side-lobe level of the lateral point spread function, dB relative to its main
    /// lobe (−80 to −20): the energy an apodised array receives from directions within
    /// ±8 λ/aperture of the beam. It fills anechoic lumens beside bright tissue with clutter.
    /// Apodised clinical arrays reach −30 to −40 dB.
    pub side_lobe_db: f64,
    /// Speed of sound in blood over that in the tissue around the vessels (1.0–1.2; 1.0 = no
    /// refraction): rays that graze a round vessel beyond the critical angle are totally
    /// reflected, casting the edge shadows below its sides. Blood 1584 m/s over fat 1450 m/s
    /// (Duck, *Physical Properties of Tissue*, 1990) is 1.09.
    pub vessel_speed_ratio: f64,
    /// Tissue displacement from rest over which its speckle decorrelates, mm (0.2–1000): tissue
    /// that deforms rearranges its scatterers within the resolution cell. The speckle is a blend
    /// of independent patterns indexed by `|displacement| / this`, so frames whose local
    /// displacement differs by it correlate ≈ 0.5 and by twice it not at all. 2 mm: the
    /// displacements here decay over ≈ 40 mm, so 2 mm is ≈ 5 % strain, where elastography sees
    /// the correlation of echo signals collapse (Varghese & Ophir 1997).
    pub speckle_decorrelation_mm: f64,
    /// Electronic (thermal) noise at the receiver input, dB relative to the skin echo, before
    /// time-gain compensation (−140 to −40). Gain and TGC raise it with the echoes, so at depth,
    /// with high gain, the noise floor is what is seen.
    pub noise_db: f64,
    /// Error of the time-gain compensation slope, dB/cm (−3 to 3; 0 = TGC matches the nominal
    /// attenuation): a mis-set TGC makes the image brighten (> 0) or darken (< 0) with depth.
    pub tgc_slope_error_db_cm: f64,
    /// The console's TGC sliders, dB each (−20 to 20), at eight equally spaced depths from the
    /// face to the imaging depth (slider k at `(k + 0.5)/8` of it), interpolated linearly between
    /// them; added to the TGC curve.
    pub tgc_sliders_db: [f64; 8],
    /// Frames averaged for display (persistence), 1–8 (1 = none). With the probe moving, the
    /// frames averaged saw the tissue at earlier probe poses: moving edges blur.
    pub persistence_frames: usize,
}

impl Default for ScannerSettings {
    fn default() -> Self {
        Self {
            frequency_mhz: 3.5,
            depth_mm: 160.0,
            gain_db: 0.0,
            dynamic_range_db: 60.0,
            tgc: true,
            attenuation_db_cm_mhz: 0.5,
            sector_deg: 60.0,
            radius_mm: 50.0,
            lines: 128,
            width_px: 512,
            height_px: 512,
            aperture_mm: 20.0,
            pulse_cycles: 2.0,
            focal_depth_mm: 80.0,
            face_reflection: 0.05,
            side_lobe_db: -35.0,
            vessel_speed_ratio: 1.09,
            speckle_decorrelation_mm: 2.0,
            noise_db: -90.0,
            tgc_slope_error_db_cm: 0.0,
            tgc_sliders_db: [0.0; 8],
            persistence_frames: 1,
        }
    }
}

/// Speed of sound in soft tissue, mm/µs.
const SOUND_SPEED_MM_PER_US: f64 = 1.54;
/// Largest time-gain compensation a scanner applies, dB (beyond it, deep echoes fade into noise
/// as on a real machine at high frequency).
pub const MAX_TGC_DB: f64 = 60.0;

impl ScannerSettings {
    /// Checks every setting; errors name it.
    pub fn validate(&self) -> Result<(), SimError> {
        let range = |field: &'static str, v: f64, lo: f64, hi: f64| {
            if v.is_finite() && (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err(SimError::Settings { field, reason: format!("{v} is outside [{lo}, {hi}]") })
            }
        };
        range("frequency_mhz", self.frequency_mhz, 1.0, 8.0)?;
        range("depth_mm", self.depth_mm, 30.0, 300.0)?;
        range("gain_db", self.gain_db, -40.0, 40.0)?;
        range("dynamic_range_db", self.dynamic_range_db, 20.0, 100.0)?;
        range("attenuation_db_cm_mhz", self.attenuation_db_cm_mhz, 0.0, 3.0)?;
        range("sector_deg", self.sector_deg, 10.0, 120.0)?;
        range("radius_mm", self.radius_mm, 5.0, 200.0)?;
        range("lines", self.lines as f64, 16.0, 1024.0)?;
        range("width_px", self.width_px as f64, 32.0, 2048.0)?;
        range("height_px", self.height_px as f64, 32.0, 2048.0)?;
        range("aperture_mm", self.aperture_mm, 2.0, 100.0)?;
        range("pulse_cycles", self.pulse_cycles, 0.5, 10.0)?;
        range("focal_depth_mm", self.focal_depth_mm, 10.0, 300.0)?;
        range("face_reflection", self.face_reflection, 0.0, 0.9)?;
        range("side_lobe_db", self.side_lobe_db, -80.0, -20.0)?;
        range("vessel_speed_ratio", self.vessel_speed_ratio, 1.0, 1.2)?;
        range("speckle_decorrelation_mm", self.speckle_decorrelation_mm, 0.2, 1000.0)?;
        range("noise_db", self.noise_db, -140.0, -40.0)?;
        range("tgc_slope_error_db_cm", self.tgc_slope_error_db_cm, -3.0, 3.0)?;
        const SLIDER_FIELDS: [&str; 8] = [
            "tgc_sliders_db[0]",
            "tgc_sliders_db[1]",
            "tgc_sliders_db[2]",
            "tgc_sliders_db[3]",
            "tgc_sliders_db[4]",
            "tgc_sliders_db[5]",
            "tgc_sliders_db[6]",
            "tgc_sliders_db[7]",
        ];
        for (field, &v) in SLIDER_FIELDS.iter().zip(&self.tgc_sliders_db) {
            range(field, v, -20.0, 20.0)?;
        }
        range("persistence_frames", self.persistence_frames as f64, 1.0, 8.0)?;
        Ok(())
    }

    /// Loads settings from a JSON file (unknown keys are errors naming the key).
    pub fn load(path: &std::path::Path) -> Result<ScannerSettings, SimError> {
        let text = std::fs::read_to_string(path).map_err(|e| SimError::Io { path: path.to_owned(), source: e })?;
        let s: ScannerSettings = serde_json::from_str(&text)
            .map_err(|e| SimError::Settings { field: "settings", reason: format!("{}: {e}", path.display()) })?;
        s.validate()?;
        Ok(s)
    }

    /// Wavelength, mm.
    fn wavelength_mm(&self) -> f64 {
        SOUND_SPEED_MM_PER_US / self.frequency_mhz
    }

    /// Axial PSF standard deviation, mm: half the pulse length is the axial FWHM.
    pub fn axial_sigma_mm(&self) -> f64 {
        self.pulse_cycles * self.wavelength_mm() / 2.0 / 2.355
    }

    /// Lateral PSF standard deviation at depth `d` mm, two-way: the product of the transmit and
    /// receive beam profiles, so `1/σ² = 1/σ_tx² + 1/σ_rx²`.
    ///
    /// * Receive is focused dynamically at every depth: FWHM ≈ λ·F# with F# = d / aperture (at
    ///   least the shallow limit of one wavelength).
    /// * Transmit is focused at [`focal_depth_mm`](Self::focal_depth_mm) `F` only: a Gaussian
    ///   beam whose waist there has the same FWHM λ·F/aperture and which widens away from it as
    ///   `√(1 + ((d − F)/z_R)²)`, with `z_R` half the depth of field `7·λ·F#²` (Szabo,
    ///   *Diagnostic Ultrasound Imaging*, 2004, §6.4).
    ///
    /// The focal zone is therefore up to √2 sharper than depths outside it.
    pub fn lateral_sigma_mm(&self, d: f64) -> f64 {
        let lambda = self.wavelength_mm();
        let receive = (lambda * (d.max(10.0) / self.aperture_mm)).max(lambda) / 2.355;
        let f = self.focal_depth_mm;
        let f_number = f / self.aperture_mm;
        let z_r = 3.5 * lambda * f_number * f_number;
        let waist = (lambda * f_number).max(lambda) / 2.355;
        let transmit = waist * (1.0 + ((d - f) / z_r).powi(2)).sqrt();
        1.0 / (1.0 / (receive * receive) + 1.0 / (transmit * transmit)).sqrt()
    }

    /// Half-width of the side-lobe region of the lateral point spread function, rad: ±8 λ/aperture
    /// (the first eight side lobes of the aperture's far-field pattern, which hold nearly all of
    /// the side-lobe energy of an apodised array).
    pub fn side_lobe_half_width_rad(&self) -> f64 {
        8.0 * self.wavelength_mm() / self.aperture_mm
    }

    /// Time to fire and receive one scan line, s: the round trip to the imaging depth
    /// (`2·depth/c`). Lines are fired one after another, left to right.
    pub fn line_period_s(&self) -> f64 {
        2.0 * self.depth_mm / SOUND_SPEED_MM_PER_US * 1e-6
    }

    /// Electronic noise amplitude at the receiver input relative to the skin echo.
    pub fn noise_amplitude(&self) -> f64 {
        10f64.powf(self.noise_db / 20.0)
    }

    /// Time-gain compensation at depth `d` mm, dB: the nominal two-way attenuation `2·α·f·d`
    /// (capped at [`MAX_TGC_DB`]) when [`tgc`](Self::tgc) is on, plus the slope error and the
    /// sliders (applied either way: they are the operator's).
    pub fn tgc_db(&self, d: f64) -> f64 {
        let d_cm = d / 10.0;
        let nominal =
            if self.tgc { (2.0 * self.attenuation_db_cm_mhz * self.frequency_mhz * d_cm).min(MAX_TGC_DB) } else { 0.0 };
        let n = self.tgc_sliders_db.len();
        let pos = (d / self.depth_mm * n as f64 - 0.5).clamp(0.0, (n - 1) as f64);
        let k = (pos.floor() as usize).min(n - 2);
        let t = pos - k as f64;
        let slider = self.tgc_sliders_db[k] * (1.0 - t) + self.tgc_sliders_db[k + 1] * t;
        nominal + self.tgc_slope_error_db_cm * d_cm + slider
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: V3, b: V3) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-9)
    }

    #[test]
    fn reference_orientation_matches_the_contract() {
        let p = ProbePose::parse("0,0,0,0,0,0").unwrap();
        assert!(close(p.axis(0), [1.0, 0.0, 0.0]));
        assert!(close(p.axis(1), [0.0, -1.0, 0.0]));
        assert!(close(p.axis(2), [0.0, 0.0, -1.0]), "the beam points into the body");
    }

    #[test]
    fn rotation_about_patient_z_turns_the_array() {
        let p = ProbePose::parse("0,0,0,0,0,90").unwrap();
        assert!(close(p.axis(0), [0.0, 1.0, 0.0]), "{:?}", p.axis(0));
        assert!(close(p.axis(2), [0.0, 0.0, -1.0]));
        let t = ProbePose::parse("0,0,0,20,0,0").unwrap(); // tilt about the patient's x
        assert!(close(t.axis(0), [1.0, 0.0, 0.0]));
        assert!((t.axis(2)[1] - 20f64.to_radians().sin()).abs() < 1e-9, "{:?}", t.axis(2));
    }

    #[test]
    fn a_twist_applied_for_dt_is_recovered_by_velocity_to() {
        let p = ProbePose::parse("3,-4,1,10,-5,20").unwrap();
        let (v, w) = ([12.0, -3.0, 0.5], [0.2, -0.1, 0.4]);
        let q = p.advanced(v, w, 0.05);
        let (v2, w2) = p.velocity_to(&q, 0.05);
        assert!(close(v, v2) && w.iter().zip(w2).all(|(a, b)| (a - b).abs() < 1e-9), "{v2:?} {w2:?}");
        let x = [1.0, 2.0, 3.0];
        assert!(close(p.to_probe(p.to_patient(x)), x));
        assert_eq!(p.velocity_to(&q, 0.0), ([0.0; 3], [0.0; 3]));
    }

    #[test]
    fn tgc_sliders_and_slope_error_add_to_the_nominal_curve() {
        let s = ScannerSettings::default();
        assert!((s.tgc_db(100.0) - 2.0 * 0.5 * 3.5 * 10.0).abs() < 1e-9);
        let mut e = ScannerSettings { tgc_slope_error_db_cm: 1.5, ..Default::default() };
        assert!((e.tgc_db(100.0) - s.tgc_db(100.0) - 15.0).abs() < 1e-9);
        e.tgc_sliders_db[3] = 8.0;
        // Slider 3 sits at 3.5/8 of the depth.
        assert!((e.tgc_db(70.0) - s.tgc_db(70.0) - 10.5 - 8.0).abs() < 1e-9);
        e.tgc_sliders_db[3] = 25.0;
        assert!(e.validate().unwrap_err().to_string().contains("tgc_sliders_db[3]"));
    }

    #[test]
    fn the_lateral_psf_is_narrowest_at_the_focus() {
        let s = ScannerSettings::default();
        let focused = |f: f64| ScannerSettings { focal_depth_mm: f, ..Default::default() }.lateral_sigma_mm(80.0);
        assert!(focused(80.0) < focused(40.0) && focused(80.0) < focused(160.0));
        assert!((s.lateral_sigma_mm(80.0) * 2.355 * std::f64::consts::SQRT_2 - 0.44 * 4.0).abs() < 0.01);
    }

    #[test]
    fn bad_poses_and_settings_are_named() {
        assert!(ProbePose::parse("1,2,3").unwrap_err().to_string().contains("probe"));
        assert!(ProbePose::parse("1,2,x,0,0,0").is_err());
        assert!(ProbePose::parse("1,2,NaN,0,0,0").is_err());
        let s = ScannerSettings { frequency_mhz: 12.0, ..Default::default() };
        assert!(s.validate().unwrap_err().to_string().contains("frequency_mhz"));
        ScannerSettings::default().validate().unwrap();
    }
}

#[cfg(test)]
mod properties {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn pose_rotations_are_proper_orthonormal(rx in -180.0f64..180.0, ry in -180.0f64..180.0, rz in -180.0f64..180.0) {
            let p = ProbePose::from_xyz_rxyz_deg([1.0, 2.0, 3.0, rx, ry, rz]).unwrap();
            let (a, b, c) = (p.axis(0), p.axis(1), p.axis(2));
            let dot = |u: V3, v: V3| u[0] * v[0] + u[1] * v[1] + u[2] * v[2];
            prop_assert!((dot(a, a) - 1.0).abs() < 1e-9 && (dot(b, b) - 1.0).abs() < 1e-9 && (dot(c, c) - 1.0).abs() < 1e-9);
            prop_assert!(dot(a, b).abs() < 1e-9 && dot(b, c).abs() < 1e-9 && dot(a, c).abs() < 1e-9);
            // Right-handed: x × y = z.
            let cross = [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
            prop_assert!((cross[0] - c[0]).abs() < 1e-9 && (cross[1] - c[1]).abs() < 1e-9 && (cross[2] - c[2]).abs() < 1e-9);
        }

        #[test]
        fn rotation_about_z_keeps_the_beam_vertical(rz in -180.0f64..180.0) {
            let p = ProbePose::from_xyz_rxyz_deg([0.0, 0.0, 0.0, 0.0, 0.0, rz]).unwrap();
            let z = p.axis(2);
            prop_assert!((z[2] + 1.0).abs() < 1e-12);
        }
    }
}
