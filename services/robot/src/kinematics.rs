//! Serial-chain kinematics from URDF: forward kinematics, the geometric Jacobian,
//! damped-least-squares differential IK with joint limits and a null-space term, manipulability.
//!
//! Works for any root→tip chain of revolute, continuous, prismatic and fixed joints (`origin`
//! xyz/rpy, `axis`); floating and planar joints are refused. Quantities are in the chain root's
//! frame, metres and radians. The Jacobian is geometric, at the tip origin, rows linear then
//! angular: column i is `[zᵢ × (p_tip − pᵢ); zᵢ]` for a revolute joint and `[zᵢ; 0]` for a
//! prismatic one (zᵢ the joint axis, pᵢ its origin, in the root frame).

use std::path::Path;

use nalgebra::{DMatrix, DVector, Isometry3, Matrix6, Translation3, Unit, UnitQuaternion, Vector3, Vector6};

/// Why a chain could not be built or evaluated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum KinematicsError {
    /// The URDF did not parse.
    #[error("URDF: {0}")]
    Urdf(String),
    /// The tip link is not in the model.
    #[error("unknown link {0:?}")]
    UnknownLink(String),
    /// A joint on the chain is of a type serial-chain kinematics cannot handle.
    #[error("joint {joint:?} has unsupported type {kind} (revolute, continuous, prismatic, fixed only)")]
    Unsupported {
        /// Joint name.
        joint: String,
        /// Its type.
        kind: String,
    },
    /// The model is not a tree (a link with two parents, or a cycle).
    #[error("link {0:?} has more than one parent joint (not a tree)")]
    NotATree(String),
    /// A joint has a zero or non-finite axis or origin.
    #[error("joint {0:?} has an invalid origin or axis")]
    BadJoint(String),
    /// The joint vector has the wrong length.
    #[error("expected {expected} joint values (movable joints of the chain: {names}), got {got}")]
    WrongJointCount {
        /// Movable joints in the chain.
        expected: usize,
        /// Values given.
        got: usize,
        /// Their names, in order.
        names: String,
    },
    /// A joint value is NaN or infinite.
    #[error("joint value {index} is not finite")]
    NonFinite {
        /// Index in the joint vector.
        index: usize,
    },
}

/// Kind of one joint of a chain, with its limits.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum JointKind {
    /// Rotation about the axis within `[lower, upper]` rad.
    Revolute {
        /// Lower limit, rad.
        lower: f64,
        /// Upper limit, rad.
        upper: f64,
    },
    /// Unlimited rotation about the axis.
    Continuous,
    /// Translation along the axis within `[lower, upper]` m.
    Prismatic {
        /// Lower limit, m.
        lower: f64,
        /// Upper limit, m.
        upper: f64,
    },
    /// No motion.
    Fixed,
}

impl JointKind {
    /// Whether the joint contributes a joint value (every kind but fixed).
    pub fn is_movable(self) -> bool {
        !matches!(self, JointKind::Fixed)
    }

    /// Limits (±∞ for continuous joints).
    pub fn limits(self) -> (f64, f64) {
        match self {
            JointKind::Revolute { lower, upper } | JointKind::Prismatic { lower, upper } => (lower, upper),
            JointKind::Continuous => (f64::NEG_INFINITY, f64::INFINITY),
            JointKind::Fixed => (0.0, 0.0),
        }
    }
}

/// One joint of a chain.
#[derive(Clone, Debug)]
pub struct ChainJoint {
    /// Joint name.
    pub name: String,
    /// Type and limits.
    pub kind: JointKind,
    /// Pose of the joint frame in the parent link frame.
    pub origin: Isometry3<f64>,
    /// Axis in the joint frame (a fixed joint's is ignored, as the URDF spec says: x here).
    pub axis: Unit<Vector3<f64>>,
    /// The link this joint moves (its child).
    pub child: String,
}

/// A root→tip serial chain.
#[derive(Clone, Debug)]
pub struct Chain {
    joints: Vec<ChainJoint>,
    movable: Vec<usize>,
    limits: Vec<(f64, f64)>,
    root: String,
    tip: String,
}

