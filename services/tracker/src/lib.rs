//! Tracker: the humans around the robot as capsules (`humans/capsules`), from a scenario file —
//! the thesis' virtual sphere on a line, a scripted person reaching over the bed, or a replay
//! of recorded tracks ([`scenario`]). A camera-based tracker would publish the same message.

pub mod scenario;
pub mod service;

/// What this crate does today, shown by `aorta up`.
pub const STATUS: &str = "humans/capsules from a scenario (default nobody; sphere, scripted human, replay)";
