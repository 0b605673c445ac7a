//! SIFT as published (Lowe 2004), written from the paper and the usual
//! reading of it (OpenCV's and VLFeat's constants): a Gaussian scale space
//! with `octave_resolution` scales per octave, difference-of-Gaussian
//! extrema refined to sub-pixel and sub-scale, low-contrast and edge
//! rejection, one or more dominant orientations, and 4x4x8 descriptors,
//! RootSIFT-normalised and quantised to bytes like COLMAP's.

use super::plane::Plane;
use crate::error::{Error, Result};

/// Descriptor length: 4 x 4 spatial cells x 8 orientation bins.
pub const DESCRIPTOR_LEN: usize = 128;
/// Extrema are searched this far inside each octave's border (VLFeat's 1;
/// the descriptor window is clipped at the border anyway).
const BORDER: usize = 1;
/// Sub-pixel refinement: at most 5 one-pixel moves, taken while the fitted
/// offset exceeds 0.6 px, and offsets of 1.5 or more rejected (VLFeat's rules).
const MAX_REFINE_STEPS: usize = 5;
const REFINE_STEP_OFFSET: f32 = 0.6;
const REFINE_MAX_OFFSET: f32 = 1.5;
/// Orientation histogram: 36 bins, window of 1.5 x scale, radius 3 sigma (Lowe section 5).
const ORIENTATION_BINS: usize = 36;
const ORIENTATION_SIGMA_FACTOR: f32 = 1.5;
/// A second orientation is kept when its peak is within 80 % of the highest (Lowe section 5).
const ORIENTATION_PEAK_RATIO: f32 = 0.8;
/// Descriptor: d x d cells of `DESCRIPTOR_CELL_FACTOR` x scale pixels, n bins each (Lowe section 6).
const DESCRIPTOR_WIDTH: usize = 4;
const DESCRIPTOR_BINS: usize = 8;
const DESCRIPTOR_CELL_FACTOR: f32 = 3.0;
/// Large gradients are clipped at 0.2 of the unit vector before renormalising (Lowe section 6.1).
const DESCRIPTOR_CLIP: f32 = 0.2;
/// Unit RootSIFT values times 512, clamped to a byte: COLMAP's quantisation.
const DESCRIPTOR_QUANT_SCALE: f32 = 512.0;

#[derive(Debug, Clone, PartialEq)]
pub struct SiftOptions {
    /// Keep at most this many detections, the strongest, spread over the
    /// image. As in COLMAP the budget applies before orientations are
    /// assigned, so a keypoint with two orientations yields two features.
    pub max_features: usize,
    /// Scales per octave (Lowe's s = 3).
    pub octave_resolution: usize,
    /// Blur of each octave's base image (Lowe's 1.6).
    pub sigma: f32,
    /// Start from the image upsampled 2x: more, smaller features, 4x the
    /// work. On by default, as in COLMAP (first octave -1): on the Oxford
    /// graffiti pair 1->2 it gave 2.6x the correct matches when measured.
    pub upsample_first_octave: bool,
    /// A DoG extremum is kept when |D| x octave_resolution reaches this
    /// (COLMAP's peak threshold 0.02 / 3 per scale, for images in [0, 1]).
    pub contrast_threshold: f32,
    /// Principal-curvature ratio above which an extremum is an edge.
    /// Lowe and COLMAP use r = 10; 12 is the default here because on the
    /// Oxford graffiti and boat sets it kept 3-12 % more keypoints whose
    /// matches were as often correct (37 % of graffiti img1's features
    /// matched correctly into img2 at both), which took the correct-match
    /// count past COLMAP's on every pair; at 10 two pairs fell 1 % short.
    pub edge_threshold: f32,
    /// Orientations kept per keypoint (COLMAP keeps 2; the GPU path takes at most 8).
    pub max_orientations: usize,
    /// Count the budget the way COLMAP 3.8 does (its `max_num_features`):
    /// whole DoG levels from the coarsest down, until the running count
    /// first exceeds `max_features`; that level is kept whole, so more than
    /// `max_features` detections survive (11814 features with orientations
    /// on boat img1 at 8192). The detections kept are still the strongest,
    /// spread over the image; only their number follows COLMAP's rule.
    /// Off: exactly `max_features` detections.
    pub budget_like_colmap: bool,
}

impl Default for SiftOptions {
    fn default() -> Self {
        Self {
            max_features: 8192,
            octave_resolution: 3,
            sigma: 1.6,
            upsample_first_octave: true,
            contrast_threshold: 0.02,
            edge_threshold: 12.0,
            max_orientations: 2,
            budget_like_colmap: true,
        }
    }
}

impl SiftOptions {
    pub fn check(&self) -> Result<()> {
        let bad = |detail: &str| Err(Error::InvalidInput { detail: format!("SIFT options: {detail}") });
        if self.max_features == 0 {
            return bad("max_features must be at least 1");
        }
        if !(1..=8).contains(&self.octave_resolution) {
            return bad("octave_resolution must be between 1 and 8");
        }
        if !(self.sigma > 0.5 && self.sigma < 10.0) {
            return bad("sigma must be between 0.5 and 10");
        }
        if !(self.contrast_threshold >= 0.0 && self.edge_threshold > 1.0 && self.max_orientations >= 1) {
            return bad("thresholds must be positive (edge_threshold > 1) and max_orientations >= 1");
        }
        Ok(())
    }
}

/// One keypoint in image pixels (COLMAP convention: the top-left pixel's
/// centre is (0.5, 0.5)); `scale` is the blur sigma in image pixels and
/// `orientation` the dominant gradient direction in radians, measured from
/// +x toward +y (clockwise on screen).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Keypoint {
    pub x: f32,
    pub y: f32,
    pub scale: f32,
    pub orientation: f32,
    /// |DoG| at the refined extremum; larger is stronger.
    pub response: f32,
}

/// Keypoints with their descriptors, `DESCRIPTOR_LEN` bytes each, in the same order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SiftFeatures {
    pub keypoints: Vec<Keypoint>,
    pub descriptors: Vec<u8>,
}

impl SiftFeatures {
    pub fn len(&self) -> usize {
        self.keypoints.len()
    }
    pub fn is_empty(&self) -> bool {
        self.keypoints.is_empty()
    }
    pub fn descriptor(&self, index: usize) -> &[u8] {
        &self.descriptors[index * DESCRIPTOR_LEN..(index + 1) * DESCRIPTOR_LEN]
    }
}

/// A refined DoG extremum before orientation assignment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Candidate {
    pub(crate) octave: usize,
    pub(crate) layer: usize,
    /// Refined position (octave pixels, pixel-centre convention) and scale (octave pixels).
    pub(crate) x_octave: f32,
    pub(crate) y_octave: f32,
    pub(crate) sigma_octave: f32,
    pub(crate) response: f32,
}

