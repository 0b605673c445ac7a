//! The crate's one family of seeded generators, identical on every target
//! (wasm included) and without a dependency, so a seed repeats a run
//! anywhere: [`Rng`] (xoshiro256++ seeded through SplitMix64) for scenes,
//! training and tests, and the bare [`SplitMix64`] that RANSAC and pair
//! selection draw from (one word of state, cheap to make per call). Both
//! step the same [`splitmix64`]. And [`pcg4d`], a counter-based generator
//! (a hash of four 32-bit words) that the GPU trainer's kernels evaluate in
//! WGSL (shaders/nerf_counter_rng.wgsl) bit for bit as here: a draw depends
//! only on its key, so thousands of invocations draw without sharing state.
//! Not for cryptography.

/// xoshiro256++ (Blackman and Vigna), state filled by SplitMix64 from one seed.
#[derive(Debug, Clone)]
pub struct Rng {
    state: [u64; 4],
}

/// One step of SplitMix64: also a good 64-bit hash of `x`.
pub fn splitmix64(x: &mut u64) -> u64 {
    *x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *x;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// SplitMix64 (Steele, Lea, Flood 2014) as a generator: tiny, fast, good
/// enough to draw RANSAC samples.
#[derive(Clone, Debug)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        Self { state: seed }
    }
    pub fn next_u64(&mut self) -> u64 {
        splitmix64(&mut self.state)
    }
    /// Uniform in `0..n` (n > 0), by Lemire's multiply-shift on 32 bits
    /// (bias < 2^-32 for the n drawn here). Not [`Rng::below`]'s 64-bit
    /// form: RANSAC's pinned outcomes depend on this exact stream.
    pub fn below(&mut self, n: usize) -> usize {
        ((self.next_u64() >> 32).wrapping_mul(n as u64) >> 32) as usize
    }
    /// Uniform in [0, 1), 53 random bits.
    pub fn unit_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
}

impl Rng {
    pub fn new(seed: u64) -> Self {
        let mut sm = seed;
        let state = [splitmix64(&mut sm), splitmix64(&mut sm), splitmix64(&mut sm), splitmix64(&mut sm)];
        Self { state }
    }

    pub fn next_u64(&mut self) -> u64 {
        let s = &mut self.state;
        let result = s[0].wrapping_add(s[3]).rotate_left(23).wrapping_add(s[0]);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        result
    }

    /// Uniform in [0, 1), 53 random bits.
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [low, high).
    pub fn uniform(&mut self, low: f64, high: f64) -> f64 {
        low + (high - low) * self.next_f64()
    }

    /// Uniform integer in [0, n); `n` must be positive.
    pub fn below(&mut self, n: u64) -> u64 {
        // Multiply-shift: bias is below 2^-64 * n, negligible here.
        ((self.next_u64() as u128 * n as u128) >> 64) as u64
    }

    /// Standard normal, by Box-Muller.
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.next_f64(); // (0, 1], so the log is finite
        let u2 = self.next_f64();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// True with probability `p`.
    pub fn chance(&mut self, p: f64) -> bool {
        self.next_f64() < p
    }

    pub fn shuffle<T>(&mut self, items: &mut [T]) {
        for i in (1..items.len()).rev() {
            let j = self.below(i as u64 + 1) as usize;
            items.swap(i, j);
        }
    }
}

/// Jarzynski and Olano's `pcg4d` (JCGT 2020, "Hash Functions for GPU
/// Rendering"): four 32-bit words of key to four of output, in 32-bit
/// wrapping arithmetic (the same on every target and in WGSL).
pub fn pcg4d(key: [u32; 4]) -> [u32; 4] {
    let mut v = key.map(|k| k.wrapping_mul(1_664_525).wrapping_add(1_013_904_223));
    let mix = |v: &mut [u32; 4]| {
        v[0] = v[0].wrapping_add(v[1].wrapping_mul(v[3]));
        v[1] = v[1].wrapping_add(v[2].wrapping_mul(v[0]));
        v[2] = v[2].wrapping_add(v[0].wrapping_mul(v[1]));
        v[3] = v[3].wrapping_add(v[1].wrapping_mul(v[2]));
    };
    mix(&mut v);
    for x in &mut v {
        *x ^= *x >> 16;
    }
    mix(&mut v);
    v
}