fn iso(xyz: [f64; 3], rpy: [f64; 3]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(xyz[0], xyz[1], xyz[2]),
        UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
    )
}

impl Chain {
    /// Parses a URDF file and extracts the chain from its root to `tip`.
    pub fn from_urdf_file(path: &Path, tip: &str) -> Result<Chain, KinematicsError> {
        let text =
            std::fs::read_to_string(path).map_err(|e| KinematicsError::Urdf(format!("{}: {e}", path.display())))?;
        Self::from_urdf_str(&text, tip).map_err(|e| match e {
            KinematicsError::Urdf(m) => KinematicsError::Urdf(format!("{}: {m}", path.display())),
            other => other,
        })
    }

    /// Parses URDF text and extracts the chain from its root to `tip`.
    pub fn from_urdf_str(xml: &str, tip: &str) -> Result<Chain, KinematicsError> {
        let robot = urdf_rs::read_from_string(xml).map_err(|e| KinematicsError::Urdf(e.to_string()))?;
        if !robot.links.iter().any(|l| l.name == tip) {
            return Err(KinematicsError::UnknownLink(tip.to_owned()));
        }
        let mut chain = Vec::new();
        let mut link = tip.to_owned();
        let mut seen = std::collections::HashSet::new();
        loop {
            let mut parents = robot.joints.iter().filter(|j| j.child.link == link);
            let Some(j) = parents.next() else { break };
            if parents.next().is_some() || !seen.insert(link.clone()) {
                return Err(KinematicsError::NotATree(link));
            }
            let kind = match j.joint_type {
                urdf_rs::JointType::Revolute => JointKind::Revolute { lower: j.limit.lower, upper: j.limit.upper },
                urdf_rs::JointType::Continuous => JointKind::Continuous,
                urdf_rs::JointType::Prismatic => JointKind::Prismatic { lower: j.limit.lower, upper: j.limit.upper },
                urdf_rs::JointType::Fixed => JointKind::Fixed,
                ref other => {
                    return Err(KinematicsError::Unsupported {
                        joint: j.name.clone(),
                        kind: format!("{other:?}").to_lowercase(),
                    });
                }
            };
            let xyz = *j.origin.xyz;
            let rpy = *j.origin.rpy;
            // A fixed joint's axis means nothing (URDF spec); published models write `0 0 0`.
            let axis = if kind == JointKind::Fixed { Vector3::x() } else { Vector3::from(*j.axis.xyz) };
            if !(xyz.iter().chain(&rpy).all(|v| v.is_finite()) && axis.iter().all(|v| v.is_finite()))
                || axis.norm() < 1e-9
            {
                return Err(KinematicsError::BadJoint(j.name.clone()));
            }
            if let JointKind::Revolute { lower, upper } | JointKind::Prismatic { lower, upper } = kind
                && !(lower.is_finite() && upper.is_finite() && lower <= upper)
            {
                return Err(KinematicsError::BadJoint(j.name.clone()));
            }
            chain.push(ChainJoint {
                name: j.name.clone(),
                kind,
                origin: iso(xyz, rpy),
                axis: Unit::new_normalize(axis),
                child: link.clone(),
            });
            link = j.parent.link.clone();
        }
        chain.reverse();
        let movable: Vec<usize> =
            chain.iter().enumerate().filter(|(_, j)| j.kind.is_movable()).map(|(i, _)| i).collect();
        let limits = movable.iter().map(|&i| chain[i].kind.limits()).collect();
        Ok(Chain { joints: chain, movable, limits, root: link, tip: tip.to_owned() })
    }

    /// Number of movable joints.
    pub fn dof(&self) -> usize {
        self.movable.len()
    }

    /// Root link name.
    pub fn root(&self) -> &str {
        &self.root
    }

    /// Tip link name.
    pub fn tip(&self) -> &str {
        &self.tip
    }

    /// Names of the movable joints, root to tip (the order of every joint vector).
    pub fn joint_names(&self) -> Vec<&str> {
        self.movable.iter().map(|&i| self.joints[i].name.as_str()).collect()
    }

