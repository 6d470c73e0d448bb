//! Values more than one service must agree on, in one place.

/// The Cartesian stiffness the probe is held with while scanning, N/m (x, y lateral; z along
/// the beam, softer so that breathing moves the probe rather than pressing harder).
pub const SCAN_STIFFNESS_N_PER_M: [f64; 3] = [1500.0, 1500.0, 800.0];
/// The rotational stiffness while scanning, N·m/rad (every axis).
pub const SCAN_ROTATIONAL_STIFFNESS_NM_PER_RAD: f64 = 150.0;
/// The probe's speed cap, m/s: the robot's safety layer clamps to it whatever the sender, and
/// the MPC's speed-and-separation limit never exceeds it.
pub const TCP_SPEED_CAP_M_S: f64 = 0.25;
/// The damping ratio of the scanning impedance.
pub const SCAN_DAMPING_RATIO: f64 = 0.9;
