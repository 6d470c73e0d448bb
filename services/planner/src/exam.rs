//! The screening exam as a pure state machine (thesis Algorithm 1): robot samples and aorta
//! measurements go in with their time stamps, impedance targets and exam events come out. The
//! same code runs in the `aorta planner` service and in `aorta simulate-exam`.
//!
//! Every target is an *observation*: move the impedance equilibrium, wait for the probe to
//! settle, take a few frames, keep the medians. Level 1 (`GridBasedSearching`) observes the grid
//! points of one layer after the other until the aorta is detected; level 2 (`GradientRoutine`
//! and `ArtificialPotentialMotion`) observes one probing move per enabled axis, estimates ∇c by
//! forward differences and steps `x_{k+1} = x_k − f_a`, `f_a = k_a·c·∇c` (eq. 3–4; the minus sign
//! makes c decrease), each component bounded; it stops when |Δc| < ε. Then the frames of one pulse
//! cycle at the final pose are averaged into the diameters, and the optional sweep follows.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::Serialize;

use crate::PlannerError;
use crate::classify::Classification;
use crate::settings::{ExamSettings, MeasureSettings};

/// A pose relative to the exam's start pose, in the start pose's probe frame:
/// `[x, y, z]` mm (x lateral, y elevation, z along the beam, into the body) and rotations about
/// those axes in degrees (applied as one rotation vector).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct PoseOffset(pub [f64; 6]);

impl PoseOffset {
    /// The base-frame pose of this offset from `start`.
    pub fn apply(&self, start: &Isometry3<f64>) -> Isometry3<f64> {
        let o = &self.0;
        let t = Translation3::new(o[0] / 1000.0, o[1] / 1000.0, o[2] / 1000.0);
        let r = UnitQuaternion::from_scaled_axis(Vector3::new(o[3], o[4], o[5]).map(f64::to_radians));
        start * Isometry3::from_parts(t, r)
    }
}

/// What the robot reports, as the planner needs it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RobotSample {
    /// Sample time, s.
    pub t_s: f64,
    /// TCP pose, base frame.
    pub pose: Isometry3<f64>,
    /// TCP speed, m/s.
    pub speed_m_s: f64,
    /// TCP angular speed, rad/s.
    pub angular_speed_rad_s: f64,
    /// Magnitude of the contact force, N.
    pub contact_force_n: f64,
}

/// One frame's aorta measurement (perception), as the planner needs it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct AortaSample {
    /// Stamp of the frame it was measured on, s.
    pub t_s: f64,
    /// An aorta was detected.
    pub detected: bool,
    /// Aorta centre minus image centre `(x right, y down)`, mm.
    pub offset_mm: [f64; 2],
    /// Minimum-enclosing-circle diameter (the thesis' measurement), mm.
    pub mec_diameter_mm: f64,
    /// Ellipse minor axis (obliquity-corrected diameter), mm.
    pub minor_diameter_mm: f64,
    /// Ellipse major axis, mm (with the minor axis, the section's shape).
    pub major_diameter_mm: f64,
    /// Perception's confidence: mean aorta probability over the component, [0, 1].
    pub confidence: f64,
}

/// The exam's state, as published in `planner/status`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Phase {
    /// Level 1.
    Searching,
    /// Level 2.
    Refining,
    /// Averaging at the final pose.
    Measuring,
    /// The cranio-caudal sweep (the re-measurement of its widest section included).
    Sweeping,
    /// Waiting for perception or the robot to come back.
    Paused,
    /// Measured; the probe retracts.
    Done,
    /// Aborted by a user or a fault; the probe retracts.
    Aborted,
    /// Ended without a measurement (not found, limits); the probe retracts.
    NotFound,
}

impl Phase {
    /// Whether the exam has ended.
    pub fn finished(self) -> bool {
        matches!(self, Phase::Done | Phase::Aborted | Phase::NotFound)
    }
}

/// One state transition, for the record.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Transition {
    /// Time, s.
    pub t_s: f64,
    /// The new phase.
    pub phase: Phase,
    /// Algorithm 1 level (1 grid, 2 refinement; 0 otherwise).
    pub level: u32,
    /// Grid layer (force level), from 0.
    pub layer: u32,
    /// Why.
    pub message: String,
}

/// The impedance target the robot should follow now.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Target {
    /// Equilibrium pose, base frame.
    pub pose: Isometry3<f64>,
    /// Force cap, N.
    pub force_cap_n: f64,
    /// Increments with every new target.
    pub seq: u64,
}

/// One section of the sweep.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct SweepSample {
    /// Offset along the probe's elevation axis (towards the feet) from the measured section, mm.
    pub offset_mm: f64,
    /// The pose the section was measured at.
    pub pose: PoseOffset,
    /// Detected at this section.
    pub detected: bool,
    /// Obliquity-corrected diameter (median of the frames), mm; 0 when not detected.
    pub minor_diameter_mm: f64,
    /// Minimum-enclosing-circle diameter, mm; 0 when not detected.
    pub mec_diameter_mm: f64,
}

/// How one end of the sweep was determined.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum SweepEndStatus {
    /// The anatomical end was seen (caudally: the bifurcation, a section that narrowed and moved
    /// sideways into one iliac artery).
    Found,
    /// Not found: the sweep stopped at its limit (its reach, or the infrarenal length above the
    /// caudal end: perception cannot see the renal arteries) with the aorta still in view.
    LimitReached,
    /// Not found: the aorta was lost (`lost_sections` undetected sections in a row).
    DetectionLost,
}

/// One end of the sweep.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SweepEnd {
    /// How it was determined.
    pub status: SweepEndStatus,
    /// Where it lies, mm from the measured section along the probe's elevation axis (+ towards
    /// the feet): the last aortic section of that direction, or, for a found bifurcation, halfway
    /// between it and the first iliac section (±½ step).
    pub offset_mm: f64,
    /// Why, in words (which rule, which sections).
    pub reason: String,
}

/// Why measuring frames were left out of the diameter, counted by reason (the first rule a
/// frame breaks, in this order).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct FrameRejections {
    /// Perception detected no aorta.
    pub not_detected: usize,
    /// Confidence below `measure.min_confidence`.
    pub low_confidence: usize,
    /// Diameter off the window's median by more than `measure.max_size_jump`.
    pub size_jump: usize,
    /// Axis ratio off the median by more than `measure.max_axis_ratio_jump`.
    pub shape_jump: usize,
    /// Centre off the median centre by more than `measure.max_position_jump_mm`.
    pub position_jump: usize,
}

impl FrameRejections {
    /// All rejected frames.
    pub fn total(&self) -> usize {
        self.not_detected + self.low_confidence + self.size_jump + self.shape_jump + self.position_jump
    }
}

/// How the reported diameter was measured ([`MeasureSettings`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct MeasurementQuality {
    /// Frames the diameter is the mean of (consistent with the window's median).
    pub frames_used: usize,
    /// Frames left out, by reason.
    pub rejected: FrameRejections,
    /// Interquartile range (Q3 − Q1, linear interpolation) of the used frames' obliquity-corrected
    /// diameters, mm: mostly the pulsation over the cycle.
    pub minor_diameter_iqr_mm: f64,
    /// How long the window ran, first frame to last, s (extended when too few frames were
    /// consistent).
    pub window_s: f64,
    /// At least `measure.min_frames` frames were consistent: the diameter is reported.
    pub consistent: bool,
}

/// How an exam ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Outcome {
    /// Diameters measured.
    Measured,
    /// The aorta was not found (or refinement did not converge) within the limits.
    NotFound,
    /// The aorta was found, but fewer than `measure.min_frames` consistent frames arrived in the
    /// longest measuring window: no diameter is reported ("measurement not consistent").
    NotConsistent,
    /// Aborted.
    Aborted,
}

/// The result of a finished exam.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ExamResult {
    /// How it ended.
    pub outcome: Outcome,
    /// Why it ended without a measurement.
    pub failure: Option<String>,
    /// Minimum-enclosing-circle diameter averaged over the consistent measuring frames, mm.
    pub mec_diameter_mm: Option<f64>,
    /// Obliquity-corrected diameter (ellipse minor axis) averaged likewise, mm.
    pub minor_diameter_mm: Option<f64>,
    /// How the diameter was measured: frames used and rejected, spread, window (also when it was
    /// not consistent).
    pub measurement_quality: Option<MeasurementQuality>,
    /// Class of the largest obliquity-corrected diameter measured (the sweep's maximum when it ran).
    pub classification: Option<Classification>,
    /// The measuring pose relative to the start.
    pub measurement_offset: Option<PoseOffset>,
    /// The measuring pose, base frame.
    #[serde(skip)]
    pub measurement_pose: Option<Isometry3<f64>>,
    /// Distance of the aorta centre from the image centre at the measuring pose, mm.
    pub final_offset_mm: Option<f64>,
    /// Grid points observed.
    pub level1_iterations: usize,
    /// APF steps taken.
    pub level2_iterations: usize,
    /// Grid layers explored.
    pub layers_used: usize,
    /// Times detection was lost during refinement or a measurement was implausible (level 1
    /// restarted).
    pub restarts: usize,
    /// Measurements not reported: too far from the image centre or too narrow for an aorta
    /// (`measure.max_centre_offset_mm`, `measure.min_diameter_mm`).
    pub measurements_rejected: usize,
    /// The cost before refinement and after each APF step (thesis Fig. 26).
    pub costs: Vec<f64>,
    /// The sweep's sections.
    pub sweep: Vec<SweepSample>,
    /// The sweep's caudal end (the bifurcation, or why it was not found).
    pub sweep_caudal_end: Option<SweepEnd>,
    /// The sweep's cranial end (the renal arteries are not visible: always a limit or a loss).
    pub sweep_cranial_end: Option<SweepEnd>,
    /// Largest obliquity-corrected diameter of the sweep, mm: its widest station measured again
    /// over a pulse cycle (the measured section's diameter when that was the widest).
    pub max_diameter_mm: Option<f64>,
    /// How the sweep's maximum was measured: frames used and rejected, spread, window; not
    /// consistent when it is the station's sweep median.
    pub max_diameter_quality: Option<MeasurementQuality>,
    /// Where it was, along the elevation axis from the measured section (+ towards the feet), mm.
    pub max_diameter_offset_mm: Option<f64>,
    /// Where it was, cranial of the bifurcation, mm (only when the bifurcation was found).
    pub max_diameter_above_bifurcation_mm: Option<f64>,
    /// Start, s.
    pub started_s: f64,
    /// End, s.
    pub finished_s: f64,
    /// Largest contact force seen, N.
    pub max_force_n: f64,
    /// Every state transition.
    pub transitions: Vec<Transition>,
    /// Every observation, in order.
    pub observations: Vec<ObservationRecord>,
}

/// One observation as recorded: where, what for, what was seen.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ObservationRecord {
    /// When it completed, s.
    pub t_s: f64,
    /// What it was for: `grid`, `probe-<axis>`, `step`, `measure`, `sweep`, `sweep-recentred`,
    /// `measure-widest`.
    pub purpose: &'static str,
    /// The pose relative to the start.
    pub at: PoseOffset,
    /// Detected in enough frames.
    pub detected: bool,
    /// Median offset of the aorta centre from the image centre, mm.
    pub offset_mm: [f64; 2],
    /// Median (measuring: mean of the consistent frames) obliquity-corrected diameter, mm.
    pub minor_diameter_mm: f64,
    /// The cost c, mm (0 when not detected).
    pub cost: f64,
}

/// The medians of one observation's frames (measuring: the consistent frames' means).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Observation {
    detected: bool,
    offset_mm: [f64; 2],
    mec_mm: f64,
    minor_mm: f64,
    cost: f64,
    /// Measuring only.
    quality: Option<MeasurementQuality>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Purpose {
    Grid,
    Probe(usize),
    Step,
    Measure,
    SweepStation,
    SweepRecentred,
    /// The sweep's widest station, measured over a pulse cycle as the measured section was.
    MeasureWidest,
}

#[derive(Clone, Debug, PartialEq)]
struct Pending {
    at: PoseOffset,
    purpose: Purpose,
    since_s: f64,
    collecting_since: Option<f64>,
    frames: Vec<AortaSample>,
    /// Measuring: how often the window has been extended for want of consistent frames.
    extensions: u32,
}

/// Which way the sweep goes now.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Direction {
    /// Towards the feet (+ offsets), looking for the bifurcation.
    Caudal,
    /// Towards the head (− offsets), up to the infrarenal length above the caudal end.
    Cranial,
}