/// `floor(x + 0.5)`: the rounding WGSL can reproduce exactly (its `round`
/// goes half to even, Rust's half away from zero).
#[inline]
pub(crate) fn round_half_up(x: f32) -> f32 {
    fast_floor(x + 0.5)
}

/// `value` brought into [0, period) by at most one period (inputs here are
/// within one period of the range), the same way in WGSL.
#[inline]
fn wrap_once(value: f32, period: f32) -> f32 {
    if value < 0.0 {
        value + period
    } else if value >= period {
        value - period
    } else {
        value
    }
}

/// An angle in (-3 pi, 3 pi) brought into [0, 2 pi), as WGSL does it.
#[inline]
fn wrap_angle(mut angle: f32) -> f32 {
    const TAU: f32 = std::f32::consts::TAU;
    if angle < 0.0 {
        angle += TAU;
    }
    if angle < 0.0 {
        angle += TAU;
    }
    if angle >= TAU {
        angle -= TAU;
    }
    angle
}

/// Solves `a x = b` by Gaussian elimination with partial pivoting; None
/// when a pivot is zero. `shaders/sift_extrema.wgsl` does the same steps.
pub(crate) fn solve3(mut a: [[f32; 3]; 3], mut b: [f32; 3]) -> Option<[f32; 3]> {
    for k in 0..3 {
        let mut p = k;
        for i in k + 1..3 {
            if a[i][k].abs() > a[p][k].abs() {
                p = i;
            }
        }
        if a[p][k] == 0.0 {
            return None;
        }
        a.swap(k, p);
        b.swap(k, p);
        for i in k + 1..3 {
            let f = a[i][k] / a[k][k];
            for j in k..3 {
                a[i][j] -= f * a[k][j];
            }
            b[i] -= f * b[k];
        }
    }
    let mut x = [0f32; 3];
    for k in (0..3).rev() {
        let mut sum = b[k];
        for j in k + 1..3 {
            sum -= a[k][j] * x[j];
        }
        x[k] = sum / a[k][k];
    }
    Some(x)
}

/// Detects keypoints in a grey image (values in [0, 1], row-major) and
/// describes them. An image smaller than 16 px on a side has no features.
pub fn detect_and_describe(width: usize, height: usize, pixels: &[f32], options: &SiftOptions) -> Result<SiftFeatures> {
    if !check_input(width, height, pixels, options)? {
        return Ok(SiftFeatures::default());
    }
    Ok(detect_streaming(plan_scale_space(width, height, pixels, options), options))
}

/// Checks the options and the image; Ok(false) when the image is too small
/// (under 16 px a side) to have features.
pub fn check_input(width: usize, height: usize, pixels: &[f32], options: &SiftOptions) -> Result<bool> {
    options.check()?;
    if pixels.len() != width * height {
        return Err(Error::InvalidInput {
            detail: format!("a {width}x{height} image needs {} pixels, got {}", width * height, pixels.len()),
        });
    }
    Ok(width.min(height) >= 16)
}

/// What a scale space is built from: the base image (upsampled when asked)
/// before its first blur, the blurs to apply, and how many octaves.
#[derive(Debug, Clone)]
pub struct ScaleSpacePlan {
    pub base: Plane,
    /// Blur that takes the base from its assumed camera blur to `sigma`.
    pub initial_blur: f32,
    /// Blur to add to go from scale i-1 to scale i within an octave.
    pub increments: Vec<f32>,
    pub octaves: usize,
    /// Input pixels per pixel of octave 0 (0.5 when upsampled).
    pub image_per_octave0: f32,
    pub octave_resolution: usize,
}

/// The Gaussian scale space: per octave, `s + 3` blurred images and their `s + 2` differences.
#[derive(Debug, Clone)]
pub struct ScaleSpace {
    pub gaussians: Vec<Vec<Plane>>,
    pub dogs: Vec<Vec<Plane>>,
    pub image_per_octave0: f32,
}

/// The plan for an image of at least 16 px a side (checked by the caller).
pub fn plan_scale_space(width: usize, height: usize, pixels: &[f32], options: &SiftOptions) -> ScaleSpacePlan {
    let input = Plane::from_pixels(width, height, pixels.to_vec());
    // Camera images are taken to carry a blur of 0.5 px already (Lowe), which
    // doubles with the image.
    let (base, image_per_octave0, assumed_blur) =
        if options.upsample_first_octave { (input.doubled(), 0.5f32, 1.0f32) } else { (input, 1.0f32, 0.5f32) };
    let initial_blur = (options.sigma * options.sigma - assumed_blur * assumed_blur).max(0.01).sqrt();
    let octaves = (((base.width.min(base.height)) as f32).log2().floor() as i32 - 3).max(1) as usize;
    let s = options.octave_resolution;
    let k = 2f32.powf(1.0 / s as f32);
    let increments = (1..s + 3)
        .map(|i| {
            let total = options.sigma * k.powi(i as i32);
            let previous = options.sigma * k.powi(i as i32 - 1);
            (total * total - previous * previous).sqrt()
        })
        .collect();
    ScaleSpacePlan { base, initial_blur, increments, octaves, image_per_octave0, octave_resolution: s }
}

/// Whether an octave of this size is still worth searching.
pub fn octave_is_usable(width: usize, height: usize) -> bool {
    width.min(height) > 2 * BORDER + 2
}

/// CPU twin of the GPU scale space (`features::gpu_sift`).
pub fn build_scale_space_cpu(plan: &ScaleSpacePlan) -> ScaleSpace {
    let s = plan.octave_resolution;
    let mut gaussians: Vec<Vec<Plane>> = Vec::with_capacity(plan.octaves);
    let mut dogs = Vec::with_capacity(plan.octaves);
    for _ in 0..plan.octaves {
        let first = match gaussians.last() {
            None => plan.base.blurred(plan.initial_blur),
            Some(previous) => previous[s].half(),
        };
        if !octave_is_usable(first.width, first.height) {
            break;
        }
        let mut levels = vec![first];
        for blur in &plan.increments {
            let next = levels.last().expect("an octave starts with its base").blurred(*blur);
            levels.push(next);
        }
        dogs.push(levels.windows(2).map(|pair| pair[1].minus(&pair[0])).collect());
        gaussians.push(levels);
    }
    ScaleSpace { gaussians, dogs, image_per_octave0: plan.image_per_octave0 }
}

