//! Conversions between the simulator's types and the `aorta.v1` messages: the `us/frame` of a
//! rendered frame (poses go through [`aorta_proto::geometry`], as everywhere).

use aorta_proto::v1;

use crate::probe::ScannerSettings;
use crate::render::Frame;

/// The wire frame of a rendered `frame`, stamped with the robot state it was imaged at, with no
/// `us/settings` acknowledgement ([`crate::control::ScannerControl::frame_message`] adds it).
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
        focal_depth_mm: settings.focal_depth_mm,
        settings_seq: 0,
        refused_settings_seq: 0,
        settings_refusal: String::new(),
    }
}
