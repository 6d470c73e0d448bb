//! What both MPC layers share: the [`Solver`] trait their solvers implement, settings, status,
//! the solution record, warm starts and the clock the caller passes in (the library reads no
//! wall clock of its own).

use crate::problem::{MpcProblem, NU, Prediction};

/// Seconds since the solve started, as the caller measures them (wall clock in a service,
/// anything monotonic in a replay).
pub trait Clock {
    /// Elapsed seconds.
    fn elapsed_s(&self) -> f64;
}

impl<F: Fn() -> f64> Clock for F {
    fn elapsed_s(&self) -> f64 {
        self()
    }
}

/// A clock that never advances: for tests and for "run to convergence" with limits on
/// iterations only.
pub struct NoClock;

impl Clock for NoClock {
    fn elapsed_s(&self) -> f64 {
        0.0
    }
}

/// A solver of the MPC problem: MBAL ([`crate::alm::Mbal`], layer 1) and SQP
/// ([`crate::sqp::Sqp`], layer 2). A solver keeps its workspace between solves (rebuilt only
/// when the horizon changes), so one instance serves a whole run.
pub trait Solver {
    /// Solves `problem` from `initial` (6·ph values, clipped to the input bound; `None`: the
    /// reference). Time is read from `clock` only, as seconds since the solve started.
    fn solve(&mut self, problem: &MpcProblem, initial: Option<&[f64]>, clock: &dyn Clock) -> Solution;

    /// [`Solver::solve`] timed on `clock` (any monotonic seconds): the solver sees the seconds
    /// since its start, and the solve time comes back with the solution, s.
    fn solve_timed(&mut self, problem: &MpcProblem, initial: Option<&[f64]>, clock: &dyn Clock) -> (Solution, f64) {
        let t0 = clock.elapsed_s();
        let since = || clock.elapsed_s() - t0;
        let solution = self.solve(problem, initial, &since);
        (solution, since())
    }
}

/// The warm start `steps` steps later: the rows of `u` shifted, the last repeated.
pub fn shifted(u: &[f64], steps: usize) -> Vec<f64> {
    let n = u.len() / NU;
    if n == 0 {
        return Vec::new();
    }
    (0..n).flat_map(|i| u[NU * (i + steps).min(n - 1)..NU * (i + steps).min(n - 1) + NU].iter().copied()).collect()
}

/// How a solve ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SolveStatus {
    /// KKT conditions met to tolerance.
    Converged,
    /// Iteration limit; the best feasible iterate is returned.
    MaxIterations,
    /// Timeout; the best feasible iterate is returned.
    TimeoutBestFeasible,
    /// Timeout before any feasible iterate; the least infeasible one is returned.
    TimeoutInfeasible,
    /// The subproblem solver failed; the best iterate so far is returned.
    SubproblemFailed,
    /// No input meets the speed limit (an obstacle pushes faster than v_max): the least
    /// violating input is returned.
    Infeasible,
}

impl SolveStatus {
    /// The status as printed by `aorta mpc solve`.
    pub fn as_str(self) -> &'static str {
        match self {
            SolveStatus::Converged => "converged",
            SolveStatus::MaxIterations => "max_iterations",
            SolveStatus::TimeoutBestFeasible => "timeout_best_feasible",
            SolveStatus::TimeoutInfeasible => "timeout_infeasible",
            SolveStatus::SubproblemFailed => "subproblem_failed",
            SolveStatus::Infeasible => "infeasible_least_violation",
        }
    }

    /// Whether the solve hit its timeout.
    pub fn is_timeout(self) -> bool {
        matches!(self, SolveStatus::TimeoutBestFeasible | SolveStatus::TimeoutInfeasible)
    }
}

/// Settings common to both solvers.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SolverSettings {
    /// Hard time limit, s (`None`: run to convergence or `max_iterations`).
    pub timeout_s: Option<f64>,
    /// Outer iteration limit.
    pub max_iterations: usize,
    /// Feasibility tolerance on the speed constraints, m/s.
    pub feasibility_tol: f64,
    /// Stationarity tolerance on the KKT residual (∞-norm of ∇ₓL).
    pub stationarity_tol: f64,
}

