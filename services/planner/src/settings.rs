//! Planner settings (`[service.exam]` in the planner's configuration, and the options of
//! `aorta simulate-exam`), validated before an exam starts. Lengths in mm and angles in degrees,
//! as their names say: these are the units a clinician configures the exam in.

use aorta_proto::validate::MAX_FORCE_CAP_N;
use serde::{Deserialize, Serialize};

use crate::PlannerError;

/// The level-1 grid (thesis §4.2, `GridBasedSearching`): `points_width × points_length` target
/// poses per layer around the start pose, in the probe frame; layer `l` puts the impedance
/// equilibrium `first_layer_depth_mm + l·layer_step_mm` below the start pose along the beam, so
/// each deeper layer presses harder (the contact force at equilibrium grows with the depth).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GridSettings {
    /// Extent along the probe's elevation axis (cranio-caudal), mm.
    pub length_mm: f64,
    /// Extent along the probe's lateral axis (left–right), mm.
    pub width_mm: f64,
    /// Grid points along the length.
    pub points_length: usize,
    /// Grid points along the width.
    pub points_width: usize,
    /// Number of layers (force levels).
    pub layers: usize,
    /// Equilibrium depth of the first layer below the start pose, mm.
    pub first_layer_depth_mm: f64,
    /// Extra equilibrium depth per further layer, mm.
    pub layer_step_mm: f64,
}

impl Default for GridSettings {
    fn default() -> Self {
        Self {
            length_mm: 30.0,
            width_mm: 60.0,
            points_length: 3,
            points_width: 5,
            layers: 3,
            first_layer_depth_mm: 15.0,
            layer_step_mm: 15.0,
        }
    }
}

/// Weights of the level-2 cost `c = w1·‖(x_u, y_u)‖ + w2/d` (thesis eq. 1), mm.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CostWeights {
    /// Weight of the aorta centre's distance from the image centre.
    pub w1: f64,
    /// Weight of the inverse diameter, mm².
    pub w2: f64,
}

impl Default for CostWeights {
    fn default() -> Self {
        Self { w1: 1.0, w2: 100.0 }
    }
}

/// `GradientRoutine` and the artificial-potential-field step (thesis eq. 2–4).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RefineSettings {
    /// Probing move along each enabled translation axis, mm.
    pub probe_translation_mm: f64,
    /// Probing rotation about each enabled axis, degrees.
    pub probe_rotation_deg: f64,
    /// Which of the six probe-frame axes are probed and moved:
    /// `[x, y, z, about x, about y, about z]` (x lateral, y elevation, z beam). Default: x and
    /// about y, the two that move the aorta across the image. Left out by default: z — the force
    /// is level 1's decision (its layers), and pressing harder only to lift the aorta in the image
    /// trades the patient's comfort for image position; about x — tilting the plane
    /// cranio-caudally lengthens the beam's path to the aorta (1/cos), which lowers y_u and so the
    /// cost while making the section oblique; y and about z — they do not move the aorta across
    /// the image, so they only add probing moves (the ellipse minor axis already corrects the
    /// obliquity they would).
    pub axes: [bool; 6],
    /// APF gain k_a of `f_a = k_a·c·∇c`, 1/mm.
    pub k_a: f64,
    /// Largest translation of one APF step, per axis, mm.
    pub max_step_mm: f64,
    /// Largest rotation of one APF step, per axis, degrees.
    pub max_step_deg: f64,
    /// Stop when the cost changes by less than this between steps, mm.
    pub epsilon: f64,
    /// Level-2 iterations after which the exam ends as not found.
    pub max_iterations: usize,
    /// Measure at the best pose so far when this many steps in a row have not lowered the best
    /// cost (breathing moves the aorta by a few mm and can keep |Δc| above ε for ever).
    pub stall_iterations: usize,
    /// Largest rotation from the start orientation about any axis, degrees.
    pub max_tilt_deg: f64,
}

impl Default for RefineSettings {
    fn default() -> Self {
        Self {
            probe_translation_mm: 4.0,
            probe_rotation_deg: 3.0,
            axes: [true, false, false, false, true, false],
            k_a: 0.25,
            max_step_mm: 8.0,
            max_step_deg: 5.0,
            epsilon: 1.0,
            max_iterations: 30,
            stall_iterations: 4,
            max_tilt_deg: 15.0,
        }
    }
}

