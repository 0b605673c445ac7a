//! Descriptor matching: exact nearest neighbours by squared distance on the
//! byte descriptors, Lowe's ratio test and a mutual (cross) check. One pass
//! over all pairs gives both directions, so the mutual check costs nothing extra.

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
    #[inline]
    fn offer(&mut self, index: u32, d2: u32) {
        if d2 < self.best_d2 {
            self.second_d2 = self.best_d2;
            self.best_d2 = d2;
            self.best = index;
        } else if d2 < self.second_d2 {
            self.second_d2 = d2;
        }
    }

    fn passes_ratio(&self, max_ratio: f32) -> bool {
        // d1 < r * d2  <=>  d1^2 < r^2 * d2^2 ; with no second neighbour the ratio is 0.
        self.best != u32::MAX && (self.second_d2 == u32::MAX || (self.best_d2 as f64) < (max_ratio as f64).powi(2) * self.second_d2 as f64)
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

/// Matches that pass the ratio test (and, with `mutual`, the cross check),
/// from nearest-neighbour lists however they were computed (CPU or GPU).
pub fn matches_from_neighbours(forward: &[Nearest], backward: &[Nearest], options: &MatchOptions) -> Vec<(u32, u32)> {
    forward
        .iter()
        .enumerate()
        .filter(|(_, near)| near.passes_ratio(options.max_ratio))
        .filter(|(i, near)| !options.mutual || backward.get(near.best as usize).is_some_and(|back| back.best == *i as u32))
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
            b.extend(originals[i * DESCRIPTOR_LEN..(i + 1) * DESCRIPTOR_LEN].iter().enumerate().map(|(k, &v)| v.saturating_add((k % 3) as u8)));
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
    fn empty_inputs_give_no_matches() {
        assert!(match_descriptors(&[], &random_descriptors(3, 1), &MatchOptions::default()).is_empty());
        assert!(match_descriptors(&random_descriptors(3, 1), &[], &MatchOptions::default()).is_empty());
    }
}