    /// Limits of the movable joints, root to tip.
    pub fn limits(&self) -> &[(f64, f64)] {
        &self.limits
    }

    /// Every joint of the chain (fixed ones included), root to tip.
    pub fn joints(&self) -> &[ChainJoint] {
        &self.joints
    }

    fn check(&self, q: &[f64]) -> Result<(), KinematicsError> {
        if q.len() != self.dof() {
            return Err(KinematicsError::WrongJointCount {
                expected: self.dof(),
                got: q.len(),
                names: self.joint_names().join(", "),
            });
        }
        if let Some(index) = q.iter().position(|v| !v.is_finite()) {
            return Err(KinematicsError::NonFinite { index });
        }
        Ok(())
    }

    /// Walks the chain, calling `visit(k, joint_origin_in_root, axis_in_root)` for movable
    /// joint k and `moved(joint, child_pose_in_root)` after every joint; returns the tip pose.
    fn walk<'a>(
        &'a self,
        q: &[f64],
        mut visit: impl FnMut(usize, Vector3<f64>, Vector3<f64>, bool),
        mut moved: impl FnMut(&'a ChainJoint, &Isometry3<f64>),
    ) -> Isometry3<f64> {
        let mut t = Isometry3::identity();
        let mut k = 0;
        for j in &self.joints {
            t *= j.origin;
            match j.kind {
                JointKind::Fixed => {}
                JointKind::Revolute { .. } | JointKind::Continuous => {
                    visit(k, t.translation.vector, t.rotation * j.axis.into_inner(), true);
                    t *= UnitQuaternion::from_axis_angle(&j.axis, q[k]);
                    k += 1;
                }
                JointKind::Prismatic { .. } => {
                    visit(k, t.translation.vector, t.rotation * j.axis.into_inner(), false);
                    t *= Translation3::from(j.axis.into_inner() * q[k]);
                    k += 1;
                }
            }
            moved(j, &t);
        }
        t
    }

    /// The pose of every link of the chain in the root frame, root first, then each joint's
    /// child (the URDF link frames).
    pub fn link_poses(&self, q: &[f64]) -> Result<Vec<(&str, Isometry3<f64>)>, KinematicsError> {
        self.check(q)?;
        let mut out = Vec::with_capacity(self.joints.len() + 1);
        out.push((self.root.as_str(), Isometry3::identity()));
        self.walk(q, |_, _, _, _| {}, |j, t| out.push((j.child.as_str(), *t)));
        Ok(out)
    }

    /// Pose of the tip in the root frame.
    pub fn fk(&self, q: &[f64]) -> Result<Isometry3<f64>, KinematicsError> {
        self.check(q)?;
        Ok(self.walk(q, |_, _, _, _| {}, |_, _| {}))
    }

    /// Tip pose and geometric Jacobian (6 × dof) at `q`, written into `jacobian`.
    pub fn fk_jacobian(&self, q: &[f64], jacobian: &mut DMatrix<f64>) -> Result<Isometry3<f64>, KinematicsError> {
        self.check(q)?;
        let n = self.dof();
        if jacobian.shape() != (6, n) {
            *jacobian = DMatrix::zeros(6, n);
        }
        let mut axes = [(Vector3::zeros(), Vector3::zeros(), true); 32];
        let mut heap = Vec::new();
        let tip = self.walk(
            q,
            |k, p, z, rev| {
                if k < axes.len() {
                    axes[k] = (p, z, rev);
                } else {
                    heap.push((p, z, rev));
                }
            },
            |_, _| {},
        );
        let pt = tip.translation.vector;
        for k in 0..n {
            let (p, z, revolute) = if k < axes.len() { axes[k] } else { heap[k - axes.len()] };
            let (lin, ang) = if revolute { (z.cross(&(pt - p)), z) } else { (z, Vector3::zeros()) };
            for r in 0..3 {
                jacobian[(r, k)] = lin[r];
                jacobian[(r + 3, k)] = ang[r];
            }
        }
        Ok(tip)
    }

