//! The MPC in the simulated cell: the planner's reference every 0.1 s, both layers every T₂
//! (layer 1 on each new set of inputs, as the service's thread does), the twist to the robot —
//! the code the `aorta mpc` service runs, without a clock (deterministic; solve times are `aorta
//! bench mpc`'s). Nobody is in the cell: the speed limit is the cap.

use aorta_mpc::controller::{ControlInputs, ControlSettings, Layer1, Layer2, ReferenceSample, TimedReference};
use aorta_planner::reference::{PERIOD_S, straight_line};
use aorta_robot::control::Command;
use nalgebra::{Isometry3, Vector3};
use serde::Serialize;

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

/// Both MPC layers between the planner and the simulated robot.
pub struct MpcLoop {
    layer1: Layer1,
    layer2: Layer2,
    every_ticks: u64,
    reference: Option<TimedReference>,
    summary: MpcSummary,
    twist_seq: u64,
}

impl Default for MpcLoop {
    /// Both layers with the service's default settings.
    fn default() -> Self {
        let control = ControlSettings::default();
        MpcLoop {
            layer1: Layer1::new(control),
            layer2: Layer2::new(control),
            every_ticks: (control.t2_s / 1e-3).round() as u64,
            reference: None,
            summary: MpcSummary { solves: 0, clamps: 0, max_speed_m_s: 0.0 },
            twist_seq: 0,
        }
    }
}

impl MpcLoop {
    /// A new planner reference from `from` to `to`, stamped at `t_s` as the wire would stamp it
    /// (whole nanoseconds).
    pub fn reference(&mut self, from: &Isometry3<f64>, to: &Isometry3<f64>, t_s: f64) {
        let stamp_ns = (t_s * 1e9) as u64;
        let samples = straight_line(from, to)
            .iter()
            .map(|s| {
                let (p, v, w) = (s.pose.translation.vector, s.linear, s.angular);
                ReferenceSample { p: [p.x, p.y, p.z], v: [v.x, v.y, v.z], w: [w.x, w.y, w.z] }
            })
            .collect();
        self.reference = Some(TimedReference { start_s: stamp_ns as f64 * 1e-9, period_s: PERIOD_S, samples });
    }

    /// Both layers at robot tick `tick` when a T₂ period starts and a reference is known: the
    /// twist that moves the equilibrium.
    pub fn cycle(
        &mut self,
        equilibrium: &Isometry3<f64>,
        tcp: &Isometry3<f64>,
        tick: u64,
        t_s: f64,
    ) -> Option<Command> {
        if !tick.is_multiple_of(self.every_ticks) {
            return None;
        }
        let reference = self.reference.clone()?;
        let (p, q) = (equilibrium.translation.vector, equilibrium.rotation);
        let (pt, qt) = (tcp.translation.vector, tcp.rotation);
        let (p, q) = ([p.x, p.y, p.z], [q.w, q.i, q.j, q.k]);
        let inputs = ControlInputs {
            now_s: t_s,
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
            reference,
        };
        let plan = self.layer1.plan(&inputs, &aorta_mpc::solver::NoClock);
        let c = self.layer2.command(&inputs, Some(&plan), &aorta_mpc::solver::NoClock);
        self.summary.solves += 1;
        self.summary.clamps = self.layer2.clamps;
        self.summary.max_speed_m_s = self.summary.max_speed_m_s.max(Vector3::from(c.linear).norm());
        self.twist_seq += 1;
        Some(Command::Twist {
            linear: Vector3::from(c.linear),
            angular: Vector3::from(c.angular),
            stamp_s: t_s,
            seq: self.twist_seq,
        })
    }

    /// What the MPC did so far.
    pub fn summary(&self) -> MpcSummary {
        self.summary
    }
}
