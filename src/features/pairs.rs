//! Which image pairs to match. Matching every pair costs n^2/2 matcher
//! runs, fine for a few dozen photos and hopeless for hundreds, so:
//! exhaustive for small sets, a sliding window for video frames, and for
//! large sets a retrieval shortlist from a VLAD global descriptor (Jegou et
//! al. 2010) over a small k-means vocabulary of the images' own SIFT.

use crate::estimators::SplitMix64;

use super::sift::DESCRIPTOR_LEN;

/// Above this many images, [`PairStrategy::Auto`] switches from exhaustive
/// matching to a retrieval shortlist (COLMAP's guidance: exhaustive up to a
/// few hundred; 150 keeps a browser tab under ~11k matcher runs).
pub const EXHAUSTIVE_MAX_IMAGES: usize = 150;

#[derive(Debug, Clone, PartialEq)]
pub enum PairStrategy {
    /// Exhaustive up to [`EXHAUSTIVE_MAX_IMAGES`], retrieval above.
    Auto,
    Exhaustive,
    /// Each image with the next `window` ones (frames of a video).
    Sequential {
        window: usize,
    },
    /// Each image with its `neighbours` most similar images by VLAD.
    Retrieval {
        neighbours: usize,
    },
}

/// Options of the VLAD vocabulary.
#[derive(Debug, Clone, PartialEq)]
pub struct RetrievalOptions {
    /// Visual words (k-means centres).
    pub words: usize,
    /// Descriptors sampled over all images to train the vocabulary.
    pub training_descriptors: usize,
    pub kmeans_iterations: usize,
    pub seed: u64,
}

impl Default for RetrievalOptions {
    fn default() -> Self {
        Self { words: 32, training_descriptors: 20_000, kmeans_iterations: 8, seed: 0 }
    }
}

fn ordered(a: usize, b: usize) -> (u32, u32) {
    (a.min(b) as u32, a.max(b) as u32)
}

pub fn exhaustive(count: usize) -> Vec<(u32, u32)> {
    (0..count).flat_map(|a| (a + 1..count).map(move |b| ordered(a, b))).collect()
}

pub fn sequential(count: usize, window: usize) -> Vec<(u32, u32)> {
    (0..count).flat_map(|a| (a + 1..count.min(a + 1 + window)).map(move |b| ordered(a, b))).collect()
}

/// Image pairs to match, each (lower index, higher index), sorted, without duplicates.
/// `descriptors[i]` holds image i's SIFT descriptors (`DESCRIPTOR_LEN` bytes each).
pub fn select_pairs(strategy: &PairStrategy, descriptors: &[&[u8]], retrieval: &RetrievalOptions) -> Vec<(u32, u32)> {
    let count = descriptors.len();
    let mut pairs = match strategy {
        PairStrategy::Exhaustive => exhaustive(count),
        PairStrategy::Auto if count <= EXHAUSTIVE_MAX_IMAGES => exhaustive(count),
        PairStrategy::Auto => shortlist(&vlad_descriptors(descriptors, retrieval), 30),
        PairStrategy::Sequential { window } => sequential(count, *window),
        PairStrategy::Retrieval { neighbours } => shortlist(&vlad_descriptors(descriptors, retrieval), *neighbours),
    };
    pairs.sort_unstable();
    pairs.dedup();
    pairs
}

/// Each image paired with its `neighbours` most similar others (cosine of VLAD vectors).
pub fn shortlist(global: &[Vec<f32>], neighbours: usize) -> Vec<(u32, u32)> {
    let mut pairs = Vec::new();
    for (a, va) in global.iter().enumerate() {
        let mut scored: Vec<(f32, usize)> = global
            .iter()
            .enumerate()
            .filter(|(b, _)| *b != a)
            .map(|(b, vb)| (va.iter().zip(vb).map(|(x, y)| x * y).sum(), b))
            .collect();
        scored.sort_by(|x, y| y.0.total_cmp(&x.0).then(x.1.cmp(&y.1)));
        pairs.extend(scored.into_iter().take(neighbours).map(|(_, b)| ordered(a, b)));
    }
    pairs.sort_unstable();
    pairs.dedup();
    pairs
}

fn as_floats(descriptor: &[u8]) -> [f32; DESCRIPTOR_LEN] {
    let mut out = [0f32; DESCRIPTOR_LEN];
    out.iter_mut().zip(descriptor).for_each(|(o, &d)| *o = d as f32);
    out
}