/// Distinct streams of one seed: `pcg4d` keyed by (index, counter, the
/// seed's low word plus `stream` times the golden ratio, its high word).
pub fn counter_draw(seed: u64, stream: u32, index: u32, counter: u32) -> [u32; 4] {
    pcg4d([index, counter, (seed as u32).wrapping_add(stream.wrapping_mul(0x9E37_79B9)), (seed >> 32) as u32])
}

/// A word of [`pcg4d`] as a float in [0, 1): its top 24 bits, exactly
/// representable, so WGSL's `f32(x >> 8u) / 16777216.0` gives the same value.
pub fn unit_f32(x: u32) -> f32 {
    (x >> 8) as f32 * (1.0 / 16_777_216.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_stream_and_different_seeds_differ() {
        let a: Vec<u64> = {
            let mut r = Rng::new(7);
            (0..5).map(|_| r.next_u64()).collect()
        };
        let b: Vec<u64> = {
            let mut r = Rng::new(7);
            (0..5).map(|_| r.next_u64()).collect()
        };
        let c: Vec<u64> = {
            let mut r = Rng::new(8);
            (0..5).map(|_| r.next_u64()).collect()
        };
        assert_eq!(a, b);
        assert_ne!(a, c);
    }

    #[test]
    fn splitmix_matches_the_reference_output() {
        // First outputs of the reference SplitMix64 for seed 0.
        let mut x = 0u64;
        assert_eq!(splitmix64(&mut x), 0xE220_A839_7B1D_CDAF);
        let mut g = SplitMix64::new(0);
        assert_eq!(g.next_u64(), 0xE220_A839_7B1D_CDAF);
        assert_eq!(g.next_u64(), 0x6E78_9E6A_A1B9_65F4);
    }

    #[test]
    fn moments_of_uniform_and_normal_are_right() {
        // 20k samples: standard error of the mean ~0.002 (uniform) / 0.007 (normal).
        const N: usize = 20_000;
        const MOMENT_TOL: f64 = 0.03;
        let mut rng = Rng::new(1);
        let uniform: Vec<f64> = (0..N).map(|_| rng.next_f64()).collect();
        let mean = uniform.iter().sum::<f64>() / N as f64;
        assert!((mean - 0.5).abs() < MOMENT_TOL && uniform.iter().all(|u| (0.0..1.0).contains(u)));
        let normal: Vec<f64> = (0..N).map(|_| rng.normal()).collect();
        let mean = normal.iter().sum::<f64>() / N as f64;
        let var = normal.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / N as f64;
        assert!(mean.abs() < MOMENT_TOL && (var - 1.0).abs() < MOMENT_TOL, "{mean} {var}");
        let counts = (0..N).fold([0usize; 3], |mut c, _| {
            c[rng.below(3) as usize] += 1;
            c
        });
        assert!(counts.iter().all(|&c| (c as f64 / N as f64 - 1.0 / 3.0).abs() < MOMENT_TOL), "{counts:?}");
    }

    #[test]
    fn counter_draws_are_uniform_keyed_and_distinct_per_stream() {
        // The first word over many counters fills 16 buckets evenly (chi-square, 15 dof).
        let mut buckets = [0u32; 16];
        for i in 0..32_000u32 {
            buckets[(counter_draw(5, 0, i, 3)[0] >> 28) as usize] += 1;
        }
        let expected = 2000.0;
        let chi2: f64 = buckets.iter().map(|&b| (b as f64 - expected).powi(2) / expected).sum();
        assert!(chi2 < 40.0, "chi-square {chi2:.1} over {buckets:?}");
        // A neighbouring index, counter, stream or seed changes every word.
        let base = counter_draw(5, 0, 10, 3);
        for other in
            [counter_draw(5, 0, 11, 3), counter_draw(5, 0, 10, 4), counter_draw(5, 1, 10, 3), counter_draw(6, 0, 10, 3)]
        {
            assert!(base.iter().zip(&other).all(|(a, b)| a != b), "{base:?} vs {other:?}");
        }
        assert_eq!(counter_draw(5, 0, 10, 3), base);
        assert_eq!(unit_f32(u32::MAX), 16_777_215.0 / 16_777_216.0);
        assert_eq!(unit_f32(255), 0.0);
    }
}
