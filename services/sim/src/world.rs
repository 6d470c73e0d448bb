//! The patient on the table in front of the robot: where the patient lies in the robot base
//! frame, and the contact between the probe and the abdomen computed from the tissue model (so
//! the contact force is an output of the simulation, not an input).
//!
//! Patient placement: the navel at `navel_m` in the robot base frame, the patient lying along the
//! base x axis, head towards +x, anterior up: patient y (cranial) = base +x, patient z (anterior)
//! = base +z, patient x (left) = base −y.

use nalgebra::{Isometry3, Matrix3, Rotation3, UnitQuaternion, Vector3};

use crate::patient::Patient;
use crate::probe::ProbePose;
use crate::tissue::contact_force_n;

/// Tissue damping at the probe contact, N·s/m.
const TISSUE_DAMPING_N_S_PER_M: f64 = 40.0;

/// A patient on the table in front of the robot.
pub struct PatientWorld {
    /// The patient.
    pub patient: Patient,
    /// Navel in the base frame, m.
    pub navel_m: Vector3<f64>,
    patient_to_base: Rotation3<f64>,
}

impl PatientWorld {
    /// `patient` with the navel at `navel_m` (base frame).
    pub fn new(patient: Patient, navel_m: Vector3<f64>) -> PatientWorld {
        let m = Matrix3::new(0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
        PatientWorld { patient, navel_m, patient_to_base: Rotation3::from_matrix_unchecked(m) }
    }

    /// A base-frame point in the patient frame, mm.
    pub fn to_patient_mm(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.patient_to_base.inverse() * (p - self.navel_m) * 1000.0
    }

    /// A patient-frame point (mm) in the base frame, m.
    fn to_base_m(&self, p_mm: &Vector3<f64>) -> Vector3<f64> {
        self.patient_to_base * (p_mm / 1000.0) + self.navel_m
    }

    /// Skin height above the navel at time `t_s` (breathing), mm.
    fn skin_lift_mm(&self, t_s: f64) -> f64 {
        self.patient.breathing.amplitude_mm * self.patient.breathing_phase(t_s)
    }

    /// How far the TCP is below the skin, mm (0 when not in contact).
    pub fn indentation_mm(&self, tcp: &Isometry3<f64>, t_s: f64) -> f64 {
        let p = self.to_patient_mm(&tcp.translation.vector);
        (self.skin_lift_mm(t_s) - p.z).max(0.0)
    }

    /// A probe pose facing into the body, above the patient point `(x, y)` mm, `depth_mm` below
    /// the resting skin (negative: above it).
    pub fn probe_pose_above(&self, x_mm: f64, y_mm: f64, depth_mm: f64) -> Isometry3<f64> {
        // Probe axes in the patient frame: x = patient x, y = −patient y, z (beam) = −patient z.
        let r_patient = Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0);
        let r = self.patient_to_base.matrix() * r_patient;
        let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
        Isometry3::from_parts(self.to_base_m(&Vector3::new(x_mm, y_mm, -depth_mm)).into(), rot)
    }

    /// [`Self::probe_pose_above`] turned about the TCP by `rotation_deg = [rx, ry, rz]`:
    /// extrinsic rotations about the patient's x, then y, then z axes, degrees — the convention
    /// of [`ProbePose::from_xyz_rxyz_deg`], so an operator's start placement reads the same in
    /// `aorta sim frame --probe` and here.
    pub fn probe_pose_rotated(&self, x_mm: f64, y_mm: f64, depth_mm: f64, rotation_deg: [f64; 3]) -> Isometry3<f64> {
        let above = self.probe_pose_above(x_mm, y_mm, depth_mm);
        let [rx, ry, rz] = rotation_deg.map(f64::to_radians);
        let in_patient = Rotation3::from_axis_angle(&Vector3::z_axis(), rz)
            * Rotation3::from_axis_angle(&Vector3::y_axis(), ry)
            * Rotation3::from_axis_angle(&Vector3::x_axis(), rx);
        let in_base = self.patient_to_base * in_patient * self.patient_to_base.inverse();
        Isometry3::from_parts(above.translation, UnitQuaternion::from_rotation_matrix(&in_base) * above.rotation)
    }