/// How one observation is taken: move, settle, then a few frames.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObservationSettings {
    /// Shortest wait after a new target before frames count, s.
    pub min_settle_s: f64,
    /// The probe has settled once it moves slower than this, mm/s ...
    pub settle_speed_mm_s: f64,
    /// ... and turns slower than this, degrees/s.
    pub settle_angular_speed_deg_s: f64,
    /// Frames count after this long even if the probe still moves (breathing), s.
    pub settle_timeout_s: f64,
    /// Frames per observation (the medians of their measurements are used).
    pub frames: usize,
    /// The aorta counts as detected when at least this fraction of the frames detect it.
    pub detect_fraction: f64,
}

impl Default for ObservationSettings {
    fn default() -> Self {
        Self {
            min_settle_s: 0.25,
            settle_speed_mm_s: 3.0,
            settle_angular_speed_deg_s: 2.0,
            settle_timeout_s: 1.5,
            frames: 3,
            detect_fraction: 0.5,
        }
    }
}

/// The optional cranio-caudal sweep after the measurement (beyond the thesis, §4.2: a single
/// section misses localised aneurysms). It covers the infrarenal aorta, where abdominal aortic
/// aneurysms are screened for, finding its range from the anatomy: first towards the feet, section
/// by section from the measured one, until the **bifurcation** into the common iliac arteries (a
/// section that narrows and moves sideways: one iliac branch), until the aorta is lost, or until
/// `length_mm`; then towards the head, up to `infrarenal_length_mm` above the caudal end (the
/// lowest renal artery, which perception cannot see) or `length_mm` above the measured section,
/// whichever comes first, or until the aorta is lost.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SweepSettings {
    /// Sweep after measuring.
    pub enabled: bool,
    /// Longest travel from the measured section in either direction, mm (the probe's reach on
    /// the abdomen; `ExamOptions.sweep_length_mm` sets it per exam).
    pub length_mm: f64,
    /// Distance between sections, mm.
    pub step_mm: f64,
    /// Length of the infrarenal aorta, from the lowest renal artery to the bifurcation, mm: the
    /// cranial end of the sweep lies this far above the caudal end. ≈ 100 mm from the textbook
    /// levels (e.g. Gray's Anatomy): the renal arteries arise at L1–L2, the aorta bifurcates at
    /// L4 (the navel's level), two and a half lumbar levels of ≈ 35–40 mm each (a vertebral body
    /// ≈ 25–30 mm high plus its disc ≈ 10 mm). The default, 110 mm, adds the bifurcation's
    /// uncertainty (± half a step) and errs towards covering the whole infrarenal aorta, which
    /// aneurysms lengthen; a few suprarenal sections cost a few seconds, a missed neck aneurysm
    /// a patient.
    pub infrarenal_length_mm: f64,
    /// This many undetected sections in a row end a direction ("detection lost").
    pub lost_sections: usize,
    /// A caudal section narrower than this fraction of the narrowest aortic section so far ...
    pub bifurcation_ratio: f64,
    /// ... whose centre lies at least this far to the side of the previous section's, mm, is an
    /// iliac branch: the bifurcation lies above it. Both are needed: the aorta below an
    /// aneurysm narrows too, but in place; tortuosity moves it sideways without narrowing.
    pub bifurcation_shift_mm: f64,
    /// After both ends, the widest section is bracketed this many times: stations half a step
    /// to either side of it, then a quarter step around the widest of those, and so on. A
    /// localised sac is short (σ 6–12 mm in the cohort): sampled only every 10 mm, a σ = 6 mm
    /// sac whose peak falls between two stations reads up to 29 % of its bulge low; two
    /// bracketings leave the peak at most 1.25 mm from a station (< 2 % of the bulge). 0: off.
    pub refine_levels: usize,
}

impl Default for SweepSettings {
    fn default() -> Self {
        Self {
            enabled: false,
            length_mm: 120.0,
            step_mm: 10.0,
            infrarenal_length_mm: 110.0,
            lost_sections: 2,
            bifurcation_ratio: 0.7,
            bifurcation_shift_mm: 5.0,
            refine_levels: 2,
        }
    }
}

