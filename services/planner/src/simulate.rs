//! The whole exam in-process, in simulated time (`aorta simulate-exam`): the sim robot (URDF
//! kinematics, 1 kHz Cartesian impedance, tissue contact), the ultrasound simulator, the
//! perception model and the planner's [`Exam`] — the libraries the services run, wired without
//! zenoh. Deterministic: the same patient, settings and seed give the same report.

use aorta_perception::segment::Segmenter;
use aorta_robot::control::{Command, Controller, Impedance, Mode, SafetyLimits};
use aorta_robot::driver::{Driver, SimDriver};
use aorta_robot::kinematics::Chain;
use aorta_sim::{Frame, Patient, PatientWorld, ScannerSettings, Simulator};
use nalgebra::{Isometry3, Matrix3, Rotation3, UnitQuaternion, Vector3};
use serde::Serialize;

use crate::PlannerError;
use crate::exam::{AortaSample, Exam, ExamResult, RobotSample};
use crate::settings::ExamSettings;

/// How the simulated exam is set up.
#[derive(Clone, Debug, PartialEq)]
pub struct SimulationSettings {
    /// The exam.
    pub exam: ExamSettings,
    /// Seed of what the operator and the patient vary: where the probe is placed (±5 mm around
    /// the nominal start) and the breathing and heart phase at the start.
    pub seed: u64,
    /// Nominal start: this far cranial of the navel, mm ("a few cm above the belly button").
    pub start_cranial_mm: f64,
    /// Where the navel lies in the robot base frame, m.
    pub navel_m: [f64; 3],
    /// Frame rate of the scanner, Hz.
    pub frame_rate_hz: f64,
    /// The scanner (default: the robot service's, 160 mm deep — 120 mm, which would put
    /// shallow aortas nearer the image centre, cuts the far wall of deep aneurysms off).
    pub scanner: ScannerSettings,
    /// Upper bound of simulated time, s (beyond the exam's own limit: the retract included).
    pub max_sim_s: f64,
    /// Put the MPC between the planner and the robot ([`aorta_mpc::controller`], both layers): the
    /// planner's targets become references, the MPC's twists move the impedance equilibrium.
    pub with_mpc: bool,
}

impl Default for SimulationSettings {
    fn default() -> Self {
        Self {
            exam: ExamSettings::default(),
            seed: 1,
            start_cranial_mm: 30.0,
            navel_m: [0.55, 0.0, 0.25],
            frame_rate_hz: 30.0,
            scanner: ScannerSettings::default(),
            max_sim_s: 600.0,
            with_mpc: false,
        }
    }
}

/// A pose in the patient frame of `aorta.patient.v1`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct PatientPose {
    /// TCP position, mm.
    pub position_mm: [f64; 3],
    /// Probe orientation `(w, x, y, z)`.
    pub quaternion: [f64; 4],
}

/// One sweep section in the report.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct SweepRow {
    /// Cranio-caudal position of the section (patient y), mm.
    pub y_mm: f64,
    /// Obliquity-corrected diameter, mm (`null` when not detected).
    pub diameter_minor_mm: Option<f64>,
}

/// What the simulator knows and the exam does not: the ground truth at the measured section.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Truth {
    /// True outer diameter at the measured section (at rest), mm.
    pub diameter_mm: f64,
    /// Where the measured section cuts the centreline (patient y), mm.
    pub section_y_mm: f64,
    /// Largest true diameter along the whole aorta, mm.
    pub max_diameter_mm: f64,
    /// Where it is (patient y), mm.
    pub max_diameter_y_mm: f64,
    /// The class of the largest true diameter.
    pub classification: &'static str,
}

/// `report.json` of `aorta simulate-exam`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SimReport {
    /// The patient's pseudonym.
    pub patient_id: String,
    /// The aorta was found and measured.
    pub detected: bool,
    /// Minimum-enclosing-circle diameter (the thesis' measurement), mm.
    pub diameter_mm: Option<f64>,
    /// Obliquity-corrected diameter (ellipse minor axis), mm.
    pub diameter_minor_mm: Option<f64>,
    /// Screening class of the largest measured diameter.
    pub classification: Option<&'static str>,
    /// The report's recommendation.
    pub recommendation: Option<&'static str>,
    /// Grid points observed.
    pub level1_iterations: usize,
    /// APF steps.
    pub level2_iterations: usize,
    /// Grid layers explored.
    pub layers_used: usize,
    /// Aorta centre to image centre at the measuring pose, mm.
    pub final_offset_mm: Option<f64>,
    /// Simulated exam time, motion and settling included, s.
    pub exam_time_s: f64,
    /// Largest contact force, N.
    pub max_force_n: f64,
    /// The measuring pose (TCP), patient frame.
    pub measurement_pose: Option<PatientPose>,
    /// The sweep's sections.
    pub sweep: Vec<SweepRow>,
    /// Largest diameter of the sweep, mm.
    pub max_diameter_mm: Option<f64>,
    /// Where it was (patient y), mm.
    pub max_diameter_y_mm: Option<f64>,
    /// Why the exam ended without a measurement.
    pub failure: Option<String>,
    /// Level-2 cost per iteration (the first value is at detection).
    pub costs: Vec<f64>,
    /// Detection lost and level 1 restarted.
    pub restarts: usize,
    /// Ground truth from the simulator.
    pub truth: Truth,
    /// The seed.
    pub seed: u64,
    /// Every observation of the exam.
    pub observations: Vec<crate::exam::ObservationRecord>,
    /// The MPC's statistics (`--with-mpc`).
    pub mpc: Option<MpcSummary>,
}

