//! Layer 1: the modified barrier augmented Lagrangian method (MBAL; Goldfarb, Polyak et al.
//! 1999; thesis eq. MBAL, 25, 26) with a damped Newton inner solver.
//!
//! Every speed constraint is written smoothly as `c_j(u) = 1 − ‖x_j(u)‖²/v_max² ≥ 0`, with
//! `x_j` an input `u_v,i` or a constrained output `v_e,i`. The problem has no equality
//! constraints, so the MBAL function reduces to
//! `F(u, ν, k) = J(u) − (1/k) Σ_j ν_j ln(k·c_j(u) + 1)` (eq. MBAL), minimised over u for fixed
//! ν and k (eq. 25), then `ν_j ← ν_j / (k·c_j + 1)` (eq. 26), k growing while the violation
//! does not shrink. The inner Newton step uses the Gauss–Newton Hessian of J and the exact
//! Hessian of the barrier terms where `x_j` is affine in u (inputs, v_e,1), Gauss–Newton
//! otherwise; both are positive semidefinite, so the step is a descent direction.

use nalgebra::{DMatrix, DVector};

use crate::problem::{MpcProblem, NU, Prediction};
use crate::solver::{BestIterate, Clock, KktResiduals, Solution, SolveStatus, SolverSettings, finish};

/// MBAL parameters.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MbalSettings {
    /// Initial barrier-penalty parameter k₀.
    pub k0: f64,
    /// Factor k grows by when the violation did not halve.
    pub k_growth: f64,
    /// Largest k.
    pub k_max: f64,
    /// Initial multipliers ν₀.
    pub nu0: f64,
    /// Newton steps per unconstrained minimisation (eq. 25), at most.
    pub max_newton_steps: usize,
}

impl Default for MbalSettings {
    fn default() -> Self {
        Self { k0: 10.0, k_growth: 5.0, k_max: 1e6, nu0: 1.0, max_newton_steps: 30 }
    }
}

/// Regularisation of the Newton matrix.
const NEWTON_REGULARISATION: f64 = 1e-9;

/// The MBAL solver with its workspaces.
pub struct Mbal {
    settings: SolverSettings,
    mbal: MbalSettings,
    pred: Prediction,
    newton: DMatrix<f64>,
    rhs: DVector<f64>,
    nu: Vec<f64>,
    trial: Vec<f64>,
}

/// `x_j` of constraint j: inputs first (ph of them), then the constrained outputs.
fn constraint_vector(problem: &MpcProblem, pred: &Prediction, u: &[f64], j: usize) -> [f64; 3] {
    let ph = problem.horizon;
    if j < ph { [u[NU * j], u[NU * j + 1], u[NU * j + 2]] } else { pred.v[j - ph] }
}

fn constraints(problem: &MpcProblem, pred: &Prediction, u: &[f64], out: &mut Vec<f64>) {
    out.clear();
    let v2 = problem.v_max * problem.v_max;
    for j in 0..problem.horizon + problem.output_steps() {
        let x = constraint_vector(problem, pred, u, j);
        out.push(1.0 - (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]) / v2);
    }
}

impl Mbal {
    /// A solver; both settings must be valid.
    pub fn new(settings: SolverSettings, mbal: MbalSettings) -> Self {
        Self {
            settings,
            mbal,
            pred: Prediction::new(1),
            newton: DMatrix::zeros(0, 0),
            rhs: DVector::zeros(0),
            nu: Vec::new(),
            trial: Vec::new(),
        }
    }

    /// F(u) for the last rollout in `pred`, or `None` outside the barrier's domain.
    fn merit(&self, cost: f64, c: &[f64], k: f64) -> Option<f64> {
        let mut f = cost;
        for (cj, nu) in c.iter().zip(&self.nu) {
            let arg = k * cj + 1.0;
            if arg <= 0.0 {
                return None;
            }
            f -= nu / k * arg.ln();
        }
        Some(f)
    }

