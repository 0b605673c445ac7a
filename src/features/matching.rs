//! Descriptor matching: exact nearest neighbours by squared distance on the
//! byte descriptors, Lowe's ratio test and a mutual (cross) check. One pass
//! over all pairs gives both directions, so the mutual check costs nothing extra.
//!
//! The pass is exhaustive, so its inner product is the cost of matching. On
//! x86-64 with AVX2 (checked at run time) the descriptors are widened to 16
//! bits once and each one of A is held in registers against four of B at a
//! time (`vpmaddwd`), over blocks of B that stay in cache: about five times
//! the plain loop, with the same integer distances and so the same matches.
//! wasm32 with SIMD (the page's build enables simd128) does the same with
//! 8-lane `i32x4.dot_i16x8_s`.

use super::sift::DESCRIPTOR_LEN;

#[derive(Debug, Clone, PartialEq)]
pub struct MatchOptions {
    /// Best distance / second-best distance must be below this (Lowe's 0.8).
    pub max_ratio: f32,
    /// Keep a match only when each descriptor is the other's nearest neighbour.
    pub mutual: bool,
}

impl Default for MatchOptions {
    fn default() -> Self {
        Self { max_ratio: 0.8, mutual: true }
    }
}

/// The nearest and second-nearest neighbour of one descriptor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Nearest {
    /// Index of the nearest neighbour, `u32::MAX` when there is none.
    pub best: u32,
    pub best_d2: u32,
    pub second_d2: u32,
}

pub const NO_NEIGHBOUR: Nearest = Nearest { best: u32::MAX, best_d2: u32::MAX, second_d2: u32::MAX };

impl Nearest {
    /// Offers a candidate; on equal distances the earlier index stays.
    #[inline(always)]
    fn offer(&mut self, index: u32, d2: u32) {
        // Most candidates beat neither neighbour: one well-predicted branch for them.
        if d2 < self.second_d2 {
            if d2 < self.best_d2 {
                self.second_d2 = self.best_d2;
                self.best_d2 = d2;
                self.best = index;
            } else {
                self.second_d2 = d2;
            }
        }
    }

    fn passes_ratio(&self, max_ratio: f32) -> bool {
        // d1 < r * d2  <=>  d1^2 < r^2 * d2^2 ; with no second neighbour the ratio is 0.
        self.best != u32::MAX
            && (self.second_d2 == u32::MAX
                || (self.best_d2 as f64) < (max_ratio as f64).powi(2) * self.second_d2 as f64)
    }
}

fn squared_norms(descriptors: &[u8]) -> Vec<u32> {
    descriptors.chunks_exact(DESCRIPTOR_LEN).map(|d| d.iter().map(|&v| v as u32 * v as u32).sum()).collect()
}

#[inline]
fn dot(a: &[u8], b: &[u8]) -> u32 {
    a.iter().zip(b).map(|(&x, &y)| x as u32 * y as u32).sum()
}

/// Nearest neighbours in both directions from one pass over all pairs:
/// (for each descriptor of A among B, for each of B among A).
pub fn nearest_neighbours(a: &[u8], b: &[u8]) -> (Vec<Nearest>, Vec<Nearest>) {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above), the only requirement
        // of this function; it touches memory through safe indexing only.
        return unsafe { avx2::nearest_neighbours(a, b) };
    }
    #[cfg(all(target_arch = "wasm32", target_feature = "simd128"))]
    return simd128::nearest_neighbours(a, b);
    #[allow(unreachable_code)]
    nearest_neighbours_portable(a, b)
}

/// [`nearest_neighbours`] in plain code, for any target.
pub fn nearest_neighbours_portable(a: &[u8], b: &[u8]) -> (Vec<Nearest>, Vec<Nearest>) {
    let (norms_a, norms_b) = (squared_norms(a), squared_norms(b));
    let mut forward = vec![NO_NEIGHBOUR; norms_a.len()];
    let mut backward = vec![NO_NEIGHBOUR; norms_b.len()];
    for (i, da) in a.chunks_exact(DESCRIPTOR_LEN).enumerate() {
        for (j, db) in b.chunks_exact(DESCRIPTOR_LEN).enumerate() {
            let d2 = norms_a[i] + norms_b[j] - 2 * dot(da, db);
            forward[i].offer(j as u32, d2);
            backward[j].offer(i as u32, d2);
        }
    }
    (forward, backward)
}