/// The CPU detector in bounded memory, with the same keypoints and
/// descriptors as building the whole [`ScaleSpace`] first: an octave's
/// levels are blurred one after another and a layer's extrema are found as
/// soon as the levels of the DoGs below and above it exist (refinement
/// stays on its layer), so at most
/// four levels take part at once. DoGs are never stored: a DoG value is
/// the difference of its two levels where it is read, the same f32
/// subtraction [`Plane::minus`] does. Only levels 1..=s, where candidates
/// are described, outlive their octave, and each is dropped once its
/// gradients are taken. At 1600x1200 (3200x2400 upsampled, 31 MB a plane)
/// this holds about 6 planes at its peak instead of about 18.
fn detect_streaming(plan: ScaleSpacePlan, options: &SiftOptions) -> SiftFeatures {
    let ScaleSpacePlan { base, initial_blur, increments, octaves, image_per_octave0, octave_resolution: s } = plan;
    let mut first = Some(base.blurred(initial_blur));
    drop(base);
    let (base_width, base_height) = first.as_ref().map_or((0, 0), |p| (p.width, p.height));
    // kept[octave][level]: Some for the levels candidates are described at.
    let mut kept: Vec<Vec<Option<Plane>>> = Vec::with_capacity(octaves);
    let mut candidates = Vec::new();
    for octave in 0..octaves {
        let Some(level0) = first.take().filter(|p| octave_is_usable(p.width, p.height)) else { break };
        let mut levels: Vec<Option<Plane>> = (0..s + 3).map(|_| None).collect();
        levels[0] = Some(level0);
        for (i, blur) in increments.iter().enumerate().map(|(i, b)| (i + 1, b)) {
            levels[i] = levels[i - 1].as_ref().map(|previous| previous.blurred(*blur));
            if i < 3 {
                continue;
            }
            // DoG layer l is level l+1 minus level l; layer i-2 lies between DoGs i-3 and i-1, which read levels i-3..=i.
            if let [Some(l0), Some(l1), Some(l2), Some(l3)] = &levels[i - 3..=i] {
                let dogs = [
                    Difference { upper: l1, lower: l0 },
                    Difference { upper: l2, lower: l1 },
                    Difference { upper: l3, lower: l2 },
                ];
                find_extrema_in_layer(dogs, octave, i - 2, options, &mut candidates);
            }
            // No later layer reads level i-3; keep it only where candidates are described.
            if !(1..=s).contains(&(i - 3)) {
                levels[i - 3] = None;
            }
        }
        for level in levels.iter_mut().skip(s + 1) {
            *level = None;
        }
        first = levels[s].as_ref().map(Plane::half);
        kept.push(levels);
    }
    drop(first);
    if kept.is_empty() {
        return SiftFeatures::default();
    }
    let selected = select_candidates(candidates, options, base_width, base_height);
    // Levels no selected candidate lies on go first.
    let used: std::collections::BTreeSet<(usize, usize)> = selected.iter().map(|c| (c.octave, c.layer)).collect();
    for (octave, levels) in kept.iter_mut().enumerate() {
        for (layer, level) in levels.iter_mut().enumerate() {
            if !used.contains(&(octave, layer)) {
                *level = None;
            }
        }
    }
    let described = describe_all(&selected, options.max_orientations, |octave, layer| {
        kept.get_mut(octave).and_then(|levels| levels.get_mut(layer)).and_then(Option::take)
    });
    collect_features(&selected, described, image_per_octave0)
}

/// Keypoints and descriptors from a whole built scale space (the shape the
/// GPU builds); [`detect_and_describe`] finds the same in bounded memory.
pub fn detect_in_scale_space(space: &ScaleSpace, options: &SiftOptions) -> SiftFeatures {
    let mut candidates = Vec::new();
    for (octave, dogs) in space.dogs.iter().enumerate() {
        for layer in 1..=options.octave_resolution {
            find_extrema_in_layer(
                [&dogs[layer - 1], &dogs[layer], &dogs[layer + 1]],
                octave,
                layer,
                options,
                &mut candidates,
            );
        }
    }
    let Some(base) = space.gaussians.first().and_then(|p| p.first()) else { return SiftFeatures::default() };
    let selected = select_candidates(candidates, options, base.width, base.height);
    let described = describe_all(&selected, options.max_orientations, |octave, layer| {
        space.gaussians.get(octave).and_then(|levels| levels.get(layer))
    });
    collect_features(&selected, described, space.image_per_octave0)
}

/// Features in candidate order, one per orientation.
fn collect_features(
    selected: &[Candidate],
    described: Vec<Vec<(f32, [u8; DESCRIPTOR_LEN])>>,
    image_per_octave0: f32,
) -> SiftFeatures {
    let mut features = SiftFeatures::default();
    for (candidate, orientations) in selected.iter().zip(described) {
        for (orientation, descriptor) in orientations {
            features.keypoints.push(to_keypoint(candidate, orientation, image_per_octave0));
            features.descriptors.extend_from_slice(&descriptor);
        }
    }
    features
}

/// The keypoint of a candidate at one orientation, in image pixels.
pub(crate) fn to_keypoint(candidate: &Candidate, orientation: f32, image_per_octave0: f32) -> Keypoint {
    let to_image = 2f32.powi(candidate.octave as i32) * image_per_octave0;
    Keypoint {
        x: candidate.x_octave * to_image + 0.5,
        y: candidate.y_octave * to_image + 0.5,
        scale: candidate.sigma_octave * to_image,
        orientation,
        response: candidate.response,
    }
}

/// Orientations and descriptors of every selected candidate, in order.
/// Level by level: the level's gradients are computed once (VLFeat does
/// the same), then its candidates are described, natively on threads.
/// `level(octave, layer)` gives the Gaussian level, asked once per level in
/// (octave, layer) order; an owned one is dropped as soon as its gradients exist.
fn describe_all<L: std::borrow::Borrow<Plane>>(
    selected: &[Candidate],
    max_orientations: usize,
    mut level: impl FnMut(usize, usize) -> Option<L>,
) -> Vec<Vec<(f32, [u8; DESCRIPTOR_LEN])>> {
    let mut results = vec![Vec::new(); selected.len()];
    let mut levels: std::collections::BTreeMap<(usize, usize), Vec<usize>> = Default::default();
    for (i, c) in selected.iter().enumerate() {
        levels.entry((c.octave, c.layer)).or_default().push(i);
    }
    for ((octave, layer), members) in levels {
        // Candidates only lie on levels the scale space has.
        let Some(plane) = level(octave, layer) else { continue };
        let gradients = Gradients::of(plane.borrow());
        drop(plane);
        let described = crate::parallel::map(&members, |&i| {
            let candidate = &selected[i];
            let mut histogram = [0f32; ORIENTATION_BINS];
            dominant_orientations(&gradients, candidate, max_orientations, &mut histogram)
                .into_iter()
                .map(|orientation| (orientation, describe(&gradients, candidate, orientation)))
                .collect::<Vec<_>>()
        });
        for (i, d) in members.into_iter().zip(described) {
            results[i] = d;
        }
    }
    results
}

/// Gradient magnitude and angle of every interior pixel of a level,
/// interleaved (magnitude, angle); the border pixels are never read.
pub(crate) struct Gradients {
    width: usize,
    height: usize,
    values: Vec<f32>,
}