    /// ∇F (into `rhs`, negated) and the Newton matrix at the linearisation in `pred`.
    fn newton_system(&mut self, problem: &MpcProblem, u: &[f64], c: &[f64], k: f64) {
        let n = problem.n_vars();
        let ph = problem.horizon;
        let v2 = problem.v_max * problem.v_max;
        self.newton.copy_from(&self.pred.hess);
        let mut grad = self.pred.grad.clone();
        for (j, (&cj, &nu)) in c.iter().zip(&self.nu).enumerate() {
            let arg = k * cj + 1.0;
            let x = constraint_vector(problem, &self.pred, u, j);
            // ∇c_j = −(2/v²)·J_xᵀx ; barrier gradient −(ν/arg)∇c_j.
            let a = 2.0 * nu / (v2 * arg);
            let b = nu * k / (arg * arg);
            if j < ph {
                let base = NU * j;
                for r in 0..3 {
                    grad[base + r] += a * x[r];
                    self.newton[(base + r, base + r)] += a;
                    for s in 0..3 {
                        self.newton[(base + r, base + s)] += b * (2.0 / v2) * (2.0 / v2) * x[r] * x[s];
                    }
                }
            } else {
                let step = j - ph;
                let cols = NU * (step + 1);
                let rows = 3 * step..3 * step + 3;
                let mut gc = vec![0.0; cols];
                for (col, g) in gc.iter_mut().enumerate() {
                    *g = rows.clone().zip(x).map(|(r, xr)| self.pred.jv[(r, col)] * xr).sum::<f64>();
                }
                for col in 0..cols {
                    grad[col] += a * gc[col];
                    for row in 0..cols {
                        let jtj: f64 = rows.clone().map(|r| self.pred.jv[(r, row)] * self.pred.jv[(r, col)]).sum();
                        self.newton[(row, col)] += a * jtj + b * (2.0 / v2) * (2.0 / v2) * gc[row] * gc[col];
                    }
                }
            }
        }
        for i in 0..n {
            self.newton[(i, i)] += NEWTON_REGULARISATION;
        }
        self.rhs.copy_from(&grad);
    }