/// What the MPC did in a simulated exam (it runs without a clock, so no solve times: those are
/// `aorta bench mpc`'s).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct MpcSummary {
    /// Layer-2 solves (one per T₂).
    pub solves: u64,
    /// Last-resort clamps to v_max.
    pub clamps: u64,
    /// Fastest commanded speed, m/s.
    pub max_speed_m_s: f64,
}

/// A simulated exam: the report, the planner's result and the last measuring frame.
pub struct SimulatedExam {
    /// `report.json`.
    pub report: SimReport,
    /// The planner's own result.
    pub result: ExamResult,
    /// The last frame measured at the measuring pose, with its measurement.
    pub best_frame: Option<(Frame, aorta_perception::segment::Measurement)>,
}

/// Progress of a running simulation, for a progress line.
#[derive(Clone, Copy, Debug)]
pub struct SimProgress {
    /// Simulated time, s.
    pub t_s: f64,
    /// Frames rendered and measured.
    pub frames: usize,
}

/// A splitmix64 step: the placement jitter needs two uniform numbers, not a generator crate.
fn uniform(state: &mut u64) -> f64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
}

/// The TCP pose in the patient frame.
fn patient_pose(world: &PatientWorld, tcp: &Isometry3<f64>) -> PatientPose {
    let p = world.to_patient_mm(&tcp.translation.vector);
    let probe = world.sim_probe_pose(tcp, 0.0);
    let r = &probe.rotation;
    let m = Matrix3::new(r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2]);
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m));
    PatientPose { position_mm: [p.x, p.y, p.z], quaternion: [q.w, q.i, q.j, q.k] }
}

/// The largest true diameter along the centreline and where it is.
fn true_maximum(patient: &Patient) -> (f64, f64) {
    let c = &patient.aorta.centerline_mm;
    let (y0, y1) = (c[0][1], c[c.len() - 1][1]);
    (0..=400)
        .map(|i| y0 + (y1 - y0) * f64::from(i) / 400.0)
        .map(|y| (patient.aorta_diameter(y), y))
        .fold((0.0, 0.0), |a, b| if b.0 > a.0 { b } else { a })
}