impl Gradients {
    fn of(plane: &Plane) -> Self {
        let (w, h) = (plane.width, plane.height);
        let mut values = vec![0f32; 2 * w * h];
        crate::parallel::for_row_bands(&mut values, 2 * w, |first_row, band| {
            for (r, row) in band.chunks_exact_mut(2 * w).enumerate() {
                let y = first_row + r;
                if y == 0 || y + 1 >= h {
                    continue;
                }
                for x in 1..w.saturating_sub(1) {
                    let (magnitude, angle) = gradient_at(plane, x, y);
                    row[2 * x] = magnitude;
                    row[2 * x + 1] = angle;
                }
            }
        });
        Self { width: w, height: h, values }
    }

    #[inline]
    fn at(&self, x: usize, y: usize) -> (f32, f32) {
        let i = 2 * (y * self.width + x);
        (self.values[i], self.values[i + 1])
    }
}

/// Candidates in the order the CPU finds them (octave, layer, row, column):
/// the budget (see [`SiftOptions::budget_like_colmap`]) then keeps the
/// strongest, spread over the image.
pub(crate) fn select_candidates(
    candidates: Vec<Candidate>,
    options: &SiftOptions,
    base_width: usize,
    base_height: usize,
) -> Vec<Candidate> {
    let budget = if options.budget_like_colmap {
        colmap_budget(&candidates, options.max_features)
    } else {
        options.max_features
    };
    spread_strongest(candidates, budget, base_width, base_height)
}

/// How many detections COLMAP 3.8 keeps for `max_features`: it walks its
/// DoG levels from the coarsest down, summing their detections, and keeps
/// every level down to the one where the sum first exceeds the budget,
/// that level included. `candidates` are grouped by (octave, layer), finest first.
pub(crate) fn colmap_budget(candidates: &[Candidate], max_features: usize) -> usize {
    let mut kept = 0usize;
    let mut index = candidates.len();
    while index > 0 {
        let level = (candidates[index - 1].octave, candidates[index - 1].layer);
        let mut start = index - 1;
        while start > 0 && (candidates[start - 1].octave, candidates[start - 1].layer) == level {
            start -= 1;
        }
        kept += index - start;
        if kept > max_features {
            break;
        }
        index = start;
    }
    kept.max(max_features.min(candidates.len()))
}

/// A DoG layer as the detector reads it: stored, or the difference of two
/// Gaussian levels taken where it is read.
trait Dog: Copy {
    fn at(&self, x: usize, y: usize) -> f32;
    fn size(&self) -> (usize, usize);
}

impl Dog for &Plane {
    #[inline]
    fn at(&self, x: usize, y: usize) -> f32 {
        Plane::at(self, x, y)
    }
    fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }
}

/// `upper - lower`, pixel by pixel, as [`Plane::minus`] computes it.
#[derive(Clone, Copy)]
struct Difference<'a> {
    upper: &'a Plane,
    lower: &'a Plane,
}

impl Dog for Difference<'_> {
    #[inline]
    fn at(&self, x: usize, y: usize) -> f32 {
        self.upper.at(x, y) - self.lower.at(x, y)
    }
    fn size(&self) -> (usize, usize) {
        (self.upper.width, self.upper.height)
    }
}

/// Local extrema of DoG layer `layer` over their 26 neighbours in the
/// DoGs `[below, here, above]`, refined, in row-major order.
fn find_extrema_in_layer<D: Dog>(
    dogs: [D; 3],
    octave: usize,
    layer: usize,
    options: &SiftOptions,
    out: &mut Vec<Candidate>,
) {
    let s = options.octave_resolution;
    let [_, here, _] = dogs;
    let (w, h) = here.size();
    let prefilter = 0.5 * options.contrast_threshold / s as f32;
    for row in BORDER..h - BORDER {
        for col in BORDER..w - BORDER {
            let v = here.at(col, row);
            if v.abs() <= prefilter {
                continue;
            }
            let is_max = v > 0.0;
            let mut extremum = true;
            'neighbours: for (k, plane) in dogs.iter().enumerate() {
                for dy in [row - 1, row, row + 1] {
                    for dx in [col - 1, col, col + 1] {
                        if k == 1 && dy == row && dx == col {
                            continue;
                        }
                        let n = plane.at(dx, dy);
                        if (is_max && n >= v) || (!is_max && n <= v) {
                            extremum = false;
                            break 'neighbours;
                        }
                    }
                }
            }
            if extremum {
                if let Some(candidate) = refine(dogs, octave, layer, col, row, options) {
                    out.push(candidate);
                }
            }
        }
    }
}

/// Fits a 3D quadratic around an extremum and moves to its peak (Brown &
/// Lowe 2002), the way VLFeat (and so COLMAP) does: the position steps by a
/// pixel while the offset exceeds 0.6, the scale stays on its layer, and the
/// result is kept when every offset is under 1.5 and the contrast and
/// curvature tests pass.
fn refine<D: Dog>(
    dogs: [D; 3],
    octave: usize,
    layer: usize,
    mut col: usize,
    mut row: usize,
    options: &SiftOptions,
) -> Option<Candidate> {
    let s = options.octave_resolution;
    let [prev, cur, next] = dogs;
    let (w, h) = cur.size();
    let mut offset = [0f32; 3];
    let mut gradient = [0f32; 3];
    let (mut dxx, mut dyy, mut dxy) = (0f32, 0f32, 0f32);
    for _ in 0..MAX_REFINE_STEPS {
        let v = cur.at(col, row);
        gradient = [
            (cur.at(col + 1, row) - cur.at(col - 1, row)) * 0.5,
            (cur.at(col, row + 1) - cur.at(col, row - 1)) * 0.5,
            (next.at(col, row) - prev.at(col, row)) * 0.5,
        ];
        dxx = cur.at(col + 1, row) + cur.at(col - 1, row) - 2.0 * v;
        dyy = cur.at(col, row + 1) + cur.at(col, row - 1) - 2.0 * v;
        let dss = next.at(col, row) + prev.at(col, row) - 2.0 * v;
        dxy = (cur.at(col + 1, row + 1) - cur.at(col - 1, row + 1) - cur.at(col + 1, row - 1)
            + cur.at(col - 1, row - 1))
            * 0.25;
        let dxs =
            (next.at(col + 1, row) - next.at(col - 1, row) - prev.at(col + 1, row) + prev.at(col - 1, row)) * 0.25;
        let dys =
            (next.at(col, row + 1) - next.at(col, row - 1) - prev.at(col, row + 1) + prev.at(col, row - 1)) * 0.25;
        let solved = solve3([[dxx, dxy, dxs], [dxy, dyy, dys], [dxs, dys, dss]], gradient)?;
        offset = [-solved[0], -solved[1], -solved[2]];
        if offset.iter().any(|o| !o.is_finite()) {
            return None;
        }
        let step = |value: usize, delta: f32, size: usize| -> usize {
            if delta > REFINE_STEP_OFFSET && value + 2 < size {
                value + 1
            } else if delta < -REFINE_STEP_OFFSET && value > 1 {
                value - 1
            } else {
                value
            }
        };
        let (new_col, new_row) = (step(col, offset[0], w), step(row, offset[1], h));
        if (new_col, new_row) == (col, row) {
            break;
        }
        (col, row) = (new_col, new_row);
    }
    if offset.iter().any(|o| o.abs() >= REFINE_MAX_OFFSET) {
        return None;
    }
    let contrast =
        cur.at(col, row) + 0.5 * (gradient[0] * offset[0] + gradient[1] * offset[1] + gradient[2] * offset[2]);
    if contrast.abs() * (s as f32) < options.contrast_threshold {
        return None;
    }
    let (trace, det) = (dxx + dyy, dxx * dyy - dxy * dxy);
    let r = options.edge_threshold;
    if det <= 0.0 || trace * trace * r >= (r + 1.0) * (r + 1.0) * det {
        return None;
    }
    let (x_octave, y_octave) = (col as f32 + offset[0], row as f32 + offset[1]);
    let layer_refined = layer as f32 + offset[2];
    if x_octave < 0.0
        || y_octave < 0.0
        || x_octave > (w - 1) as f32
        || y_octave > (h - 1) as f32
        || layer_refined < 0.0
        || layer_refined > (s + 1) as f32
    {
        return None;
    }
    Some(Candidate {
        octave,
        layer,
        x_octave,
        y_octave,
        sigma_octave: options.sigma * (layer_refined / s as f32).exp2(),
        response: contrast.abs(),
    })
}

