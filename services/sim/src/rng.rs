//! Deterministic randomness: a SplitMix64 generator for cohorts and textures, and position
//! hashes for scatterers fixed in tissue. No global state, no OS entropy.

/// SplitMix64 (Steele, Lea & Flood 2014): tiny, fast, and good enough for simulation.
#[derive(Clone, Debug)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// Generator seeded with `seed`.
    pub fn new(seed: u64) -> Self {
        SplitMix64(seed)
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        mix(self.0)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// True with probability `p`.
    pub fn chance(&mut self, p: f64) -> bool {
        self.uniform() < p
    }
}

/// SplitMix64's finaliser: a bijective 64-bit mixer.
#[inline]
pub fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// `x.floor()`, bit for bit, without the call into libm that `f64::floor` becomes on the
/// baseline x86-64 target (no SSE4.1 `roundsd`): the lattice lookups take several floors per
/// sample. Exact: truncation is exact below 2⁵², and the sign of a zero result is the sign of
/// `x` (`floor(−0) = −0`, `floor(0.5) = +0`); larger or non-finite `x` go to `f64::floor`.
#[inline]
pub(crate) fn floor(x: f64) -> f64 {
    if x.abs() < 4_503_599_627_370_496.0 {
        let t = x as i64 as f64;
        let f = if t > x { t - 1.0 } else { t };
        f.copysign(x)
    } else {
        x.floor()
    }
}

/// `(x.floor(), x.floor() as i32)`, bit for bit, from one truncation: the lattice cell of a
/// coordinate and its integer index (see [`floor`]).
#[inline]
pub(crate) fn floor_i32(x: f64) -> (f64, i32) {
    if x.abs() < 2_147_483_647.0 {
        let t = x as i32;
        let t = if f64::from(t) > x { t - 1 } else { t };
        (f64::from(t).copysign(x), t)
    } else {
        let f = x.floor();
        (f, f as i32)
    }
}

/// Hash of an integer lattice point and a seed.
#[inline]
pub fn hash3(seed: u64, x: i32, y: i32, z: i32) -> u64 {
    let k = (x as u32 as u64) | ((y as u32 as u64) << 21) ^ ((z as u32 as u64) << 42);
    mix(k ^ seed.wrapping_mul(0xD6E8_FEB8_6659_FD93))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_sequence_and_sane_moments() {
        let mut a = SplitMix64::new(7);
        let mut b = SplitMix64::new(7);
        assert_eq!(a.next_u64(), b.next_u64());
        let n = 20_000;
        let xs: Vec<f64> = (0..n).map(|_| a.normal()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.03 && (var - 1.0).abs() < 0.05, "{mean} {var}");
    }

    #[test]
    fn floor_is_bit_identical_to_std() {
        let mut r = SplitMix64::new(11);
        let edge = [0.0, -0.0, 0.5, -0.5, 1.0, -1.0, 4.5e15, -4.5e15, 1e300, -1e300, f64::INFINITY, f64::NAN];
        let random = (0..100_000).map(|k| r.normal() * 10f64.powi(k % 12 - 4));
        for x in edge.into_iter().chain(random) {
            assert_eq!(floor(x).to_bits(), x.floor().to_bits(), "{x}");
            let (f, i) = floor_i32(x);
            assert_eq!((f.to_bits(), i), (x.floor().to_bits(), x.floor() as i32), "{x}");
        }
    }

    #[test]
    fn lattice_hash_differs_between_neighbours_and_seeds() {
        assert_ne!(hash3(1, 0, 0, 0), hash3(1, 1, 0, 0));
        assert_ne!(hash3(1, 0, 0, 0), hash3(1, 0, 0, 1));
        assert_ne!(hash3(1, 0, 0, 0), hash3(2, 0, 0, 0));
        assert_eq!(hash3(3, -5, 9, 2), hash3(3, -5, 9, 2));
    }
}