/// Where the sweep stands.
#[derive(Clone, Debug, PartialEq)]
struct SweepState {
    direction: Direction,
    /// The measured section: offsets run along its elevation axis from here.
    centre: PoseOffset,
    /// Offset of the section observed now, mm (+ towards the feet).
    offset_mm: f64,
    /// The farthest offset this direction may reach, mm (signed as the offsets).
    limit_mm: f64,
    /// Why the limit is where it is, for the end's reason.
    limit_reason: String,
    /// Undetected sections in a row.
    lost: usize,
    /// The last section of this direction that showed the aorta (the measured one at first), mm.
    last_aortic_mm: f64,
    /// The narrowest aortic diameter so far (the measured section's at first), mm.
    narrowest_mm: f64,
    /// Set once both ends are known: the stations bracketing the widest section.
    bracket: Option<Bracket>,
    /// A section that looked like an iliac branch, waiting for the next caudal one to confirm
    /// the bifurcation above it (gas can hide the aorta at one section and leave a small
    /// vessel to the side).
    bifurcation: Option<SweepEnd>,
}

/// Stations either side of the widest section so far (`SweepSettings::refine_levels`).
#[derive(Clone, Debug, PartialEq)]
struct Bracket {
    /// Offsets still to observe at this level, mm.
    queue: Vec<f64>,
    /// Distance of this level's stations from the widest section, mm.
    half_mm: f64,
    /// Levels after this one.
    levels_left: usize,
    /// The widest section's pose: the stations start laterally where it was measured.
    anchor: PoseOffset,
}

/// Level 2's probing around `base`: the gradient components so far and the axis probed now.
struct Probing {
    base: PoseOffset,
    base_obs: Observation,
    probes: Vec<(usize, f64)>,
    axis: usize,
    layer: usize,
}

#[derive(Clone, Debug, PartialEq)]
enum Stage {
    Approach { since_s: f64 },
    Search { layer: usize, points: Vec<PoseOffset>, next: usize },
    Refine { base: PoseOffset, base_obs: Observation, probes: Vec<(usize, f64)>, axis: usize, layer: usize },
    Measure { at: PoseOffset, layer: usize },
    Sweep(SweepState),
    MeasureWidest { station: SweepSample },
    Finished,
}

/// The exam state machine. Allocation happens on transitions, not per sample.
pub struct Exam {
    settings: ExamSettings,
    start: Isometry3<f64>,
    started_s: f64,
    stage: Stage,
    pending: Option<Pending>,
    phase: Phase,
    paused_from: Option<Phase>,
    target: Target,
    result: ExamResult,
    events: Vec<Transition>,
    last_cost: f64,
    iteration: usize,
    max_layer: usize,
    /// The lowest-cost pose of this refinement, its cost and the iteration it was seen at.
    best: Option<(PoseOffset, f64, usize)>,
    /// Whether the planner sets the imaging depth (see [`Exam::set_depth_controlled`]).
    depth_controlled: bool,
}

/// Retract this far out of the body (along the beam, from where the probe touched the skin)
/// when the exam ends, mm; an exam that never touched the skin returns to where it began.
pub const RETRACT_MM: f64 = 30.0;

/// The median of one quantity over frames.
fn median_of(frames: &[AortaSample], f: impl Fn(&AortaSample) -> f64) -> f64 {
    median(&mut frames.iter().map(f).collect::<Vec<_>>())
}

/// The median offset from the image centre over frames (per axis), mm.
fn median_offset(frames: &[AortaSample]) -> [f64; 2] {
    [median_of(frames, |s| s.offset_mm[0]), median_of(frames, |s| s.offset_mm[1])]
}

fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    if n == 0 {
        0.0
    } else if n % 2 == 1 {
        values[n / 2]
    } else {
        0.5 * (values[n / 2 - 1] + values[n / 2])
    }
}

/// Evenly spaced values over `[-extent/2, extent/2]` (one point: 0).
fn spread(extent: f64, n: usize) -> impl Iterator<Item = f64> {
    (0..n).map(move |i| if n == 1 { 0.0 } else { -extent / 2.0 + extent * i as f64 / (n - 1) as f64 })
}

/// Q3 − Q1 of `values` (linear interpolation between order statistics); 0 for fewer than two.
fn interquartile_range(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    if n < 2 {
        return 0.0;
    }
    let quantile = |q: f64| {
        let h = q * (n - 1) as f64;
        let (lo, hi) = (h.floor() as usize, h.ceil() as usize);
        values[lo] + (h - lo as f64) * (values[hi] - values[lo])
    };
    quantile(0.75) - quantile(0.25)
}

/// Whether at least `fraction` of `frames` (and at least one) detect the aorta.
fn detected_enough(frames: &[AortaSample], fraction: f64) -> bool {
    let detected = frames.iter().filter(|f| f.detected).count();
    detected >= ((fraction * frames.len() as f64).ceil() as usize).max(1)
}

/// Section shape: ellipse minor / major axis (1 for a circle, or when no major axis was fitted).
fn axis_ratio(f: &AortaSample) -> f64 {
    if f.major_diameter_mm > 0.0 { (f.minor_diameter_mm / f.major_diameter_mm).min(1.0) } else { 1.0 }
}

/// The measuring frames consistent with the window's medians ([`MeasureSettings`]) and the
/// others counted by the first rule they break: not detected, low confidence, then a jump in
/// size (|d − median d| > `max_size_jump`·median d), shape (|ratio − median ratio| >
/// `max_axis_ratio_jump`) or position (centre further than `max_position_jump_mm` from the median
/// centre). The medians are those of the detected, confident frames.
fn consistent_frames(frames: &[AortaSample], s: &MeasureSettings) -> (Vec<AortaSample>, FrameRejections) {
    let mut rejected = FrameRejections::default();
    let candidates: Vec<AortaSample> = frames
        .iter()
        .filter(|f| {
            if !f.detected {
                rejected.not_detected += 1;
            } else if f.confidence < s.min_confidence {
                rejected.low_confidence += 1;
            }
            f.detected && f.confidence >= s.min_confidence
        })
        .copied()
        .collect();
    let med = |f: &dyn Fn(&AortaSample) -> f64| median(&mut candidates.iter().map(f).collect::<Vec<_>>());
    let (size, ratio) = (med(&|f| f.minor_diameter_mm), med(&|f| axis_ratio(f)));
    let centre = [med(&|f| f.offset_mm[0]), med(&|f| f.offset_mm[1])];
    let used = candidates
        .into_iter()
        .filter(|f| {
            if (f.minor_diameter_mm - size).abs() > s.max_size_jump * size {
                rejected.size_jump += 1;
            } else if (axis_ratio(f) - ratio).abs() > s.max_axis_ratio_jump {
                rejected.shape_jump += 1;
            } else if (f.offset_mm[0] - centre[0]).hypot(f.offset_mm[1] - centre[1]) > s.max_position_jump_mm {
                rejected.position_jump += 1;
            } else {
                return true;
            }
            false
        })
        .collect();
    (used, rejected)
}

impl Exam {
    /// Starts an exam at `start` (the probe placed on the abdomen, transverse, in contact) at
    /// time `t_s`. The first target is the first grid point.
    pub fn new(settings: ExamSettings, start: Isometry3<f64>, t_s: f64) -> Result<Exam, PlannerError> {
        settings.validate()?;
        if !(t_s.is_finite()
            && start.translation.vector.iter().all(|v| v.is_finite())
            && start.rotation.coords.iter().all(|v| v.is_finite()))
        {
            return Err(PlannerError::Input("start pose or time is not finite".into()));
        }
        let force_cap_n = settings.force_cap_n;
        let mut exam = Exam {
            settings,
            start,
            started_s: t_s,
            stage: Stage::Finished,
            pending: None,
            phase: Phase::Searching,
            paused_from: None,
            target: Target { pose: start, force_cap_n, seq: 0 },
            result: ExamResult {
                outcome: Outcome::NotFound,
                failure: None,
                mec_diameter_mm: None,
                minor_diameter_mm: None,
                measurement_quality: None,
                classification: None,
                measurement_offset: None,
                measurement_pose: None,
                final_offset_mm: None,
                level1_iterations: 0,
                level2_iterations: 0,
                layers_used: 0,
                restarts: 0,
                measurements_rejected: 0,
                costs: Vec::new(),
                sweep: Vec::new(),
                sweep_caudal_end: None,
                sweep_cranial_end: None,
                max_diameter_mm: None,
                max_diameter_offset_mm: None,
                max_diameter_quality: None,
                max_diameter_above_bifurcation_mm: None,
                started_s: t_s,
                finished_s: t_s,
                max_force_n: 0.0,
                transitions: Vec::new(),
                observations: Vec::new(),
            },
            events: Vec::new(),
            last_cost: 0.0,
            iteration: 0,
            max_layer: 0,
            best: None,
            depth_controlled: true,
        };
        // Hold where the operator placed the probe (it may already press: breathing lifts the
        // skin); the approach's lower cap applies only once it moves the equilibrium.
        exam.target = Target { pose: start, force_cap_n, seq: 1 };
        exam.stage = Stage::Approach { since_s: t_s };
        exam.transition(t_s, Phase::Searching, "exam started: lowering the probe onto the skin");
        Ok(exam)
    }

    /// Tells the exam whether the planner sets the imaging depth now (the default), so where the
    /// aorta lies above or below the image centre is the planner's doing. When the depth is the
    /// scanner's (imaging control disabled, or a scanner that has not acknowledged), only the
    /// lateral offset — the one level 2 centres — counts against `measure.max_centre_offset_mm`.
    pub fn set_depth_controlled(&mut self, controlled: bool) {
        self.depth_controlled = controlled;
    }

    /// The settings the exam runs with.
    pub fn settings(&self) -> &ExamSettings {
        &self.settings
    }

    /// The start pose (where the probe touched the skin, once it has).
    #[cfg(test)]
    fn start_pose(&self) -> Isometry3<f64> {
        self.start
    }

    /// The current impedance target.
    pub fn target(&self) -> &Target {
        &self.target
    }

    /// The current phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// Whether the exam is measuring its section (the measurement the report and Table 4's
    /// distance come from; not the sweep's re-measurement of its widest station).
    pub fn measuring_section(&self) -> bool {
        matches!(self.stage, Stage::Measure { .. })
    }

    /// Whether the exam is taking a measurement over a pulse cycle: its section's, or the
    /// sweep's widest station's (the imaging depth must stay put for either).
    pub fn measuring(&self) -> bool {
        matches!(self.stage, Stage::Measure { .. } | Stage::MeasureWidest { .. })
    }

    /// Whether the probe is still being lowered onto the skin.
    pub fn approaching(&self) -> bool {
        matches!(self.stage, Stage::Approach { .. })
    }

    /// Algorithm 1 level now (1 grid, 2 refinement, 0 otherwise).
    pub fn level(&self) -> u32 {
        match self.stage {
            Stage::Search { .. } => 1,
            Stage::Refine { .. } => 2,
            _ => 0,
        }
    }

    /// The grid layer now.
    pub fn layer(&self) -> u32 {
        match self.stage {
            Stage::Search { layer, .. } | Stage::Refine { layer, .. } | Stage::Measure { layer, .. } => layer as u32,
            _ => self.max_layer as u32,
        }
    }

    /// Level-2 iterations so far.
    pub fn iteration(&self) -> usize {
        self.iteration
    }

    /// The last observed cost c, mm.
    pub fn cost(&self) -> f64 {
        self.last_cost
    }

    /// Seconds since the start.
    pub fn elapsed_s(&self, t_s: f64) -> f64 {
        (t_s - self.started_s).max(0.0)
    }

    /// Whether frames are wanted now (the probe has settled on an observation's target).
    pub fn wants_frames(&self) -> bool {
        self.paused_from.is_none() && self.pending.as_ref().is_some_and(|p| p.collecting_since.is_some())
    }

    /// The result, once the exam has ended.
    pub fn result(&self) -> Option<&ExamResult> {
        self.phase.finished().then_some(&self.result)
    }

    /// Transitions since the last call.
    pub fn take_events(&mut self) -> Vec<Transition> {
        std::mem::take(&mut self.events)
    }

    fn transition(&mut self, t_s: f64, phase: Phase, message: impl Into<String>) {
        let tr = Transition { t_s, phase, level: self.level(), layer: self.layer(), message: message.into() };
        self.phase = phase;
        self.result.transitions.push(tr.clone());
        self.events.push(tr);
    }

    fn observe(&mut self, at: PoseOffset, purpose: Purpose, t_s: f64) {
        self.target =
            Target { pose: at.apply(&self.start), force_cap_n: self.settings.force_cap_n, seq: self.target.seq + 1 };
        self.pending = Some(Pending {
            at,
            purpose,
            since_s: t_s,
            collecting_since: None,
            frames: Vec::with_capacity(self.settings.observe.frames.max(48)),
            extensions: 0,
        });
    }

    fn layer_depth_mm(&self, layer: usize) -> f64 {
        self.settings.grid.first_layer_depth_mm + layer as f64 * self.settings.grid.layer_step_mm
    }

