//! MPC: DS modulation around moving human capsules and the dual-layer MPC of thesis chapter 5,
//! formulated exactly as in DESIGN §8, with ISO/TS 15066 speed and separation monitoring.
//!
//! * [`geometry`] — capsules, closest points between their axes, `n`, `p1`, `d`, Γ.
//! * [`modulation`] — `M = λ_t I + (λ_n − λ_t) n nᵀ` (eq. 13–18), moving and several obstacles.
//! * [`problem`] — prediction, cost J(u), constraints, exact Jacobians by forward-mode AD ([`dual`]).
//! * [`alm`] — layer 1, MBAL with Newton; [`sqp`] — layer 2, SQP with clarabel cones.
//! * [`ssm`] — v_max from the protective separation distance.
//! * [`controller`] — the dual-layer controller on live inputs: the `aorta mpc` service and
//!   `aorta simulate-exam --with-mpc` run it.
//!
//! Decisions DESIGN §8 leaves open, written down here:
//! * The speed constraints are second-order cones in SQP (exact) and `1 − ‖x‖²/v_max² ≥ 0` in
//!   MBAL (smooth, same feasible set).
//! * The Hessian is Gauss–Newton (J is a sum of squares); a regularisation of 1e-8 keeps the
//!   subproblems strictly convex where the modulation's normal eigenvalue vanishes.
//! * When the two capsule axes touch (ℓ = 0) the normal falls back to the direction between the
//!   frames' origins, then +z; Γ is 0 there and M uses Γ = 1.
//! * The obstacle's linear velocity is used at the closest point (its rotation moves only its
//!   capsule's pose along the horizon).
//! * A timeout never starts an iteration that the previous one's duration says cannot finish;
//!   the best feasible iterate (lowest cost) is returned, else the least infeasible one, with a
//!   status that says which.
//! * The library reads no clock: solvers take a [`solver::Clock`].

pub mod alm;
#[cfg(test)]
mod checks;
pub mod controller;
pub mod dual;
pub mod experiment;
pub mod geometry;
pub mod modulation;
pub mod monitor;
pub mod problem;
pub mod request;
pub mod riccati;
pub mod scenario;
pub mod service;
pub mod solver;
pub mod sqp;
pub mod ssm;

/// What this crate does today, shown by `aorta up`.
pub const STATUS: &str = "dual-layer MPC (MBAL + SQP) → robot/cmd/twist, mpc/safety (SSM), mpc/diag";
