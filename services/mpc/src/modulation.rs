//! Dynamical-system modulation around moving obstacles (thesis eq. 13–18, after Huber et al.
//! and Khansari-Zadeh & Billard): the commanded velocity is reshaped so that its component
//! towards an obstacle shrinks to zero at contact while the tangential one grows.

use crate::dual::Scalar;
use crate::geometry::{V3, add, dot, scale, sub};

/// Reactivity ρ of the eigenvalues (DESIGN §8 fixes ρ = 1).
pub const RHO: f64 = 1.0;

/// `M = λ_t·I + (λ_n − λ_t)·n·nᵀ` (thesis eq. 14–16, DESIGN §8), with
/// `λ_n = 1 − w/Γ^{1/ρ}`, `λ_t = 1 + w/Γ^{1/ρ}`; `w` is the obstacle's weight (1 alone).
#[derive(Clone, Copy, Debug)]
pub struct ModulationMatrix<S> {
    /// Row-major 3×3.
    pub m: [[S; 3]; 3],
}

impl<S: Scalar> ModulationMatrix<S> {
    /// M for unit normal `n` and Γ (clamped to ≥ 1 here: inside the obstacle's radius the
    /// normal eigenvalue is 0, never negative), weighted by `weight` ∈ [0, 1].
    pub fn new(normal: V3<S>, gamma: S, weight: f64) -> Self {
        let g = if gamma.value() < 1.0 { S::cst(1.0) } else { gamma };
        let inv = S::cst(weight) / g.powf(1.0 / RHO);
        let lambda_n = S::cst(1.0) - inv;
        let lambda_t = S::cst(1.0) + inv;
        let k = lambda_n - lambda_t;
        let mut m = [[S::cst(0.0); 3]; 3];
        for (r, row) in m.iter_mut().enumerate() {
            for (c, e) in row.iter_mut().enumerate() {
                *e = k * normal[r] * normal[c];
                if r == c {
                    *e = *e + lambda_t;
                }
            }
        }
        Self { m }
    }

    /// `M·v`.
    pub fn apply(&self, v: V3<S>) -> V3<S> {
        let row = |r: usize| self.m[r][0] * v[0] + self.m[r][1] * v[1] + self.m[r][2] * v[2];
        [row(0), row(1), row(2)]
    }

    /// `M·M2` (composition of several obstacles' modulations).
    pub fn then(&self, other: &Self) -> Self {
        let mut m = [[S::cst(0.0); 3]; 3];
        for (r, row) in m.iter_mut().enumerate() {
            for (c, e) in row.iter_mut().enumerate() {
                *e = self.m[r][0] * other.m[0][c] + self.m[r][1] * other.m[1][c] + self.m[r][2] * other.m[2][c];
            }
        }
        Self { m }
    }

    /// The moving-obstacle form (thesis eq. 18): `v_p1 = M·(u_v − v_o) + v_o`.
    pub fn modulate(&self, u_v: V3<S>, v_o: V3<S>) -> V3<S> {
        add(self.apply(sub(u_v, v_o)), v_o)
    }

    /// Plain values.
    pub fn values(&self) -> [[f64; 3]; 3] {
        self.m.map(|row| row.map(|e| e.value()))
    }
}

/// One obstacle as the multi-obstacle combination sees it.
#[derive(Clone, Copy, Debug)]
pub struct ObstacleView {
    /// Unit normal from the obstacle towards the robot.
    pub normal: [f64; 3],
    /// Γ, unclamped.
    pub gamma: f64,
    /// Obstacle velocity at the closest point, m/s.
    pub velocity: [f64; 3],
}

