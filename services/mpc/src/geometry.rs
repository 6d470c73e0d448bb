//! Capsules and their closest points (DESIGN §8): the robot's end-effector capsule against a
//! human capsule, with the quantities the modulation needs — `ℓ`, `n`, `p1`, `d` and Γ.
//!
//! Closest points between the two axis segments follow Ericson, *Real-Time Collision Detection*
//! §5.1.9 (deterministic for parallel axes: the first segment's parameter is fixed first). The
//! implementation is generic over [`Scalar`] so the solvers get exact derivatives through it;
//! that is why it is written here and not taken from parry3d, whose queries are `f32`/`f64` only.

use crate::dual::Scalar;

/// A 3-vector of scalars.
pub type V3<S> = [S; 3];

/// `a + b`.
pub fn add<S: Scalar>(a: V3<S>, b: V3<S>) -> V3<S> {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// `a − b`.
pub fn sub<S: Scalar>(a: V3<S>, b: V3<S>) -> V3<S> {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// `s·a`.
pub fn scale<S: Scalar>(a: V3<S>, s: S) -> V3<S> {
    [a[0] * s, a[1] * s, a[2] * s]
}

/// `a·b`.
pub fn dot<S: Scalar>(a: V3<S>, b: V3<S>) -> S {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// `a × b`.
pub fn cross<S: Scalar>(a: V3<S>, b: V3<S>) -> V3<S> {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

/// A vector of constants.
pub fn cst3<S: Scalar>(a: [f64; 3]) -> V3<S> {
    [S::cst(a[0]), S::cst(a[1]), S::cst(a[2])]
}

/// The values of a vector.
pub fn val3<S: Scalar>(a: V3<S>) -> [f64; 3] {
    [a[0].value(), a[1].value(), a[2].value()]
}

/// Euclidean norm of plain values.
pub fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}

/// A unit quaternion `[w, x, y, z]`.
pub type Quat<S> = [S; 4];

/// Hamilton product `a ⊗ b`.
pub fn qmul<S: Scalar>(a: Quat<S>, b: Quat<S>) -> Quat<S> {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

/// `exp(½·dt·ω)` as a quaternion: the rotation by the world-frame angular velocity ω over dt
/// (DESIGN §8, `q_{i+1} = exp(½Tω) ⊗ q_i`). Smooth at ω = 0 (series below 1e-6 rad).
pub fn qexp<S: Scalar>(omega: V3<S>, dt: f64) -> Quat<S> {
    let half = scale(omega, S::cst(0.5 * dt));
    let phi2 = dot(half, half);
    if phi2.value() < 1e-12 {
        let k = S::cst(1.0) - phi2 / 6.0;
        [S::cst(1.0) - phi2 * 0.5, half[0] * k, half[1] * k, half[2] * k]
    } else {
        let phi = phi2.sqrt();
        let k = phi.sin() / phi;
        [phi.cos(), half[0] * k, half[1] * k, half[2] * k]
    }
}

/// `q` normalised; `None` when its norm is not finite or ≈ 0.
pub fn normalised(q: [f64; 4]) -> Option<[f64; 4]> {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    (n.is_finite() && n > 1e-9).then(|| [q[0] / n, q[1] / n, q[2] / n, q[3] / n])
}

/// Renormalises a quaternion of scalars (keeps a long prediction on the unit sphere).
pub fn qnormalise<S: Scalar>(q: Quat<S>) -> Quat<S> {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
}

/// `q·v·q*` for a unit quaternion.
pub fn rotate<S: Scalar>(q: Quat<S>, v: V3<S>) -> V3<S> {
    let u = [q[1], q[2], q[3]];
    let t = scale(cross(u, v), S::cst(2.0));
    add(add(v, scale(t, q[0])), cross(u, t))
}

/// A capsule: the segment `a`–`b` in its body's frame, inflated by `radius` (m).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Capsule {
    /// First end of the axis, m (body frame).
    pub a: [f64; 3],
    /// Second end of the axis, m (body frame); equal to `a` for a sphere.
    pub b: [f64; 3],
    /// Radius, m.
    pub radius: f64,
}

impl Capsule {
    /// Checks that every number is finite and the radius positive; names the field otherwise.
    pub fn validate(&self, what: &str) -> Result<(), String> {
        if !self.a.iter().chain(&self.b).all(|v| v.is_finite()) {
            return Err(format!("{what}: a and b must be finite"));
        }
        if !(self.radius.is_finite() && self.radius > 0.0) {
            return Err(format!("{what}.radius must be > 0 (m), got {}", self.radius));
        }
        Ok(())
    }

    /// The axis' ends in the world for a body at `p` with orientation `q`.
    pub fn world_axis<S: Scalar>(&self, p: V3<S>, q: Quat<S>) -> (V3<S>, V3<S>) {
        (add(p, rotate(q, cst3(self.a))), add(p, rotate(q, cst3(self.b))))
    }
}

fn clamp01<S: Scalar>(x: S) -> S {
    if x.value() < 0.0 {
        S::cst(0.0)
    } else if x.value() > 1.0 {
        S::cst(1.0)
    } else {
        x
    }
}

/// Closest points `(c1, c2)` between segments `p1–q1` and `p2–q2` (Ericson §5.1.9).
pub fn closest_points_segments<S: Scalar>(p1: V3<S>, q1: V3<S>, p2: V3<S>, q2: V3<S>) -> (V3<S>, V3<S>) {
    const EPS: f64 = 1e-12;
    let d1 = sub(q1, p1);
    let d2 = sub(q2, p2);
    let r = sub(p1, p2);
    let a = dot(d1, d1);
    let e = dot(d2, d2);
    let f = dot(d2, r);
    let zero = S::cst(0.0);
    let (s, t) = if a.value() <= EPS && e.value() <= EPS {
        (zero, zero)
    } else if a.value() <= EPS {
        (zero, clamp01(f / e))
    } else {
        let c = dot(d1, r);
        if e.value() <= EPS {
            (clamp01(-c / a), zero)
        } else {
            let b = dot(d1, d2);
            let denom = a * e - b * b;
            let s = if denom.value() > EPS * a.value() * e.value() { clamp01((b * f - c * e) / denom) } else { zero };
            let t = (b * s + f) / e;
            if t.value() < 0.0 {
                (clamp01(-c / a), zero)
            } else if t.value() > 1.0 {
                (clamp01((b - c) / a), S::cst(1.0))
            } else {
                (s, t)
            }
        }
    };
    (add(p1, scale(d1, s)), add(p2, scale(d2, t)))
}

/// The robot–obstacle quantities of DESIGN §8 for one pair of capsules.
#[derive(Clone, Copy, Debug)]
pub struct CapsuleContact<S> {
    /// Closest point on the robot's axis.
    pub c_r: V3<S>,
    /// Closest point on the obstacle's axis.
    pub c_o: V3<S>,
    /// Axis distance ℓ = ‖c_r − c_o‖.
    pub axis_distance: S,
    /// Unit normal n = (c_r − c_o)/ℓ, from the obstacle towards the robot.
    pub normal: V3<S>,
    /// Agent point p1 = c_r − r_r·n on the robot's surface.
    pub p1: V3<S>,
    /// Signed surface distance d = ℓ − r_r − r_o, m.
    pub distance: S,
    /// Γ = (max(ℓ − r_r, 0)/r_o)², unclamped.
    pub gamma: S,
}

/// Evaluates the pair: robot capsule at `(p_e, q_e)`, obstacle capsule at `(p_o, q_o)`.
///
/// When the axes touch (ℓ ≈ 0) the normal is undefined; the direction from the obstacle's
/// frame origin to the robot's is used, then +z, so the result stays finite (Γ is 0 there).
pub fn capsule_contact<S: Scalar>(
    robot: &Capsule,
    p_e: V3<S>,
    q_e: Quat<S>,
    obstacle: &Capsule,
    p_o: V3<S>,
    q_o: Quat<S>,
) -> CapsuleContact<S> {
    let (ra, rb) = robot.world_axis(p_e, q_e);
    let (oa, ob) = obstacle.world_axis(p_o, q_o);
    let (c_r, c_o) = closest_points_segments(ra, rb, oa, ob);
    let diff = sub(c_r, c_o);
    let l2 = dot(diff, diff);
    let (axis_distance, normal) = if l2.value() > 1e-18 {
        let l = l2.sqrt();
        (l, scale(diff, S::cst(1.0) / l))
    } else {
        let fallback = sub(p_e, p_o);
        let fl = dot(fallback, fallback);
        let n = if fl.value() > 1e-18 { scale(fallback, S::cst(1.0) / fl.sqrt()) } else { cst3([0.0, 0.0, 1.0]) };
        (S::cst(0.0), n)
    };
    let p1 = sub(c_r, scale(normal, S::cst(robot.radius)));
    let distance = axis_distance - (robot.radius + obstacle.radius);
    let outside = axis_distance - robot.radius;
    let outside = if outside.value() > 0.0 { outside } else { S::cst(0.0) };
    let ratio = outside / obstacle.radius;
    CapsuleContact { c_r, c_o, axis_distance, normal, p1, distance, gamma: ratio * ratio }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn point_on(p: [f64; 3], q: [f64; 3], s: f64) -> [f64; 3] {
        add(p, scale(sub(q, p), s))
    }

    fn v3() -> impl Strategy<Value = [f64; 3]> {
        prop::array::uniform3(-1.0..1.0f64)
    }

    proptest! {
        #![proptest_config(ProptestConfig { rng_seed: proptest::test_runner::RngSeed::Fixed(7), ..ProptestConfig::default() })]

        /// The closest points lie on their segments and no sampled pair of points is closer.
        #[test]
        fn closest_points_are_closest(p1 in v3(), q1 in v3(), p2 in v3(), q2 in v3()) {
            let (c1, c2) = closest_points_segments(p1, q1, p2, q2);
            let best = norm(sub(c1, c2));
            for i in 0..=40 {
                for j in 0..=40 {
                    let a = point_on(p1, q1, i as f64 / 40.0);
                    let b = point_on(p2, q2, j as f64 / 40.0);
                    prop_assert!(norm(sub(a, b)) >= best - 1e-9);
                }
            }
            // c1 on segment 1: |p1c1| + |c1q1| = |p1q1|.
            prop_assert!((norm(sub(c1, p1)) + norm(sub(q1, c1)) - norm(sub(q1, p1))).abs() < 1e-9);
            prop_assert!((norm(sub(c2, p2)) + norm(sub(q2, c2)) - norm(sub(q2, p2))).abs() < 1e-9);
        }

        /// parry (an independent implementation) agrees with the closed form the MPC keeps for
        /// its derivatives: the distance between two capsules' axes (parry's segment–segment
        /// query) to 1e-9 m, so their surface distance ℓ − r₁ − r₂ too; parry's general convex
        /// query (GJK on the capsules as shapes, iterative) to 1e-5 m (seen: 1.1e-6 m).
        #[test]
        fn parry_agrees_with_the_closed_form_capsule_distance(
            p1 in v3(), q1 in v3(), p2 in v3(), q2 in v3(), r1 in 0.01..0.2f64, r2 in 0.01..0.2f64,
        ) {
            use parry3d_f64::na::{Isometry3, Point3};
            use parry3d_f64::shape::{Capsule as ParryCapsule, Segment};
            let robot = Capsule { a: p1, b: q1, radius: r1 };
            let other = Capsule { a: p2, b: q2, radius: r2 };
            let id = [1.0, 0.0, 0.0, 0.0];
            let ours = capsule_contact(&robot, [0.0; 3], id, &other, [0.0; 3], id);
            let pt = |v: [f64; 3]| Point3::new(v[0], v[1], v[2]);
            let at = Isometry3::identity();
            let axis = parry3d_f64::query::distance(&at, &Segment::new(pt(p1), pt(q1)), &at, &Segment::new(pt(p2), pt(q2)))
                .unwrap();
            prop_assert!((axis - ours.axis_distance).abs() < 1e-9, "axes: parry {axis}, ours {}", ours.axis_distance);
            if ours.distance > 1e-3 {
                let shapes = parry3d_f64::query::distance(
                    &at, &ParryCapsule::new(pt(p1), pt(q1), r1), &at, &ParryCapsule::new(pt(p2), pt(q2), r2),
                ).unwrap();
                prop_assert!((shapes - ours.distance).abs() < 1e-5, "surfaces: parry {shapes}, ours {}", ours.distance);
            }
        }

        /// Rotations keep lengths and `qexp` composes to the rotation about a fixed axis.
        #[test]
        fn rotation_is_rigid(v in v3(), w in v3(), dt in 0.001..0.1f64) {
            let q = qexp(w, dt);
            let r = rotate(q, v);
            prop_assert!((norm(r) - norm(v)).abs() < 1e-12);
            let q2 = qmul(q, q);
            let direct = qexp(w, 2.0 * dt);
            for k in 0..4 {
                prop_assert!((q2[k] - direct[k]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn parallel_axes_are_deterministic() {
        let (c1, c2) = closest_points_segments([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, 1.0, 0.0], [1.5, 1.0, 0.0]);
        // Overlapping parallel axes: s = 0 is tried first, t clamps to 0, then s is re-solved.
        assert_eq!(c1, [0.5, 0.0, 0.0]);
        assert_eq!(c2, [0.5, 1.0, 0.0]);
    }

    #[test]
    fn sphere_contact_quantities() {
        let robot = Capsule { a: [0.0; 3], b: [0.0, 0.0, 0.12], radius: 0.04 };
        let ball = Capsule { a: [0.0; 3], b: [0.0; 3], radius: 0.05 };
        let id = [1.0, 0.0, 0.0, 0.0];
        let c = capsule_contact(&robot, [0.5, 0.0, 0.3], id, &ball, [0.7, 0.0, 0.36], id);
        assert!((c.axis_distance - 0.2).abs() < 1e-12);
        assert!((c.distance - 0.11).abs() < 1e-12);
        assert_eq!(c.normal, [-1.0, 0.0, 0.0]);
        assert!((c.p1[0] - 0.54).abs() < 1e-12 && (c.p1[2] - 0.36).abs() < 1e-12);
        assert!((c.gamma - (0.16f64 / 0.05).powi(2)).abs() < 1e-9);
        // Axes touching: finite, Γ = 0.
        let c = capsule_contact(&robot, [0.5, 0.0, 0.3], id, &ball, [0.5, 0.0, 0.35], id);
        assert_eq!(c.gamma, 0.0);
        assert!(c.normal.iter().all(|v| v.is_finite()));
    }
}