    /// Geometric Jacobian (6 × dof).
    pub fn jacobian(&self, q: &[f64]) -> Result<DMatrix<f64>, KinematicsError> {
        let mut j = DMatrix::zeros(6, self.dof());
        self.fk_jacobian(q, &mut j)?;
        Ok(j)
    }

    /// Yoshikawa manipulability `√det(J Jᵀ)`.
    pub fn manipulability(&self, q: &[f64]) -> Result<f64, KinematicsError> {
        let j = self.jacobian(q)?;
        Ok((&j * j.transpose()).determinant().max(0.0).sqrt())
    }
}

/// Settings of [`IkSolver`].
#[derive(Clone, Debug, PartialEq)]
pub struct IkSettings {
    /// Iteration limit.
    pub max_iterations: usize,
    /// Converged when the position error is below this, m.
    pub position_tolerance_m: f64,
    /// … and the orientation error below this, rad.
    pub orientation_tolerance_rad: f64,
    /// Largest damping λ₀ of the least-squares step (`Jᵀ(JJᵀ + λ²I)⁻¹`), used at singularities.
    pub damping: f64,
    /// Manipulability below which damping is applied.
    pub singularity_threshold: f64,
    /// Gain of the null-space motion towards the middle of the joint ranges.
    pub nullspace_gain: f64,
    /// Largest joint change per iteration, rad or m.
    pub max_step: f64,
}

impl Default for IkSettings {
    fn default() -> Self {
        Self {
            max_iterations: 200,
            position_tolerance_m: 1e-5,
            orientation_tolerance_rad: 1e-4,
            damping: 0.05,
            singularity_threshold: 0.01,
            nullspace_gain: 0.05,
            max_step: 0.2,
        }
    }
}

impl IkSettings {
    /// Checks the settings.
    pub fn validate(&self) -> Result<(), String> {
        let ok = self.max_iterations > 0
            && [
                self.position_tolerance_m,
                self.orientation_tolerance_rad,
                self.damping,
                self.max_step,
                self.singularity_threshold,
            ]
            .iter()
            .all(|v| v.is_finite() && *v > 0.0)
            && self.nullspace_gain.is_finite()
            && self.nullspace_gain >= 0.0;
        if ok { Ok(()) } else { Err("IK settings must be finite and positive".into()) }
    }
}

/// Result of one IK solve.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IkStatus {
    /// Iterations used.
    pub iterations: usize,
    /// Final position error, m.
    pub position_error_m: f64,
    /// Final orientation error, rad.
    pub orientation_error_rad: f64,
    /// Whether both tolerances were met.
    pub converged: bool,
}

/// Damped-least-squares differential IK (singularity-adaptive damping) with joint limits and a null-space term; the
/// workspace is allocated once per chain size and reused.
pub struct IkSolver {
    settings: IkSettings,
    jacobian: DMatrix<f64>,
    /// Joint step.
    dq: DVector<f64>,
    /// Null-space preference (towards mid-range).
    z: DVector<f64>,
    /// Its task-space component mapped back, `J⁺ J z`.
    proj: DVector<f64>,
}

/// Pose error `[p* − p; θ·k]` with θ·k the axis-angle of `R* Rᵀ` (root frame).
fn pose_error(target: &Isometry3<f64>, current: &Isometry3<f64>) -> Vector6<f64> {
    let dp = target.translation.vector - current.translation.vector;
    let dr = (target.rotation * current.rotation.inverse()).scaled_axis();
    Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
}

impl IkSolver {
    /// A solver for chains of `dof` joints.
    pub fn new(settings: IkSettings, dof: usize) -> Result<IkSolver, String> {
        settings.validate()?;
        Ok(IkSolver {
            settings,
            jacobian: DMatrix::zeros(6, dof),
            dq: DVector::zeros(dof),
            z: DVector::zeros(dof),
            proj: DVector::zeros(dof),
        })
    }