/// How the diameter at the measuring pose is measured: only frames consistent with the
/// window's median count, and at least `min_frames` of them, spread over the window (≥ one
/// pulse cycle: `ExamSettings::measure_s`); with fewer, the window is extended (up to
/// `max_window_s`) and then the exam says "measurement not consistent" instead of a number.
///
/// Each detected frame is compared with the medians of the window's detected, confident frames
/// (the window's median rather than a running one, so that an outlier among the first frames
/// cannot become the reference); the first rule it breaks is the reason it is counted under.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MeasureSettings {
    /// K: the fewest consistent frames a reported diameter comes from.
    pub min_frames: usize,
    /// The measuring window is extended by `measure_s` at a time up to this long, s.
    pub max_window_s: f64,
    /// Frames whose perception confidence (mean aorta probability of the component) is lower
    /// are rejected, [0, 1].
    pub min_confidence: f64,
    /// Frames whose obliquity-corrected diameter differs from the median by more than this
    /// fraction of it are rejected ("size jump"). 0.15: the aorta's diameter changes by ≈ 5–15 %
    /// between diastole and systole (less with age and in aneurysms), so a pulse cycle stays
    /// inside it.
    pub max_size_jump: f64,
    /// Frames whose axis ratio (ellipse minor / major) differs from the median ratio by more
    /// than this are rejected ("shape jump": a wrong or merged component).
    pub max_axis_ratio_jump: f64,
    /// Frames whose centre lies further than this from the median centre are rejected, mm
    /// ("position jump": another vessel; breathing moves the aorta by a few mm only).
    pub max_position_jump_mm: f64,
    /// A measurement whose aorta centre lies further than this from the image centre is not
    /// reported, mm: level 2 centres the aorta (thesis Table 4, requirement < 25 mm), so a
    /// structure this far off is not the one it centred (a fluid-filled bowel loop beside it).
    /// The exam goes back to level 1, as when detection is lost.
    pub max_centre_offset_mm: f64,
    /// A measured diameter below this is not an adult abdominal aorta and is not reported, mm
    /// (the narrowest normal infrarenal aortas are ≈ 12–14 mm; the superior mesenteric artery
    /// in front of it is 6–8 mm): back to level 1.
    pub min_diameter_mm: f64,
}

impl Default for MeasureSettings {
    fn default() -> Self {
        Self {
            min_frames: 8,
            max_window_s: 3.6,
            min_confidence: 0.6,
            max_size_jump: 0.15,
            max_axis_ratio_jump: 0.15,
            max_position_jump_mm: 8.0,
            max_centre_offset_mm: 25.0,
            min_diameter_mm: 10.0,
        }
    }
}

/// Everything the exam is configured with.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExamSettings {
    /// Level 1.
    pub grid: GridSettings,
    /// The cost.
    pub cost: CostWeights,
    /// Level 2.
    pub refine: RefineSettings,
    /// Observations.
    pub observe: ObservationSettings,
    /// Frames are averaged over this long at the final pose (one pulse cycle or more), s.
    pub measure_s: f64,
    /// Which of the measuring frames count ([`MeasureSettings`]).
    pub measure: MeasureSettings,
    /// The sweep.
    pub sweep: SweepSettings,
    /// Force cap requested with every impedance target, N (the robot applies the lower of this
    /// and its own cap; both stay under ISO/TS 15066's 110 N for the abdomen).
    pub force_cap_n: f64,
    /// The exam ends as not found after this long, s.
    pub max_exam_s: f64,
    /// How often detection may be lost during refinement before the exam ends as not found.
    pub max_restarts: usize,
    /// The probe is in contact once the contact force reaches this, N. An exam started with the
    /// probe above the skin first lowers it along the beam until it is.
    pub min_contact_n: f64,
    /// How far the approach may go along the beam, mm.
    pub approach_depth_mm: f64,
    /// How fast the approach lowers the equilibrium, mm/s (slow, so the first contact's
    /// transient force stays small).
    pub approach_speed_mm_s: f64,
    /// Force cap while approaching, N.
    pub approach_force_cap_n: f64,
    /// The approach gives up after this long, s.
    pub approach_timeout_s: f64,
}

impl Default for ExamSettings {
    fn default() -> Self {
        Self {
            grid: GridSettings::default(),
            cost: CostWeights::default(),
            refine: RefineSettings::default(),
            observe: ObservationSettings::default(),
            measure_s: 1.2,
            measure: MeasureSettings::default(),
            sweep: SweepSettings::default(),
            force_cap_n: 20.0,
            max_exam_s: 240.0,
            max_restarts: 3,
            min_contact_n: 1.0,
            approach_depth_mm: 80.0,
            approach_speed_mm_s: 15.0,
            approach_force_cap_n: 4.0,
            approach_timeout_s: 10.0,
        }
    }
}

fn positive(field: &str, v: f64) -> Result<(), PlannerError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(PlannerError::Settings(format!("{field} must be a positive number, got {v}")))
    }
}

fn at_least(field: &str, v: f64, min: f64) -> Result<(), PlannerError> {
    if v.is_finite() && v >= min {
        Ok(())
    } else {
        Err(PlannerError::Settings(format!("{field} must be a number ≥ {min}, got {v}")))
    }
}

