//! The screening robot: the arm that holds the ultrasound probe.
//!
//! * [`kinematics`] — URDF serial chains (KUKA LBR Med 14 R820 and Franka Panda models with the
//!   probe as a fixed tool ship in `urdf/`): forward kinematics, geometric Jacobian, DLS IK,
//!   manipulability.
//!
//! **Status:** kinematics landed (issue #4); the Cartesian impedance sim driver, safety layer,
//! UDP driver and C shim are not implemented yet, so the `aorta robot` service still only
//! announces itself.

pub mod control;
pub mod kinematics;
pub mod service;
pub mod world;

/// The Franka Panda + probe URDF shipped with the crate.
pub const PANDA_URDF: &str = include_str!("../urdf/franka_panda_probe.urdf");
/// The KUKA LBR Med 14 R820 + probe URDF shipped with the crate.
pub const KUKA_URDF: &str = include_str!("../urdf/kuka_lbr_med14_r820_probe.urdf");

/// What this crate does today, shown by `aorta up`.
pub const STATUS: &str = "skeleton (issue #4): kinematics only";