impl Default for SolverSettings {
    fn default() -> Self {
        Self { timeout_s: None, max_iterations: 100, feasibility_tol: 1e-7, stationarity_tol: 1e-6 }
    }
}

impl SolverSettings {
    /// Checks the settings; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        if let Some(t) = self.timeout_s
            && !(t.is_finite() && t > 0.0)
        {
            return Err(format!("timeout_s must be > 0 s, got {t}"));
        }
        if self.max_iterations == 0 {
            return Err("max_iterations must be ≥ 1".into());
        }
        for (name, v) in [("feasibility_tol", self.feasibility_tol), ("stationarity_tol", self.stationarity_tol)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be > 0, got {v}"));
            }
        }
        Ok(())
    }
}

/// KKT residuals at the returned point.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct KktResiduals {
    /// ‖∇J + Σ μ_j ∇g_j‖∞ with the solver's multipliers.
    pub stationarity: f64,
    /// max_j |μ_j·g_j|.
    pub complementarity: f64,
    /// Largest constraint violation, m/s.
    pub primal: f64,
}

/// A solve's result (the `aorta mpc solve` output).
#[derive(Clone, Debug, PartialEq)]
pub struct Solution {
    /// Inputs, ph rows of `(u_v, u_ω)`, flattened.
    pub u: Vec<f64>,
    /// J(u).
    pub cost: f64,
    /// Largest violation of the speed constraints, m/s.
    pub max_violation: f64,
    /// How it ended.
    pub status: SolveStatus,
    /// Outer iterations.
    pub iterations: usize,
    /// Inner iterations (Newton steps for ALM, interior-point iterations for SQP).
    pub inner_iterations: usize,
    /// KKT residuals.
    pub kkt: KktResiduals,
    /// Predicted positions, steps 1…ph.
    pub predicted_p: Vec<[f64; 3]>,
    /// Predicted velocities, steps 1…ph.
    pub predicted_v: Vec<[f64; 3]>,
}

impl Solution {
    /// `u` as ph rows of 6.
    pub fn rows(&self) -> Vec<[f64; NU]> {
        self.u.chunks_exact(NU).map(|c| std::array::from_fn(|k| c[k])).collect()
    }

    /// Whether the KKT conditions were met.
    pub fn converged(&self) -> bool {
        self.status == SolveStatus::Converged
    }
}

/// Keeps the best iterate: feasible with the lowest cost, else the least infeasible.
#[derive(Clone, Debug, Default)]
pub(crate) struct BestIterate {
    pub u: Vec<f64>,
    pub cost: f64,
    pub violation: f64,
    pub set: bool,
}

impl BestIterate {
    pub fn offer(&mut self, u: &[f64], cost: f64, violation: f64, tol: f64) {
        let better = if !self.set {
            true
        } else {
            let (feasible, best_feasible) = (violation <= tol, self.violation <= tol);
            match (feasible, best_feasible) {
                (true, true) => cost < self.cost,
                (true, false) => true,
                (false, true) => false,
                (false, false) => violation < self.violation,
            }
        };
        if better {
            self.u.clear();
            self.u.extend_from_slice(u);
            self.cost = cost;
            self.violation = violation;
            self.set = true;
        }
    }
}

/// Finishes a solution at `u`: rollout for the prediction and the violation.
pub(crate) fn finish(
    problem: &MpcProblem,
    pred: &mut Prediction,
    u: Vec<f64>,
    status: SolveStatus,
    iterations: usize,
    inner_iterations: usize,
    kkt: KktResiduals,
) -> Solution {
    let cost = pred.rollout(problem, &u);
    let max_violation = pred.max_violation(problem, &u);
    Solution {
        cost,
        max_violation,
        status,
        iterations,
        inner_iterations,
        kkt: KktResiduals { primal: max_violation, ..kkt },
        predicted_p: pred.positions(),
        predicted_v: pred.v.clone(),
        u,
    }
}