fn fraction(field: &str, v: f64) -> Result<(), PlannerError> {
    if (0.0..=1.0).contains(&v) {
        Ok(())
    } else {
        Err(PlannerError::Settings(format!("{field} must be within [0, 1], got {v}")))
    }
}

fn count(field: &str, v: usize, max: usize) -> Result<(), PlannerError> {
    if (1..=max).contains(&v) {
        Ok(())
    } else {
        Err(PlannerError::Settings(format!("{field} must be within [1, {max}], got {v}")))
    }
}

impl ExamSettings {
    /// Checks every setting; errors name it.
    pub fn validate(&self) -> Result<(), PlannerError> {
        let g = &self.grid;
        at_least("grid.length_mm", g.length_mm, 0.0)?;
        at_least("grid.width_mm", g.width_mm, 0.0)?;
        count("grid.points_length", g.points_length, 50)?;
        count("grid.points_width", g.points_width, 50)?;
        count("grid.layers", g.layers, 10)?;
        at_least("grid.first_layer_depth_mm", g.first_layer_depth_mm, 0.0)?;
        at_least("grid.layer_step_mm", g.layer_step_mm, 0.0)?;
        if g.first_layer_depth_mm + (g.layers - 1) as f64 * g.layer_step_mm > 100.0 {
            return Err(PlannerError::Settings(
                "grid: the deepest layer lies more than 100 mm below the start pose".into(),
            ));
        }
        at_least("cost.w1", self.cost.w1, 0.0)?;
        at_least("cost.w2", self.cost.w2, 0.0)?;
        if self.cost.w1 + self.cost.w2 <= 0.0 {
            return Err(PlannerError::Settings("cost: w1 and w2 are both zero".into()));
        }
        let r = &self.refine;
        positive("refine.probe_translation_mm", r.probe_translation_mm)?;
        positive("refine.probe_rotation_deg", r.probe_rotation_deg)?;
        if !r.axes.iter().any(|a| *a) {
            return Err(PlannerError::Settings("refine.axes: at least one axis must be enabled".into()));
        }
        positive("refine.k_a", r.k_a)?;
        positive("refine.max_step_mm", r.max_step_mm)?;
        positive("refine.max_step_deg", r.max_step_deg)?;
        positive("refine.epsilon", r.epsilon)?;
        count("refine.max_iterations", r.max_iterations, 1000)?;
        count("refine.stall_iterations", r.stall_iterations, 1000)?;
        positive("refine.max_tilt_deg", r.max_tilt_deg)?;
        if r.max_tilt_deg > 45.0 {
            return Err(PlannerError::Settings(format!("refine.max_tilt_deg must be ≤ 45, got {}", r.max_tilt_deg)));
        }
        let o = &self.observe;
        at_least("observe.min_settle_s", o.min_settle_s, 0.0)?;
        positive("observe.settle_speed_mm_s", o.settle_speed_mm_s)?;
        positive("observe.settle_angular_speed_deg_s", o.settle_angular_speed_deg_s)?;
        positive("observe.settle_timeout_s", o.settle_timeout_s)?;
        count("observe.frames", o.frames, 100)?;
        if !(o.detect_fraction.is_finite() && o.detect_fraction > 0.0 && o.detect_fraction <= 1.0) {
            return Err(PlannerError::Settings(format!(
                "observe.detect_fraction must be within (0, 1], got {}",
                o.detect_fraction
            )));
        }
        positive("measure_s", self.measure_s)?;
        let m = &self.measure;
        count("measure.min_frames", m.min_frames, 1000)?;
        if !(m.max_window_s.is_finite() && m.max_window_s >= self.measure_s && m.max_window_s <= 60.0) {
            return Err(PlannerError::Settings(format!(
                "measure.max_window_s must be within [measure_s ({}), 60] s, got {}",
                self.measure_s, m.max_window_s
            )));
        }
        fraction("measure.min_confidence", m.min_confidence)?;
        positive("measure.max_size_jump", m.max_size_jump)?;
        positive("measure.max_axis_ratio_jump", m.max_axis_ratio_jump)?;
        positive("measure.max_position_jump_mm", m.max_position_jump_mm)?;
        positive("measure.max_centre_offset_mm", m.max_centre_offset_mm)?;
        positive("measure.min_diameter_mm", m.min_diameter_mm)?;
        if self.sweep.enabled {
            let s = &self.sweep;
            positive("sweep.length_mm", s.length_mm)?;
            positive("sweep.step_mm", s.step_mm)?;
            if s.length_mm > 300.0 {
                return Err(PlannerError::Settings(format!("sweep.length_mm must be ≤ 300, got {}", s.length_mm)));
            }
            if s.length_mm / s.step_mm > 100.0 {
                return Err(PlannerError::Settings("sweep: more than 100 sections each way".into()));
            }
            positive("sweep.infrarenal_length_mm", s.infrarenal_length_mm)?;
            count("sweep.lost_sections", s.lost_sections, 100)?;
            fraction("sweep.bifurcation_ratio", s.bifurcation_ratio)?;
            at_least("sweep.bifurcation_shift_mm", s.bifurcation_shift_mm, 0.0)?;
            if s.refine_levels > 5 {
                return Err(PlannerError::Settings(format!(
                    "sweep.refine_levels must be within [0, 5], got {}",
                    s.refine_levels
                )));
            }
        }
        if !(self.force_cap_n.is_finite() && self.force_cap_n > 0.0 && self.force_cap_n <= MAX_FORCE_CAP_N) {
            return Err(PlannerError::Settings(format!(
                "force_cap_n must be within (0, {MAX_FORCE_CAP_N}] N (ISO/TS 15066 abdomen), got {}",
                self.force_cap_n
            )));
        }
        positive("max_exam_s", self.max_exam_s)?;
        positive("min_contact_n", self.min_contact_n)?;
        positive("approach_depth_mm", self.approach_depth_mm)?;
        positive("approach_speed_mm_s", self.approach_speed_mm_s)?;
        if self.approach_speed_mm_s > 50.0 {
            return Err(PlannerError::Settings(format!(
                "approach_speed_mm_s must be ≤ 50 (the robot's approach speed cap), got {}",
                self.approach_speed_mm_s
            )));
        }
        if !(self.approach_force_cap_n.is_finite()
            && self.approach_force_cap_n > self.min_contact_n
            && self.approach_force_cap_n <= self.force_cap_n)
        {
            return Err(PlannerError::Settings(format!(
                "approach_force_cap_n must lie between min_contact_n ({}) and force_cap_n ({}), got {}",
                self.min_contact_n, self.force_cap_n, self.approach_force_cap_n
            )));
        }
        positive("approach_timeout_s", self.approach_timeout_s)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_errors_name_the_setting() {
        ExamSettings::default().validate().unwrap();
        type Edit = Box<dyn Fn(&mut ExamSettings)>;
        let cases: Vec<(Edit, &str)> = vec![
            (Box::new(|s| s.grid.layers = 0), "grid.layers"),
            (Box::new(|s| s.grid.width_mm = f64::NAN), "grid.width_mm"),
            (Box::new(|s| s.refine.k_a = -1.0), "refine.k_a"),
            (Box::new(|s| s.refine.axes = [false; 6]), "refine.axes"),
            (Box::new(|s| s.observe.detect_fraction = 1.5), "observe.detect_fraction"),
            (Box::new(|s| s.force_cap_n = 200.0), "force_cap_n"),
            (Box::new(|s| s.grid.layer_step_mm = 60.0), "deepest layer"),
            (Box::new(|s| s.measure.min_frames = 0), "measure.min_frames"),
            (Box::new(|s| s.measure.max_window_s = 0.5), "measure.max_window_s"),
            (Box::new(|s| s.measure.min_confidence = 1.2), "measure.min_confidence"),
            (Box::new(|s| s.measure.max_centre_offset_mm = f64::NAN), "measure.max_centre_offset_mm"),
            (Box::new(|s| s.measure.min_diameter_mm = -10.0), "measure.min_diameter_mm"),
            (
                Box::new(|s| {
                    s.sweep.enabled = true;
                    s.sweep.bifurcation_ratio = -0.1;
                }),
                "sweep.bifurcation_ratio",
            ),
            (
                Box::new(|s| {
                    s.sweep.enabled = true;
                    s.sweep.infrarenal_length_mm = 0.0;
                }),
                "sweep.infrarenal_length_mm",
            ),
        ];
        for (edit, field) in cases {
            let mut s = ExamSettings::default();
            edit(&mut s);
            let e = s.validate().unwrap_err().to_string();
            assert!(e.contains(field), "{e} should name {field}");
        }
        let toml_text = "[grid]\nlayers = 2\n[refine]\nk_a = 0.2\n";
        let s: ExamSettings = toml::from_str(toml_text).unwrap();
        assert_eq!((s.grid.layers, s.refine.k_a, s.grid.points_width), (2, 0.2, 5));
        assert!(toml::from_str::<ExamSettings>("[grid]\nlayer = 2\n").is_err(), "unknown keys are refused");
    }
}
