//! Conversions between the simulator's types and the `aorta.v1` messages: poses (the TCP the
//! scanner images at, and the robot's, which shares them) and the `us/frame` of a rendered
//! frame.

use aorta_proto::v1;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};

use crate::probe::ScannerSettings;
use crate::render::Frame;

/// A wire vector; a missing one becomes NaN, which the robot's controller rejects.
pub fn vector(v: &Option<v1::Vector3>) -> Vector3<f64> {
    v.as_ref().map_or(Vector3::repeat(f64::NAN), |v| Vector3::new(v.x, v.y, v.z))
}

/// A vector on the wire.
pub fn to_vector(v: &Vector3<f64>) -> Option<v1::Vector3> {
    Some(v1::Vector3 { x: v.x, y: v.y, z: v.z })
}

/// A wire pose; a missing part becomes NaN, which the controller rejects.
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

/// The wire frame of a rendered `frame`, stamped with the robot state it was imaged at.
pub fn frame_message(
    frame: Frame,
    settings: &ScannerSettings,
    header: v1::Header,
    probe_pose: Option<v1::Pose>,
) -> v1::UltrasoundFrame {
    v1::UltrasoundFrame {
        header: Some(header),
        width: frame.width as u32,
        height: frame.height as u32,
        mm_per_px: frame.mm_per_px,
        depth_mm: settings.depth_mm,
        frequency_mhz: settings.frequency_mhz,
        gain_db: settings.gain_db,
        dynamic_range_db: settings.dynamic_range_db,
        probe_pose,
        pixels: frame.pixels,
    }
}
