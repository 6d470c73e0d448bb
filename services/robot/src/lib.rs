//! Screening robot: URDF kinematics, 1 kHz Cartesian impedance with tissue contact, robot state, safety watchdog, drivers (sim, udp, C shim).
//!
//! **Status: skeleton.** This crate's capability lands with issue #4. Until then the
//! service only joins the zenoh network and declares its liveliness token, so `aorta up` and
//! `aorta status` can show the whole system; it does not do the robot arm that holds the probe.

pub mod service;

/// What this crate does today, shown by `aorta up`.
pub const STATUS: &str = "skeleton (issue #4)";