/// Keeps the `max` strongest candidates, spread over the image: candidates
/// are bucketed into a 16-wide grid and taken round-robin, strongest first
/// in each cell, so one busy corner cannot take the whole budget.
fn spread_strongest(
    mut candidates: Vec<Candidate>,
    max: usize,
    base_width: usize,
    base_height: usize,
) -> Vec<Candidate> {
    if candidates.len() <= max {
        candidates.sort_by(|a, b| b.response.total_cmp(&a.response));
        return candidates;
    }
    const GRID: usize = 16;
    let cell = (base_width.max(base_height) as f32 / GRID as f32).max(1.0);
    let cols = (base_width as f32 / cell).ceil() as usize;
    let rows = (base_height as f32 / cell).ceil() as usize;
    let mut cells: Vec<Vec<Candidate>> = vec![Vec::new(); cols * rows];
    for c in candidates {
        let scale = 2f32.powi(c.octave as i32);
        let gx = ((c.x_octave * scale / cell) as usize).min(cols - 1);
        let gy = ((c.y_octave * scale / cell) as usize).min(rows - 1);
        cells[gy * cols + gx].push(c);
    }
    for bucket in &mut cells {
        bucket.sort_by(|a, b| b.response.total_cmp(&a.response));
    }
    let mut selected = Vec::with_capacity(max);
    for round in 0.. {
        let mut this_round: Vec<Candidate> = cells.iter().filter_map(|bucket| bucket.get(round).copied()).collect();
        if this_round.is_empty() {
            break;
        }
        this_round.sort_by(|a, b| b.response.total_cmp(&a.response));
        let room = max - selected.len();
        selected.extend(this_round.into_iter().take(room));
        if selected.len() == max {
            break;
        }
    }
    selected
}

/// Image gradient at an interior pixel as (magnitude, angle), angle from +x toward +y.
#[inline]
fn gradient_at(plane: &Plane, x: usize, y: usize) -> (f32, f32) {
    let gx = plane.at(x + 1, y) - plane.at(x - 1, y);
    let gy = plane.at(x, y + 1) - plane.at(x, y - 1);
    ((gx * gx + gy * gy).sqrt(), fast_atan2(gy, gx))
}

/// atan2 in [-pi, pi] from an odd polynomial for atan on [0, 1] (Hastings'
/// 11th-order fit, error about 1e-5 rad, far below the 10-degree
/// orientation bins); libm's atan2 was a third of the CPU SIFT's time.
/// `shaders/sift_describe.wgsl` evaluates the same polynomial.
#[inline]
pub(crate) fn fast_atan2(y: f32, x: f32) -> f32 {
    use std::f32::consts::{FRAC_PI_2, PI};
    let (ax, ay) = (x.abs(), y.abs());
    if ax == 0.0 && ay == 0.0 {
        return 0.0;
    }
    let swap = ay > ax;
    let t = if swap { ax / ay } else { ay / ax };
    let t2 = t * t;
    let mut a = t
        * (0.999_977_26
            + t2 * (-0.332_623_47
                + t2 * (0.193_543_46 + t2 * (-0.116_432_87 + t2 * (0.052_653_32 + t2 * -0.011_721_2)))));
    if swap {
        a = FRAC_PI_2 - a;
    }
    if x < 0.0 {
        a = PI - a;
    }
    if y < 0.0 {
        a = -a;
    }
    a
}

/// `floor` for values well inside the i32 range, without a libm call
/// (on x86-64 without SSE 4.1 `f32::floor` is one); exact there.
#[inline]
fn fast_floor(v: f32) -> f32 {
    let t = v as i32 as f32;
    if t > v {
        t - 1.0
    } else {
        t
    }
}

/// Peaks of the Gaussian-weighted gradient orientation histogram around a
/// keypoint: the highest, then others within 80 % of it, strongest first.
fn dominant_orientations(
    gaussian: &Gradients,
    candidate: &Candidate,
    max: usize,
    histogram: &mut [f32; ORIENTATION_BINS],
) -> Vec<f32> {
    let sigma = ORIENTATION_SIGMA_FACTOR * candidate.sigma_octave;
    let radius = round_half_up(3.0 * sigma) as i64;
    let weight_scale = -1.0 / (2.0 * sigma * sigma);
    histogram.fill(0.0);
    let n = ORIENTATION_BINS;
    // The Gaussian weight exp(-(ox^2 + oy^2) / (2 sigma^2)) as a column
    // factor times a row factor (the GPU twin multiplies the same two).
    let (w, h) = (gaussian.width as i64, gaussian.height as i64);
    let (centre_x, centre_y) = (round_half_up(candidate.x_octave) as i64, round_half_up(candidate.y_octave) as i64);
    let (x_first, x_last) = ((centre_x - radius).max(1), (centre_x + radius).min(w - 2));
    let column_weights: Vec<f32> = (x_first..=x_last)
        .map(|x| {
            let ox = x as f32 - candidate.x_octave;
            (ox * ox * weight_scale).exp()
        })
        .collect();
    for y in (centre_y - radius).max(1)..=(centre_y + radius).min(h - 2) {
        let oy = y as f32 - candidate.y_octave;
        let row_weight = (oy * oy * weight_scale).exp();
        for (x, column_weight) in (x_first..=x_last).zip(&column_weights) {
            let (magnitude, angle) = gaussian.at(x as usize, y as usize);
            let vote = magnitude * (column_weight * row_weight);
            // Split between the two nearest bin centres (bin b is centred
            // on angle b * 2 pi / n): a gradient near a bin edge no longer
            // jumps a whole bin when the image changes a little.
            let position = angle / std::f32::consts::TAU * n as f32;
            let below = fast_floor(position);
            let above_share = position - below;
            let below = (below as i64).rem_euclid(n as i64) as usize;
            histogram[below] += (1.0 - above_share) * vote;
            histogram[(below + 1) % n] += above_share * vote;
        }
    }
    // Smooth with [1 4 6 4 1] / 16, circularly.
    let raw = *histogram;
    for i in 0..n {
        histogram[i] = (raw[(i + n - 2) % n] + raw[(i + 2) % n]) / 16.0
            + (raw[(i + n - 1) % n] + raw[(i + 1) % n]) * 4.0 / 16.0
            + raw[i] * 6.0 / 16.0;
    }
    let highest = histogram.iter().copied().fold(0.0f32, f32::max);
    if highest <= 0.0 {
        return Vec::new();
    }
    let mut peaks: Vec<(f32, f32)> = Vec::new();
    for i in 0..n {
        let (left, centre, right) = (histogram[(i + n - 1) % n], histogram[i], histogram[(i + 1) % n]);
        if centre > left && centre > right && centre >= ORIENTATION_PEAK_RATIO * highest {
            // Parabola through the three bins for the sub-bin peak.
            let shift = 0.5 * (left - right) / (left - 2.0 * centre + right);
            let bin = wrap_once(i as f32 + shift, n as f32);
            peaks.push((centre, bin / n as f32 * std::f32::consts::TAU));
        }
    }
    peaks.sort_by(|a, b| b.0.total_cmp(&a.0));
    peaks.into_iter().take(max).map(|(_, angle)| angle).collect()
}