    /// The simulator's probe pose for a TCP at `tcp`: the face where it meets the resting skin
    /// (the simulator adds the indentation from the force itself).
    pub fn sim_probe_pose(&self, tcp: &Isometry3<f64>, t_s: f64) -> ProbePose {
        let p = self.to_patient_mm(&tcp.translation.vector);
        let r = self.patient_to_base.inverse() * tcp.rotation.to_rotation_matrix();
        let beam = r * Vector3::z();
        let depth = self.indentation_mm(tcp, t_s);
        let lift = self.skin_lift_mm(t_s);
        let face = p - beam * depth - Vector3::new(0.0, 0.0, lift);
        let m = r.matrix();
        ProbePose {
            position_mm: [face.x, face.y, face.z],
            rotation: [
                [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
                [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
                [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
            ],
        }
    }

    /// The elastic part of the contact force (what indents the tissue), N: the force the
    /// simulator renders the frame with.
    pub fn indenting_force_n(&self, tcp: &Isometry3<f64>, t_s: f64) -> f64 {
        let depth = self.indentation_mm(tcp, t_s);
        if depth <= 0.0 { 0.0 } else { contact_force_n(self.patient.stiffness_n_per_mm, depth) }
    }

    /// The force the abdomen applies to a TCP at `pose` moving with `velocity` at time `t_s`
    /// (base frame, N): the elastic force plus tissue damping along the surface normal. Tissue
    /// pushes and never pulls, so a fast withdrawal gives zero, not a negative force.
    pub fn contact_force(&self, pose: &Isometry3<f64>, velocity: &Vector3<f64>, t_s: f64) -> Vector3<f64> {
        let spring = self.indenting_force_n(pose, t_s);
        if spring <= 0.0 {
            return Vector3::zeros();
        }
        let n = self.surface_normal();
        let viscous = -TISSUE_DAMPING_N_S_PER_M * velocity.dot(&n);
        n * (spring + viscous).max(0.0)
    }

    /// Unit normal of the abdomen at the contact (base frame), pointing out of the body.
    pub fn surface_normal(&self) -> Vector3<f64> {
        self.patient_to_base * Vector3::z()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tissue::indentation_mm;

    fn world() -> PatientWorld {
        let patient = Patient::from_json(crate::patient::EXAMPLE_PATIENT).unwrap();
        PatientWorld::new(patient, Vector3::new(0.55, 0.0, 0.25))
    }

    #[test]
    fn frames_map_patient_axes_onto_the_base() {
        let w = world();
        let cranial = w.to_base_m(&Vector3::new(0.0, 100.0, 0.0));
        assert!((cranial - Vector3::new(0.65, 0.0, 0.25)).norm() < 1e-12);
        let left = w.to_base_m(&Vector3::new(100.0, 0.0, 0.0));
        assert!((left - Vector3::new(0.55, -0.1, 0.25)).norm() < 1e-12);
        let p = Vector3::new(12.0, -34.0, -56.0);
        assert!((w.to_patient_mm(&w.to_base_m(&p)) - p).norm() < 1e-9);
        assert!((w.surface_normal() - Vector3::z()).norm() < 1e-12);
    }

    #[test]
    fn probe_above_the_navel_maps_to_the_simulators_reference_pose() {
        let w = world();
        let t = 0.0; // end-expiration: the skin at rest
        let tcp = w.probe_pose_above(10.0, -20.0, 8.0);
        let pose = w.sim_probe_pose(&tcp, t);
        assert!((pose.position_mm[0] - 10.0).abs() < 1e-9 && (pose.position_mm[1] + 20.0).abs() < 1e-9);
        assert!(pose.position_mm[2].abs() < 1e-9, "the face meets the resting skin");
        for (r, row) in crate::probe::REFERENCE.iter().enumerate() {
            for (c, v) in row.iter().enumerate() {
                assert!((pose.rotation[r][c] - v).abs() < 1e-12);
            }
        }
        assert!((w.indentation_mm(&tcp, t) - 8.0).abs() < 1e-9);
        // The force and the simulator's indentation law agree.
        let f = w.indenting_force_n(&tcp, t);
        assert!((indentation_mm(w.patient.stiffness_n_per_mm, f) - 8.0).abs() < 1e-6);
        assert_eq!(w.indenting_force_n(&w.probe_pose_above(0.0, 0.0, -5.0), t), 0.0);
    }

    #[test]
    fn a_rotated_start_matches_the_frame_commands_convention() {
        let w = world();
        let rotation_deg = [4.0, -7.0, 9.5];
        let tcp = w.probe_pose_rotated(-12.0, 41.0, 0.0, rotation_deg);
        let pose = w.sim_probe_pose(&tcp, 0.0);
        let expected =
            ProbePose::from_xyz_rxyz_deg([-12.0, 41.0, 0.0, rotation_deg[0], rotation_deg[1], rotation_deg[2]])
                .unwrap();
        for (r, row) in expected.rotation.iter().enumerate() {
            for (c, v) in row.iter().enumerate() {
                assert!((pose.rotation[r][c] - v).abs() < 1e-12, "{:?} vs {:?}", pose.rotation, expected.rotation);
            }
        }
        assert!((pose.position_mm[0] + 12.0).abs() < 1e-9 && (pose.position_mm[1] - 41.0).abs() < 1e-9);
        let same = w.probe_pose_rotated(3.0, 5.0, 2.0, [0.0; 3]);
        assert!((same.to_homogeneous() - w.probe_pose_above(3.0, 5.0, 2.0).to_homogeneous()).norm() < 1e-12);
    }
}
