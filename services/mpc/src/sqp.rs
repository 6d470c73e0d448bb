//! Layer 2: sequential quadratic programming (thesis §5.4.4) with second-order-cone
//! subproblems solved by clarabel.
//!
//! At the iterate `u` the subproblem in the step `d` is
//! `min ½ dᵀ(H + δI)d + ∇Jᵀd` s.t. `‖u_v,i + d_v,i‖ ≤ v_max` (every i) and
//! `‖v_e,j + J_v,j d‖ ≤ v_max` (the constrained steps), with H the Gauss–Newton Hessian of J.
//! The input cones are exact and so is the first output cone (v_e,1 is affine in u_0, DESIGN §8),
//! so with the default constraint set every full step is feasible; an ℓ1 merit function with
//! backtracking handles the rest. The output cones are elastic (`≤ v_max + σ`, σ ≥ 0 at a
//! price of [`ELASTIC_PENALTY`] per m/s): when an obstacle pushes faster than v_max no input
//! meets the limit, and the subproblem then finds the least violation instead of failing. The clarabel workspace is built once per problem size and
//! its data overwritten in place for every subproblem.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};

use crate::problem::{MpcProblem, NU, Prediction};
use crate::solver::{BestIterate, Clock, KktResiduals, Solution, SolveStatus, SolverSettings, finish};

/// Regularisation δ added to the Hessian's diagonal (keeps the subproblem strictly convex
/// where the modulation's normal eigenvalue vanishes).
const HESSIAN_REGULARISATION: f64 = 1e-8;

/// Price of one m/s of output-speed violation in the subproblem (far above the multipliers of
/// feasible problems, so it is an exact penalty there).
pub const ELASTIC_PENALTY: f64 = 1e3;

struct Subproblem {
    horizon: usize,
    outputs: usize,
    solver: DefaultSolver<f64>,
    p_vals: Vec<f64>,
    a_vals: Vec<f64>,
    q: Vec<f64>,
    b: Vec<f64>,
}

/// The SQP solver with its workspaces.
pub struct Sqp {
    settings: SolverSettings,
    pred: Prediction,
    sub: Option<Subproblem>,
    trial: Vec<f64>,
}

fn qp_settings() -> DefaultSettings<f64> {
    DefaultSettingsBuilder::default()
        .verbose(false)
        .presolve_enable(false)
        .input_sparse_dropzeros(false)
        .max_iter(60)
        .build()
        .unwrap_or_default()
}

impl Subproblem {
    /// The sparsity patterns (dense upper-triangular P; A as the cones need it) for ph, outputs.
    fn new(ph: usize, outputs: usize) -> Result<Self, String> {
        let n = NU * ph;
        // Variables: d (n), then the elastic σ.
        let mut colptr = vec![0];
        let mut rowval = Vec::new();
        for j in 0..=n {
            rowval.extend(0..=j);
            colptr.push(rowval.len());
        }
        let p_vals = vec![0.0; rowval.len()];
        let p = CscMatrix::new(n + 1, n + 1, colptr, rowval, p_vals.clone());
        let m = 4 * (ph + outputs) + 1;
        let mut colptr = vec![0];
        let mut rowval = Vec::new();
        for c in 0..n {
            let (step, k) = (c / NU, c % NU);
            if k < 3 {
                rowval.push(4 * step + 1 + k);
            }
            for j in step..outputs {
                for r in 0..3 {
                    rowval.push(4 * (ph + j) + 1 + r);
                }
            }
            colptr.push(rowval.len());
        }
        // σ: in each output cone's first row, and σ ≥ 0 in the last row.
        for j in 0..outputs {
            rowval.push(4 * (ph + j));
        }
        rowval.push(m - 1);
        colptr.push(rowval.len());
        let a_vals = vec![0.0; rowval.len()];
        let a = CscMatrix::new(m, n + 1, colptr, rowval, a_vals.clone());
        let q = vec![0.0; n + 1];
        let b = vec![0.0; m];
        let mut cones = vec![SupportedConeT::SecondOrderConeT(4); ph + outputs];
        cones.push(SupportedConeT::NonnegativeConeT(1));
        let solver =
            DefaultSolver::new(&p, &q, &a, &b, &cones, qp_settings()).map_err(|e| format!("clarabel setup: {e}"))?;
        Ok(Self { horizon: ph, outputs, solver, p_vals, a_vals, q, b })
    }