/// The 128-D descriptor of a keypoint at `orientation` (Lowe section 6,
/// with trilinear interpolation into the 4x4x8 histogram), RootSIFT
/// normalised and quantised.
fn describe(gaussian: &Gradients, candidate: &Candidate, orientation: f32) -> [u8; DESCRIPTOR_LEN] {
    const D: usize = DESCRIPTOR_WIDTH;
    const N: usize = DESCRIPTOR_BINS;
    let cell_px = DESCRIPTOR_CELL_FACTOR * candidate.sigma_octave;
    let (w, h) = (gaussian.width as i64, gaussian.height as i64);
    let radius = (round_half_up(cell_px * std::f32::consts::SQRT_2 * (D as f32 + 1.0) * 0.5) as i64).min(w.max(h));
    let (cos_t, sin_t) = (orientation.cos() / cell_px, orientation.sin() / cell_px);
    // The Gaussian weight exp(-(c_rot^2 + r_rot^2) / (D^2 / 2)) in cells:
    // a rotation keeps lengths, so it is exp(ox^2 s) exp(oy^2 s) with
    // s = weight_scale / cell_px^2, one factor per column and per row
    // (the GPU twin multiplies the same two factors).
    let pixel_scale = -1.0 / (0.5 * (D * D) as f32) / (cell_px * cell_px);
    // Cells -1..=D in each direction so interpolation never needs a bounds check.
    let mut hist = [0f32; (D + 2) * (D + 2) * (N + 2)];
    let index = |r: usize, c: usize, o: usize| (r * (D + 2) + c) * (N + 2) + o;
    let (centre_x, centre_y) = (round_half_up(candidate.x_octave) as i64, round_half_up(candidate.y_octave) as i64);
    let (x_first, x_last) = ((centre_x - radius).max(1), (centre_x + radius).min(w - 2));
    let column_weights: Vec<f32> = (x_first..=x_last)
        .map(|x| {
            let ox = x as f32 - candidate.x_octave;
            (ox * ox * pixel_scale).exp()
        })
        .collect();
    // A pixel counts when both rotated offsets lie within half of the
    // D + 1 cells that interpolation reaches.
    let half = D as f32 / 2.0 + 0.5;
    for y in (centre_y - radius).max(1)..=(centre_y + radius).min(h - 2) {
        let oy = y as f32 - candidate.y_octave;
        let row_weight = (oy * oy * pixel_scale).exp();
        // The columns where both offsets can be inside, widened by a pixel:
        // the exact test below decides, this only skips what cannot pass.
        let (mut lo, mut hi) = (f32::NEG_INFINITY, f32::INFINITY);
        for (slope, offset) in [(cos_t, oy * sin_t), (-sin_t, oy * cos_t)] {
            if slope.abs() > 1e-6 {
                let (a, b) = ((-half - offset) / slope, (half - offset) / slope);
                lo = lo.max(a.min(b));
                hi = hi.min(a.max(b));
            } else if offset.abs() >= half {
                (lo, hi) = (1.0, -1.0);
            }
        }
        if lo > hi {
            continue;
        }
        let span_first = ((candidate.x_octave + lo).floor() as i64 - 1).max(x_first);
        let span_last = ((candidate.x_octave + hi).ceil() as i64 + 1).min(x_last);
        for x in span_first..=span_last {
            let ox = x as f32 - candidate.x_octave;
            // Offsets from the sub-pixel keypoint, in the keypoint's frame, in cells.
            let c_rot = ox * cos_t + oy * sin_t;
            let r_rot = -ox * sin_t + oy * cos_t;
            let r_bin = r_rot + D as f32 / 2.0 - 0.5;
            let c_bin = c_rot + D as f32 / 2.0 - 0.5;
            if !(r_bin > -1.0 && r_bin < D as f32 && c_bin > -1.0 && c_bin < D as f32) {
                continue;
            }
            let (magnitude, angle) = gaussian.at(x as usize, y as usize);
            let o_bin = wrap_once(wrap_angle(angle - orientation) / std::f32::consts::TAU * N as f32, N as f32);
            let weight = magnitude * (column_weights[(x - x_first) as usize] * row_weight);
            let (r0, c0, o0) = (fast_floor(r_bin), fast_floor(c_bin), fast_floor(o_bin));
            let (fr, fc, fo) = (r_bin - r0, c_bin - c0, o_bin - o0);
            let (r0, c0, o0) = ((r0 as i64 + 1) as usize, (c0 as i64 + 1) as usize, (o0 as usize) % N);
            for (dr, wr) in [(0, 1.0 - fr), (1, fr)] {
                for (dc, wc) in [(0, 1.0 - fc), (1, fc)] {
                    for (dob, wo) in [(0, 1.0 - fo), (1, fo)] {
                        hist[index(r0 + dr, c0 + dc, o0 + dob)] += weight * wr * wc * wo;
                    }
                }
            }
        }
    }
    let mut values = [0f32; DESCRIPTOR_LEN];
    for r in 0..D {
        for c in 0..D {
            for o in 0..N {
                let mut v = hist[index(r + 1, c + 1, o)];
                if o == 0 {
                    v += hist[index(r + 1, c + 1, N)]; // the bin past 2*pi wraps to 0
                }
                values[(r * D + c) * N + o] = v;
            }
        }
    }
    normalise_root_sift(&mut values);
    let mut out = [0u8; DESCRIPTOR_LEN];
    for (o, v) in out.iter_mut().zip(values) {
        *o = round_half_up(v * DESCRIPTOR_QUANT_SCALE).min(255.0) as u8;
    }
    out
}

