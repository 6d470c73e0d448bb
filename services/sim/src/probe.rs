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
        }
    }
}

/// Speed of sound in soft tissue, mm/µs.
const SOUND_SPEED_MM_PER_US: f64 = 1.54;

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

    /// Lateral PSF standard deviation at depth `d` mm: FWHM ≈ λ·F# with F# = d / aperture
    /// (dynamic receive focusing; at least the shallow limit of one wavelength).
    pub fn lateral_sigma_mm(&self, d: f64) -> f64 {
        (self.wavelength_mm() * (d.max(10.0) / self.aperture_mm)).max(self.wavelength_mm()) / 2.355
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
