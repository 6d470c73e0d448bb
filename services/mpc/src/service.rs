//! The `aorta mpc` process. Today it is the speed-and-separation monitor: from `robot/state` and
//! `humans/capsules` it publishes `mpc/safety` at `rate_hz` — the closest human capsule, the
//! closest points, S_p and the speed limit v_max (zero while the human data are stale). The
//! dual-layer controller that will also command `robot/cmd/twist` is issue #7's remaining part;
//! until then the service commands nothing.

use std::time::Duration;

use aorta_proto::{Topic, v1};
use aorta_runtime::{ConfigError, Node, RuntimeError, ServiceConfig, Shutdown};

use crate::geometry::Capsule;
use crate::monitor::{TrackedCapsule, assess};
use crate::ssm::SeparationSettings;

/// Liveliness name of this service (`alive/mpc`).
pub const NAME: &str = "mpc";

/// Settings of the `[service]` table.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Settings {
    /// `mpc/safety` rate, Hz (the thesis' obstacle updates every 15 ms ≈ 66 Hz).
    pub rate_hz: f64,
    /// Human data older than this are stale (speed limit zero), s.
    pub human_timeout_s: f64,
    /// Robot state older than this is not assessed, s.
    pub robot_timeout_s: f64,
    /// The robot's capsule in the TCP frame (probe and holder along −z), m.
    pub robot_capsule: Capsule,
    /// ISO/TS 15066 protective separation distance parameters.
    pub separation: SeparationSettings,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            rate_hz: 66.0,
            human_timeout_s: 0.2,
            robot_timeout_s: 0.5,
            robot_capsule: Capsule { a: [0.0; 3], b: [0.0, 0.0, -0.15], radius: 0.04 },
            separation: SeparationSettings::default(),
        }
    }
}

impl Settings {
    /// Checks every setting; errors name the key.
    pub fn validate(&self) -> Result<(), String> {
        for (key, v, lo, hi) in [
            ("service.rate_hz", self.rate_hz, 1.0, 1000.0),
            ("service.human_timeout_s", self.human_timeout_s, 0.01, 10.0),
            ("service.robot_timeout_s", self.robot_timeout_s, 0.01, 10.0),
        ] {
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                return Err(format!("{key} = {v} must be within [{lo}, {hi}]"));
            }
        }
        self.robot_capsule.validate("service.robot_capsule")?;
        self.separation.validate().map_err(|e| format!("service.{e}"))
    }
}

fn arr3(v: &Option<v1::Vector3>) -> [f64; 3] {
    v.as_ref().map_or([0.0; 3], |v| [v.x, v.y, v.z])
}

/// The tracked capsules of a `humans/capsules` message (validated by the decoder).
pub fn tracked(m: &v1::HumanState) -> Vec<TrackedCapsule> {
    m.capsules
        .iter()
        .map(|c| {
            let pose = c.pose.as_ref();
            let q = pose.and_then(|p| p.orientation.as_ref()).map_or([1.0, 0.0, 0.0, 0.0], |q| [q.w, q.x, q.y, q.z]);
            TrackedCapsule {
                id: c.id,
                capsule: Capsule { a: arr3(&c.a), b: arr3(&c.b), radius: c.radius },
                position: pose.map_or([0.0; 3], |p| arr3(&p.position)),
                orientation: q,
                velocity: c.velocity.as_ref().map_or([0.0; 3], |t| arr3(&t.linear)),
            }
        })
        .collect()
}

/// The `mpc/safety` message for one robot state among the humans (`None` data: stale).
pub fn safety_status(
    s: &Settings,
    robot: &v1::RobotState,
    humans: Option<&v1::HumanState>,
    seq: u64,
    stamp_ns: u64,
) -> v1::SafetyStatus {
    let pose = robot.ee_pose.as_ref();
    let p = pose.map_or([0.0; 3], |p| arr3(&p.position));
    let q = pose.and_then(|p| p.orientation.as_ref()).map_or([1.0, 0.0, 0.0, 0.0], |q| [q.w, q.x, q.y, q.z]);
    let speed = crate::geometry::norm(robot.ee_twist.as_ref().map_or([0.0; 3], |t| arr3(&t.linear)));
    let capsules = humans.map(tracked).unwrap_or_default();
    let r = assess(&s.robot_capsule, p, q, speed, &capsules, humans.is_none(), &s.separation);
    let v3 = |a: [f64; 3]| Some(v1::Vector3 { x: a[0], y: a[1], z: a[2] });
    v1::SafetyStatus {
        header: Some(v1::Header { stamp_ns, seq, frame_id: "base".into() }),
        human_present: r.human_present,
        closest_capsule_id: r.closest_id,
        min_distance_m: if r.human_present { r.min_distance_m } else { 0.0 },
        closest_point_robot: v3(r.closest_point_robot),
        closest_point_human: v3(r.closest_point_human),
        protective_separation_m: r.protective_separation_m,
        speed_limit_m_s: r.speed_limit_m_s,
        ee_speed_m_s: speed.min(aorta_proto::validate::MAX_LINEAR_SPEED_M_S),
        clamp_count: 0,
    }
}