    /// Solves for joint values reaching `target`, starting at `q` (updated in place, always
    /// within the joint limits).
    pub fn solve(
        &mut self,
        chain: &Chain,
        target: &Isometry3<f64>,
        q: &mut [f64],
    ) -> Result<IkStatus, KinematicsError> {
        chain.check(q)?;
        let n = chain.dof();
        let limits = chain.limits();
        if self.dq.len() != n {
            self.jacobian = DMatrix::zeros(6, n);
            self.dq = DVector::zeros(n);
            self.z = DVector::zeros(n);
            self.proj = DVector::zeros(n);
        }
        for (k, v) in q.iter_mut().enumerate() {
            *v = v.clamp(limits[k].0, limits[k].1);
        }
        let s = self.settings.clone();
        let mut status = IkStatus {
            iterations: 0,
            position_error_m: f64::INFINITY,
            orientation_error_rad: f64::INFINITY,
            converged: false,
        };
        for it in 0..=s.max_iterations {
            let pose = chain.fk_jacobian(q, &mut self.jacobian)?;
            let e = pose_error(target, &pose);
            status.position_error_m = e.fixed_rows::<3>(0).norm();
            status.orientation_error_rad = e.fixed_rows::<3>(3).norm();
            status.iterations = it;
            if status.position_error_m < s.position_tolerance_m
                && status.orientation_error_rad < s.orientation_tolerance_rad
            {
                status.converged = true;
                break;
            }
            if it == s.max_iterations {
                break;
            }
            let j = &self.jacobian;
            // J Jᵀ (6×6) without a temporary: the loop runs every control period.
            let jjt0 = Matrix6::from_fn(|r, c| (0..n).map(|k| j[(r, k)] * j[(c, k)]).sum::<f64>());
            // Damping only near singularities (Nakamura & Hanafusa): λ² = λ₀²(1 − w/w₀)² below
            // the manipulability threshold w₀, so away from them the step and the null-space
            // projection are exact and convergence is fast.
            let w = jjt0.determinant().max(0.0).sqrt();
            // The damping also shrinks with the error (Levenberg–Marquardt): close to the target
            // the steps are small anyway, and undamped steps converge even near a singularity.
            let near = (e.norm() / 1e-2).clamp(1e-6, 1.0);
            let lambda2 = if w < s.singularity_threshold {
                s.damping * s.damping * (1.0 - w / s.singularity_threshold).powi(2) * near
            } else {
                1e-12
            };
            let jjt = jjt0 + Matrix6::identity() * lambda2;
            let Some(inv) = jjt.try_inverse() else { break };
            // dq = Jᵀ (J Jᵀ + λ² I)⁻¹ e
            self.dq.gemv_tr(1.0, j, &(inv * e), 0.0);
            // The null-space motion is only first-order free of task error; fade it out over the
            // last millimetre so it cannot hold the solution off the target.
            let fade = (status.position_error_m / 1e-3 + status.orientation_error_rad / 1e-2).min(1.0);
            if s.nullspace_gain > 0.0 && fade > 0.0 {
                // Null-space motion towards mid-range: (I − J⁺J)·k·(q_mid − q), J⁺ the damped inverse.
                for k in 0..n {
                    let (lo, hi) = limits[k];
                    self.z[k] = if lo.is_finite() && hi.is_finite() && hi > lo {
                        fade * s.nullspace_gain * ((lo + hi) / 2.0 - q[k]) / (hi - lo)
                    } else {
                        0.0
                    };
                }
                let mut jz = Vector6::zeros();
                jz.gemv(1.0, j, &self.z, 0.0);
                self.proj.gemv_tr(1.0, j, &(inv * jz), 0.0);
                self.dq += &self.z;
                self.dq -= &self.proj;
            }
            let dq = &mut self.dq;
            let biggest = dq.amax();
            if biggest > s.max_step {
                *dq *= s.max_step / biggest;
            }
            for k in 0..n {
                q[k] = (q[k] + dq[k]).clamp(limits[k].0, limits[k].1);
            }
        }
        Ok(status)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) const PANDA: &str = include_str!("../urdf/franka_panda_probe.urdf");
    pub(crate) const KUKA: &str = include_str!("../urdf/kuka_lbr_med14_r820_probe.urdf");