    fn search(&mut self, layer: usize, centre: PoseOffset, t_s: f64, message: &str) {
        let g = &self.settings.grid;
        let z = self.layer_depth_mm(layer);
        let mut points: Vec<PoseOffset> = spread(g.length_mm, g.points_length)
            .flat_map(|y| spread(g.width_mm, g.points_width).map(move |x| (x, y)))
            .map(|(x, y)| {
                let c = centre.0;
                PoseOffset([c[0] + x, c[1] + y, z, c[3], c[4], c[5]])
            })
            .collect();
        // Nearest first: the probe was placed where the aorta is expected.
        points.sort_by(|a, b| {
            let d = |p: &PoseOffset| (p.0[0] - centre.0[0]).hypot(p.0[1] - centre.0[1]);
            d(a).total_cmp(&d(b)).then(a.0[0].abs().total_cmp(&b.0[0].abs()))
        });
        self.max_layer = self.max_layer.max(layer);
        self.result.layers_used = self.max_layer + 1;
        let first = points[0];
        self.stage = Stage::Search { layer, points, next: 1 };
        self.transition(t_s, Phase::Searching, message);
        self.observe(first, Purpose::Grid, t_s);
    }

    fn cost_of(&self, offset_mm: [f64; 2], d_mm: f64) -> f64 {
        let w = &self.settings.cost;
        w.w1 * offset_mm[0].hypot(offset_mm[1]) + if d_mm > 0.0 { w.w2 / d_mm } else { 0.0 }
    }

    /// A robot sample: tracks the force and decides when the probe has settled.
    pub fn on_robot(&mut self, s: &RobotSample) {
        if !(s.t_s.is_finite()
            && s.speed_m_s.is_finite()
            && s.angular_speed_rad_s.is_finite()
            && s.contact_force_n.is_finite())
        {
            return;
        }
        if !self.phase.finished() {
            self.result.max_force_n = self.result.max_force_n.max(s.contact_force_n);
        }
        if let Stage::Approach { since_s } = self.stage
            && self.paused_from.is_none()
        {
            if s.contact_force_n >= self.settings.min_contact_n {
                // In contact: this pose is where the operator's placement ends and the grid starts.
                self.start = s.pose;
                self.search(0, PoseOffset::default(), s.t_s, "in contact: level 1, layer 0");
            } else if s.t_s - since_s <= self.settings.approach_timeout_s {
                // Lower the equilibrium along the beam at the approach speed, in 0.5 mm steps.
                let a = &self.settings;
                let depth = ((s.t_s - since_s) * a.approach_speed_mm_s).min(a.approach_depth_mm);
                let now = (self.start.inverse() * self.target.pose).translation.vector.z * 1000.0;
                if depth - now >= 0.5 {
                    let pose = PoseOffset([0.0, 0.0, depth, 0.0, 0.0, 0.0]).apply(&self.start);
                    self.target = Target { pose, force_cap_n: a.approach_force_cap_n, seq: self.target.seq + 1 };
                }
            } else {
                let reason = format!(
                    "no skin contact (≥ {} N) within {} mm of the start pose",
                    self.settings.min_contact_n, self.settings.approach_depth_mm
                );
                self.finish_not_found(s.t_s, reason);
            }
            return;
        }
        let o = &self.settings.observe;
        if let Some(p) = self.pending.as_mut().filter(|p| p.collecting_since.is_none()) {
            let waited = s.t_s - p.since_s;
            let still = s.speed_m_s * 1000.0 < o.settle_speed_mm_s
                && s.angular_speed_rad_s.to_degrees() < o.settle_angular_speed_deg_s;
            if waited >= o.min_settle_s && (still || waited >= o.settle_timeout_s) {
                p.collecting_since = Some(s.t_s);
            }
        }
    }

    /// A measured frame. Frames stamped before the probe settled on the current target are ignored.
    pub fn on_frame(&mut self, m: &AortaSample, t_s: f64) {
        if self.paused_from.is_some() {
            return;
        }
        let finite = m.t_s.is_finite()
            && m.offset_mm.iter().all(|v| v.is_finite())
            && m.mec_diameter_mm.is_finite()
            && m.minor_diameter_mm.is_finite()
            && m.major_diameter_mm.is_finite()
            && m.confidence.is_finite();
        if !finite {
            return;
        }
        let (measure_s, max_window_s) = (self.settings.measure_s, self.settings.measure.max_window_s);
        let wanted = match self.pending.as_ref() {
            Some(p) if matches!(p.purpose, Purpose::Measure | Purpose::MeasureWidest) => 0,
            _ => self.settings.observe.frames,
        };
        let Some(p) = self.pending.as_mut() else { return };
        let Some(since) = p.collecting_since else { return };
        if m.t_s < since {
            return;
        }
        p.frames.push(*m);
        let complete = if wanted == 0 {
            let window_s = measure_s * f64::from(p.extensions + 1);
            if m.t_s - since < window_s {
                false
            } else if measure_s * f64::from(p.extensions + 2) <= max_window_s + 1e-9
                && detected_enough(&p.frames, self.settings.observe.detect_fraction)
                && consistent_frames(&p.frames, &self.settings.measure).0.len() < self.settings.measure.min_frames
            {
                // The aorta is in view but too few frames agree: one more window, bounded.
                p.extensions += 1;
                false
            } else {
                true
            }
        } else {
            p.frames.len() >= wanted
        };
        if complete && let Some(p) = self.pending.take() {
            self.observed(p, t_s);
        }
    }

    /// Checks the time limit; call it periodically.
    pub fn poll(&mut self, t_s: f64) {
        if !self.phase.finished() && self.paused_from.is_none() && self.elapsed_s(t_s) > self.settings.max_exam_s {
            self.finish_not_found(t_s, format!("time limit of {:.0} s reached", self.settings.max_exam_s));
        }
    }

    /// Pauses the exam (perception or robot outage): the probe holds the current target.
    pub fn pause(&mut self, t_s: f64, reason: &str) {
        if self.phase.finished() || self.paused_from.is_some() {
            return;
        }
        self.paused_from = Some(self.phase);
        self.transition(t_s, Phase::Paused, format!("paused: {reason}"));
    }

    /// Resumes a paused exam: the interrupted observation starts again from its move.
    pub fn resume(&mut self, t_s: f64) {
        let Some(phase) = self.paused_from.take() else { return };
        // Paused time counts neither against the time limit nor as approach progress: the
        // probe held its target, so the descent goes on from the depth it had reached.
        let paused_s = self.result.transitions.last().map_or(0.0, |last| (t_s - last.t_s).max(0.0));
        self.started_s += paused_s;
        if let Stage::Approach { since_s } = &mut self.stage {
            *since_s += paused_s;
        }
        self.transition(t_s, phase, "resumed");
        if let Some(p) = self.pending.as_mut() {
            p.since_s = t_s;
            p.collecting_since = None;
            p.frames.clear();
        }
    }

    /// Whether the exam is paused.
    pub fn paused(&self) -> bool {
        self.paused_from.is_some()
    }

    /// Aborts: releases the force and retracts.
    pub fn abort(&mut self, t_s: f64, reason: &str) {
        if self.phase.finished() {
            return;
        }
        self.paused_from = None;
        self.result.outcome = Outcome::Aborted;
        self.result.failure = Some(format!("aborted: {reason}"));
        self.finish(t_s, Phase::Aborted, format!("aborted: {reason}"));
    }

    fn finish(&mut self, t_s: f64, phase: Phase, message: String) {
        self.pending = None;
        // Retract above the skin where it was touched; an exam that never touched it goes back
        // to where it began. Retracting above an untouched start would climb RETRACT_MM with
        // every such exam, until the next one starts out of reach of the skin.
        let lift_mm = if self.approaching() { 0.0 } else { RETRACT_MM };
        self.stage = Stage::Finished;
        self.result.finished_s = t_s;
        self.result.level2_iterations = self.iteration;
        let retract = PoseOffset([0.0, 0.0, -lift_mm, 0.0, 0.0, 0.0]);
        self.target =
            Target { pose: retract.apply(&self.start), force_cap_n: self.target.force_cap_n, seq: self.target.seq + 1 };
        self.transition(t_s, phase, message);
    }

    fn finish_not_found(&mut self, t_s: f64, reason: String) {
        self.result.outcome = Outcome::NotFound;
        self.result.failure = Some(reason.clone());
        self.finish(t_s, Phase::NotFound, format!("not found: {reason}"));
    }

    fn aggregate(&self, p: &Pending) -> Observation {
        if !detected_enough(&p.frames, self.settings.observe.detect_fraction) {
            return Observation::default();
        }
        if matches!(p.purpose, Purpose::Measure | Purpose::MeasureWidest) {
            return self.aggregate_measurement(p);
        }
        let detected: Vec<AortaSample> = p.frames.iter().filter(|f| f.detected).copied().collect();
        let offset_mm = median_offset(&detected);
        let mec_mm = median_of(&detected, |s| s.mec_diameter_mm);
        let minor_mm = median_of(&detected, |s| s.minor_diameter_mm);
        self.sighting(offset_mm, mec_mm, minor_mm, None)
    }

    /// An observation that saw the aorta, with its cost.
    fn sighting(
        &self,
        offset_mm: [f64; 2],
        mec_mm: f64,
        minor_mm: f64,
        quality: Option<MeasurementQuality>,
    ) -> Observation {
        Observation { detected: true, offset_mm, mec_mm, minor_mm, cost: self.cost_of(offset_mm, minor_mm), quality }
    }

    /// The measuring window: the means of its consistent frames over the pulse cycle, their
    /// spread, and what was left out; no diameter when fewer than K frames were consistent.
    fn aggregate_measurement(&self, p: &Pending) -> Observation {
        let (used, rejected) = consistent_frames(&p.frames, &self.settings.measure);
        let window_s = match (p.frames.first(), p.frames.last()) {
            (Some(a), Some(b)) => b.t_s - a.t_s,
            _ => 0.0,
        };
        let consistent = used.len() >= self.settings.measure.min_frames;
        let mut minors: Vec<f64> = used.iter().map(|f| f.minor_diameter_mm).collect();
        let quality = MeasurementQuality {
            frames_used: used.len(),
            rejected,
            minor_diameter_iqr_mm: interquartile_range(&mut minors),
            window_s,
            consistent,
        };
        if !consistent || used.is_empty() {
            return Observation { detected: true, quality: Some(quality), ..Observation::default() };
        }
        let n = used.len() as f64;
        let offset_mm = median_offset(&used);
        let mec_mm = used.iter().map(|s| s.mec_diameter_mm).sum::<f64>() / n;
        let minor_mm = used.iter().map(|s| s.minor_diameter_mm).sum::<f64>() / n;
        self.sighting(offset_mm, mec_mm, minor_mm, Some(quality))
    }

    /// Clamps an offset into the region the planner may move in: rotations within the tilt limit,
    /// the equilibrium depth between the start and the deepest layer, translations within the
    /// grid plus one APF step on each side.
    fn bounded(&self, mut x: PoseOffset) -> PoseOffset {
        let g = &self.settings.grid;
        let r = &self.settings.refine;
        let deepest = self.layer_depth_mm(g.layers - 1);
        let (hx, hy) = (g.width_mm / 2.0 + r.max_step_mm, g.length_mm / 2.0 + r.max_step_mm);
        x.0[0] = x.0[0].clamp(-hx, hx);
        x.0[1] = x.0[1].clamp(-hy, hy);
        x.0[2] = x.0[2].clamp(0.0, deepest);
        for a in 3..6 {
            x.0[a] = x.0[a].clamp(-r.max_tilt_deg, r.max_tilt_deg);
        }
        x
    }

    fn probe_step(&self, axis: usize) -> f64 {
        if axis < 3 { self.settings.refine.probe_translation_mm } else { self.settings.refine.probe_rotation_deg }
    }

    /// The next enabled axis at or after `from`.
    fn next_axis(&self, from: usize) -> Option<usize> {
        (from..6).find(|&a| self.settings.refine.axes[a])
    }

    fn start_probe(&mut self, base: PoseOffset, axis: usize, t_s: f64) {
        let mut at = base;
        at.0[axis] += self.probe_step(axis);
        let at = self.bounded(at);
        self.observe(at, Purpose::Probe(axis), t_s);
    }

    fn refine(&mut self, base: PoseOffset, base_obs: Observation, layer: usize, t_s: f64) {
        let Some(axis) = self.next_axis(0) else { return };
        self.stage = Stage::Refine { base, base_obs, probes: Vec::with_capacity(6), axis, layer };
        self.start_probe(base, axis, t_s);
    }

