//! Poses and vectors of the wire messages as nalgebra types, for every crate that reads or
//! writes them (the robot, the planner): one conversion, with one rule for missing parts.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};

use crate::v1;

/// A wire vector; a missing one becomes NaN, which every consumer rejects.
pub fn vector(v: &Option<v1::Vector3>) -> Vector3<f64> {
    v.as_ref().map_or(Vector3::repeat(f64::NAN), |v| Vector3::new(v.x, v.y, v.z))
}

/// A vector as a wire vector.
pub fn to_vector(v: &Vector3<f64>) -> Option<v1::Vector3> {
    Some(v1::Vector3 { x: v.x, y: v.y, z: v.z })
}

/// A wire pose; a missing part becomes NaN, which every consumer rejects.
pub fn pose(p: &Option<v1::Pose>) -> Isometry3<f64> {
    let (t, q) = match p {
        Some(p) => (vector(&p.position), p.orientation.as_ref()),
        None => (Vector3::repeat(f64::NAN), None),
    };
    let q = q.map_or(Quaternion::new(f64::NAN, 0.0, 0.0, 0.0), |q| Quaternion::new(q.w, q.x, q.y, q.z));
    Isometry3::from_parts(Translation3::from(t), UnitQuaternion::new_unchecked(q))
}

/// An isometry as a wire pose.
pub fn to_pose(p: &Isometry3<f64>) -> Option<v1::Pose> {
    let q = p.rotation;
    Some(v1::Pose {
        position: to_vector(&p.translation.vector),
        orientation: Some(v1::Quaternion { w: q.w, x: q.i, y: q.j, z: q.k }),
    })
}

/// The magnitude of a wire vector (0 when it is missing).
pub fn norm(v: Option<&v1::Vector3>) -> f64 {
    v.map_or(0.0, |v| (v.x * v.x + v.y * v.y + v.z * v.z).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn poses_survive_the_wire_and_missing_parts_are_nan() {
        let p = Isometry3::new(Vector3::new(0.5, -0.1, 0.3), Vector3::new(0.1, 0.2, -0.3));
        let back = pose(&to_pose(&p));
        assert_eq!(back.translation.vector, p.translation.vector);
        assert_eq!(back.rotation.coords, p.rotation.coords);
        assert!(pose(&None).translation.vector.x.is_nan());
        let no_orientation = Some(v1::Pose { position: to_vector(&Vector3::zeros()), orientation: None });
        assert!(pose(&no_orientation).rotation.w.is_nan());
        assert_eq!(norm(to_vector(&Vector3::new(3.0, 4.0, 0.0)).as_ref()), 5.0);
        assert_eq!(norm(None), 0.0);
    }
}