/// The blocked pass both SIMD paths run: each descriptor of A against four
/// of B at a time (`dots4`, then `dot` for the rest) over blocks of `BLOCK`
/// descriptors of B. Written once as a macro so that it expands inside each
/// path's own function: a shared generic function would not inherit
/// `#[target_feature(enable = "avx2")]`, and its intrinsics would not inline.
/// It uses the calling module's `widen`, `dots4`, `dot` and `BLOCK`.
#[allow(unused_macros)]
macro_rules! blocked_nearest_neighbours {
    ($a:expr, $b:expr) => {{
        let (a, b): (&[u8], &[u8]) = ($a, $b);
        let (norms_a, norms_b) = (squared_norms(a), squared_norms(b));
        let (wide_a, wide_b) = (widen(a), widen(b));
        let mut forward = vec![NO_NEIGHBOUR; wide_a.len()];
        let mut backward = vec![NO_NEIGHBOUR; wide_b.len()];
        for j0 in (0..wide_b.len()).step_by(BLOCK) {
            let j1 = (j0 + BLOCK).min(wide_b.len());
            for (i, da) in wide_a.iter().enumerate() {
                let mut near = forward[i];
                let mut j = j0;
                while j + 4 <= j1 {
                    let d = dots4(da, &wide_b[j..j + 4]);
                    for (t, &dt) in d.iter().enumerate() {
                        let d2 = norms_a[i] + norms_b[j + t] - 2 * dt as u32;
                        near.offer((j + t) as u32, d2);
                        backward[j + t].offer(i as u32, d2);
                    }
                    j += 4;
                }
                for j in j..j1 {
                    let d2 = norms_a[i] + norms_b[j] - 2 * dot(da, &wide_b[j]) as u32;
                    near.offer(j as u32, d2);
                    backward[j].offer(i as u32, d2);
                }
                forward[i] = near;
            }
        }
        (forward, backward)
    }};
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{squared_norms, Nearest, DESCRIPTOR_LEN, NO_NEIGHBOUR};
    use std::arch::x86_64::*;

    /// 16 lanes of 16 bits per register, so a descriptor is eight registers.
    const REGISTERS: usize = DESCRIPTOR_LEN / 16;
    type Wide = [__m256i; REGISTERS];
    /// Descriptors of B per block: 256 x 256 bytes, which stays in L2 while
    /// every descriptor of A passes over it.
    const BLOCK: usize = 256;

    fn widen(descriptors: &[u8]) -> Vec<Wide> {
        descriptors
            .chunks_exact(DESCRIPTOR_LEN)
            .map(|d| bytemuck::cast::<[i16; DESCRIPTOR_LEN], Wide>(std::array::from_fn(|k| d[k] as i16)))
            .collect()
    }

    /// Dot products of `a` with four descriptors. Bytes are at most 255, so
    /// each `vpmaddwd` pair sum (< 2^17) and the total (< 2^23) are exact.
    #[target_feature(enable = "avx2")]
    fn dots4(a: &Wide, b: &[Wide]) -> [i32; 4] {
        let mut acc = [_mm256_setzero_si256(); 4];
        for (t, bt) in b.iter().take(4).enumerate() {
            for c in 0..REGISTERS {
                acc[t] = _mm256_add_epi32(acc[t], _mm256_madd_epi16(a[c], bt[c]));
            }
        }
        let h = _mm256_hadd_epi32(_mm256_hadd_epi32(acc[0], acc[1]), _mm256_hadd_epi32(acc[2], acc[3]));
        bytemuck::cast(_mm_add_epi32(_mm256_castsi256_si128(h), _mm256_extracti128_si256::<1>(h)))
    }

    #[target_feature(enable = "avx2")]
    fn dot(a: &Wide, b: &Wide) -> i32 {
        let mut acc = _mm256_setzero_si256();
        for c in 0..REGISTERS {
            acc = _mm256_add_epi32(acc, _mm256_madd_epi16(a[c], b[c]));
        }
        bytemuck::cast::<__m256i, [i32; 8]>(acc).iter().sum()
    }

    /// Same results as [`super::nearest_neighbours_portable`]: the distances
    /// are the same integers and each list hears its candidates in index order.
    #[target_feature(enable = "avx2")]
    pub(super) fn nearest_neighbours(a: &[u8], b: &[u8]) -> (Vec<Nearest>, Vec<Nearest>) {
        blocked_nearest_neighbours!(a, b)
    }
}