    fn lost(&mut self, base: PoseOffset, layer: usize, t_s: f64) {
        self.result.restarts += 1;
        if self.result.restarts > self.settings.max_restarts {
            let (n, rejected) = (self.settings.max_restarts, self.result.measurements_rejected);
            let of_them =
                if rejected > 0 { format!(" ({rejected} of them implausible measurements)") } else { String::new() };
            self.finish_not_found(t_s, format!("detection lost more than {n} times during refinement{of_them}"));
        } else {
            self.search(
                layer,
                PoseOffset([base.0[0], base.0[1], 0.0, base.0[3], base.0[4], base.0[5]]),
                t_s,
                "detection lost: back to level 1",
            );
        }
    }

    /// One observation completed: recorded, then Algorithm 1 goes on from the stage it belongs to.
    fn observed(&mut self, p: Pending, t_s: f64) {
        let obs = self.aggregate(&p);
        self.record(&p, &obs, t_s);
        let stage = std::mem::replace(&mut self.stage, Stage::Finished);
        match (stage, p.purpose) {
            (Stage::Search { layer, points, next }, Purpose::Grid) => {
                self.grid_observed(layer, points, next, &p, obs, t_s)
            }
            (Stage::Refine { base, base_obs, probes, axis, layer }, Purpose::Probe(probed)) if probed == axis => {
                self.probe_observed(Probing { base, base_obs, probes, axis, layer }, obs, t_s)
            }
            (Stage::Refine { base, base_obs, layer, .. }, Purpose::Step) => {
                self.step_observed(base, base_obs, layer, &p, obs, t_s)
            }
            (Stage::Measure { at, layer }, Purpose::Measure) => self.measure_observed(at, layer, obs, t_s),
            (Stage::Sweep(sweep), Purpose::SweepStation) => self.station_observed(sweep, &p, obs, t_s),
            (Stage::Sweep(sweep), Purpose::SweepRecentred) => self.section_observed(sweep, &p, obs, t_s),
            (Stage::MeasureWidest { station }, Purpose::MeasureWidest) => self.widest_measured(station, obs, t_s),
            (stage, _) => {
                // An observation that no longer belongs to the stage (cannot happen: each stage
                // only issues its own purposes); keep the stage and observe again.
                self.stage = stage;
                self.observe(p.at, p.purpose, t_s);
            }
        }
    }

    /// Keeps the observation for the record; a detection's cost becomes the last cost.
    fn record(&mut self, p: &Pending, obs: &Observation, t_s: f64) {
        const PROBES: [&str; 6] = ["probe-x", "probe-y", "probe-z", "probe-rx", "probe-ry", "probe-rz"];
        let purpose = match p.purpose {
            Purpose::Grid => "grid",
            Purpose::Probe(a) => PROBES[a],
            Purpose::Step => "step",
            Purpose::Measure => "measure",
            Purpose::SweepStation => "sweep",
            Purpose::SweepRecentred => "sweep-recentred",
            Purpose::MeasureWidest => "measure-widest",
        };
        self.result.observations.push(ObservationRecord {
            t_s,
            purpose,
            at: p.at,
            detected: obs.detected,
            offset_mm: obs.offset_mm,
            minor_diameter_mm: obs.minor_mm,
            cost: obs.cost,
        });
        if obs.detected {
            self.last_cost = obs.cost;
        }
    }