/// Lowe's L2 normalisation with clipping, then RootSIFT (Arandjelovic &
/// Zisserman 2012): L1-normalise and take square roots, giving a unit L2 vector.
fn normalise_root_sift(values: &mut [f32; DESCRIPTOR_LEN]) {
    let norm = values.iter().map(|v| v * v).sum::<f32>().sqrt();
    if norm <= 0.0 {
        return;
    }
    let clip = DESCRIPTOR_CLIP * norm;
    values.iter_mut().for_each(|v| *v = v.min(clip));
    let l1: f32 = values.iter().sum();
    if l1 <= 0.0 {
        return;
    }
    values.iter_mut().for_each(|v| *v = (*v / l1).sqrt());
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::features::matching::{match_descriptors, MatchOptions};

    /// Smooth random texture in [0, 1]: white noise blurred at several scales.
    pub(crate) fn texture(width: usize, height: usize, seed: u64) -> Plane {
        let mut rng = crate::estimators::SplitMix64::new(seed);
        let mut noise = || (rng.next_u64() >> 40) as f32 / (1u64 << 24) as f32;
        let mut sum = Plane::new(width, height);
        for (sigma, amplitude) in [(1.5f32, 0.8f32), (3.0, 1.5), (6.0, 2.5)] {
            let layer =
                Plane::from_pixels(width, height, (0..width * height).map(|_| noise()).collect()).blurred(sigma);
            sum.data.iter_mut().zip(&layer.data).for_each(|(s, l)| *s += amplitude * (l - 0.5));
        }
        sum.data.iter_mut().for_each(|v| *v = (0.5 + *v).clamp(0.0, 1.0));
        sum
    }

    /// Matches between two feature sets whose positions map by `truth` to within `tolerance_px`.
    fn correct_matches(
        a: &SiftFeatures,
        b: &SiftFeatures,
        truth: impl Fn(f32, f32) -> (f32, f32),
        tolerance_px: f32,
    ) -> (usize, usize) {
        let matches = match_descriptors(&a.descriptors, &b.descriptors, &MatchOptions::default());
        let correct = matches
            .iter()
            .filter(|(i, j)| {
                let (ka, kb) = (a.keypoints[*i as usize], b.keypoints[*j as usize]);
                let (x, y) = truth(ka.x, ka.y);
                ((x - kb.x).powi(2) + (y - kb.y).powi(2)).sqrt() <= tolerance_px
            })
            .count();
        (correct, matches.len())
    }

    #[test]
    fn a_gaussian_blob_is_found_at_its_centre_and_scale() {
        let (w, h) = (128, 128);
        let (cx, cy, blob_sigma) = (64.3f32, 60.7f32, 4.0f32);
        let pixels: Vec<f32> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                0.2 + 0.6 * (-((x - cx).powi(2) + (y - cy).powi(2)) / (2.0 * blob_sigma * blob_sigma)).exp()
            })
            .collect();
        let features = detect_and_describe(w, h, &pixels, &SiftOptions::default()).unwrap();
        let strongest =
            features.keypoints.iter().max_by(|a, b| a.response.total_cmp(&b.response)).expect("the blob is detected");
        // Pixel (64, 60) has its centre at (64.5, 60.5) in keypoint coordinates.
        assert!((strongest.x - (cx + 0.5)).abs() < 0.3 && (strongest.y - (cy + 0.5)).abs() < 0.3, "{strongest:?}");
        // The scale-normalised Laplacian of a Gaussian blob peaks at sigma = blob sigma.
        assert!(
            (strongest.scale / blob_sigma - 1.0).abs() < 0.2,
            "scale {} for a blob of sigma {blob_sigma}",
            strongest.scale
        );
    }

    /// Row bands and per-candidate maps are cut by the data, not the pool:
    /// 1, 2 and 4 threads find the same keypoints and descriptors, bit for bit.
    #[test]
    fn features_do_not_depend_on_the_threads() {
        let (w, h) = (200, 150);
        let image = texture(w, h, 12);
        let run = |threads| {
            crate::parallel::with_threads(threads, || {
                detect_and_describe(w, h, &image.data, &SiftOptions::default()).unwrap()
            })
        };
        let one = run(1);
        assert!(one.len() > 100, "{} keypoints", one.len());
        assert!(run(2) == one, "2 threads");
        assert!(run(4) == one, "4 threads");
    }

    #[test]
    fn features_survive_a_quarter_turn() {
        let (w, h) = (192, 160);
        let image = texture(w, h, 5);
        // Rotate by 90 degrees: pixel (x, y) goes to (h - 1 - y, x) in a h x w image.
        let mut rotated = Plane::new(h, w);
        for y in 0..h {
            for x in 0..w {
                rotated.data[x * h + (h - 1 - y)] = image.at(x, y);
            }
        }
        let options = SiftOptions::default();
        let a = detect_and_describe(w, h, &image.data, &options).unwrap();
        let b = detect_and_describe(h, w, &rotated.data, &options).unwrap();
        assert!(a.len() > 100, "{} keypoints", a.len());
        // In keypoint coordinates (pixel centres at +0.5) the map is (x, y) -> (h - y, x).
        let (correct, total) = correct_matches(&a, &b, |x, y| (h as f32 - y, x), 1.5);
        assert!(correct >= 60 && correct as f32 >= 0.9 * total as f32, "{correct} of {total} matches correct");
    }

    #[test]
    fn features_survive_halving_the_image() {
        let (w, h) = (256, 224);
        let image = texture(w, h, 9);
        let small = Plane::from_pixels(
            w / 2,
            h / 2,
            (0..(w / 2) * (h / 2))
                .map(|i| {
                    let (x, y) = (2 * (i % (w / 2)), 2 * (i / (w / 2)));
                    (image.at(x, y) + image.at(x + 1, y) + image.at(x, y + 1) + image.at(x + 1, y + 1)) * 0.25
                })
                .collect(),
        );
        let options = SiftOptions::default();
        let a = detect_and_describe(w, h, &image.data, &options).unwrap();
        let b = detect_and_describe(w / 2, h / 2, &small.data, &options).unwrap();
        let (correct, total) = correct_matches(&a, &b, |x, y| (x * 0.5, y * 0.5), 1.5);
        assert!(correct >= 40 && correct as f32 >= 0.85 * total as f32, "{correct} of {total} matches correct");
        // Matched keypoints report half the scale in the half-size image.
        let matches = match_descriptors(&a.descriptors, &b.descriptors, &MatchOptions::default());
        let mut ratios: Vec<f32> =
            matches.iter().map(|(i, j)| b.keypoints[*j as usize].scale / a.keypoints[*i as usize].scale).collect();
        ratios.sort_by(f32::total_cmp);
        let median = ratios[ratios.len() / 2];
        assert!((median - 0.5).abs() < 0.06, "median scale ratio {median}");
    }

    #[test]
    fn budget_keeps_the_strongest_spread_out_and_descriptors_are_unit_root_sift() {
        let (w, h) = (256, 192);
        let image = texture(w, h, 3);
        let all = detect_and_describe(w, h, &image.data, &SiftOptions::default()).unwrap();
        let few = detect_and_describe(
            w,
            h,
            &image.data,
            &SiftOptions { max_features: 40, budget_like_colmap: false, ..Default::default() },
        )
        .unwrap();
        // 40 detections, each with one or two orientations.
        assert!(all.len() > 200 && (40..=80).contains(&few.len()), "{} and {}", all.len(), few.len());
        assert_eq!(few.descriptors.len(), few.len() * DESCRIPTOR_LEN);
        // Spread: the 40 kept points touch every quarter of the image.
        for (qx, qy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
            let inside =
                few.keypoints.iter().filter(|k| (k.x as usize * 2 / w) == qx && (k.y as usize * 2 / h) == qy).count();
            assert!(inside > 0, "quarter ({qx}, {qy}) has no keypoint");
        }
        // RootSIFT vectors are unit length; quantised by 512 their squared norm is near 512^2.
        for i in 0..few.len() {
            let norm2: u32 = few.descriptor(i).iter().map(|&v| v as u32 * v as u32).sum();
            let norm = (norm2 as f32).sqrt() / DESCRIPTOR_QUANT_SCALE;
            assert!((norm - 1.0).abs() < 0.05, "descriptor {i} has norm {norm}");
        }
    }

    #[test]
    fn colmap_budget_keeps_whole_levels_from_the_coarsest() {
        let at =
            |octave, layer| Candidate { octave, layer, x_octave: 0.0, y_octave: 0.0, sigma_octave: 1.0, response: 1.0 };
        // Levels (finest first): 50 at (0,1), 30 at (0,2), 20 at (1,1).
        let mut candidates = vec![at(0, 1); 50];
        candidates.extend(vec![at(0, 2); 30]);
        candidates.extend(vec![at(1, 1); 20]);
        // 20 <= 25, 20 + 30 > 25: the crossing level is kept whole.
        assert_eq!(colmap_budget(&candidates, 25), 50);
        assert_eq!(colmap_budget(&candidates, 10), 20);
        assert_eq!(colmap_budget(&candidates, 60), 100);
        assert_eq!(colmap_budget(&candidates, 1000), 100);
        assert_eq!(colmap_budget(&[], 10), 0);
    }

    #[test]
    fn fast_atan2_is_within_2e_5_rad_of_libm_everywhere() {
        let mut worst = 0f32;
        for i in 0..20_000 {
            let angle = i as f32 / 20_000.0 * std::f32::consts::TAU - std::f32::consts::PI;
            for radius in [1e-3f32, 0.37, 5.0] {
                let (y, x) = (radius * angle.sin(), radius * angle.cos());
                let d = (fast_atan2(y, x) - y.atan2(x)).abs();
                // -pi and pi are the same direction.
                worst = worst.max(d.min((d - std::f32::consts::TAU).abs()));
            }
        }
        assert!(worst < 2e-5, "worst error {worst} rad");
        assert_eq!(fast_atan2(0.0, 0.0), 0.0);
        assert_eq!((fast_floor(-0.5), fast_floor(2.0), fast_floor(2.7), fast_floor(-3.0)), (-1.0, 2.0, 2.0, -3.0));
    }

    #[test]
    fn solve3_matches_a_known_solution_and_refuses_singular_systems() {
        let a = [[0.0, 2.0, 1.0], [1.0, -1.0, 0.5], [3.0, 0.0, -2.0]];
        let x = [0.5f32, -1.25, 2.0];
        let b = [0, 1, 2].map(|i| a[i][0] * x[0] + a[i][1] * x[1] + a[i][2] * x[2]);
        let solved = solve3(a, b).unwrap();
        assert!((0..3).all(|i| (solved[i] - x[i]).abs() < 1e-5), "{solved:?}");
        assert!(solve3([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 0.0]], [1.0, 2.0, 0.0]).is_none());
    }

    /// The streaming detector against the whole scale space, bit for bit.
    fn assert_streaming_matches_whole(width: usize, height: usize, pixels: &[f32], options: &SiftOptions) -> usize {
        let streamed = detect_and_describe(width, height, pixels, options).unwrap();
        let whole =
            detect_in_scale_space(&build_scale_space_cpu(&plan_scale_space(width, height, pixels, options)), options);
        assert_eq!(streamed.keypoints.len(), whole.keypoints.len());
        assert!(streamed.keypoints == whole.keypoints, "keypoints differ");
        assert!(streamed.descriptors == whole.descriptors, "descriptors differ");
        streamed.len()
    }

    #[test]
    fn bounded_memory_detection_equals_the_whole_scale_space() {
        // Synthetic texture, with and without upsampling and with a budget
        // that leaves some levels without a selected candidate.
        let plane = texture(200, 150, 3);
        for options in [
            SiftOptions::default(),
            SiftOptions { upsample_first_octave: false, ..Default::default() },
            SiftOptions { max_features: 40, budget_like_colmap: false, ..Default::default() },
        ] {
            assert!(assert_streaming_matches_whole(plane.width, plane.height, &plane.data, &options) > 30);
        }
        // A real photo: temple-ring's first view (640x480).
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/temple-ring/templeR0001.png");
        let bytes = std::fs::read(&path).unwrap_or_else(|e| {
            panic!("missing test data {} ({e}): this test reads ../shared/data beside the repository", path.display())
        });
        let grey = crate::io::image::grey_from_rgba(&crate::io::image::decode("templeR0001.png", &bytes).unwrap());
        let count = assert_streaming_matches_whole(
            grey.width as usize,
            grey.height as usize,
            &grey.pixels,
            &SiftOptions::default(),
        );
        assert!(count > 1000, "{count} features on a temple photo");
    }

    #[test]
    fn flat_tiny_and_malformed_images_are_handled() {
        let flat = vec![0.5f32; 64 * 64];
        assert!(detect_and_describe(64, 64, &flat, &SiftOptions::default()).unwrap().is_empty());
        assert!(detect_and_describe(8, 8, &[0.0; 64], &SiftOptions::default()).unwrap().is_empty());
        assert_eq!(
            detect_and_describe(10, 10, &[0.0; 3], &SiftOptions::default()).unwrap_err().kind(),
            "invalid-input"
        );
        let bad = SiftOptions { octave_resolution: 0, ..Default::default() };
        assert_eq!(detect_and_describe(64, 64, &flat, &bad).unwrap_err().kind(), "invalid-input");
    }
}