/// Weights of several obstacles (Khansari-Zadeh & Billard 2012, eq. 18):
/// `w_k = Π_{j≠k}(Γ_j − 1) / Σ_l Π_{j≠l}(Γ_j − 1)` — the nearest obstacle dominates, and an
/// obstacle in contact (Γ ≤ 1) takes all the weight.
pub fn obstacle_weights(gammas: &[f64]) -> Vec<f64> {
    let g: Vec<f64> = gammas.iter().map(|g| (g.max(1.0) - 1.0).max(0.0)).collect();
    if let Some(k) = g.iter().position(|&x| x == 0.0) {
        return (0..g.len()).map(|i| if i == k { 1.0 } else { 0.0 }).collect();
    }
    // Π_{j≠k} g_j / Σ_l Π_{j≠l} g_j = (1/g_k) / Σ_l (1/g_l): stable for large Γ.
    let total: f64 = g.iter().map(|x| 1.0 / x).sum();
    g.iter().map(|x| (1.0 / x) / total).collect()
}

/// Modulation by several obstacles at once: the product of the weighted matrices applied to
/// the velocity relative to the weighted obstacle velocity. One obstacle reduces to
/// [`ModulationMatrix::modulate`] exactly.
pub fn modulate_many(u_v: [f64; 3], obstacles: &[ObstacleView]) -> [f64; 3] {
    if obstacles.is_empty() {
        return u_v;
    }
    let weights = obstacle_weights(&obstacles.iter().map(|o| o.gamma).collect::<Vec<_>>());
    let mut m: Option<ModulationMatrix<f64>> = None;
    let mut v_o = [0.0; 3];
    for (o, &w) in obstacles.iter().zip(&weights) {
        let mk = ModulationMatrix::new(o.normal, o.gamma, w);
        m = Some(match m {
            None => mk,
            Some(prev) => prev.then(&mk),
        });
        v_o = add(v_o, scale(o.velocity, w));
    }
    match m {
        Some(m) => m.modulate(u_v, v_o),
        None => u_v,
    }
}

/// The normal component of `v` (`n·v`), for diagnostics.
pub fn normal_speed(normal: [f64; 3], v: [f64; 3]) -> f64 {
    dot(normal, v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_motion_stops_at_contact_and_passes_far_away() {
        let n = [1.0, 0.0, 0.0];
        // Γ = 1 (contact): no approach along n; tangential doubled.
        let m = ModulationMatrix::new(n, 1.0, 1.0);
        let v = m.modulate([-0.1, 0.1, 0.0], [0.0; 3]);
        assert!(v[0].abs() < 1e-15);
        assert!((v[1] - 0.2).abs() < 1e-15);
        // Far away: M → I.
        let m = ModulationMatrix::new(n, 1e12, 1.0);
        let v = m.modulate([-0.1, 0.1, 0.0], [0.0; 3]);
        assert!((v[0] + 0.1).abs() < 1e-9 && (v[1] - 0.1).abs() < 1e-9);
        // Inside (Γ < 1) is clamped, not reversed.
        let inside = ModulationMatrix::new(n, 0.0, 1.0).values();
        assert_eq!(inside, ModulationMatrix::new(n, 1.0, 1.0).values());
    }

    #[test]
    fn moving_obstacle_is_followed_along_the_normal() {
        // At contact the robot's normal velocity equals the obstacle's.
        let m = ModulationMatrix::new([1.0, 0.0, 0.0], 1.0, 1.0);
        let v = m.modulate([0.0, 0.0, 0.0], [0.2, 0.0, 0.0]);
        assert!((v[0] - 0.2).abs() < 1e-15);
    }

    #[test]
    fn many_obstacles_reduce_to_one_and_weight_the_nearest() {
        let o = ObstacleView { normal: [0.0, 1.0, 0.0], gamma: 2.5, velocity: [0.0, -0.1, 0.0] };
        let single = ModulationMatrix::new(o.normal, o.gamma, 1.0).modulate([0.0, -0.2, 0.05], o.velocity);
        assert_eq!(modulate_many([0.0, -0.2, 0.05], &[o]), single);
        let w = obstacle_weights(&[1.5, 11.0]);
        assert!((w[0] - 20.0 / 21.0).abs() < 1e-12 && (w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert_eq!(obstacle_weights(&[3.0, 0.5]), vec![0.0, 1.0]);
    }
}