    /// Level 1 (`GridBasedSearching`): detected → level 2 from here; else the next grid point,
    /// the next layer (more force), or not found after the last.
    fn grid_observed(
        &mut self,
        layer: usize,
        points: Vec<PoseOffset>,
        next: usize,
        p: &Pending,
        obs: Observation,
        t_s: f64,
    ) {
        self.result.level1_iterations += 1;
        if obs.detected {
            self.result.costs.push(obs.cost);
            self.best = None;
            self.refine(p.at, obs, layer, t_s);
            self.transition(
                t_s,
                Phase::Refining,
                format!("aorta detected at grid point {next} of layer {layer}: level 2"),
            );
        } else if next < points.len() {
            let at = points[next];
            self.stage = Stage::Search { layer, points, next: next + 1 };
            self.observe(at, Purpose::Grid, t_s);
        } else if layer + 1 < self.settings.grid.layers {
            let centre = PoseOffset([0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
            let message = format!("not detected in layer {layer}: layer {} (more force)", layer + 1);
            self.search(layer + 1, centre, t_s, &message);
        } else {
            let g = &self.settings.grid;
            let reason = format!(
                "aorta not detected at any of the {} grid points in {} layers",
                g.points_length * g.points_width,
                g.layers
            );
            self.finish_not_found(t_s, reason);
        }
    }

    /// Level 2, `GradientRoutine`: one forward difference per enabled axis; after the last, the
    /// `ArtificialPotentialMotion` step (eq. 3–4): x_{k+1} = x_k − k_a·c·∇c, each component bounded.
    fn probe_observed(&mut self, probing: Probing, obs: Observation, t_s: f64) {
        let Probing { base, base_obs, mut probes, axis, layer } = probing;
        if !obs.detected {
            self.lost(base, layer, t_s);
            return;
        }
        probes.push((axis, (obs.cost - base_obs.cost) / self.probe_step(axis)));
        if let Some(next) = self.next_axis(axis + 1) {
            self.stage = Stage::Refine { base, base_obs, probes, axis: next, layer };
            self.start_probe(base, next, t_s);
            return;
        }
        let r = &self.settings.refine;
        let mut x = base;
        for (a, g) in &probes {
            let bound = if *a < 3 { r.max_step_mm } else { r.max_step_deg };
            x.0[*a] += (-r.k_a * base_obs.cost * g).clamp(-bound, bound);
        }
        let x = self.bounded(x);
        self.stage = Stage::Refine { base, base_obs, probes, axis, layer };
        self.observe(x, Purpose::Step, t_s);
    }

    /// Level 2 after a step: measure when |Δc| < ε (or no lower cost for `stall_iterations`
    /// steps: at the best pose), give up after `max_iterations`, else refine from here.
    fn step_observed(
        &mut self,
        base: PoseOffset,
        base_obs: Observation,
        layer: usize,
        p: &Pending,
        obs: Observation,
        t_s: f64,
    ) {
        if !obs.detected {
            self.lost(base, layer, t_s);
            return;
        }
        self.iteration += 1;
        self.result.level2_iterations = self.iteration;
        self.result.costs.push(obs.cost);
        let dc = obs.cost - base_obs.cost;
        let best = match self.best {
            Some(b) if b.1 <= obs.cost.min(base_obs.cost) => b,
            _ if obs.cost <= base_obs.cost => (p.at, obs.cost, self.iteration),
            _ => (base, base_obs.cost, self.iteration),
        };
        self.best = Some(best);
        let stalled = self.iteration - best.2 >= self.settings.refine.stall_iterations;
        if dc.abs() < self.settings.refine.epsilon || stalled {
            let at = if stalled {
                best.0
            } else if obs.cost <= base_obs.cost {
                p.at
            } else {
                base
            };
            self.stage = Stage::Measure { at, layer };
            let why = if stalled {
                format!(
                    "no lower cost in {} steps: measuring at the best pose (c = {:.1})",
                    self.settings.refine.stall_iterations, best.1
                )
            } else {
                format!("|Δc| = {:.2} < ε: measuring", dc.abs())
            };
            self.transition(t_s, Phase::Measuring, why);
            self.observe(at, Purpose::Measure, t_s);
        } else if self.iteration >= self.settings.refine.max_iterations {
            let n = self.settings.refine.max_iterations;
            self.finish_not_found(t_s, format!("level 2 did not converge in {n} iterations"));
        } else {
            self.refine(p.at, obs, layer, t_s);
        }
    }

    /// The measurement over one pulse cycle: the result (or "not consistent"), then the sweep or
    /// done.
    fn measure_observed(&mut self, at: PoseOffset, layer: usize, obs: Observation, t_s: f64) {
        if !obs.detected {
            self.lost(at, layer, t_s);
            return;
        }
        let consistent = obs.quality.is_none_or(|q| q.consistent);
        if let Some(reason) = self.implausible(&obs).filter(|_| consistent) {
            self.result.measurements_rejected += 1;
            self.transition(t_s, Phase::Measuring, reason);
            self.lost(at, layer, t_s);
            return;
        }
        self.result.measurement_quality = obs.quality;
        self.result.measurement_offset = Some(at);
        self.result.measurement_pose = Some(at.apply(&self.start));
        if let Some(q) = obs.quality.filter(|q| !q.consistent) {
            let r = &q.rejected;
            let reason = format!(
                "measurement not consistent: {} of the {} frames needed agreed within {:.1} s \
                 (rejected: {} not detected, {} low confidence, {} size jump, {} shape jump, {} position jump)",
                q.frames_used,
                self.settings.measure.min_frames,
                q.window_s,
                r.not_detected,
                r.low_confidence,
                r.size_jump,
                r.shape_jump,
                r.position_jump
            );
            self.result.outcome = Outcome::NotConsistent;
            self.result.failure = Some(reason.clone());
            self.finish(t_s, Phase::NotFound, reason);
            return;
        }
        self.result.mec_diameter_mm = Some(obs.mec_mm);
        self.result.minor_diameter_mm = Some(obs.minor_mm);
        self.result.final_offset_mm = Some(obs.offset_mm[0].hypot(obs.offset_mm[1]));
        self.result.classification = Classification::of(obs.minor_mm);
        if !self.settings.sweep.enabled {
            self.result.outcome = Outcome::Measured;
            self.finish(t_s, Phase::Done, format!("measured {:.1} mm", obs.minor_mm));
            return;
        }
        self.transition(t_s, Phase::Sweeping, format!("measured {:.1} mm: sweeping towards the feet", obs.minor_mm));
        let s = &self.settings.sweep;
        let sweep = SweepState {
            direction: Direction::Caudal,
            centre: at,
            offset_mm: s.step_mm,
            limit_mm: s.length_mm,
            limit_reason: format!("no bifurcation within the sweep's reach (sweep.length_mm = {} mm)", s.length_mm),
            lost: 0,
            last_aortic_mm: 0.0,
            narrowest_mm: obs.minor_mm,
            bracket: None,
            bifurcation: None,
        };
        // The measured section is the sweep's first, at offset 0.
        self.result.sweep.push(SweepSample {
            offset_mm: 0.0,
            pose: at,
            detected: true,
            minor_diameter_mm: obs.minor_mm,
            mec_diameter_mm: obs.mec_mm,
        });
        self.observe_section(sweep, at, t_s);
    }

    /// Why a consistent measurement is not the aorta level 2 centred, if it is not: too far from
    /// the image centre (laterally only, when the depth is the scanner's), or too narrow for an
    /// adult aorta.
    fn implausible(&self, obs: &Observation) -> Option<String> {
        let m = &self.settings.measure;
        let centre_offset_mm =
            if self.depth_controlled { obs.offset_mm[0].hypot(obs.offset_mm[1]) } else { obs.offset_mm[0].abs() };
        if centre_offset_mm > m.max_centre_offset_mm {
            Some(format!(
                "measured {:.1} mm at {centre_offset_mm:.0} mm from the image centre (> measure.max_centre_offset_mm \
                 = {} mm): not the aorta level 2 centred",
                obs.minor_mm, m.max_centre_offset_mm
            ))
        } else if obs.minor_mm < m.min_diameter_mm {
            Some(format!(
                "measured {:.1} mm (< measure.min_diameter_mm = {} mm): not an adult aorta",
                obs.minor_mm, m.min_diameter_mm
            ))
        } else {
            None
        }
    }

    /// Observes the section at `sweep.offset_mm`, laterally where `from` was.
    fn observe_section(&mut self, sweep: SweepState, from: PoseOffset, t_s: f64) {
        let mut x = from;
        x.0[1] = sweep.centre.0[1] + sweep.offset_mm;
        let x = self.bounded_sweep(x);
        self.stage = Stage::Sweep(sweep);
        self.observe(x, Purpose::SweepStation, t_s);
    }

    /// A sweep station: an iliac-looking section (narrow and to the side) ends the caudal
    /// direction (the bifurcation above it) unless the next section shows the aorta again —
    /// as wide as the aorta and where it was; a detected aorta is re-centred laterally before
    /// its section is measured; an undetected section is recorded as such.
    fn station_observed(&mut self, mut sweep: SweepState, p: &Pending, obs: Observation, t_s: f64) {
        let s = &self.settings.sweep;
        let branch = obs.detected
            && sweep.bracket.is_none()
            && sweep.direction == Direction::Caudal
            && obs.minor_mm < s.bifurcation_ratio * sweep.narrowest_mm
            && obs.offset_mm[0].abs() >= s.bifurcation_shift_mm;
        let aortic = obs.detected
            && obs.minor_mm >= s.bifurcation_ratio * sweep.narrowest_mm
            && obs.offset_mm[0].abs() < s.bifurcation_shift_mm;
        if let Some(mut end) = sweep.bifurcation.take() {
            if !aortic {
                let seen = if obs.detected {
                    format!("{:.1} mm wide, {:.1} mm to the side", obs.minor_mm, obs.offset_mm[0].abs())
                } else {
                    "no aorta".to_owned()
                };
                end.reason = format!("{}; confirmed by the section at {:+.0} mm ({seen})", end.reason, sweep.offset_mm);
                self.end_direction(sweep, end, t_s);
                return;
            }
            self.transition(
                t_s,
                Phase::Sweeping,
                format!(
                    "no bifurcation after all: the aorta is back at {:+.0} mm ({:.1} mm)",
                    sweep.offset_mm, obs.minor_mm
                ),
            );
        }
        if !obs.detected {
            self.section_observed(sweep, p, obs, t_s);
            return;
        }
        if branch {
            let s = &self.settings.sweep;
            let end = SweepEnd {
                status: SweepEndStatus::Found,
                offset_mm: 0.5 * (sweep.last_aortic_mm + sweep.offset_mm),
                reason: format!(
                    "bifurcation between {:+.0} and {:+.0} mm: the section at {:+.0} mm is {:.1} mm wide \
                     (< {} × the narrowest aortic section, {:.1} mm) and {:.1} mm to the side",
                    sweep.last_aortic_mm,
                    sweep.offset_mm,
                    sweep.offset_mm,
                    obs.minor_mm,
                    s.bifurcation_ratio,
                    sweep.narrowest_mm,
                    obs.offset_mm[0].abs()
                ),
            };
            let next = sweep.offset_mm + s.step_mm;
            if next - sweep.limit_mm > 1e-9 {
                let end = SweepEnd { reason: format!("{} (at the sweep's limit, not confirmed)", end.reason), ..end };
                self.end_direction(sweep, end, t_s);
                return;
            }
            sweep.bifurcation = Some(end);
            sweep.offset_mm = next;
            self.observe_section(sweep, p.at, t_s);
            return;
        }
        let mut x = p.at;
        let bound = self.settings.refine.max_step_mm * 2.0;
        x.0[0] += obs.offset_mm[0].clamp(-bound, bound);
        let x = self.bounded_sweep(x);
        self.stage = Stage::Sweep(sweep);
        self.observe(x, Purpose::SweepRecentred, t_s);
    }

    /// A section measured (or not detected): recorded; then the next section, or the end of this
    /// direction after `lost_sections` undetected ones in a row or at the limit.
    fn section_observed(&mut self, mut sweep: SweepState, p: &Pending, obs: Observation, t_s: f64) {
        self.result.sweep.push(SweepSample {
            offset_mm: sweep.offset_mm,
            pose: p.at,
            detected: obs.detected,
            minor_diameter_mm: if obs.detected { obs.minor_mm } else { 0.0 },
            mec_diameter_mm: if obs.detected { obs.mec_mm } else { 0.0 },
        });
        if let Some(mut bracket) = sweep.bracket.take() {
            match bracket.queue.pop() {
                Some(next) => {
                    sweep.offset_mm = next;
                    let anchor = bracket.anchor;
                    sweep.bracket = Some(bracket);
                    self.observe_section(sweep, anchor, t_s);
                }
                None => self.bracket_widest(sweep, 0.5 * bracket.half_mm, bracket.levels_left, t_s),
            }
            return;
        }
        let s = &self.settings.sweep;
        if obs.detected {
            sweep.lost = 0;
            sweep.last_aortic_mm = sweep.offset_mm;
            sweep.narrowest_mm = sweep.narrowest_mm.min(obs.minor_mm);
        } else {
            sweep.lost += 1;
            if sweep.lost >= s.lost_sections {
                let end = SweepEnd {
                    status: SweepEndStatus::DetectionLost,
                    offset_mm: sweep.last_aortic_mm,
                    reason: format!(
                        "aorta not detected in {} sections in a row after {:+.0} mm",
                        sweep.lost, sweep.last_aortic_mm
                    ),
                };
                self.end_direction(sweep, end, t_s);
                return;
            }
        }
        let step = match sweep.direction {
            Direction::Caudal => s.step_mm,
            Direction::Cranial => -s.step_mm,
        };
        let next = sweep.offset_mm + step;
        if (next - sweep.limit_mm) * step.signum() > 1e-9 {
            let end = SweepEnd {
                status: SweepEndStatus::LimitReached,
                offset_mm: sweep.last_aortic_mm,
                reason: sweep.limit_reason.clone(),
            };
            self.end_direction(sweep, end, t_s);
            return;
        }
        sweep.offset_mm = next;
        self.observe_section(sweep, p.at, t_s);
    }

    /// One direction ended: after the caudal end, the cranial direction up to the infrarenal
    /// length above it (or the sweep's reach); after the cranial end, the sweep is done.
    fn end_direction(&mut self, sweep: SweepState, end: SweepEnd, t_s: f64) {
        if sweep.direction == Direction::Cranial {
            self.result.sweep_cranial_end = Some(end);
            let (half_mm, levels) = (0.5 * self.settings.sweep.step_mm, self.settings.sweep.refine_levels);
            self.bracket_widest(sweep, half_mm, levels, t_s);
            return;
        }
        let s = &self.settings.sweep;
        // Without the bifurcation the measured section may lie at it: cover the infrarenal
        // length above the measured section.
        let (bottom_mm, above) = if end.status == SweepEndStatus::Found {
            (end.offset_mm, "the bifurcation")
        } else {
            (0.0, "the measured section (bifurcation not found)")
        };
        let anatomical_mm = bottom_mm - s.infrarenal_length_mm;
        let (limit_mm, limit_reason) = if anatomical_mm >= -s.length_mm {
            (
                anatomical_mm,
                format!(
                    "renal arteries not visible: stopped {} mm (sweep.infrarenal_length_mm) above {above}",
                    s.infrarenal_length_mm
                ),
            )
        } else {
            (
                -s.length_mm,
                format!("the sweep's reach (sweep.length_mm = {} mm) above the measured section", s.length_mm),
            )
        };
        let message = format!("caudal end at {:+.0} mm ({}): sweeping towards the head", end.offset_mm, end.reason);
        self.result.sweep_caudal_end = Some(end);
        if -s.step_mm < limit_mm - 1e-9 {
            self.result.sweep_cranial_end =
                Some(SweepEnd { status: SweepEndStatus::LimitReached, offset_mm: 0.0, reason: limit_reason });
            let (half_mm, levels) = (0.5 * s.step_mm, s.refine_levels);
            self.bracket_widest(sweep, half_mm, levels, t_s);
            return;
        }
        let step_mm = s.step_mm;
        self.transition(t_s, Phase::Sweeping, message);
        let centre = sweep.centre;
        let cranial = SweepState {
            direction: Direction::Cranial,
            centre,
            offset_mm: -step_mm,
            limit_mm,
            limit_reason,
            lost: 0,
            last_aortic_mm: 0.0,
            narrowest_mm: sweep.narrowest_mm,
            bracket: None,
            bifurcation: None,
        };
        self.observe_section(cranial, centre, t_s);
    }

    /// Sweep stations keep the tilt bound but may leave the search grid along the elevation axis.
    fn bounded_sweep(&self, x: PoseOffset) -> PoseOffset {
        let mut b = self.bounded(PoseOffset([x.0[0], 0.0, x.0[2], x.0[3], x.0[4], x.0[5]]));
        b.0[1] = x.0[1];
        b
    }

    /// The widest aortic section of the sweep so far.
    fn widest_section(&self) -> Option<SweepSample> {
        self.result
            .sweep
            .iter()
            .filter(|s| s.detected)
            .max_by(|a, b| a.minor_diameter_mm.total_cmp(&b.minor_diameter_mm))
            .copied()
    }

    /// Both ends known: observes the stations `half_mm` either side of the widest section that
    /// lie within the swept range and were not observed yet, then the next level at half the
    /// distance; after `levels` levels, the sweep is done.
    fn bracket_widest(&mut self, sweep: SweepState, half_mm: f64, levels: usize, t_s: f64) {
        let Some(widest) = self.widest_section().filter(|_| levels > 0) else {
            self.measure_widest(t_s);
            return;
        };
        let swept = |f: fn(f64, f64) -> f64| self.result.sweep.iter().map(|s| s.offset_mm).fold(widest.offset_mm, f);
        let (first, last) = (swept(f64::min), swept(f64::max));
        let observed = |o: f64| self.result.sweep.iter().any(|s| (s.offset_mm - o).abs() < 0.25 * half_mm);
        let mut queue: Vec<f64> = [widest.offset_mm + half_mm, widest.offset_mm - half_mm]
            .into_iter()
            .filter(|&o| o >= first - 1e-9 && o <= last + 1e-9 && !observed(o))
            .collect();
        let Some(next) = queue.pop() else {
            self.bracket_widest(sweep, 0.5 * half_mm, levels - 1, t_s);
            return;
        };
        self.transition(
            t_s,
            Phase::Sweeping,
            format!(
                "widest section {:.1} mm at {:+.0} mm: stations {half_mm:.1} mm either side",
                widest.minor_diameter_mm, widest.offset_mm
            ),
        );
        let bracket = Bracket { queue, half_mm, levels_left: levels - 1, anchor: widest.pose };
        let sweep = SweepState { offset_mm: next, lost: 0, bracket: Some(bracket), ..sweep };
        self.observe_section(sweep, widest.pose, t_s);
    }

    /// Both ends known and the widest section bracketed: the widest station is measured again,
    /// over a pulse cycle from ≥ K consistent frames, as the measured section was. A station's
    /// diameter is the median of a few frames, and the largest of some twenty such medians reads
    /// high (in the 60-patient cohort by a median 1.8 mm, enough to call an ectatic aorta an
    /// aneurysm); a new measurement of the chosen station does not share the noise it was chosen
    /// for. The measured section already has that measurement.
    fn measure_widest(&mut self, t_s: f64) {
        match self.widest_section() {
            Some(station) if station.offset_mm != 0.0 => {
                self.transition(
                    t_s,
                    Phase::Sweeping,
                    format!(
                        "widest section {:.1} mm at {:+.0} mm: measuring it over a pulse cycle",
                        station.minor_diameter_mm, station.offset_mm
                    ),
                );
                self.stage = Stage::MeasureWidest { station };
                self.observe(station.pose, Purpose::MeasureWidest, t_s);
            }
            widest => {
                let quality = self.result.measurement_quality;
                self.finish_sweep(widest.map(|w| (w, w.minor_diameter_mm, quality)), t_s);
            }
        }
    }

    /// The widest station re-measured: its consistent frames' mean is the sweep's maximum; when
    /// too few frames agreed (or the aorta was lost), the station's own median stands, and the
    /// quality says it was not consistent; when what was measured is not plausibly the aorta
    /// ([`Exam::implausible`]), the station's median stands without a quality, and the
    /// rejection is counted.
    fn widest_measured(&mut self, station: SweepSample, obs: Observation, t_s: f64) {
        let consistent = obs.quality.is_some_and(|q| q.consistent);
        let rejected = if obs.detected && consistent { self.implausible(&obs) } else { None };
        let (diameter_mm, quality) = if let Some(reason) = rejected {
            self.result.measurements_rejected += 1;
            self.transition(
                t_s,
                Phase::Sweeping,
                format!(
                    "widest section's re-measurement rejected ({reason}): reporting its sweep median {:.1} mm",
                    station.minor_diameter_mm
                ),
            );
            (station.minor_diameter_mm, None)
        } else if obs.detected && consistent {
            (obs.minor_mm, obs.quality)
        } else {
            self.transition(
                t_s,
                Phase::Sweeping,
                format!(
                    "widest section not re-measured consistently: reporting its sweep median {:.1} mm",
                    station.minor_diameter_mm
                ),
            );
            (station.minor_diameter_mm, obs.quality)
        };
        self.finish_sweep(Some((station, diameter_mm, quality)), t_s);
    }

    /// The sweep's maximum (the widest station, its diameter and how that was measured), where
    /// it is (from the measured section and from the bifurcation), the class of the largest
    /// diameter, done.
    fn finish_sweep(&mut self, widest: Option<(SweepSample, f64, Option<MeasurementQuality>)>, t_s: f64) {
        if let Some((b, diameter_mm, quality)) = widest {
            self.result.max_diameter_mm = Some(diameter_mm);
            self.result.max_diameter_quality = quality;
            self.result.max_diameter_offset_mm = Some(b.offset_mm);
            self.result.max_diameter_above_bifurcation_mm = self
                .result
                .sweep_caudal_end
                .as_ref()
                .filter(|e| e.status == SweepEndStatus::Found)
                .map(|e| e.offset_mm - b.offset_mm);
            let largest = diameter_mm.max(self.result.minor_diameter_mm.unwrap_or(0.0));
            self.result.classification = Classification::of(largest);
        }
        self.result.outcome = Outcome::Measured;
        let detected = self.result.sweep.iter().filter(|s| s.detected).count();
        let name = |e: &Option<SweepEnd>| match e.as_ref().map(|e| e.status) {
            Some(SweepEndStatus::Found) => "found",
            Some(SweepEndStatus::LimitReached) => "not found (limit reached)",
            Some(SweepEndStatus::DetectionLost) => "not found (detection lost)",
            None => "not reached",
        };
        let message = format!(
            "sweep done: {detected}/{} sections measured; caudal end {}, cranial end {}",
            self.result.sweep.len(),
            name(&self.result.sweep_caudal_end),
            name(&self.result.sweep_cranial_end)
        );
        self.finish(t_s, Phase::Done, message);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A synthetic scanner: the aorta lies `lateral_mm` to the right of the start pose's image
    /// centre; moving the probe right (x) or rocking it (about y, 0.9 mm per degree at depth)
    /// moves it left in the image; it is visible only with enough force (equilibrium depth).
    struct Phantom {
        lateral_mm: f64,
        vertical_mm: f64,
        diameter_mm: f64,
        min_depth_mm: f64,
    }

    impl Phantom {
        fn frame(&self, at: &PoseOffset, t_s: f64) -> AortaSample {
            let x = self.lateral_mm - at.0[0] - 0.9 * at.0[4];
            let visible = at.0[2] >= self.min_depth_mm && x.abs() < 60.0;
            AortaSample {
                t_s,
                detected: visible,
                offset_mm: [x, self.vertical_mm],
                mec_diameter_mm: self.diameter_mm + 1.0,
                minor_diameter_mm: self.diameter_mm,
                major_diameter_mm: self.diameter_mm + 1.0,
                confidence: 0.9,
            }
        }
    }

    /// Drives `exam` against `phantom` with a robot that reaches each target at once, at 100 Hz
    /// state and 30 Hz frames, until the exam ends or `limit_s`.
    fn drive(exam: &mut Exam, phantom: &Phantom, limit_s: f64) -> f64 {
        drive_with(exam, limit_s, &|at, t| phantom.frame(at, t))
    }

    /// [`drive`] with any scanner: `scan(pose offset from the start, t)` gives the frame.
    fn drive_with(exam: &mut Exam, limit_s: f64, scan: &dyn Fn(&PoseOffset, f64) -> AortaSample) -> f64 {
        let start = exam.start_pose();
        let mut t = 0.0;
        while t < limit_s && !exam.phase().finished() {
            t += 0.01;
            // In contact where the probe was placed; then each target is reached at once.
            let pose = if exam.approaching() { start } else { exam.target().pose };
            exam.on_robot(&RobotSample {
                t_s: t,
                pose,
                speed_m_s: 0.0,
                angular_speed_rad_s: 0.0,
                contact_force_n: 5.0,
            });
            if (t * 100.0).round() as i64 % 3 == 0 && exam.wants_frames() {
                // Recover the offset of the target pose from the start pose.
                let rel = start.inverse() * pose;
                let v = rel.translation.vector * 1000.0;
                let r = rel.rotation.scaled_axis().map(f64::to_degrees);
                let at = PoseOffset([v.x, v.y, v.z, r.x, r.y, r.z]);
                exam.on_frame(&scan(&at, t), t);
            }
            exam.poll(t);
        }
        t
    }

    #[test]
    fn searches_deeper_layers_then_centres_and_measures() {
        let phantom = Phantom { lateral_mm: 18.0, vertical_mm: 0.0, diameter_mm: 21.0, min_depth_mm: 25.0 };
        let mut exam = Exam::new(ExamSettings::default(), Isometry3::identity(), 0.0).unwrap();
        drive(&mut exam, &phantom, 300.0);
        let r = exam.result().expect("finished").clone();
        assert_eq!(r.outcome, Outcome::Measured, "{:?}", r.failure);
        assert_eq!(r.layers_used, 2, "layer 0 (15 mm) is too shallow, layer 1 (30 mm) is enough");
        assert!(r.level1_iterations > 15, "all of layer 0 was searched first: {}", r.level1_iterations);
        assert!(r.level2_iterations >= 1);
        assert!((r.minor_diameter_mm.unwrap() - 21.0).abs() < 1e-9);
        assert!((r.mec_diameter_mm.unwrap() - 22.0).abs() < 1e-9);
        assert_eq!(r.classification, Some(Classification::Normal));
        assert!(r.final_offset_mm.unwrap() < 4.0, "centred: {:?}", r.final_offset_mm);
        assert!(r.costs.last().unwrap() < &r.costs[0], "refinement lowered the cost: {:?}", r.costs);
        let phases: Vec<Phase> = r.transitions.iter().map(|t| t.phase).collect();
        assert_eq!(phases[0], Phase::Searching);
        assert!(phases.contains(&Phase::Refining) && phases.contains(&Phase::Measuring));
        assert_eq!(*phases.last().unwrap(), Phase::Done);
        // Released: the last target is the retract pose, out of the body.
        assert!((exam.target().pose.translation.vector.z + RETRACT_MM / 1000.0).abs() < 1e-12);
    }

    #[test]
    fn exams_aborted_before_touching_the_skin_do_not_climb() {
        // Ten exams aborted during the approach, each starting where the last one left the
        // probe, then one that reaches the skin: every start stays at the first one, and the
        // last exam ends RETRACT_MM above the skin it touched.
        let first = Isometry3::translation(0.0, 0.0, 0.284);
        let mut start = first;
        for i in 0..10 {
            let mut exam = Exam::new(ExamSettings::default(), start, 0.0).unwrap();
            for k in 1..=50 {
                // Lowered for 0.5 s at the approach speed, no contact yet.
                let t = f64::from(k) * 0.01;
                exam.on_robot(&RobotSample {
                    t_s: t,
                    pose: exam.target().pose,
                    speed_m_s: 0.0,
                    angular_speed_rad_s: 0.0,
                    contact_force_n: 0.0,
                });
            }
            assert!(exam.approaching());
            exam.abort(0.6, "operator");
            start = exam.target().pose;
            let climbed_mm = (first.inverse() * start).translation.vector.norm() * 1000.0;
            assert!(climbed_mm < 1e-9, "exam {i} left the probe {climbed_mm:.1} mm from where the first began");
        }
        let mut exam = Exam::new(ExamSettings::default(), start, 0.0).unwrap();
        let skin = PoseOffset([0.0, 0.0, 12.0, 0.0, 0.0, 0.0]).apply(&start);
        exam.on_robot(&RobotSample {
            t_s: 0.1,
            pose: skin,
            speed_m_s: 0.0,
            angular_speed_rad_s: 0.0,
            contact_force_n: 5.0,
        });
        assert!(!exam.approaching(), "in contact");
        exam.abort(0.2, "operator");
        let above_skin = skin.inverse() * exam.target().pose;
        assert!((above_skin.translation.vector.z * 1000.0 + RETRACT_MM).abs() < 1e-9, "{above_skin}");
    }

    #[test]
    fn not_found_after_every_layer_and_the_time_limit_ends_exams() {
        let phantom = Phantom { lateral_mm: 0.0, vertical_mm: 0.0, diameter_mm: 20.0, min_depth_mm: 500.0 };
        let mut exam = Exam::new(ExamSettings::default(), Isometry3::identity(), 0.0).unwrap();
        drive(&mut exam, &phantom, 600.0);
        let r = exam.result().unwrap();
        assert_eq!(r.outcome, Outcome::NotFound);
        assert_eq!(r.level1_iterations, 45, "3 layers × 15 points");
        assert!(r.failure.as_deref().unwrap().contains("grid points"), "{:?}", r.failure);

        let settings = ExamSettings { max_exam_s: 5.0, ..ExamSettings::default() };
        let mut exam = Exam::new(settings, Isometry3::identity(), 0.0).unwrap();
        let t = drive(&mut exam, &phantom, 600.0);
        assert!(t < 6.0 && exam.result().unwrap().failure.as_deref().unwrap().contains("time limit"));

        // Never touching the skin: the approach gives up.
        let mut exam = Exam::new(ExamSettings::default(), Isometry3::identity(), 0.0).unwrap();
        for i in 1..2000 {
            let t = f64::from(i) * 0.01;
            exam.on_robot(&RobotSample {
                t_s: t,
                pose: Isometry3::identity(),
                speed_m_s: 0.0,
                angular_speed_rad_s: 0.0,
                contact_force_n: 0.0,
            });
        }
        assert!(exam.result().unwrap().failure.as_deref().unwrap().contains("no skin contact"));
    }

    #[test]
    fn a_pause_during_the_approach_neither_ends_it_nor_skips_depth() {
        let mut exam = Exam::new(ExamSettings::default(), Isometry3::identity(), 0.0).unwrap();
        let air = |t_s: f64| RobotSample {
            t_s,
            pose: Isometry3::identity(),
            speed_m_s: 0.0,
            angular_speed_rad_s: 0.0,
            contact_force_n: 0.0,
        };
        let depth_mm = |e: &Exam| e.target().pose.translation.vector.z * 1000.0;
        for i in 1..=100 {
            exam.on_robot(&air(f64::from(i) * 0.01));
        }
        let before = depth_mm(&exam);
        assert!((before - 15.0).abs() < 0.6, "1 s at 15 mm/s: {before} mm");
        // A 30 s outage (longer than the whole approach may take), then the robot is back.
        exam.pause(1.0, "robot state stale");
        exam.resume(31.0);
        exam.on_robot(&air(31.01));
        assert_eq!(exam.phase(), Phase::Searching, "{:?}", exam.result().and_then(|r| r.failure.clone()));
        assert!((depth_mm(&exam) - before).abs() < 0.6, "no jump in depth: {} mm", depth_mm(&exam));
        // The skin 20 mm down: contact, and the grid search starts there.
        for i in 2..=200 {
            let t = 31.0 + f64::from(i) * 0.01;
            let touching = depth_mm(&exam) >= 20.0;
            exam.on_robot(&RobotSample { contact_force_n: if touching { 2.0 } else { 0.0 }, ..air(t) });
        }
        assert!(exam.result().is_none_or(|r| r.failure.is_none()), "{:?}", exam.result());
        assert!(matches!(exam.stage, Stage::Search { .. }), "{:?}", exam.stage);
    }

    /// A straight aorta along the elevation axis at the start pose's image centre laterally,
    /// `diameter(y)` wide at elevation offset `y` (probe frame, + towards the feet).
    fn section(at: &PoseOffset, t: f64, d: f64) -> AortaSample {
        AortaSample {
            t_s: t,
            detected: true,
            offset_mm: [-at.0[0], 0.0],
            mec_diameter_mm: d,
            minor_diameter_mm: d,
            major_diameter_mm: d,
            confidence: 0.9,
        }
    }

    fn sweeping() -> ExamSettings {
        let mut settings = ExamSettings::default();
        settings.sweep.enabled = true;
        settings
    }

    #[test]
    fn sweep_finds_the_widest_section() {
        // An aneurysm 40 mm caudal of the measured section (+y in the probe frame).
        let mut exam = Exam::new(sweeping(), Isometry3::identity(), 0.0).unwrap();
        drive_with(&mut exam, 300.0, &|at, t| section(at, t, 20.0 + 25.0 * (-(at.0[1] - 40.0).powi(2) / 200.0).exp()));
        let r = exam.result().unwrap();
        assert_eq!(r.outcome, Outcome::Measured);
        assert!((r.minor_diameter_mm.unwrap() - 20.0).abs() < 0.5, "the start section is normal");
        assert!((r.max_diameter_offset_mm.unwrap() - 40.0).abs() <= 5.0, "{:?}", r.max_diameter_offset_mm);
        assert!(r.max_diameter_mm.unwrap() > 40.0);
        assert_eq!(r.classification, Some(Classification::AneurysmMedium), "classified by the largest section");
    }

    #[test]
    fn sweep_finds_an_aneurysm_70_mm_cranial_and_reports_the_end_it_did_not_find() {
        // Today's simulated world: no bifurcation within reach. A localised aneurysm (45 mm,
        // σ = 10 mm) 70 mm cranial of the measured section (−y).
        let mut exam = Exam::new(sweeping(), Isometry3::identity(), 0.0).unwrap();
        drive_with(&mut exam, 300.0, &|at, t| section(at, t, 20.0 + 25.0 * (-(at.0[1] + 70.0).powi(2) / 200.0).exp()));
        let r = exam.result().unwrap();
        assert_eq!(r.outcome, Outcome::Measured, "{:?}", r.failure);
        assert!((r.max_diameter_offset_mm.unwrap() + 70.0).abs() <= 5.0, "{:?}", r.max_diameter_offset_mm);
        assert!(r.max_diameter_mm.unwrap() > 0.9 * 45.0, "within 10 %: {:?}", r.max_diameter_mm);
        assert_eq!(r.classification, Some(Classification::AneurysmMedium));
        let caudal = r.sweep_caudal_end.as_ref().unwrap();
        assert_eq!(caudal.status, SweepEndStatus::LimitReached, "{caudal:?}");
        assert!((caudal.offset_mm - 120.0).abs() < 1e-9 && caudal.reason.contains("no bifurcation"), "{caudal:?}");
        let cranial = r.sweep_cranial_end.as_ref().unwrap();
        assert_eq!(cranial.status, SweepEndStatus::LimitReached);
        assert!(cranial.reason.contains("renal arteries not visible"), "{cranial:?}");
        assert!((cranial.offset_mm + 110.0).abs() < 1e-9, "infrarenal length above the start section: {cranial:?}");
        assert_eq!(r.max_diameter_above_bifurcation_mm, None, "no bifurcation, no distance from it");
        let offsets: Vec<f64> = r.sweep.iter().map(|s| s.offset_mm).collect();
        assert_eq!(offsets[..24].len(), 13 + 11, "0..=120 and −10..=−110 in 10 mm steps: {offsets:?}");
        assert_eq!(offsets[24..], [-75.0, -65.0, -72.5, -67.5], "then the widest (−70) bracketed twice");
    }

    #[test]
    fn bracketing_finds_the_peak_of_a_short_sac_between_two_stations() {
        // A 45 mm localised sac, σ = 6 mm, peaking 65 mm cranial: halfway between the −60 and
        // −70 stations, where it reads 20 + 25·e^(−25/72) = 37.7 mm, 16 % low.
        let sac = |y: f64| 20.0 + 25.0 * (-(y + 65.0).powi(2) / 72.0).exp();
        let run = |levels: usize| {
            let mut settings = sweeping();
            settings.sweep.refine_levels = levels;
            let mut exam = Exam::new(settings, Isometry3::identity(), 0.0).unwrap();
            drive_with(&mut exam, 300.0, &|at, t| section(at, t, sac(at.0[1])));
            exam.result().unwrap().clone()
        };
        let coarse = run(0);
        assert!((coarse.max_diameter_mm.unwrap() - sac(-60.0)).abs() < 0.5, "{:?}", coarse.max_diameter_mm);
        let r = run(2);
        assert_eq!(r.outcome, Outcome::Measured, "{:?}", r.failure);
        assert!(r.max_diameter_mm.unwrap() > 0.98 * 45.0, "{:?}", r.max_diameter_mm);
        assert!((r.max_diameter_offset_mm.unwrap() + 65.0).abs() < 1e-9, "{:?}", r.max_diameter_offset_mm);
        assert_eq!(r.sweep.len(), coarse.sweep.len() + 4, "two stations per level");
    }

    #[test]
    fn the_widest_station_is_measured_again_so_an_ectatic_aorta_is_not_called_an_aneurysm() {
        // A straight 29 mm (ectatic) aorta; each frame reads up to ±2 mm off (deterministic in
        // time). The largest of the stations' three-frame medians reads high.
        let noise = |t: f64| 2.0 * (2.0 * ((t * 12.9898).sin() * 43758.5453).rem_euclid(1.0) - 1.0);
        let mut exam = Exam::new(sweeping(), Isometry3::identity(), 0.0).unwrap();
        drive_with(&mut exam, 300.0, &|at, t| {
            let d = 29.0 + noise(t);
            AortaSample { mec_diameter_mm: d, minor_diameter_mm: d, major_diameter_mm: d, ..section(at, t, d) }
        });
        let r = exam.result().unwrap();
        assert_eq!(r.outcome, Outcome::Measured, "{:?}", r.failure);
        let widest = r.sweep.iter().find(|s| Some(s.offset_mm) == r.max_diameter_offset_mm).unwrap();
        assert!(widest.offset_mm != 0.0 && widest.minor_diameter_mm >= 30.0, "the luckiest station: {widest:?}");
        let q = r.max_diameter_quality.unwrap();
        assert!(q.consistent && q.frames_used >= ExamSettings::default().measure.min_frames, "{q:?}");
        assert!((r.max_diameter_mm.unwrap() - 29.0).abs() < 0.5, "re-measured: {:?}", r.max_diameter_mm);
        assert_eq!(r.classification, Some(Classification::Ectatic));
        let last = r.observations.last().unwrap();
        assert_eq!((last.purpose, last.at), ("measure-widest", widest.pose));
        let measuring = r.transitions.iter().filter(|t| t.phase == Phase::Measuring).count();
        assert_eq!(measuring, 1, "the re-measurement is part of the sweep: {:?}", r.transitions);
    }

    #[test]
    fn an_implausible_re_measurement_of_the_widest_station_leaves_its_sweep_median() {
        // A 35 mm sac 40 mm caudal of the start section; dwelling there (only the re-measurement
        // does, off the start section) perception prefers a 50 mm loop 58 mm to the side.
        let sac = |y: f64| 20.0 + 15.0 * (-(y - 40.0).powi(2) / 200.0).exp();
        let dwell = std::cell::Cell::new((PoseOffset::default(), 0.0));
        let mut exam = Exam::new(sweeping(), Isometry3::identity(), 0.0).unwrap();
        drive_with(&mut exam, 300.0, &|at, t| {
            let (pose, since) = dwell.get();
            if pose != *at {
                dwell.set((*at, t));
            }
            if pose == *at && t - since > 0.5 && at.0[1] != 0.0 {
                AortaSample { offset_mm: [58.0, 0.0], ..section(at, t, 50.0) }
            } else {
                section(at, t, sac(at.0[1]))
            }
        });
        let r = exam.result().unwrap();
        assert_eq!(r.outcome, Outcome::Measured, "{:?}", r.failure);
        let widest = r.sweep.iter().find(|s| Some(s.offset_mm) == r.max_diameter_offset_mm).unwrap();
        assert!((widest.offset_mm - 40.0).abs() <= 5.0, "{widest:?}");
        assert_eq!(r.max_diameter_mm, Some(widest.minor_diameter_mm), "the station's median, not the loop's 50 mm");
        assert!(r.max_diameter_mm.unwrap() > 30.0 && r.max_diameter_mm.unwrap() < 36.0, "{:?}", r.max_diameter_mm);
        assert_eq!(r.max_diameter_quality, None, "no quality for a rejected re-measurement");
        assert_eq!(r.measurements_rejected, 1);
        assert!(
            r.transitions
                .iter()
                .any(|t| t.message.contains("re-measurement rejected") && t.message.contains("image centre")),
            "{:?}",
            r.transitions
        );
        assert_eq!(r.classification, Some(Classification::AneurysmSmall));
    }

    #[test]
    fn a_vessel_too_narrow_for_an_aorta_is_never_reported() {
        // Perception centres on a 7 mm vessel (the SMA's calibre) wherever the probe is.
        let mut exam = Exam::new(ExamSettings::default(), Isometry3::identity(), 0.0).unwrap();
        drive_with(&mut exam, 300.0, &|at, t| AortaSample {
            mec_diameter_mm: 7.0,
            minor_diameter_mm: 7.0,
            major_diameter_mm: 7.0,
            ..section(at, t, 7.0)
        });
        let r = exam.result().unwrap();
        assert_ne!(r.outcome, Outcome::Measured);
        assert_eq!((r.minor_diameter_mm, r.classification), (None, None));
        assert_eq!((r.measurement_offset, r.measurement_quality), (None, None), "no measuring pose is reported");
        assert_eq!(r.measurements_rejected, ExamSettings::default().max_restarts + 1);
        assert!(r.transitions.iter().any(|t| t.message.contains("not an adult aorta")), "{:?}", r.transitions);
        assert!(r.failure.as_deref().unwrap_or_default().contains("implausible measurements"), "{:?}", r.failure);
    }

    #[test]
    fn a_structure_far_from_the_image_centre_is_not_measured_as_the_aorta() {
        // A 20 mm aorta, centred by level 2; after half a second at one pose (only the
        // measuring window dwells that long) perception prefers a 25 mm loop 58 mm to the side.
        let dwell = std::cell::Cell::new((PoseOffset::default(), 0.0));
        let mut exam = Exam::new(ExamSettings::default(), Isometry3::identity(), 0.0).unwrap();
        drive_with(&mut exam, 300.0, &|at, t| {
            let (pose, since) = dwell.get();
            if pose != *at {
                dwell.set((*at, t));
            }
            if pose == *at && t - since > 0.5 {
                AortaSample { offset_mm: [58.0, 0.0], ..section(at, t, 25.0) }
            } else {
                section(at, t, 20.0)
            }
        });
        let r = exam.result().unwrap();
        assert!(r.measurements_rejected >= 1, "{:?}", r.transitions);
        assert!(r.transitions.iter().any(|t| t.message.contains("not the aorta level 2 centred")));
        assert!(
            r.minor_diameter_mm.is_none_or(|d| (d - 20.0).abs() < 0.5),
            "the loop's 25 mm: {:?}",
            r.minor_diameter_mm
        );
    }

    #[test]
    fn an_aorta_below_the_image_centre_counts_against_the_limit_only_where_the_planner_sets_the_depth() {
        // Level 2 centres the aorta laterally; it lies 40 mm below the image centre.
        let below = |at: &PoseOffset, t: f64| {
            let s = section(at, t, 20.0);
            AortaSample { offset_mm: [s.offset_mm[0], 40.0], ..s }
        };
        let mut controlled = Exam::new(ExamSettings::default(), Isometry3::identity(), 0.0).unwrap();
        drive_with(&mut controlled, 300.0, &below);
        let r = controlled.result().unwrap();
        assert_ne!(r.outcome, Outcome::Measured, "a depth the planner set leaves no aorta 40 mm off its centre");
        assert!(r.transitions.iter().any(|t| t.message.contains("not the aorta level 2 centred")));
        // The scanner's own depth: where the aorta lies in depth is not the robot's doing.
        let mut scanners = Exam::new(ExamSettings::default(), Isometry3::identity(), 0.0).unwrap();
        scanners.set_depth_controlled(false);
        drive_with(&mut scanners, 300.0, &below);
        let r = scanners.result().unwrap();
        assert_eq!(r.outcome, Outcome::Measured, "{:?}", r.transitions);
        assert_eq!(r.measurements_rejected, 0);
        assert!(r.minor_diameter_mm.is_some_and(|d| (d - 20.0).abs() < 0.5), "{:?}", r.minor_diameter_mm);
    }

    #[test]
    fn sweep_stops_at_the_bifurcation_and_measures_from_it() {
        // The aorta bifurcates 30 mm caudal of the measured section: below it the largest
        // component is the left iliac artery, 10 mm wide and 15 mm to the side. An aneurysm
        // 90 mm above the bifurcation.
        let mut exam = Exam::new(sweeping(), Isometry3::identity(), 0.0).unwrap();
        drive_with(&mut exam, 300.0, &|at, t| {
            let y = at.0[1];
            if y >= 30.0 {
                AortaSample { offset_mm: [15.0 - at.0[0], 0.0], ..section(at, t, 10.0) }
            } else {
                section(at, t, 20.0 + 20.0 * (-(y + 60.0).powi(2) / 200.0).exp())
            }
        });
        let r = exam.result().unwrap();
        let caudal = r.sweep_caudal_end.as_ref().unwrap();
        assert_eq!(caudal.status, SweepEndStatus::Found, "{caudal:?}");
        assert!((caudal.offset_mm - 25.0).abs() < 1e-9, "between +20 and +30: {caudal:?}");
        assert!(caudal.reason.contains("confirmed by the section at +40 mm"), "{caudal:?}");
        assert!(r.sweep.iter().all(|s| s.offset_mm < 30.0), "no iliac section among the aorta's");
        let cranial = r.sweep_cranial_end.as_ref().unwrap();
        assert_eq!(cranial.status, SweepEndStatus::LimitReached);
        assert!(cranial.reason.contains("above the bifurcation"), "{cranial:?}");
        assert!(r.sweep.iter().all(|s| s.offset_mm >= 25.0 - 110.0), "not above the renal arteries' estimate");
        assert!((r.max_diameter_offset_mm.unwrap() + 60.0).abs() <= 5.0, "{:?}", r.max_diameter_offset_mm);
        let above = r.max_diameter_above_bifurcation_mm.unwrap();
        assert!((above - 85.0).abs() <= 5.0, "90 mm above the bifurcation (±½ step): {above}");
    }

    #[test]
    fn one_small_vessel_to_the_side_is_no_bifurcation_when_the_aorta_is_back_below_it() {
        // Gas hides the aorta 10 mm caudal of the measured section, where perception finds a
        // 6 mm vessel 15 mm to the side; below it a 35 mm localised sac at +25 mm, the true
        // bifurcation at +60 mm (the left iliac, 10 mm, 15 mm to the side).
        let mut exam = Exam::new(sweeping(), Isometry3::identity(), 0.0).unwrap();
        drive_with(&mut exam, 300.0, &|at, t| {
            let y = at.0[1];
            if (y - 10.0).abs() < 1e-9 {
                AortaSample { offset_mm: [15.0 - at.0[0], 0.0], ..section(at, t, 6.0) }
            } else if y >= 60.0 {
                AortaSample { offset_mm: [15.0 - at.0[0], 0.0], ..section(at, t, 10.0) }
            } else {
                section(at, t, 20.0 + 15.0 * (-(y - 25.0).powi(2) / 72.0).exp())
            }
        });
        let r = exam.result().unwrap();
        assert_eq!(r.outcome, Outcome::Measured, "{:?}", r.failure);
        let caudal = r.sweep_caudal_end.as_ref().unwrap();
        assert_eq!(caudal.status, SweepEndStatus::Found, "{caudal:?}");
        assert!((caudal.offset_mm - 55.0).abs() < 1e-9, "between +50 and +60, not at +5: {caudal:?}");
        assert!(
            r.transitions.iter().any(|t| t.message.contains("no bifurcation after all: the aorta is back at +20 mm")),
            "{:?}",
            r.transitions
        );
        assert!((r.max_diameter_offset_mm.unwrap() - 25.0).abs() <= 2.5, "{:?}", r.max_diameter_offset_mm);
        assert!(r.max_diameter_mm.unwrap() > 0.9 * 35.0, "the sac within 10 %: {:?}", r.max_diameter_mm);
        assert_eq!(r.classification, Some(Classification::AneurysmSmall));
    }

    #[test]
    fn an_iliac_looking_section_at_the_sweeps_reach_ends_it_unconfirmed() {
        // The aorta is normal down to +110 mm; the last station within the sweep's reach
        // (+120 mm) shows a 10 mm vessel 15 mm to the side, and there is no station below it.
        let mut exam = Exam::new(sweeping(), Isometry3::identity(), 0.0).unwrap();
        drive_with(&mut exam, 300.0, &|at, t| {
            if at.0[1] >= 115.0 {
                AortaSample { offset_mm: [15.0 - at.0[0], 0.0], ..section(at, t, 10.0) }
            } else {
                section(at, t, 20.0)
            }
        });
        let r = exam.result().unwrap();
        assert_eq!(r.outcome, Outcome::Measured, "{:?}", r.failure);
        let caudal = r.sweep_caudal_end.as_ref().unwrap();
        assert_eq!(caudal.status, SweepEndStatus::Found, "{caudal:?}");
        assert!((caudal.offset_mm - 115.0).abs() < 1e-9, "between +110 and +120: {caudal:?}");
        assert!(caudal.reason.contains("not confirmed"), "{caudal:?}");
        assert!(r.sweep.iter().all(|s| s.offset_mm <= 110.0), "no section beyond the reach: {:?}", r.sweep);
    }

    #[test]
    fn sweep_ends_where_the_aorta_is_lost_and_not_below_an_aneurysm() {
        // Measured in a 45 mm aneurysm that narrows caudally in place (no bifurcation), and
        // lost (bowel gas) from 60 mm towards the feet.
        let mut exam = Exam::new(sweeping(), Isometry3::identity(), 0.0).unwrap();
        drive_with(&mut exam, 300.0, &|at, t| {
            let y = at.0[1];
            AortaSample { detected: y < 55.0, ..section(at, t, 20.0 + 25.0 * (-y.powi(2) / 200.0).exp()) }
        });
        let r = exam.result().unwrap();
        let caudal = r.sweep_caudal_end.as_ref().unwrap();
        assert_eq!(caudal.status, SweepEndStatus::DetectionLost, "narrowing in place is no bifurcation: {caudal:?}");
        assert!((caudal.offset_mm - 50.0).abs() < 1e-9 && caudal.reason.contains("2 sections"), "{caudal:?}");
        assert_eq!(r.sweep.iter().filter(|s| !s.detected).count(), 2);
        assert!((r.max_diameter_mm.unwrap() - 45.0).abs() < 0.5 && r.max_diameter_offset_mm == Some(0.0));
    }

    /// A measuring frame: `d` mm wide, axis ratio `ratio`, centre `x` mm right.
    fn frame(d: f64, ratio: f64, x: f64, confidence: f64) -> AortaSample {
        AortaSample {
            t_s: 0.0,
            detected: true,
            offset_mm: [x, 1.0],
            mec_diameter_mm: d / ratio,
            minor_diameter_mm: d,
            major_diameter_mm: d / ratio,
            confidence,
        }
    }

    #[test]
    fn measuring_frames_are_rejected_by_reason() {
        // 30 frames of a 20 mm aorta pulsating ±1 mm, and among them: two undetected, two of low
        // confidence, three of another vessel's size, two flattened (merged with a neighbour),
        // two shifted by 12 mm.
        let mut frames: Vec<AortaSample> = (0..30)
            .map(|i| frame(20.0 + (f64::from(i) * 0.7).sin(), 0.9, 2.0, 0.95))
            .map(|f| AortaSample { t_s: 0.0, ..f })
            .collect();
        frames.extend([
            AortaSample { detected: false, ..Default::default() },
            AortaSample { detected: false, ..Default::default() },
            frame(20.0, 0.9, 2.0, 0.3),
            frame(20.0, 0.9, 2.0, 0.55),
            frame(35.0, 0.9, 2.0, 0.9),
            frame(34.0, 0.9, 2.0, 0.9),
            frame(9.0, 0.9, 2.0, 0.9),
            frame(20.0, 0.5, 2.0, 0.9),
            frame(20.0, 0.6, 2.0, 0.9),
            frame(20.0, 0.9, 14.0, 0.9),
            frame(20.0, 0.9, -10.0, 0.9),
        ]);
        let (used, rejected) = consistent_frames(&frames, &MeasureSettings::default());
        assert_eq!(used.len(), 30);
        let expected =
            FrameRejections { not_detected: 2, low_confidence: 2, size_jump: 3, shape_jump: 2, position_jump: 2 };
        assert_eq!(rejected, expected);
        assert_eq!(rejected.total(), 11);
        let mean = used.iter().map(|f| f.minor_diameter_mm).sum::<f64>() / 30.0;
        assert!((mean - 20.0).abs() < 0.2, "the outliers do not bias it: {mean}");
        let mut d: Vec<f64> = used.iter().map(|f| f.minor_diameter_mm).collect();
        let iqr = interquartile_range(&mut d);
        assert!(iqr > 0.8 && iqr < 2.0, "a ±1 mm pulsation: {iqr}");
        assert_eq!(interquartile_range(&mut [1.0, 2.0, 3.0, 4.0, 5.0]), 2.0);
        assert_eq!(interquartile_range(&mut [7.0]), 0.0);
    }

    /// Drives an exam whose frames come from `scan` with the aorta centred and detected; returns
    /// the result.
    fn measure_with(scan: &dyn Fn(usize) -> AortaSample) -> ExamResult {
        let mut exam = Exam::new(ExamSettings::default(), Isometry3::identity(), 0.0).unwrap();
        drive_with(&mut exam, 300.0, &|at, t| {
            let k = (t * 100.0).round() as usize / 3;
            AortaSample { t_s: t, offset_mm: [-at.0[0] + scan(k).offset_mm[0], 0.0], ..scan(k) }
        });
        exam.result().unwrap().clone()
    }

    #[test]
    fn a_jump_to_another_vessel_is_left_out_of_the_diameter() {
        // Every fourth frame segments a 32 mm neighbour 15 mm to the side.
        let r = measure_with(&|k| if k % 4 == 0 { frame(32.0, 0.9, 15.0, 0.9) } else { frame(20.0, 0.9, 0.0, 0.9) });
        assert_eq!(r.outcome, Outcome::Measured, "{:?}", r.failure);
        assert!((r.minor_diameter_mm.unwrap() - 20.0).abs() < 1e-9, "not biased: {:?}", r.minor_diameter_mm);
        let q = r.measurement_quality.unwrap();
        assert!(q.consistent && q.frames_used >= 25, "{q:?}");
        assert!(q.rejected.size_jump >= 8 && q.rejected.total() == q.rejected.size_jump, "{q:?}");
        assert!(q.minor_diameter_iqr_mm < 1e-9);
        assert!(q.window_s >= 1.15 && q.window_s < 1.3, "one window: {q:?}");
    }

    #[test]
    fn too_few_consistent_frames_extend_the_window_then_say_not_consistent() {
        // One confident frame in six: 6 in the first 1.2 s window, 12 once it is extended to 2.4 s.
        let r = measure_with(&|k| frame(20.0, 0.9, 0.0, if k % 6 == 0 { 0.9 } else { 0.2 }));
        assert_eq!(r.outcome, Outcome::Measured, "{:?}", r.failure);
        let q = r.measurement_quality.unwrap();
        assert!(q.consistent && q.frames_used >= 8, "{q:?}");
        assert!(q.window_s > 2.3 && q.window_s < 2.5, "extended once: {q:?}");
        assert!(q.rejected.low_confidence > 50, "{q:?}");
        // One in twenty: at most 6 in the longest window (3.6 s): no number.
        let r = measure_with(&|k| frame(20.0, 0.9, 0.0, if k % 20 == 0 { 0.9 } else { 0.2 }));
        assert_eq!(r.outcome, Outcome::NotConsistent);
        assert_eq!((r.minor_diameter_mm, r.mec_diameter_mm, r.classification), (None, None, None));
        assert!(r.failure.as_deref().unwrap().starts_with("measurement not consistent"), "{:?}", r.failure);
        let q = r.measurement_quality.unwrap();
        assert!(!q.consistent && q.frames_used < 8 && q.window_s > 3.5, "{q:?}");
        assert_eq!(r.transitions.last().unwrap().phase, Phase::NotFound);
    }

    #[test]
    fn abort_pause_and_bad_frames() {
        let phantom = Phantom { lateral_mm: 5.0, vertical_mm: 3.0, diameter_mm: 31.0, min_depth_mm: 0.0 };
        let mut exam = Exam::new(ExamSettings::default(), Isometry3::identity(), 0.0).unwrap();
        // Frames before the probe settled, NaN frames and frames while paused are ignored.
        exam.on_frame(&phantom.frame(&PoseOffset::default(), 0.0), 0.0);
        assert!(!exam.wants_frames());
        assert!(exam.approaching());
        exam.on_robot(&RobotSample {
            t_s: 0.1,
            pose: Isometry3::identity(),
            speed_m_s: 0.0,
            angular_speed_rad_s: 0.0,
            contact_force_n: 0.2,
        });
        assert!(exam.approaching() && exam.target().force_cap_n < 5.0, "0.2 N is not contact: lowered, gently");
        let z = exam.target().pose.translation.vector.z;
        assert!((z - 0.0015).abs() < 1e-9, "lowered at 15 mm/s: {z} m after 0.1 s");
        exam.on_robot(&RobotSample {
            t_s: 0.2,
            pose: Isometry3::identity(),
            speed_m_s: 0.0,
            angular_speed_rad_s: 0.0,
            contact_force_n: 1.5,
        });
        assert!(!exam.approaching() && exam.level() == 1);
        exam.on_robot(&RobotSample {
            t_s: 0.5,
            pose: exam.target().pose,
            speed_m_s: 0.0,
            angular_speed_rad_s: 0.0,
            contact_force_n: 5.0,
        });
        assert!(exam.wants_frames());
        let nan = AortaSample { t_s: 0.4, detected: true, offset_mm: [f64::NAN, 0.0], ..Default::default() };
        for _ in 0..10 {
            exam.on_frame(&nan, 0.4);
        }
        assert_eq!(exam.level(), 1, "NaN frames complete nothing");
        exam.pause(0.5, "perception silent");
        assert!(exam.paused() && !exam.wants_frames() && exam.phase() == Phase::Paused);
        exam.resume(10.5);
        assert!(!exam.wants_frames(), "the observation restarts with a settle");
        assert!(exam.elapsed_s(10.5) < 1.0, "paused time does not count");
        exam.abort(11.0, "operator pressed abort");
        let r = exam.result().unwrap();
        assert_eq!(r.outcome, Outcome::Aborted);
        assert!(r.failure.as_deref().unwrap().contains("operator"));
        assert!(exam.target().pose.translation.vector.z < 0.0, "retracting");
        let seq = exam.target().seq;
        exam.abort(12.0, "again");
        assert_eq!(exam.target().seq, seq, "a finished exam ignores further aborts");
        assert!(Exam::new(ExamSettings::default(), Isometry3::identity(), f64::NAN).is_err());
    }
}