    /// Solves `problem` from `initial` (clipped to the input bound; `None`: the reference).
    pub fn solve(&mut self, problem: &MpcProblem, initial: Option<&[f64]>, clock: &dyn Clock) -> Solution {
        let n = problem.n_vars();
        if self.pred.horizon() != problem.horizon {
            self.pred = Prediction::new(problem.horizon);
        }
        if self.newton.nrows() != n {
            self.newton = DMatrix::zeros(n, n);
            self.rhs = DVector::zeros(n);
        }
        let mut u = match initial {
            Some(w) if w.len() == n => w.to_vec(),
            _ => problem.reference_guess(),
        };
        problem.clip_to_input_bound(&mut u);
        let m = problem.horizon + problem.output_steps();
        self.nu.clear();
        self.nu.resize(m, self.mbal.nu0);
        let s = self.settings;
        let tol = s.feasibility_tol;
        let mut k = self.mbal.k0;
        let mut c = Vec::with_capacity(m);
        let mut best = BestIterate::default();
        let mut status = SolveStatus::MaxIterations;
        let (mut outer, mut newton_steps) = (0, 0);
        let mut kkt = KktResiduals::default();
        let mut last_step_s = 0.0f64;
        let mut previous_violation = f64::INFINITY;
        let mut timed_out = false;
        // The start must lie in the barrier's domain (k·c + 1 > 0); the clip makes inputs feasible,
        // and k₀ is lowered until the outputs are too.
        let cost0 = self.pred.rollout(problem, &u);
        constraints(problem, &self.pred, &u, &mut c);
        while self.merit(cost0, &c, k).is_none() && k > 1e-6 {
            k *= 0.1;
        }
        'outer: for _ in 0..s.max_iterations {
            outer += 1;
            // Eq. 25: minimise F(·, ν, k) by damped Newton.
            for _ in 0..self.mbal.max_newton_steps {
                if let Some(limit) = s.timeout_s
                    && clock.elapsed_s() + last_step_s > limit
                {
                    timed_out = true;
                    break 'outer;
                }
                let t0 = clock.elapsed_s();
                let cost = self.pred.linearise(problem, &u);
                constraints(problem, &self.pred, &u, &mut c);
                let Some(f0) = self.merit(cost, &c, k) else { break };
                self.newton_system(problem, &u, &c, k);
                let grad_inf = self.rhs.amax();
                if grad_inf <= 0.1 * s.stationarity_tol {
                    break;
                }
                let matrix = std::mem::replace(&mut self.newton, DMatrix::zeros(0, 0));
                let Some(chol) = matrix.cholesky() else {
                    status = SolveStatus::SubproblemFailed;
                    break 'outer;
                };
                let mut step = self.rhs.clone();
                chol.solve_mut(&mut step);
                self.newton = chol.unpack();
                // Newton direction −H⁻¹∇F; slope ∇Fᵀd = −∇FᵀH⁻¹∇F.
                let slope = -self.rhs.dot(&step);
                let mut alpha = 1.0;
                let mut accepted = false;
                for _ in 0..30 {
                    self.trial.clear();
                    self.trial.extend(u.iter().zip(step.iter()).map(|(x, d)| x - alpha * d));
                    let ct = self.pred.rollout(problem, &self.trial);
                    constraints(problem, &self.pred, &self.trial, &mut c);
                    if let Some(f) = self.merit(ct, &c, k)
                        && f <= f0 + 1e-4 * alpha * slope
                    {
                        accepted = true;
                        break;
                    }
                    alpha *= 0.5;
                }
                newton_steps += 1;
                last_step_s = clock.elapsed_s() - t0;
                if !accepted {
                    break;
                }
                std::mem::swap(&mut u, &mut self.trial);
                if alpha * step.amax() <= 1e-12 {
                    break;
                }
            }
            // Eq. 26 and the KKT residuals with the updated multipliers.
            let cost = self.pred.linearise(problem, &u);
            constraints(problem, &self.pred, &u, &mut c);
            let violation = self.pred.max_violation(problem, &u);
            best.offer(&u, cost, violation, tol);
            for (nu, cj) in self.nu.iter_mut().zip(&c) {
                *nu /= k * cj + 1.0;
            }
            kkt = self.residuals(problem, &u, &c);
            if violation <= tol && kkt.stationarity <= s.stationarity_tol && kkt.complementarity <= s.stationarity_tol {
                status = SolveStatus::Converged;
                break;
            }
            if violation > 0.5 * previous_violation {
                // Grow k, but keep the iterate well inside the barrier's domain (k·c + 1 ≥ ½).
                let worst = c.iter().fold(0.0f64, |m, &cj| m.max(-cj));
                let cap = if worst > 0.0 { 0.5 / worst } else { f64::INFINITY };
                k = (k * self.mbal.k_growth).min(self.mbal.k_max).min(cap.max(k));
            }
            previous_violation = violation;
        }
        if timed_out {
            status =
                if best.violation <= tol { SolveStatus::TimeoutBestFeasible } else { SolveStatus::TimeoutInfeasible };
        }
        let end_u = if status == SolveStatus::Converged {
            u
        } else if best.set {
            best.u.clone()
        } else {
            u
        };
        finish(problem, &mut self.pred, end_u, status, outer, newton_steps, kkt)
    }

    /// ‖∇J − Σ ν_j ∇c_j‖∞ and max|ν_j c_j| (with the linearisation in `pred` at `u`).
    fn residuals(&mut self, problem: &MpcProblem, u: &[f64], c: &[f64]) -> KktResiduals {
        let ph = problem.horizon;
        let v2 = problem.v_max * problem.v_max;
        let mut r = self.pred.grad.clone();
        for (j, &nu) in self.nu.iter().enumerate() {
            let x = constraint_vector(problem, &self.pred, u, j);
            let a = 2.0 * nu / v2;
            if j < ph {
                for k in 0..3 {
                    r[NU * j + k] += a * x[k];
                }
            } else {
                let step = j - ph;
                for col in 0..NU * (step + 1) {
                    r[col] += a * (0..3).map(|k| self.pred.jv[(3 * step + k, col)] * x[k]).sum::<f64>();
                }
            }
        }
        let complementarity = self.nu.iter().zip(c).map(|(nu, cj)| (nu * cj).abs()).fold(0.0, f64::max);
        KktResiduals { stationarity: r.amax(), complementarity, primal: 0.0 }
    }
}
