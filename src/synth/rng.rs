//! Counter-based random numbers.
//!
//! Every random decision is drawn from a generator seeded by a hash of where
//! it is made (seed, sequence, frame, pixel, ...), never from a shared stream.
//! That way rayon may render rows in any order and the output is still the
//! same, and the generator is a few lines of integer arithmetic that cannot
//! change under us with a dependency update.

/// SplitMix64's finaliser: a cheap, well-mixed 64-bit bijection.
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Hashes a tuple of integers into one well-mixed 64-bit value.
pub fn hash(parts: &[u64]) -> u64 {
    let mut h = 0x9e37_79b9_7f4a_7c15u64;
    for &p in parts {
        h = mix64(h ^ mix64(p.wrapping_add(0x6a09_e667_f3bc_c909)));
    }
    h
}

/// Domain tags so that, say, the scene layout and the VO noise of the same
/// sequence never share a stream.
pub mod tag {
    /// Scene layout of a sequence.
    pub const SCENE: u64 = 1;
    /// Vehicle trajectory of a sequence.
    pub const PATH: u64 = 2;
    /// Anti-aliasing jitter of a pixel.
    pub const PIXEL: u64 = 3;
    /// Stereo VO noise of a frame.
    pub const VO_STEREO: u64 = 4;
    /// Monocular VO noise of a frame.
    pub const VO_MONO: u64 = 5;
    /// Monocular VO scale drift of a sequence.
    pub const MONO_SCALE: u64 = 6;
    /// Texture lattice values.
    pub const TEXTURE: u64 = 7;
    /// Rig and world of a sequence (`--variety`).
    pub const RIG: u64 = 8;
}

/// A SplitMix64 stream.
#[derive(Clone, Debug)]
pub struct Rng {
    state: u64,
}

impl Rng {
    /// A stream seeded by a hash of `parts`.
    pub fn new(parts: &[u64]) -> Self {
        Self { state: hash(parts) }
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        mix64(self.state)
    }

    /// Uniform in [0, 1).
    pub fn f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.f64()
    }

    /// Uniform integer in [0, n) (n > 0).
    pub fn below(&mut self, n: usize) -> usize {
        (((self.next_u64() >> 32) * n as u64) >> 32) as usize
    }

    /// True with probability `p`.
    pub fn chance(&mut self, p: f64) -> bool {
        self.f64() < p
    }

    /// Standard normal by Box–Muller; libm keeps log and cos identical on
    /// every platform.
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.f64(); // (0, 1]: log stays finite
        let u2 = self.f64();
        (-2.0 * libm::log(u1)).sqrt() * libm::cos(std::f64::consts::TAU * u2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_has_unit_moments() {
        let mut r = Rng::new(&[42]);
        let n = 20000;
        let xs: Vec<f64> = (0..n).map(|_| r.normal()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.03, "mean {mean}");
        assert!((var - 1.0).abs() < 0.04, "var {var}");
    }

    #[test]
    fn below_stays_in_range_and_covers_it() {
        let mut r = Rng::new(&[7, 8]);
        let mut seen = [false; 5];
        for _ in 0..1000 {
            let k = r.below(5);
            seen[k] = true;
        }
        assert!(seen.iter().all(|&s| s));
    }
}