/// Runs one exam on `patient`. `progress` is called about once per simulated second.
pub fn simulate_exam(
    patient: &Patient,
    segmenter: &mut Segmenter,
    settings: &SimulationSettings,
    progress: &mut dyn FnMut(SimProgress),
) -> Result<SimulatedExam, PlannerError> {
    settings.exam.validate()?;
    if !(settings.frame_rate_hz.is_finite() && (1.0..=200.0).contains(&settings.frame_rate_hz)) {
        return Err(PlannerError::Settings(format!(
            "frame_rate_hz must be within [1, 200], got {}",
            settings.frame_rate_hz
        )));
    }
    let world = PatientWorld::new(patient.clone(), Vector3::from(settings.navel_m));
    let mut rng = settings.seed ^ 0xA0E7_A000;
    let jitter = [uniform(&mut rng) * 10.0 - 5.0, uniform(&mut rng) * 10.0 - 5.0];
    // The breathing and heart phase at the start: up to one breath into the cycle.
    let t0 = uniform(&mut rng) * patient.breathing.period_s;
    let start = world.probe_pose_above(jitter[0], settings.start_cranial_mm + jitter[1], 0.0);
    let chain =
        Chain::from_urdf_str(aorta_robot::KUKA_URDF, "probe_tcp").map_err(|e| PlannerError::Sim(e.to_string()))?;
    let limits = SafetyLimits { force_cap_n: settings.exam.force_cap_n.min(20.0), ..SafetyLimits::default() };
    let seed_q = vec![0.0, 0.6, 0.0, -1.4, 0.0, 1.0, 0.0];
    let controller =
        Controller::at_home(limits, chain, seed_q, &start).map_err(|e| PlannerError::Sim(e.to_string()))?;
    let mut driver = SimDriver::new(controller, world);
    let mut sim = Simulator::new(settings.scanner.clone()).map_err(|e| PlannerError::Sim(e.to_string()))?;
    let mut exam = Exam::new(settings.exam.clone(), start, t0)?;

    let dt = 1e-3;
    let frame_every = (1.0 / settings.frame_rate_hz / dt).round().max(1.0) as u64;
    let mut commanded = 0u64;
    let mut frames = 0usize;
    let mut best_frame = None;
    let mut measured_at = None;
    let mut tick = 0u64;
    let mut t = t0;
    let mut finished_at = None;
    // `--with-mpc`: the planner's reference every 0.1 s, both MPC layers every T₂ (layer 1 on each
    // new set of inputs, as the service's thread does), the twist to the robot — the code the
    // `aorta mpc` service runs, without a clock (deterministic; solve times are `aorta bench
    // mpc`'s). Nobody in the cell: the speed limit is the cap.
    let control = aorta_mpc::controller::ControlSettings::default();
    let mut mpc = settings
        .with_mpc
        .then(|| (aorta_mpc::controller::Layer1::new(control), aorta_mpc::controller::Layer2::new(control)));
    let mpc_every = (control.t2_s / dt).round() as u64;
    let reference_every = (0.1 / dt).round() as u64;
    let mut reference = None;
    let mut commanded_cap_n = None;
    let mut mpc_stats = MpcSummary { solves: 0, clamps: 0, max_speed_m_s: 0.0 };
    let mut twist_seq = 0u64;
    while t - t0 < settings.max_sim_s {
        let target = *exam.target();
        if let Some((layer1, layer2)) = mpc.as_mut() {
            let eq = driver.controller().equilibrium();
            if commanded_cap_n != Some(target.force_cap_n) {
                // The force cap changes at the current equilibrium: the pose does not jump.
                commanded_cap_n = Some(target.force_cap_n);
                let cmd = Command::Impedance {
                    pose: eq,
                    impedance: Impedance::default(),
                    force_cap_n: target.force_cap_n,
                    stamp_s: t,
                    seq: target.seq,
                };
                if let Err(e) = driver.command(cmd, t) {
                    exam.abort(t, &format!("robot refused the force cap: {e}"));
                }
            }
            if tick.is_multiple_of(reference_every) {
                let msg = crate::reference::reference_to(&eq, &target.pose, (t * 1e9) as u64, tick);
                reference = Some(aorta_mpc::service::timed_reference(&msg));
            }
            if tick.is_multiple_of(mpc_every)
                && let Some(r) = reference.clone()
            {
                let tcp = driver.output().arm.pose;
                let (p, q) = (eq.translation.vector, eq.rotation);
                let (pt, qt) = (tcp.translation.vector, tcp.rotation);
                let (p, q) = ([p.x, p.y, p.z], [q.w, q.i, q.j, q.k]);
                let inputs = aorta_mpc::controller::ControlInputs {
                    now_s: t,
                    p,
                    q,
                    robot_capsule: aorta_mpc::controller::capsule_at_tcp(
                        &aorta_mpc::service::Settings::default().robot_capsule,
                        p,
                        q,
                        [pt.x, pt.y, pt.z],
                        [qt.w, qt.i, qt.j, qt.k],
                    ),
                    obstacle: None,
                    v_max: aorta_mpc::ssm::SeparationSettings::default().v_cap_mps,
                    reference: r,
                };
                let plan = layer1.plan(&inputs, &aorta_mpc::solver::NoClock);
                let c = layer2.command(&inputs, Some(&plan), &aorta_mpc::solver::NoClock);
                mpc_stats.solves += 1;
                mpc_stats.clamps = layer2.clamps;
                mpc_stats.max_speed_m_s = mpc_stats.max_speed_m_s.max(Vector3::from(c.linear).norm());
                twist_seq += 1;
                let cmd = Command::Twist {
                    linear: Vector3::from(c.linear),
                    angular: Vector3::from(c.angular),
                    stamp_s: t,
                    seq: twist_seq,
                };
                if let Err(e) = driver.command(cmd, t) {
                    exam.abort(t, &format!("robot refused the MPC's twist: {e}"));
                }
            }
        } else if target.seq != commanded {
            commanded = target.seq;
            let cmd = Command::Impedance {
                pose: target.pose,
                impedance: Impedance::default(),
                force_cap_n: target.force_cap_n,
                stamp_s: t,
                seq: target.seq,
            };
            if let Err(e) = driver.command(cmd, t) {
                exam.abort(t, &format!("robot refused the target: {e}"));
            }
        }
        tick += 1;
        t = t0 + tick as f64 * dt;
        driver.step(t, dt);
        let out = driver.output();
        if matches!(out.mode, Mode::Hold | Mode::EStop) && !exam.phase().finished() {
            let faults = out.faults.join(", ");
            exam.abort(t, &format!("robot holds ({faults})"));
        }
        if tick.is_multiple_of(10) {
            let arm = &out.arm;
            exam.on_robot(&RobotSample {
                t_s: t,
                pose: arm.pose,
                speed_m_s: arm.linear_velocity.norm(),
                angular_speed_rad_s: arm.angular_velocity.norm(),
                contact_force_n: arm.contact_force.norm(),
            });
        }
        if tick.is_multiple_of(frame_every) && exam.wants_frames() {
            let out_pose = driver.output().arm.pose;
            let Some((pose, force)) = driver.scan_input(t) else {
                return Err(PlannerError::Sim("the sim driver gave no probe pose".into()));
            };
            let frame = sim.render_patient(patient, &pose, force, t);
            let m = segmenter
                .measure(&frame.pixels, frame.width, frame.height, frame.mm_per_px)
                .map_err(|e| PlannerError::Sim(format!("perception: {e}")))?;
            frames += 1;
            // The measuring frames: those the exam takes while it measures (the frame that
            // completes an observation may already see the next phase).
            let measuring = exam.phase() == crate::exam::Phase::Measuring;
            exam.on_frame(
                &AortaSample {
                    t_s: t,
                    detected: m.detected,
                    offset_mm: m.offset_mm,
                    mec_diameter_mm: m.diameter_mm,
                    minor_diameter_mm: m.diameter_minor_mm,
                },
                t,
            );
            if m.detected && measuring {
                best_frame = Some((frame, m));
                measured_at = Some((out_pose, pose, force, t));
            }
        }
        exam.poll(t);
        if tick.is_multiple_of(1000) {
            progress(SimProgress { t_s: t - t0, frames });
        }
        if exam.phase().finished() {
            let end = *finished_at.get_or_insert(t);
            // Let the retract settle so the record shows the force released.
            if t - end > 1.0 {
                break;
            }
        }
    }
    let Some(result) = exam.result().cloned() else {
        return Err(PlannerError::Sim(format!(
            "the exam did not end within {:.0} s of simulated time",
            settings.max_sim_s
        )));
    };
    let world = driver.world();
    let (true_max, true_max_y) = true_maximum(patient);
    // The truth at the section the measuring frames were taken at (actual probe pose and force).
    let (measured_tcp, section_y, true_d) = match (result.measurement_pose, measured_at) {
        (Some(_), Some((tcp, probe, force, t_frame))) => {
            let s = sim.section(patient, &probe, force, t_frame);
            (Some(tcp), s.centerline_y_mm, patient.aorta_diameter(s.centerline_y_mm))
        }
        _ => (None, f64::NAN, f64::NAN),
    };
    let sweep_y = |offset: &crate::exam::PoseOffset| world.to_patient_mm(&offset.apply(&start).translation.vector).y;
    let report = SimReport {
        patient_id: patient.id.clone(),
        detected: result.minor_diameter_mm.is_some(),
        diameter_mm: result.mec_diameter_mm,
        diameter_minor_mm: result.minor_diameter_mm,
        classification: result.classification.map(|c| c.name()),
        recommendation: result.classification.map(|c| c.recommendation()),
        level1_iterations: result.level1_iterations,
        level2_iterations: result.level2_iterations,
        layers_used: result.layers_used,
        final_offset_mm: result.final_offset_mm,
        exam_time_s: result.finished_s - result.started_s,
        max_force_n: result.max_force_n,
        measurement_pose: measured_tcp.map(|p| patient_pose(world, &p)),
        sweep: result
            .sweep
            .iter()
            .map(|s| SweepRow { y_mm: sweep_y(&s.pose), diameter_minor_mm: s.detected.then_some(s.diameter_minor_mm) })
            .collect(),
        max_diameter_mm: result.max_diameter_mm,
        max_diameter_y_mm: result
            .sweep
            .iter()
            .filter(|s| s.detected && Some(s.diameter_minor_mm) == result.max_diameter_mm)
            .map(|s| sweep_y(&s.pose))
            .next(),
        failure: result.failure.clone(),
        costs: result.costs.clone(),
        restarts: result.restarts,
        truth: Truth {
            diameter_mm: true_d,
            section_y_mm: section_y,
            max_diameter_mm: true_max,
            max_diameter_y_mm: true_max_y,
            classification: aorta_sim::cohort::classify(true_max),
        },
        seed: settings.seed,
        observations: result.observations.clone(),
        mpc: settings.with_mpc.then_some(mpc_stats),
    };
    Ok(SimulatedExam { report, result, best_frame })
}