/// The AVX2 path's twin for wasm32 built with simd128 (every current
/// browser runs it): descriptors widened to 16 bits once, each one of A
/// against four of B at a time, blocks of B kept small.
#[cfg(all(target_arch = "wasm32", target_feature = "simd128"))]
mod simd128 {
    use super::{squared_norms, Nearest, DESCRIPTOR_LEN, NO_NEIGHBOUR};
    use core::arch::wasm32::*;

    /// 8 lanes of 16 bits per register, so a descriptor is 16 registers.
    const REGISTERS: usize = DESCRIPTOR_LEN / 8;
    type Wide = [v128; REGISTERS];
    /// Descriptors of B per block (64 KiB of widened descriptors).
    const BLOCK: usize = 256;

    fn widen(descriptors: &[u8]) -> Vec<Wide> {
        descriptors
            .chunks_exact(DESCRIPTOR_LEN)
            .map(|d| {
                std::array::from_fn(|c| {
                    let v = |k: usize| d[c * 8 + k] as i16;
                    i16x8(v(0), v(1), v(2), v(3), v(4), v(5), v(6), v(7))
                })
            })
            .collect()
    }

    #[inline(always)]
    fn lanes_sum(v: v128) -> i32 {
        i32x4_extract_lane::<0>(v)
            + i32x4_extract_lane::<1>(v)
            + i32x4_extract_lane::<2>(v)
            + i32x4_extract_lane::<3>(v)
    }

    /// Dot products of `a` with four descriptors. Bytes are at most 255, so
    /// each lane's pair sum (< 2^17) and the total (< 2^23) are exact.
    #[inline(always)]
    fn dots4(a: &Wide, b: &[Wide]) -> [i32; 4] {
        let mut acc = [i32x4_splat(0); 4];
        for (t, bt) in b.iter().take(4).enumerate() {
            for c in 0..REGISTERS {
                acc[t] = i32x4_add(acc[t], i32x4_dot_i16x8(a[c], bt[c]));
            }
        }
        acc.map(lanes_sum)
    }

    #[inline(always)]
    fn dot(a: &Wide, b: &Wide) -> i32 {
        let mut acc = i32x4_splat(0);
        for c in 0..REGISTERS {
            acc = i32x4_add(acc, i32x4_dot_i16x8(a[c], b[c]));
        }
        lanes_sum(acc)
    }

    /// Same results as [`super::nearest_neighbours_portable`]: the distances
    /// are the same integers and each list hears its candidates in index order.
    pub(super) fn nearest_neighbours(a: &[u8], b: &[u8]) -> (Vec<Nearest>, Vec<Nearest>) {
        blocked_nearest_neighbours!(a, b)
    }
}

/// Matches that pass the ratio test (and, with `mutual`, the cross check),
/// from nearest-neighbour lists however they were computed (CPU or GPU).
pub fn matches_from_neighbours(forward: &[Nearest], backward: &[Nearest], options: &MatchOptions) -> Vec<(u32, u32)> {
    forward
        .iter()
        .enumerate()
        .filter(|(_, near)| near.passes_ratio(options.max_ratio))
        .filter(|(i, near)| {
            !options.mutual || backward.get(near.best as usize).is_some_and(|back| back.best == *i as u32)
        })
        .map(|(i, near)| (i as u32, near.best))
        .collect()
}