/// Runs the service until `shutdown`.
pub async fn run(config: ServiceConfig<Settings>, shutdown: Shutdown) -> Result<(), RuntimeError> {
    let s = config.service.clone();
    s.validate().map_err(|e| RuntimeError::Config(ConfigError::Invalid(e)))?;
    let node = Node::start(NAME, &config, shutdown.clone()).await?;
    let (_robot_sub, robot) = node.subscribe_latest::<v1::RobotState>(Topic::RobotState).await?;
    let (_humans_sub, humans) = node.subscribe_latest::<v1::HumanState>(Topic::HumanCapsules).await?;
    let safety = node.publisher::<v1::SafetyStatus>(Topic::SafetyStatus).await?;
    tracing::info!(rate_hz = s.rate_hz, "mpc ready: speed and separation monitor (no twist commands yet)");
    let fresh = |stamp: Option<&v1::Header>, now: u64, timeout_s: f64| {
        stamp.is_some_and(|h| now.saturating_sub(h.stamp_ns) as f64 * 1e-9 <= timeout_s)
    };
    let mut seq = 0u64;
    let period = Duration::from_secs_f64(1.0 / s.rate_hz);
    safety
        .put_every(period, &shutdown, || {
            let now = aorta_runtime::now_ns();
            let state = robot.borrow().clone().filter(|r| fresh(r.header.as_ref(), now, s.robot_timeout_s))?;
            let people = humans.borrow().clone().filter(|h| fresh(h.header.as_ref(), now, s.human_timeout_s));
            seq += 1;
            Some(safety_status(&s, &state, people.as_ref(), seq, now))
        })
        .await;
    node.close().await;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use aorta_proto::validate::Validate;

    #[test]
    fn safety_messages_validate_and_stale_humans_stop_the_robot() {
        let s = Settings::default();
        s.validate().unwrap();
        let robot = v1::RobotState {
            header: Some(v1::Header { stamp_ns: 1, seq: 1, frame_id: "base".into() }),
            ee_pose: Some(v1::Pose {
                position: Some(v1::Vector3 { x: 0.5, y: 0.0, z: 0.3 }),
                orientation: Some(v1::Quaternion { w: 1.0, x: 0.0, y: 0.0, z: 0.0 }),
            }),
            ..Default::default()
        };
        let scenario = sphere_ahead();
        let msg = safety_status(&s, &robot, Some(&scenario), 1, 2);
        msg.validate().unwrap();
        assert!(msg.human_present && msg.closest_capsule_id == 3);
        assert!((msg.min_distance_m - (0.3 - 0.04 - 0.05)).abs() < 1e-9, "{}", msg.min_distance_m);
        assert_eq!(msg.speed_limit_m_s, s.separation.v_cap_mps, "21 cm away: the cap");
        let stale = safety_status(&s, &robot, None, 2, 3);
        stale.validate().unwrap();
        assert!(!stale.human_present && stale.speed_limit_m_s == 0.0);
        let bad = Settings { rate_hz: 0.0, ..Settings::default() };
        assert!(bad.validate().unwrap_err().contains("service.rate_hz"));
    }

    /// A sphere of 5 cm radius 0.3 m ahead of the probe along x.
    fn sphere_ahead() -> v1::HumanState {
        let v = |x, y, z| Some(v1::Vector3 { x, y, z });
        v1::HumanState {
            header: Some(v1::Header { stamp_ns: 1, seq: 1, frame_id: "world".into() }),
            capsules: vec![v1::Capsule {
                id: 3,
                pose: Some(v1::Pose {
                    position: v(0.8, 0.0, 0.3),
                    orientation: Some(v1::Quaternion { w: 1.0, x: 0.0, y: 0.0, z: 0.0 }),
                }),
                a: v(0.0, 0.0, 0.0),
                b: v(0.0, 0.0, 0.0),
                radius: 0.05,
                velocity: Some(v1::Twist { linear: v(-0.25, 0.0, 0.0), angular: v(0.0, 0.0, 0.0) }),
            }],
        }
    }
}