fn squared_distance(a: &[f32; DESCRIPTOR_LEN], b: &[f32; DESCRIPTOR_LEN]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

fn nearest(centres: &[[f32; DESCRIPTOR_LEN]], d: &[f32; DESCRIPTOR_LEN]) -> usize {
    let mut best = (f32::INFINITY, 0);
    for (i, c) in centres.iter().enumerate() {
        let dist = squared_distance(c, d);
        if dist < best.0 {
            best = (dist, i);
        }
    }
    best.1
}

/// k-means++ seeding then Lloyd iterations, deterministic for a seed.
fn kmeans(
    samples: &[[f32; DESCRIPTOR_LEN]],
    words: usize,
    iterations: usize,
    rng: &mut SplitMix64,
) -> Vec<[f32; DESCRIPTOR_LEN]> {
    if samples.is_empty() {
        return Vec::new();
    }
    let words = words.min(samples.len()).max(1);
    let mut centres = vec![samples[rng.below(samples.len())]];
    let mut closest: Vec<f32> = samples.iter().map(|s| squared_distance(s, &centres[0])).collect();
    while centres.len() < words {
        let total: f64 = closest.iter().map(|&d| d as f64).sum();
        let next = if total <= 0.0 {
            rng.below(samples.len())
        } else {
            let mut target = rng.unit_f64() * total;
            closest
                .iter()
                .position(|&d| {
                    target -= d as f64;
                    target <= 0.0
                })
                .unwrap_or(samples.len() - 1)
        };
        centres.push(samples[next]);
        let newest = centres[centres.len() - 1];
        closest.iter_mut().zip(samples).for_each(|(c, s)| *c = c.min(squared_distance(s, &newest)));
    }
    for _ in 0..iterations {
        let mut sums = vec![[0f64; DESCRIPTOR_LEN]; centres.len()];
        let mut counts = vec![0usize; centres.len()];
        for s in samples {
            let i = nearest(&centres, s);
            counts[i] += 1;
            sums[i].iter_mut().zip(s).for_each(|(acc, v)| *acc += *v as f64);
        }
        for ((centre, sum), count) in centres.iter_mut().zip(&sums).zip(&counts) {
            if *count > 0 {
                centre.iter_mut().zip(sum).for_each(|(c, s)| *c = (*s / *count as f64) as f32);
            }
        }
    }
    centres
}

/// One VLAD vector per image: residuals to the nearest word summed per word,
/// each word's block L2-normalised (intra-normalisation), then signed
/// square roots and a global L2 normalisation.
pub fn vlad_descriptors(descriptors: &[&[u8]], options: &RetrievalOptions) -> Vec<Vec<f32>> {
    let mut rng = SplitMix64::new(options.seed);
    let total: usize = descriptors.iter().map(|d| d.len() / DESCRIPTOR_LEN).sum();
    let stride = (total / options.training_descriptors.max(1)).max(1);
    let samples: Vec<[f32; DESCRIPTOR_LEN]> =
        descriptors.iter().flat_map(|d| d.chunks_exact(DESCRIPTOR_LEN)).step_by(stride).map(as_floats).collect();
    let centres = kmeans(&samples, options.words, options.kmeans_iterations, &mut rng);
    descriptors
        .iter()
        .map(|image| {
            let mut vlad = vec![0f32; centres.len() * DESCRIPTOR_LEN];
            for d in image.chunks_exact(DESCRIPTOR_LEN) {
                let d = as_floats(d);
                let word = nearest(&centres, &d);
                vlad[word * DESCRIPTOR_LEN..(word + 1) * DESCRIPTOR_LEN]
                    .iter_mut()
                    .zip(d.iter().zip(&centres[word]))
                    .for_each(|(v, (x, c))| *v += x - c);
            }
            for block in vlad.chunks_exact_mut(DESCRIPTOR_LEN) {
                let norm = block.iter().map(|v| v * v).sum::<f32>().sqrt();
                if norm > 0.0 {
                    block.iter_mut().for_each(|v| *v /= norm);
                }
            }
            vlad.iter_mut().for_each(|v| *v = v.signum() * v.abs().sqrt());
            let norm = vlad.iter().map(|v| v * v).sum::<f32>().sqrt();
            if norm > 0.0 {
                vlad.iter_mut().for_each(|v| *v /= norm);
            }
            vlad
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exhaustive_and_sequential_pair_counts() {
        assert_eq!(exhaustive(5).len(), 10);
        assert_eq!(exhaustive(1), vec![]);
        assert_eq!(sequential(5, 2), vec![(0, 1), (0, 2), (1, 2), (1, 3), (2, 3), (2, 4), (3, 4)]);
        let none: Vec<&[u8]> = Vec::new();
        assert!(select_pairs(&PairStrategy::Auto, &none, &RetrievalOptions::default()).is_empty());
    }

    /// Three "places", each with its own pool of descriptors; each image of a
    /// place sees a random subset of its pool, with noise.
    fn places(images_per_place: usize, seed: u64) -> Vec<Vec<u8>> {
        let mut rng = SplitMix64::new(seed);
        let pools: Vec<Vec<[u8; DESCRIPTOR_LEN]>> = (0..3)
            .map(|_| {
                (0..200)
                    .map(|_| {
                        let mut d = [0u8; DESCRIPTOR_LEN];
                        d.iter_mut().for_each(|v| *v = rng.below(100) as u8);
                        d
                    })
                    .collect()
            })
            .collect();
        let mut images = Vec::new();
        for pool in &pools {
            for _ in 0..images_per_place {
                let mut image = Vec::new();
                for d in pool {
                    if rng.unit_f64() < 0.5 {
                        image.extend(d.iter().map(|v| v + rng.below(8) as u8));
                    }
                }
                images.push(image);
            }
        }
        images
    }

    #[test]
    fn retrieval_shortlists_images_of_the_same_place() {
        let images = places(6, 4);
        let views: Vec<&[u8]> = images.iter().map(|v| v.as_slice()).collect();
        let pairs = select_pairs(&PairStrategy::Retrieval { neighbours: 5 }, &views, &RetrievalOptions::default());
        let place = |i: u32| i / 6;
        let same = pairs.iter().filter(|(a, b)| place(*a) == place(*b)).count();
        assert_eq!(same, pairs.len(), "every shortlisted pair is within one place: {pairs:?}");
        // Each image's 5 neighbours are exactly the other 5 of its place: 3 places x 15 pairs.
        assert_eq!(pairs.len(), 45);
        // Deterministic for a seed.
        assert_eq!(
            pairs,
            select_pairs(&PairStrategy::Retrieval { neighbours: 5 }, &views, &RetrievalOptions::default())
        );
    }
}