/// Matches descriptors of image A to image B (each `DESCRIPTOR_LEN` bytes
/// per keypoint); returns (index in A, index in B) pairs, ordered by A.
pub fn match_descriptors(a: &[u8], b: &[u8], options: &MatchOptions) -> Vec<(u32, u32)> {
    let (forward, backward) = nearest_neighbours(a, b);
    matches_from_neighbours(&forward, &backward, options)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn random_descriptors(count: usize, seed: u64) -> Vec<u8> {
        let mut rng = crate::estimators::SplitMix64::new(seed);
        (0..count * DESCRIPTOR_LEN).map(|_| (rng.next_u64() % 128) as u8).collect()
    }

    #[test]
    fn perturbed_copies_match_their_originals_and_distractors_do_not() {
        let originals = random_descriptors(200, 1);
        // B holds a noisy copy of the first 150 originals in reverse order, then 100 unrelated.
        let mut b = Vec::new();
        for i in (0..150).rev() {
            b.extend(
                originals[i * DESCRIPTOR_LEN..(i + 1) * DESCRIPTOR_LEN]
                    .iter()
                    .enumerate()
                    .map(|(k, &v)| v.saturating_add((k % 3) as u8)),
            );
        }
        b.extend(random_descriptors(100, 2));
        let matches = match_descriptors(&originals, &b, &MatchOptions::default());
        assert_eq!(matches.len(), 150, "each copy matches once and nothing else passes the ratio test");
        for (i, j) in matches {
            assert_eq!(j, 149 - i, "original {i} matched copy {j}");
        }
    }

    #[test]
    fn ratio_test_rejects_ambiguous_neighbours_and_mutual_check_one_sided_ones() {
        let a = random_descriptors(1, 7);
        // Two candidates one step away on every byte, up and down: ambiguous, so no match.
        let mut b: Vec<u8> = a.iter().map(|v| v + 1).collect();
        b.extend(a.iter().map(|v| v.saturating_sub(1)));
        assert!(match_descriptors(&a, &b, &MatchOptions::default()).is_empty());
        // Without the ratio test it takes one of them.
        let loose = MatchOptions { max_ratio: 1.1, mutual: true };
        assert_eq!(match_descriptors(&a, &b, &loose).len(), 1);
        // Two A descriptors whose nearest B is the same one: mutual keeps only the closer.
        let mut a2 = a.clone();
        a2.extend(a.iter().map(|v| v.saturating_add(9)));
        let b2 = a.clone();
        let mutual = match_descriptors(&a2, &b2, &MatchOptions::default());
        assert_eq!(mutual, vec![(0, 0)]);
        let one_sided = match_descriptors(&a2, &b2, &MatchOptions { mutual: false, ..Default::default() });
        assert_eq!(one_sided.len(), 2);
    }

    #[test]
    fn fast_path_gives_the_portable_neighbours_exactly() {
        // Sizes off the block and the four-wide step; bytes up to 255; exact ties.
        let mut a: Vec<u8> = random_descriptors(301, 3).iter().map(|v| v.wrapping_mul(2) | 1).collect();
        let b = random_descriptors(523, 4);
        a.extend_from_slice(&b[..DESCRIPTOR_LEN]);
        a.extend_from_slice(&b[..DESCRIPTOR_LEN]);
        let fast = nearest_neighbours(&a, &b);
        let portable = nearest_neighbours_portable(&a, &b);
        assert_eq!(fast, portable);
        assert_eq!(fast.0[301].best, 0);
        assert_eq!(fast.0[301].best_d2, 0);
        assert_eq!(fast.1[0].best, 301, "the earlier of two equal candidates stays");
    }

    #[test]
    fn empty_inputs_give_no_matches() {
        assert!(match_descriptors(&[], &random_descriptors(3, 1), &MatchOptions::default()).is_empty());
        assert!(match_descriptors(&random_descriptors(3, 1), &[], &MatchOptions::default()).is_empty());
    }
}
