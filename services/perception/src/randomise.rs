//! Domain randomisation of the simulated scanner for training data.
//!
//! A network trained on one simulated scanner learns that scanner: its speckle size, its point
//! spread function, its dynamic range, its sector. Drawing every frame's scanner from wide,
//! physically plausible ranges (Tobin et al., "Domain randomization for transferring deep neural
//! networks from simulation to the real world", IROS 2017) makes those properties nuisance
//! variables the network must ignore, which is what a frame from an unseen scanner needs.
//!
//! The ranges cover clinical abdominal convex probes (2–6 MHz, 45–90° sectors, radii 20–70 mm,
//! 96–256 lines) and the console settings a sonographer turns (depth, gain, dynamic range, focus).
//! Speckle statistics change with frequency, pulse length and aperture (the resolution cell)
//! against the simulator's fixed scatterer field; tissue attenuation varies between patients
//! (0.35–0.8 dB/cm/MHz for abdominal soft tissue, Szabo, *Diagnostic Ultrasound Imaging*, 2nd
//! ed., table 4.x); time-gain compensation is sometimes off, sometimes mis-set. The artefacts
//! of `aorta_sim::ScannerSettings` (reverberation from the probe face, side-lobe clutter,
//! electronic noise) are drawn too, and the transmit focus anywhere from a third of the image
//! to its bottom, so no one scanner's look becomes what an aorta looks like.

use aorta_sim::ScannerSettings;
use aorta_sim::rng::SplitMix64;
use serde::{Deserialize, Serialize};

/// Ranges `[low, high]` each scanner setting is drawn from, uniformly.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScannerDomain {
    /// Centre frequency, MHz.
    pub frequency_mhz: [f64; 2],
    /// Imaging depth, mm.
    pub depth_mm: [f64; 2],
    /// Overall gain, dB.
    pub gain_db: [f64; 2],
    /// Displayed dynamic range, dB.
    pub dynamic_range_db: [f64; 2],
    /// Soft-tissue attenuation, dB/cm/MHz.
    pub attenuation_db_cm_mhz: [f64; 2],
    /// Sector angle, degrees.
    pub sector_deg: [f64; 2],
    /// Radius of curvature of the array, mm.
    pub radius_mm: [f64; 2],
    /// Scan lines.
    pub lines: [usize; 2],
    /// Effective aperture, mm.
    pub aperture_mm: [f64; 2],
    /// Pulse length, cycles.
    pub pulse_cycles: [f64; 2],
    /// Transmit focal depth as a fraction of the imaging depth.
    pub focal_depth_fraction: [f64; 2],
    /// Probe-face reflection coefficient (reverberation).
    pub face_reflection: [f64; 2],
    /// Integrated side-lobe level, dB.
    pub side_lobe_db: [f64; 2],
    /// Electronic noise at the receiver input, dB.
    pub noise_db: [f64; 2],
    /// Mis-set TGC slope, dB/cm.
    pub tgc_slope_error_db_cm: [f64; 2],
    /// Probability that time-gain compensation is off.
    pub tgc_off_probability: f64,
}

impl Default for ScannerDomain {
    fn default() -> Self {
        Self {
            frequency_mhz: [2.0, 6.0],
            depth_mm: [90.0, 300.0],
            gain_db: [-12.0, 12.0],
            dynamic_range_db: [40.0, 80.0],
            attenuation_db_cm_mhz: [0.35, 0.8],
            sector_deg: [45.0, 90.0],
            radius_mm: [20.0, 70.0],
            lines: [96, 256],
            aperture_mm: [12.0, 30.0],
            pulse_cycles: [1.2, 3.5],
            focal_depth_fraction: [0.3, 0.9],
            face_reflection: [0.0, 0.6],
            side_lobe_db: [-45.0, -25.0],
            noise_db: [-110.0, -70.0],
            tgc_slope_error_db_cm: [-1.0, 1.0],
            tgc_off_probability: 0.1,
        }
    }
}

impl ScannerDomain {
    /// Checks that every range is ordered and that both of its ends are valid scanner settings.
    pub fn validate(&self) -> Result<(), String> {
        let ordered = |name: &str, r: [f64; 2]| {
            if r[0].is_finite() && r[1].is_finite() && r[0] <= r[1] {
                Ok(())
            } else {
                Err(format!("randomisation.{name} = {r:?}: must be [low, high] with low ≤ high"))
            }
        };
        ordered("frequency_mhz", self.frequency_mhz)?;
        ordered("depth_mm", self.depth_mm)?;
        ordered("gain_db", self.gain_db)?;
        ordered("dynamic_range_db", self.dynamic_range_db)?;
        ordered("attenuation_db_cm_mhz", self.attenuation_db_cm_mhz)?;
        ordered("sector_deg", self.sector_deg)?;
        ordered("radius_mm", self.radius_mm)?;
        ordered("lines", [self.lines[0] as f64, self.lines[1] as f64])?;
        ordered("aperture_mm", self.aperture_mm)?;
        ordered("pulse_cycles", self.pulse_cycles)?;
        ordered("focal_depth_fraction", self.focal_depth_fraction)?;
        ordered("face_reflection", self.face_reflection)?;
        ordered("side_lobe_db", self.side_lobe_db)?;
        ordered("noise_db", self.noise_db)?;
        ordered("tgc_slope_error_db_cm", self.tgc_slope_error_db_cm)?;
        if !(0.0 < self.focal_depth_fraction[0] && self.focal_depth_fraction[1] <= 1.0) {
            return Err(format!(
                "randomisation.focal_depth_fraction = {:?}: must lie in (0, 1]",
                self.focal_depth_fraction
            ));
        }
        if !(0.0..=1.0).contains(&self.tgc_off_probability) {
            return Err(format!("randomisation.tgc_off_probability = {}: must be in [0, 1]", self.tgc_off_probability));
        }
        for end in 0..2 {
            self.at(end, 256)
                .validate()
                .map_err(|e| format!("randomisation: an end of a range is not a valid scanner: {e}"))?;
        }
        Ok(())
    }

