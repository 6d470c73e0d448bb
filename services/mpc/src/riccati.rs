//! The Gauss–Newton step of a stage-wise least-squares problem by a backward Riccati recursion
//! over the local Jacobians: O(ph·13³) instead of forming and factoring the dense (6ph)² Hessian.
//!
//! Model: minimise over δu `Σ_i ½‖δv_{i+1}‖²_{W_v,i} + g_v,iᵀδv_{i+1} + ½‖δu_i‖²_{W_u,i} + g_u,iᵀδu_i
//! + ½ w_p‖δp_{i+1}‖² + g_p,iᵀδp_{i+1}` subject to `δv_{i+1} = Cᵢδx_i + Dᵢδu_i`,
//! `δx_{i+1} = Aᵢδx_i + Bᵢδu_i`, `δx_0 = 0`. The value function `½δxᵀPδx + sᵀδx` is carried
//! backwards; the optimal `δu_i = Kᵢδx_i + kᵢ` is rolled forwards.

use nalgebra::{Matrix3, Matrix6, SMatrix, SVector, Vector6};

use crate::problem::{NU, NX, StageGradients, StageJacobian};

/// Second-order weights of the model.
#[derive(Clone, Debug)]
pub struct StageWeights {
    /// W_v,i (3×3, positive semidefinite).
    pub v: Vec<Matrix3<f64>>,
    /// w_p (the same for every step).
    pub p: f64,
    /// W_u,i (6×6, positive definite).
    pub u: Vec<Matrix6<f64>>,
}

impl StageWeights {
    /// Zero weights for horizon `ph`.
    pub fn zeros(ph: usize) -> Self {
        Self { v: vec![Matrix3::zeros(); ph], p: 0.0, u: vec![Matrix6::zeros(); ph] }
    }
}

type M77 = SMatrix<f64, NX, NX>;
type M67 = SMatrix<f64, NU, NX>;

/// Workspace of the recursion.
#[derive(Clone, Debug)]
pub struct Riccati {
    gain: Vec<M67>,
    feedforward: Vec<Vector6<f64>>,
}

impl Riccati {
    /// Workspace for horizon `ph`.
    pub fn new(ph: usize) -> Self {
        Self { gain: vec![M67::zeros(); ph], feedforward: vec![Vector6::zeros(); ph] }
    }

    /// The step δu (6·ph values into `out`); `false` when a stage's Hessian is not positive
    /// definite.
    pub fn solve(&mut self, stages: &[StageJacobian], w: &StageWeights, g: &StageGradients, out: &mut [f64]) -> bool {
        let ph = stages.len();
        if self.gain.len() != ph {
            *self = Self::new(ph);
        }
        let mut p = M77::zeros();
        let mut s = SVector::<f64, NX>::zeros();
        for k in 0..3 {
            p[(k, k)] = w.p;
            s[k] = g.p[ph - 1][k];
        }
        for i in (0..ph).rev() {
            let st = &stages[i];
            let wv_c = w.v[i] * st.c;
            let wv_d = w.v[i] * st.d;
            let q = st.c.transpose() * wv_c;
            let cross = st.d.transpose() * wv_c;
            let r = st.d.transpose() * wv_d + w.u[i];
            let qv = st.c.transpose() * g.v[i];
            let rv = st.d.transpose() * g.v[i] + g.u[i];
            let pb = p * st.b;
            let huu = r + st.b.transpose() * pb;
            let hux = cross + pb.transpose() * st.a;
            let hu = rv + st.b.transpose() * s;
            let Some(chol) = huu.cholesky() else { return false };
            let gain = -chol.solve(&hux);
            let ff = -chol.solve(&hu);
            let mut p_next = q + st.a.transpose() * p * st.a + hux.transpose() * gain;
            let mut s_next = qv + st.a.transpose() * s + hux.transpose() * ff;
            if i > 0 {
                for k in 0..3 {
                    p_next[(k, k)] += w.p;
                    s_next[k] += g.p[i - 1][k];
                }
            }
            p = (p_next + p_next.transpose()) * 0.5;
            s = s_next;
            self.gain[i] = gain;
            self.feedforward[i] = ff;
        }
        let mut dx = SVector::<f64, NX>::zeros();
        for (i, st) in stages.iter().enumerate() {
            let du = self.gain[i] * dx + self.feedforward[i];
            out[NU * i..NU * i + NU].copy_from_slice(du.as_slice());
            dx = st.a * dx + st.b * du;
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::problem::Prediction;
    use crate::problem::tests::example;
    use nalgebra::{DMatrix, DVector, Vector3};

    /// The Riccati step equals the dense Gauss–Newton step built from the full Jacobians
    /// (each row obtained by one adjoint sweep with a unit stage derivative).
    #[test]
    fn riccati_step_equals_the_dense_gauss_newton_step() {
        let ph = 7;
        let mut problem = example(ph);
        problem.state.p_obs = [0.62, 0.03, 0.33];
        let mut pred = Prediction::new(ph);
        let mut u = problem.reference_guess();
        for (k, x) in u.iter_mut().enumerate() {
            *x += 0.05 * ((k * 5 % 9) as f64 / 9.0 - 0.5);
        }
        pred.linearise(&problem, &u);
        let n = NU * ph;
        // Rows of ∂v/∂u and ∂p/∂u by unit adjoints.
        let mut jv = DMatrix::zeros(3 * ph, n);
        let mut jp = DMatrix::zeros(3 * ph, n);
        let mut row = vec![0.0; n];
        for i in 0..ph {
            for k in 0..3 {
                let mut g = StageGradients::zeros(ph);
                g.v[i][k] = 1.0;
                pred.adjoint(&g, &mut row);
                jv.row_mut(3 * i + k).copy_from_slice(&row);
                let mut g = StageGradients::zeros(ph);
                g.p[i][k] = 1.0;
                pred.adjoint(&g, &mut row);
                jp.row_mut(3 * i + k).copy_from_slice(&row);
            }
        }
        let mut w = StageWeights::zeros(ph);
        let mut g = StageGradients::zeros(ph);
        w.p = 20.0;
        let mut h = jp.transpose() * &jp * w.p;
        for i in 0..ph {
            let a = Vector3::new(1.0 + i as f64, 0.5, 2.0);
            w.v[i] = Matrix3::from_diagonal(&a) + Matrix3::repeat(0.1);
            w.u[i] = Matrix6::from_diagonal(&Vector6::new(1e-3, 2e-3, 1e-3, 0.02, 0.02, 0.02));
            g.v[i] = Vector3::new(0.1, -0.2, 0.05 * i as f64);
            g.p[i] = Vector3::new(-0.3, 0.1, 0.2);
            g.u[i] = Vector6::new(0.01, 0.0, -0.01, 0.02, 0.0, 0.01);
            let rows = jv.rows(3 * i, 3);
            h += rows.transpose() * w.v[i] * rows;
            let mut block = h.view_mut((NU * i, NU * i), (NU, NU));
            block += w.u[i];
        }
        let mut grad = vec![0.0; n];
        pred.adjoint(&g, &mut grad);
        let dense = h.cholesky().unwrap().solve(&(-DVector::from_vec(grad)));
        let mut step = vec![0.0; n];
        assert!(Riccati::new(ph).solve(&pred.stages, &w, &g, &mut step));
        let scale = dense.amax();
        let worst = step.iter().zip(dense.iter()).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(worst <= 1e-9 * scale.max(1.0), "worst {worst} (scale {scale})");
    }
}