    #[test]
    fn zero_pose_of_both_arms_matches_the_published_dimensions() {
        let kuka = Chain::from_urdf_str(KUKA, "lbr_flange").unwrap();
        assert_eq!(kuka.dof(), 7);
        let p = kuka.fk(&[0.0; 7]).unwrap().translation.vector;
        assert!((p - Vector3::new(0.0, 0.0, 1.306)).norm() < 1e-12, "{p}");
        let kuka_tcp = Chain::from_urdf_str(KUKA, "probe_tcp").unwrap();
        assert!((kuka_tcp.fk(&[0.0; 7]).unwrap().translation.vector.z - 1.466).abs() < 1e-12);

        let panda = Chain::from_urdf_str(PANDA, "panda_link8").unwrap();
        let t = panda.fk(&[0.0; 7]).unwrap();
        // Franka's documented zero pose of the flange: x = a4 + a5 + a7 = 0.088, z = 0.926, facing down.
        assert!((t.translation.vector - Vector3::new(0.088, 0.0, 0.926)).norm() < 1e-12, "{}", t.translation.vector);
        let z = t.rotation * Vector3::z();
        assert!((z - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12, "{z}");
        assert_eq!(panda.joint_names()[0], "panda_joint1");
    }

    #[test]
    fn a_fixed_joints_axis_is_ignored_and_every_link_has_a_pose() {
        // As Franka's own description and pybullet's panda.urdf write it.
        let xml = PANDA.replace(
            r#"<joint name="panda_joint8" type="fixed">"#,
            r#"<joint name="panda_joint8" type="fixed"><axis xyz="0 0 0"/>"#,
        );
        assert!(xml.contains(r#"<axis xyz="0 0 0"/>"#));
        let c = Chain::from_urdf_str(&xml, "probe_tcp").unwrap();
        let q = [0.1, -0.4, 0.2, -2.0, 0.3, 1.7, 0.5];
        let links = c.link_poses(&q).unwrap();
        let names: Vec<&str> = links.iter().map(|(n, _)| *n).collect();
        assert_eq!(names[0], "panda_link0");
        assert_eq!(names.last(), Some(&"probe_tcp"));
        assert_eq!(names.len(), c.joints().len() + 1);
        let tip = c.fk(&q).unwrap();
        assert!((links.last().unwrap().1.translation.vector - tip.translation.vector).norm() < 1e-15);
        let bad = PANDA.replace(
            r#"<origin xyz="0 0 0.333" rpy="0 0 0"/><axis xyz="0 0 1"/>"#,
            r#"<origin xyz="0 0 0.333" rpy="0 0 0"/><axis xyz="0 0 0"/>"#,
        );
        // A movable joint still needs its axis.
        assert!(
            matches!(Chain::from_urdf_str(&bad, "probe_tcp"), Err(KinematicsError::BadJoint(j)) if j == "panda_joint1")
        );
    }

    #[test]
    fn bad_inputs_are_clear_errors() {
        assert!(matches!(Chain::from_urdf_str(PANDA, "nope"), Err(KinematicsError::UnknownLink(_))));
        assert!(matches!(Chain::from_urdf_str("<robot", "x"), Err(KinematicsError::Urdf(_))));
        let c = Chain::from_urdf_str(PANDA, "probe_tcp").unwrap();
        let e = c.fk(&[0.0; 6]).unwrap_err().to_string();
        assert!(e.contains("expected 7") && e.contains("panda_joint7"), "{e}");
        assert!(matches!(
            c.fk(&[0.0, 0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0]),
            Err(KinematicsError::NonFinite { index: 2 })
        ));
        let floating = r#"<robot name="f"><link name="a"/><link name="b"/><joint name="j" type="floating"><parent link="a"/><child link="b"/></joint></robot>"#;
        assert!(matches!(Chain::from_urdf_str(floating, "b"), Err(KinematicsError::Unsupported { .. })));
    }

    #[test]
    fn prismatic_and_continuous_joints_work() {
        let xml = r#"<robot name="r">
          <link name="base"/><link name="l1"/><link name="l2"/><link name="tip"/>
          <joint name="slide" type="prismatic"><parent link="base"/><child link="l1"/>
            <axis xyz="1 0 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
          <joint name="spin" type="continuous"><parent link="l1"/><child link="l2"/>
            <origin xyz="0 0 0.5"/><axis xyz="0 0 1"/></joint>
          <joint name="arm" type="fixed"><parent link="l2"/><child link="tip"/><origin xyz="0.2 0 0"/></joint>
        </robot>"#;
        let c = Chain::from_urdf_str(xml, "tip").unwrap();
        let t = c.fk(&[0.3, std::f64::consts::FRAC_PI_2]).unwrap();
        assert!((t.translation.vector - Vector3::new(0.3, 0.2, 0.5)).norm() < 1e-12, "{}", t.translation.vector);
        let j = c.jacobian(&[0.3, std::f64::consts::FRAC_PI_2]).unwrap();
        assert!((j[(0, 0)] - 1.0).abs() < 1e-12 && j[(3, 0)].abs() < 1e-12, "prismatic column");
        assert!((j[(0, 1)] + 0.2).abs() < 1e-12 && (j[(5, 1)] - 1.0).abs() < 1e-12, "revolute column {j}");
    }
}

#[cfg(test)]
mod properties {
    use super::tests::{KUKA, PANDA};
    use super::*;
    use proptest::prelude::*;

    fn random_q(chain: &Chain, u: &[f64]) -> Vec<f64> {
        chain.limits().iter().zip(u).map(|((lo, hi), u)| lo + (hi - lo) * (0.1 + 0.8 * u)).collect()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn jacobian_matches_finite_differences(u in proptest::collection::vec(0.0f64..1.0, 7), which in 0usize..2) {
            let chain = Chain::from_urdf_str(if which == 0 { PANDA } else { KUKA }, "probe_tcp").unwrap();
            let q = random_q(&chain, &u);
            let j = chain.jacobian(&q).unwrap();
            let h = 1e-6;
            for k in 0..7 {
                let (mut qp, mut qm) = (q.clone(), q.clone());
                qp[k] += h;
                qm[k] -= h;
                let (tp, tm) = (chain.fk(&qp).unwrap(), chain.fk(&qm).unwrap());
                let dp = (tp.translation.vector - tm.translation.vector) / (2.0 * h);
                let dr = (tp.rotation * tm.rotation.inverse()).scaled_axis() / (2.0 * h);
                for r in 0..3 {
                    prop_assert!((j[(r, k)] - dp[r]).abs() < 1e-6, "linear ({r},{k}): {} vs {}", j[(r, k)], dp[r]);
                    prop_assert!((j[(r + 3, k)] - dr[r]).abs() < 1e-6, "angular ({r},{k})");
                }
            }
        }

        #[test]
        fn ik_reaches_reachable_targets_within_limits(u in proptest::collection::vec(0.0f64..1.0, 7), v in proptest::collection::vec(-0.15f64..0.15, 7), which in 0usize..2) {
            let chain = Chain::from_urdf_str(if which == 0 { PANDA } else { KUKA }, "probe_tcp").unwrap();
            let q_true = random_q(&chain, &u);
            // Differential IK is local: targets at (near-)singular configurations are a
            // different problem (the robot's workspace keeps it away from them).
            prop_assume!(chain.manipulability(&q_true).unwrap() > 0.005);
            let target = chain.fk(&q_true).unwrap();
            // Start near the true solution, as differential IK does in a control loop.
            let mut q: Vec<f64> = q_true.iter().zip(&v).map(|(a, b)| a + b).collect();
            let mut ik = IkSolver::new(IkSettings::default(), 7).unwrap();
            let status = ik.solve(&chain, &target, &mut q).unwrap();
            prop_assert!(status.converged, "{status:?}");
            for (k, (lo, hi)) in chain.limits().iter().enumerate() {
                prop_assert!(q[k] >= *lo && q[k] <= *hi);
            }
            let reached = chain.fk(&q).unwrap();
            prop_assert!(pose_error(&target, &reached).norm() < 1e-4);
        }
    }
}