    /// The scanner at the low (`end` = 0) or high (1) end of every range.
    fn at(&self, end: usize, size_px: usize) -> ScannerSettings {
        ScannerSettings {
            frequency_mhz: self.frequency_mhz[end],
            depth_mm: self.depth_mm[end],
            gain_db: self.gain_db[end],
            dynamic_range_db: self.dynamic_range_db[end],
            attenuation_db_cm_mhz: self.attenuation_db_cm_mhz[end],
            sector_deg: self.sector_deg[end],
            radius_mm: self.radius_mm[end],
            lines: self.lines[end],
            aperture_mm: self.aperture_mm[end],
            pulse_cycles: self.pulse_cycles[end],
            focal_depth_mm: self.focal_depth_fraction[end] * self.depth_mm[end],
            face_reflection: self.face_reflection[end],
            side_lobe_db: self.side_lobe_db[end],
            noise_db: self.noise_db[end],
            tgc_slope_error_db_cm: self.tgc_slope_error_db_cm[end],
            width_px: size_px,
            height_px: size_px,
            ..ScannerSettings::default()
        }
    }

    /// Draws one scanner rendering `size_px`² frames.
    pub fn draw(&self, rng: &mut SplitMix64, size_px: usize) -> ScannerSettings {
        let mut u = |r: [f64; 2]| rng.range(r[0], r[1]);
        let frequency_mhz = u(self.frequency_mhz);
        let depth_mm = u(self.depth_mm);
        let gain_db = u(self.gain_db);
        let dynamic_range_db = u(self.dynamic_range_db);
        let attenuation_db_cm_mhz = u(self.attenuation_db_cm_mhz);
        let sector_deg = u(self.sector_deg);
        let radius_mm = u(self.radius_mm);
        let lines = u([self.lines[0] as f64, self.lines[1] as f64 + 0.999]).floor() as usize;
        let aperture_mm = u(self.aperture_mm);
        let pulse_cycles = u(self.pulse_cycles);
        let focal_depth_mm = u(self.focal_depth_fraction) * depth_mm;
        let face_reflection = u(self.face_reflection);
        let side_lobe_db = u(self.side_lobe_db);
        let noise_db = u(self.noise_db);
        let tgc_slope_error_db_cm = u(self.tgc_slope_error_db_cm);
        let tgc = rng.uniform() >= self.tgc_off_probability;
        ScannerSettings {
            frequency_mhz,
            depth_mm,
            gain_db,
            dynamic_range_db,
            tgc,
            attenuation_db_cm_mhz,
            sector_deg,
            radius_mm,
            lines: lines.clamp(self.lines[0], self.lines[1]),
            width_px: size_px,
            height_px: size_px,
            aperture_mm,
            pulse_cycles,
            focal_depth_mm,
            face_reflection,
            side_lobe_db,
            noise_db,
            tgc_slope_error_db_cm,
            ..ScannerSettings::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_stay_in_range_are_valid_and_spread() {
        let d = ScannerDomain::default();
        d.validate().unwrap();
        let mut rng = SplitMix64::new(5);
        let draws: Vec<ScannerSettings> = (0..500).map(|_| d.draw(&mut rng, 256)).collect();
        for s in &draws {
            s.validate().unwrap();
            assert!((2.0..=6.0).contains(&s.frequency_mhz) && (90.0..=300.0).contains(&s.depth_mm));
            assert!((96..=256).contains(&s.lines) && s.width_px == 256);
        }
        let off = draws.iter().filter(|s| !s.tgc).count();
        assert!((25..=80).contains(&off), "{off} of 500 without TGC at p = 0.1");
        let (lo, hi) = draws.iter().fold((f64::MAX, f64::MIN), |(a, b), s| (a.min(s.sector_deg), b.max(s.sector_deg)));
        assert!(lo < 50.0 && hi > 85.0, "sector {lo}–{hi}° covers its range");
    }

    #[test]
    fn bad_ranges_are_named() {
        let e = ScannerDomain { depth_mm: [200.0, 100.0], ..Default::default() }.validate().unwrap_err();
        assert!(e.contains("depth_mm"), "{e}");
        let e = ScannerDomain { frequency_mhz: [0.5, 6.0], ..Default::default() }.validate().unwrap_err();
        assert!(e.contains("frequency_mhz"), "{e}");
        let e = ScannerDomain { tgc_off_probability: 1.5, ..Default::default() }.validate().unwrap_err();
        assert!(e.contains("tgc_off_probability"), "{e}");
        let e = ScannerDomain { focal_depth_fraction: [0.0, 0.9], ..Default::default() }.validate().unwrap_err();
        assert!(e.contains("focal_depth_fraction"), "{e}");
        let e = ScannerDomain { noise_db: [-200.0, -70.0], ..Default::default() }.validate().unwrap_err();
        assert!(e.contains("noise_db"), "{e}");
    }
}