    /// Fills the data for the linearisation in `pred` at `u` and solves; returns `(d, z, iterations)`.
    fn solve(
        &mut self,
        problem: &MpcProblem,
        pred: &Prediction,
        u: &[f64],
    ) -> Result<(Vec<f64>, Vec<f64>, u32), String> {
        let (ph, outputs) = (self.horizon, self.outputs);
        let n = NU * ph;
        let mut idx = 0;
        for j in 0..n {
            for i in 0..=j {
                self.p_vals[idx] = pred.hess[(i, j)] + if i == j { HESSIAN_REGULARISATION } else { 0.0 };
                idx += 1;
            }
        }
        for i in 0..=n {
            self.p_vals[idx] = if i == n { HESSIAN_REGULARISATION } else { 0.0 };
            idx += 1;
        }
        let mut idx = 0;
        for c in 0..n {
            let (step, k) = (c / NU, c % NU);
            if k < 3 {
                self.a_vals[idx] = -1.0;
                idx += 1;
            }
            for j in step..outputs {
                for r in 0..3 {
                    self.a_vals[idx] = -pred.jv[(3 * j + r, c)];
                    idx += 1;
                }
            }
        }
        for _ in 0..=outputs {
            self.a_vals[idx] = -1.0;
            idx += 1;
        }
        self.q[..n].copy_from_slice(pred.grad.as_slice());
        self.q[n] = ELASTIC_PENALTY;
        for i in 0..ph {
            self.b[4 * i] = problem.v_max;
            self.b[4 * i + 1..4 * i + 4].copy_from_slice(&u[NU * i..NU * i + 3]);
        }
        for j in 0..outputs {
            let row = 4 * (ph + j);
            self.b[row] = problem.v_max;
            self.b[row + 1..row + 4].copy_from_slice(&pred.v[j]);
        }
        let s = &mut self.solver;
        s.update_P(&self.p_vals).map_err(|e| e.to_string())?;
        s.update_A(&self.a_vals).map_err(|e| e.to_string())?;
        s.update_q(&self.q).map_err(|e| e.to_string())?;
        s.update_b(&self.b).map_err(|e| e.to_string())?;
        s.solve();
        let sol = &s.solution;
        match sol.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {
                Ok((sol.x[..n].to_vec(), sol.z.clone(), sol.iterations))
            }
            other => Err(format!("clarabel: {other:?}")),
        }
    }
}

impl Sqp {
    /// A solver; `settings` must be valid ([`SolverSettings::validate`]).
    pub fn new(settings: SolverSettings) -> Self {
        Self { settings, pred: Prediction::new(1), sub: None, trial: Vec::new() }
    }

    /// Solves `problem` from `initial` (6·ph values, clipped to the input bound; `None`: the
    /// reference velocities). Time is read from `clock` only.
    pub fn solve(&mut self, problem: &MpcProblem, initial: Option<&[f64]>, clock: &dyn Clock) -> Solution {
        let ph = problem.horizon;
        let outputs = problem.output_steps();
        if self.pred.horizon() != ph {
            self.pred = Prediction::new(ph);
        }
        if self.sub.as_ref().is_none_or(|s| s.horizon != ph || s.outputs != outputs) {
            self.sub = Subproblem::new(ph, outputs).ok();
        }
        let mut u = match initial {
            Some(w) if w.len() == problem.n_vars() => w.to_vec(),
            _ => problem.reference_guess(),
        };
        problem.clip_to_input_bound(&mut u);
        let s = self.settings;
        let tol = s.feasibility_tol;
        let mut best = BestIterate::default();
        let mut status = SolveStatus::MaxIterations;
        let mut iterations = 0;
        let mut inner = 0usize;
        let mut kkt = KktResiduals::default();
        let mut last_qp_s = 0.0f64;
        let mut penalty = 10.0f64;
        for _ in 0..s.max_iterations {
            let cost = self.pred.linearise(problem, &u);
            let violation = self.pred.max_violation(problem, &u);
            best.offer(&u, cost, violation, tol);
            if let Some(limit) = s.timeout_s {
                // Hard limit: do not start a subproblem that would not finish in time.
                if clock.elapsed_s() + last_qp_s > limit {
                    status = if best.violation <= tol {
                        SolveStatus::TimeoutBestFeasible
                    } else {
                        SolveStatus::TimeoutInfeasible
                    };
                    break;
                }
            }
            let Some(sub) = self.sub.as_mut() else {
                status = SolveStatus::SubproblemFailed;
                break;
            };
            let t0 = clock.elapsed_s();
            let (d, z, qp_iterations) = match sub.solve(problem, &self.pred, &u) {
                Ok(r) => r,
                Err(_) => {
                    status = SolveStatus::SubproblemFailed;
                    break;
                }
            };
            last_qp_s = clock.elapsed_s() - t0;
            iterations += 1;
            inner += qp_iterations as usize;
            kkt = stationarity(&self.pred, sub, &z);
            let step_inf = d.iter().fold(0.0f64, |m, x| m.max(x.abs()));
            if kkt.stationarity <= s.stationarity_tol && violation <= tol {
                status = SolveStatus::Converged;
                break;
            }
            // ℓ1 merit with a penalty above the multipliers' size.
            let z_max = z.iter().fold(0.0f64, |m, x| m.max(x.abs()));
            penalty = penalty.max(2.0 * z_max);
            let merit = cost + penalty * violation;
            let slope = self.pred.grad.as_slice().iter().zip(&d).map(|(g, x)| g * x).sum::<f64>() - penalty * violation;
            let mut alpha = 1.0;
            let mut accepted = false;
            for _ in 0..20 {
                self.trial.clear();
                self.trial.extend(u.iter().zip(&d).map(|(x, dx)| x + alpha * dx));
                let c = self.pred.rollout(problem, &self.trial);
                let v = self.pred.max_violation(problem, &self.trial);
                if c + penalty * v <= merit + 1e-4 * alpha * slope.min(0.0) + 1e-15 {
                    accepted = true;
                    break;
                }
                alpha *= 0.5;
            }
            if !accepted || alpha * step_inf <= 1e-10 {
                // No progress along the step: converged to round-off, or to the least violation.
                status = if violation <= tol { SolveStatus::Converged } else { SolveStatus::Infeasible };
                break;
            }
            std::mem::swap(&mut u, &mut self.trial);
        }
        let end_u = if matches!(status, SolveStatus::Converged | SolveStatus::Infeasible) {
            let c = self.pred.rollout(problem, &u);
            best.offer(&u, c, self.pred.max_violation(problem, &u), tol);
            u
        } else {
            best.u.clone()
        };
        finish(problem, &mut self.pred, end_u, status, iterations, inner, kkt)
    }
}

/// ‖∇J + Aᵀz‖∞ and max|s∘z| of the last subproblem at d = 0 (the NLP's KKT residuals).
fn stationarity(pred: &Prediction, sub: &Subproblem, z: &[f64]) -> KktResiduals {
    let (ph, outputs) = (sub.horizon, sub.outputs);
    let n = NU * ph;
    let mut r = pred.grad.clone();
    for c in 0..n {
        let (step, k) = (c / NU, c % NU);
        let mut acc = 0.0;
        if k < 3 {
            acc -= z[4 * step + 1 + k];
        }
        for j in step..outputs {
            for rr in 0..3 {
                acc -= pred.jv[(3 * j + rr, c)] * z[4 * (ph + j) + 1 + rr];
            }
        }
        r[c] += acc;
    }
    let s = &sub.solver.solution.s;
    let complementarity = s
        .chunks(4)
        .zip(z.chunks(4))
        .map(|(s, z)| s.iter().zip(z).map(|(a, b)| a * b).sum::<f64>().abs())
        .fold(0.0, f64::max);
    KktResiduals { stationarity: r.amax(), complementarity, primal: 0.0 }
}
