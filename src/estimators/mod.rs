//! Robust model estimation: minimal solvers and the one RANSAC.
//!
//! Every model (fundamental, essential, homography, absolute pose) is an
//! [`Estimator`]: a solver that fits models to a handful of samples and a
//! residual that scores one sample against one model. [`ransac`] is written
//! once over that trait: MSAC scoring, LO-RANSAC local optimisation whenever a
//! new best model appears, adaptive stopping at a confidence, and a seeded RNG
//! it owns, so runs repeat exactly. All buffers are allocated before the loop;
//! solvers write into a fixed-capacity [`Solutions`] so nothing inside the
//! loop touches the heap.
//!
//! Coordinates: the calibrated solvers (essential, PnP) work in normalised
//! image coordinates `K^-1 [u v 1]^T`; the uncalibrated ones (fundamental,
//! homography) in whatever 2D units they are given (usually pixels) and
//! normalise internally (Hartley). Thresholds are in the residual's units.

// `!(x > 0.0)` is used on purpose throughout: it is true for NaN, so bad
// input fails the check instead of slipping through.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod essential;
pub mod fundamental;
pub mod homography;
pub mod p3p;
pub mod pnp;
pub mod point_observation;
pub mod polynomial;
pub mod relative_pose;
pub mod two_view;

use nalgebra::{Matrix3, SMatrix, SVector, SymmetricEigen, Vector2, Vector3, SVD};
use std::fmt;

/// The most models one minimal solve can return: 10 for the 5-point solver.
pub const MAX_SOLUTIONS: usize = 10;

/// A fixed-capacity list of models from one solve (no heap).
#[derive(Clone, Copy, Debug)]
pub struct Solutions<M: Copy> {
    items: [Option<M>; MAX_SOLUTIONS],
    len: usize,
}

impl<M: Copy> Default for Solutions<M> {
    fn default() -> Self {
        Self { items: [None; MAX_SOLUTIONS], len: 0 }
    }
}

impl<M: Copy> Solutions<M> {
    pub fn clear(&mut self) {
        self.items = [None; MAX_SOLUTIONS];
        self.len = 0;
    }
    /// Adds a model; silently drops it when full (never happens for the
    /// solvers here, whose root counts are bounded by `MAX_SOLUTIONS`).
    pub fn push(&mut self, model: M) {
        if self.len < MAX_SOLUTIONS {
            self.items[self.len] = Some(model);
            self.len += 1;
        }
    }
    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    pub fn get(&self, i: usize) -> Option<M> {
        if i < self.len {
            self.items[i]
        } else {
            None
        }
    }
    pub fn iter(&self) -> impl Iterator<Item = M> + '_ {
        self.items[..self.len].iter().flatten().copied()
    }
}

/// A model that RANSAC can estimate.
pub trait Estimator {
    type Sample: Copy;
    type Model: Copy;
    /// Samples a minimal solve needs.
    const MIN_SAMPLES: usize;
    /// Fits models to `samples` (at least `MIN_SAMPLES`; with more, a
    /// least-squares fit, which local optimisation uses). Writes nothing when
    /// the samples are degenerate.
    fn fit(&self, samples: &[Self::Sample], out: &mut Solutions<Self::Model>);
    /// Squared residual of one sample under a model, in the units the RANSAC
    /// threshold is given in (squared). Non-finite means "not an inlier".
    fn residual_sq(&self, model: &Self::Model, sample: &Self::Sample) -> f64;
}

/// A point correspondence between two images.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Correspondence {
    pub x1: Vector2<f64>,
    pub x2: Vector2<f64>,
}

impl Correspondence {
    pub fn new(x1: Vector2<f64>, x2: Vector2<f64>) -> Self {
        Self { x1, x2 }
    }
}

/// RANSAC's generator: the crate's one SplitMix64 ([`crate::rng`]).
pub use crate::rng::SplitMix64;

/// Options of [`ransac`]. Defaults follow COLMAP's `RANSACOptions` where it
/// has one.
#[derive(Clone, Debug, PartialEq)]
pub struct RansacOptions {
    /// Inlier threshold on the residual (not squared), in residual units.
    pub max_error: f64,
    /// Stop once an all-inlier sample has been drawn with this probability.
    pub confidence: f64,
    pub min_iterations: usize,
    pub max_iterations: usize,
    /// Refits on the inliers per local optimisation (0 turns LO off).
    pub local_optimisation_iterations: usize,
    pub random_seed: u64,
}

impl Default for RansacOptions {
    fn default() -> Self {
        Self {
            max_error: 1.0,
            confidence: 0.999,
            min_iterations: 20,
            max_iterations: 10_000,
            local_optimisation_iterations: 10,
            random_seed: 0x1357_9BDF_2468_ACE0,
        }
    }
}

impl RansacOptions {
    pub fn check(&self) -> Result<(), RansacError> {
        let bad = |detail: &str| Err(RansacError::InvalidOptions(detail.to_string()));
        if !(self.max_error.is_finite() && self.max_error > 0.0) {
            return bad("max_error must be a positive finite number");
        }
        if !(self.confidence > 0.0 && self.confidence < 1.0) {
            return bad("confidence must lie strictly between 0 and 1");
        }
        if self.max_iterations == 0 || self.min_iterations > self.max_iterations {
            return bad("need 0 < max_iterations and min_iterations <= max_iterations");
        }
        Ok(())
    }
}

/// What [`ransac`] found.
#[derive(Clone, Debug)]
pub struct RansacReport<M> {
    pub model: M,
    /// `inlier_mask[i]`: sample i's residual is below `max_error`.
    pub inlier_mask: Vec<bool>,
    pub num_inliers: usize,
    /// Hypothesis samples drawn.
    pub iterations: usize,
    /// MSAC cost of `model`: sum over samples of min(residual^2, max_error^2). Lower is better.
    pub score: f64,
    /// Local optimisations run (one per new best model).
    pub local_optimisations: usize,
}

/// Why [`ransac`] returned no model.
#[derive(Clone, Debug, PartialEq)]
pub enum RansacError {
    InvalidOptions(String),
    TooFewSamples {
        needed: usize,
        got: usize,
    },
    /// Every sample drawn was degenerate for the solver.
    NoModel,
}

impl fmt::Display for RansacError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RansacError::InvalidOptions(d) => write!(f, "invalid RANSAC options: {d}"),
            RansacError::TooFewSamples { needed, got } => {
                write!(f, "{got} correspondences given but the solver needs at least {needed}; match more features")
            }
            RansacError::NoModel => {
                write!(f, "no model fits the correspondences (they are degenerate, e.g. all identical or collinear)")
            }
        }
    }
}

impl std::error::Error for RansacError {}

impl From<RansacError> for crate::Error {
    fn from(e: RansacError) -> Self {
        crate::Error::InvalidInput { detail: e.to_string() }
    }
}

/// Hypotheses needed so that an all-inlier minimal sample has been drawn with
/// probability `confidence` (Fischler & Bolles 1981).
pub fn required_iterations(inlier_ratio: f64, sample_size: usize, confidence: f64, max: usize) -> usize {
    if inlier_ratio >= 1.0 {
        return 1;
    }
    let p_good = inlier_ratio.powi(sample_size as i32);
    let denom = (1.0 - p_good).ln();
    if !(denom < 0.0) {
        return max;
    }
    let n = ((1.0 - confidence).ln() / denom).ceil();
    if n.is_finite() && n < max as f64 {
        (n as usize).max(1)
    } else {
        max
    }
}

/// MSAC cost of `model` over all samples; stops early (returning infinity)
/// once it exceeds `bound`, since the model can no longer win.
fn msac_score<E: Estimator>(est: &E, model: &E::Model, samples: &[E::Sample], t2: f64, bound: f64) -> f64 {
    let mut score = 0.0;
    for s in samples {
        let r2 = est.residual_sq(model, s);
        score += if r2 < t2 { r2 } else { t2 };
        if score > bound {
            return f64::INFINITY;
        }
    }
    score
}

/// RANSAC with MSAC scoring and LO-RANSAC local optimisation (Chum, Matas,
/// Kittler 2003: on each new best model, refit on its inliers with the
/// non-minimal solver and repeat while the score improves).
///
/// Any [`Estimator`] runs here. A line `y = a x + b` through points with
/// two gross outliers among them:
///
/// ```
/// use instant3d::estimators::{ransac, Estimator, RansacOptions, Solutions};
///
/// struct Line;
/// impl Estimator for Line {
///     type Sample = (f64, f64);
///     type Model = (f64, f64); // (a, b)
///     const MIN_SAMPLES: usize = 2;
///     fn fit(&self, s: &[(f64, f64)], out: &mut Solutions<(f64, f64)>) {
///         // Least squares through all the samples given (two for a minimal solve).
///         let n = s.len() as f64;
///         let (sx, sy) = s.iter().fold((0.0, 0.0), |(x, y), p| (x + p.0, y + p.1));
///         let (mx, my) = (sx / n, sy / n);
///         let sxx: f64 = s.iter().map(|p| (p.0 - mx).powi(2)).sum();
///         if sxx > 1e-12 {
///             let a = s.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum::<f64>() / sxx;
///             out.push((a, my - a * mx));
///         }
///     }
///     fn residual_sq(&self, &(a, b): &(f64, f64), &(x, y): &(f64, f64)) -> f64 {
///         (y - (a * x + b)).powi(2)
///     }
/// }
///
/// let mut points: Vec<(f64, f64)> = (0..20).map(|i| (i as f64, 2.0 * i as f64 + 1.0)).collect();
/// points[3].1 = 40.0;
/// points[11].1 = -7.0;
/// let options = RansacOptions { max_error: 0.1, ..Default::default() };
/// let report = ransac(&Line, &points, &options).unwrap();
/// let (a, b) = report.model;
/// assert!((a - 2.0).abs() < 1e-9 && (b - 1.0).abs() < 1e-9);
/// assert_eq!(report.num_inliers, 18);
/// assert!(!report.inlier_mask[3] && !report.inlier_mask[11]);
/// ```
pub fn ransac<E: Estimator>(
    est: &E,
    samples: &[E::Sample],
    options: &RansacOptions,
) -> Result<RansacReport<E::Model>, RansacError> {
    options.check()?;
    let n = samples.len();
    let s = E::MIN_SAMPLES;
    if n < s {
        return Err(RansacError::TooFewSamples { needed: s, got: n });
    }
    let t2 = options.max_error * options.max_error;
    let mut rng = SplitMix64::new(options.random_seed);
    // Every buffer the loop uses, allocated once here.
    let mut indices: Vec<usize> = (0..n).collect();
    let mut minimal: Vec<E::Sample> = Vec::with_capacity(s);
    let mut inliers: Vec<E::Sample> = Vec::with_capacity(n);
    let mut solutions = Solutions::<E::Model>::default();
    let mut lo_solutions = Solutions::<E::Model>::default();

    let mut best: Option<(E::Model, f64)> = None;
    let mut iterations = 0;
    let mut local_optimisations = 0;
    let mut needed = options.max_iterations;
    while iterations < needed.max(options.min_iterations).min(options.max_iterations) {
        iterations += 1;
        // Partial Fisher-Yates: the first s entries become a uniform sample
        // without replacement.
        minimal.clear();
        for k in 0..s {
            let j = k + rng.below(n - k);
            indices.swap(k, j);
            minimal.push(samples[indices[k]]);
        }
        solutions.clear();
        est.fit(&minimal, &mut solutions);
        for model in solutions.iter() {
            let bound = best.map_or(f64::INFINITY, |b| b.1);
            let score = msac_score(est, &model, samples, t2, bound);
            if score >= bound {
                continue;
            }
            let (mut best_model, mut best_score) = (model, score);
            // Local optimisation.
            for _ in 0..options.local_optimisation_iterations {
                inliers.clear();
                inliers.extend(samples.iter().filter(|x| est.residual_sq(&best_model, x) < t2));
                if inliers.len() < s {
                    break;
                }
                lo_solutions.clear();
                est.fit(&inliers, &mut lo_solutions);
                let mut improved = false;
                for candidate in lo_solutions.iter() {
                    let cs = msac_score(est, &candidate, samples, t2, best_score);
                    if cs < best_score {
                        best_model = candidate;
                        best_score = cs;
                        improved = true;
                    }
                }
                if !improved {
                    break;
                }
            }
            if options.local_optimisation_iterations > 0 {
                local_optimisations += 1;
            }
            best = Some((best_model, best_score));
            let num_inliers = samples.iter().filter(|x| est.residual_sq(&best_model, x) < t2).count();
            needed = required_iterations(num_inliers as f64 / n as f64, s, options.confidence, options.max_iterations);
        }
    }
    let (model, score) = best.ok_or(RansacError::NoModel)?;
    let inlier_mask: Vec<bool> = samples.iter().map(|x| est.residual_sq(&model, x) < t2).collect();
    let num_inliers = inlier_mask.iter().filter(|&&b| b).count();
    Ok(RansacReport { model, inlier_mask, num_inliers, iterations, score, local_optimisations })
}

// ---------------------------------------------------------------------------
// Shared numerical helpers for the solvers.

/// Collects rows of a homogeneous system `A v = 0` with `v` in R^N and returns
/// the (approximate) null space. A minimal system (K = N - rows) is solved
/// by elimination; up to N rows it keeps `A` itself (zero padded) and takes
/// the SVD, so small solves lose no precision; beyond N it
/// uses the normal matrix `A^T A`, which needs no heap and is well conditioned
/// once the inputs are Hartley-normalised.
pub(crate) struct HomogeneousSystem<const N: usize> {
    rows: SMatrix<f64, N, N>,
    normal: SMatrix<f64, N, N>,
    count: usize,
}

pub(crate) type HomogeneousSystem9 = HomogeneousSystem<9>;

/// The row of the epipolar constraint `x2^T M x1 = 0` in the nine entries of
/// M (row-major), for homogeneous points `a = x1` and `b = x2` (last entry 1):
/// shared by the 8-point F and 5-point E systems.
pub(crate) fn epipolar_row(a: &nalgebra::Vector2<f64>, b: &nalgebra::Vector2<f64>) -> [f64; 9] {
    [b.x * a.x, b.x * a.y, b.x, b.y * a.x, b.y * a.y, b.y, a.x, a.y, 1.0]
}

// nalgebra's decompositions need concrete sizes, hence a macro over the two we use.
macro_rules! homogeneous_system_impl {
    ($n:literal) => {
        impl HomogeneousSystem<$n> {
            const SIZE: usize = $n;
            pub(crate) fn new() -> Self {
                Self { rows: SMatrix::zeros(), normal: SMatrix::zeros(), count: 0 }
            }
            pub(crate) fn push(&mut self, row: [f64; $n]) {
                let r = SVector::<f64, $n>::from_row_slice(&row);
                // The normal matrix only once there are more rows than
                // unknowns: minimal solves (most calls) never need it.
                if self.count < Self::SIZE {
                    self.rows.set_row(self.count, &r.transpose());
                } else {
                    if self.count == Self::SIZE {
                        self.normal = self.rows.transpose() * self.rows;
                    }
                    self.normal += r * r.transpose();
                }
                self.count += 1;
            }
            /// The `K` right singular vectors of smallest singular value, smallest
            /// last. `None` when the system has non-finite entries or the SVD fails.
            pub(crate) fn null_space<const K: usize>(&self) -> Option<[SVector<f64, $n>; K]> {
                let held = if self.count <= Self::SIZE { &self.rows } else { &self.normal };
                if !held.iter().all(|v| v.is_finite()) || K > Self::SIZE {
                    return None;
                }
                // A minimal solve's null space (8-point F, 4-point H, 5-point
                // E): elimination, a tenth of the SVD's cost.
                if self.count < Self::SIZE && K == Self::SIZE - self.count {
                    return self.exact_null_space::<K>();
                }
                let mut out = [SVector::<f64, $n>::zeros(); K];
                let mut order: [usize; $n] = std::array::from_fn(|i| i);
                if self.count <= Self::SIZE {
                    let svd = SVD::try_new(self.rows, false, true, f64::EPSILON, 500)?;
                    let v_t = svd.v_t?;
                    order.sort_by(|&a, &b| svd.singular_values[b].total_cmp(&svd.singular_values[a]));
                    for k in 0..K {
                        out[k] = v_t.row(order[Self::SIZE - K + k]).transpose();
                    }
                } else {
                    let eig = SymmetricEigen::try_new(self.normal, f64::EPSILON, 500)?;
                    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
                    for k in 0..K {
                        out[k] = eig.eigenvectors.column(order[Self::SIZE - K + k]).into_owned();
                    }
                }
                Some(out)
            }
            /// The null space of fewer than N rows when it is exactly
            /// N - rows wide, as minimal solves have it: Gauss-Jordan with full
            /// pivoting, then Gram-Schmidt to an orthonormal basis. A tenth
            /// of an SVD's cost; `None` when the rows are (numerically)
            /// dependent, which is a degenerate sample.
            fn exact_null_space<const K: usize>(&self) -> Option<[SVector<f64, $n>; K]> {
                let rows = self.count;
                let mut m = self.rows;
                let scale = m.amax();
                if !(scale > 0.0) {
                    return None;
                }
                let mut columns: [usize; $n] = std::array::from_fn(|i| i);
                for p in 0..rows {
                    let (mut best_row, mut best_col, mut best_abs) = (p, p, 0.0);
                    for r in p..rows {
                        for c in p..Self::SIZE {
                            let v = m[(r, columns[c])].abs();
                            if v > best_abs {
                                (best_row, best_col, best_abs) = (r, c, v);
                            }
                        }
                    }
                    if !(best_abs > MIN_RELATIVE_PIVOT * scale) {
                        return None;
                    }
                    m.swap_rows(p, best_row);
                    columns.swap(p, best_col);
                    let pivot_col = columns[p];
                    let pivot = m[(p, pivot_col)];
                    for c in 0..Self::SIZE {
                        m[(p, c)] /= pivot;
                    }
                    for r in 0..rows {
                        let f = m[(r, pivot_col)];
                        if r != p && f != 0.0 {
                            for c in 0..Self::SIZE {
                                m[(r, c)] -= f * m[(p, c)];
                            }
                        }
                    }
                }
                // Row p reads x[columns[p]] + sum over free columns f of m[p][f] x[f] = 0.
                let mut out = [SVector::<f64, $n>::zeros(); K];
                for k in 0..K {
                    let free = columns[rows + k];
                    let mut v = SVector::<f64, $n>::zeros();
                    v[free] = 1.0;
                    for p in 0..rows {
                        v[columns[p]] = -m[(p, free)];
                    }
                    for q in 0..k {
                        let d = out[q].dot(&v);
                        v -= out[q] * d;
                    }
                    let norm = v.norm();
                    if !(norm > 0.0 && norm.is_finite()) {
                        return None;
                    }
                    out[k] = v / norm;
                }
                Some(out)
            }
        }
    };
}
/// Gauss-Jordan pivots below this fraction of the largest entry mean the
/// rows are dependent. Far above rounding (1e-16) and far below the pivots of
/// a usable sample, even one close to degenerate.
const MIN_RELATIVE_PIVOT: f64 = 1e-12;
homogeneous_system_impl!(9);
homogeneous_system_impl!(12);

/// Hartley's normalisation: the similarity that moves the points' centroid
/// to the origin and their mean distance from it to sqrt(2). `None` when all
/// points coincide (no scale to normalise) or any is non-finite.
pub(crate) fn hartley_normalisation(points: impl Iterator<Item = Vector2<f64>> + Clone) -> Option<Matrix3<f64>> {
    let mut count = 0usize;
    let mut centroid = Vector2::zeros();
    for p in points.clone() {
        centroid += p;
        count += 1;
    }
    if count == 0 {
        return None;
    }
    centroid /= count as f64;
    let mean_dist = points.map(|p| (p - centroid).norm()).sum::<f64>() / count as f64;
    if !(mean_dist.is_finite() && mean_dist > 1e-12 * (1.0 + centroid.norm())) {
        return None;
    }
    let s = std::f64::consts::SQRT_2 / mean_dist;
    Some(Matrix3::new(s, 0.0, -s * centroid.x, 0.0, s, -s * centroid.y, 0.0, 0.0, 1.0))
}

pub(crate) fn apply_h(t: &Matrix3<f64>, p: &Vector2<f64>) -> Vector2<f64> {
    let q = t * Vector3::new(p.x, p.y, 1.0);
    Vector2::new(q.x / q.z, q.y / q.z)
}

/// Sampson's first-order approximation of the squared geometric distance of a
/// correspondence to the epipolar geometry `x2^T M x1 = 0` (M = F or E).
pub fn sampson_error_sq(m: &Matrix3<f64>, c: &Correspondence) -> f64 {
    let x1 = Vector3::new(c.x1.x, c.x1.y, 1.0);
    let x2 = Vector3::new(c.x2.x, c.x2.y, 1.0);
    let m_x1 = m * x1;
    let mt_x2 = m.transpose() * x2;
    let e = x2.dot(&m_x1);
    let d = m_x1.x * m_x1.x + m_x1.y * m_x1.y + mt_x2.x * mt_x2.x + mt_x2.y * mt_x2.y;
    if d > 0.0 {
        e * e / d
    } else {
        f64::INFINITY
    }
}

/// Cross-product matrix: `skew(t) * v == t.cross(v)`.
pub fn skew(t: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -t.z, t.y, t.z, 0.0, -t.x, -t.y, t.x, 0.0)
}

/// Levenberg-Marquardt over `P` parameters with a central-difference
/// Jacobian, for the small refinements (relative pose, PnP), on the one
/// dense loop ([`crate::geometry::least_squares`]). `residual(params, i)`
/// is sample i's residual vector; samples whose residual or Jacobian is not
/// finite are left out of the normal equations. Returns the final
/// parameters and their cost (sum of squared residuals).
pub(crate) fn levenberg_marquardt<const P: usize, const R: usize>(
    initial: SVector<f64, P>,
    num_samples: usize,
    max_iterations: usize,
    residual: impl Fn(&SVector<f64, P>, usize) -> SVector<f64, R>,
) -> (SVector<f64, P>, f64) {
    use crate::geometry::least_squares::{levenberg_marquardt, Tolerances};
    /// Central-difference step: about cbrt(machine epsilon), the optimum for
    /// a central difference of a smooth function with O(1) parameters.
    const DIFF_STEP: f64 = 6e-6;
    let cost = |x: &SVector<f64, P>| -> f64 { (0..num_samples).map(|i| residual(x, i).norm_squared()).sum() };
    let normal_equations = |x: &SVector<f64, P>| {
        let mut jtj = SMatrix::<f64, P, P>::zeros();
        let mut jtr = SVector::<f64, P>::zeros();
        for i in 0..num_samples {
            let r = residual(x, i);
            let mut jac = SMatrix::<f64, R, P>::zeros();
            for p in 0..P {
                let mut xp = *x;
                let mut xm = *x;
                xp[p] += DIFF_STEP;
                xm[p] -= DIFF_STEP;
                jac.set_column(p, &((residual(&xp, i) - residual(&xm, i)) / (2.0 * DIFF_STEP)));
            }
            if !(jac.iter().all(|v| v.is_finite()) && r.iter().all(|v| v.is_finite())) {
                continue;
            }
            jtj += jac.transpose() * jac;
            jtr += jac.transpose() * r;
        }
        (jtj, jtr)
    };
    let tolerances = Tolerances { relative_cost: 1e-12, step: 1e-12, step_scale_by_x: false };
    levenberg_marquardt(initial, max_iterations, tolerances, cost, normal_equations)
}

#[cfg(test)]
pub(crate) mod test_scenes;

#[cfg(test)]
mod tests {
    use super::*;

    /// A 1D line model y = a x + b, to test the consensus on its own.
    struct LineEstimator;
    impl Estimator for LineEstimator {
        type Sample = Vector2<f64>;
        type Model = (f64, f64);
        const MIN_SAMPLES: usize = 2;
        fn fit(&self, s: &[Vector2<f64>], out: &mut Solutions<(f64, f64)>) {
            // Least squares (exact for two points).
            let n = s.len() as f64;
            let (sx, sy) = s.iter().fold((0.0, 0.0), |a, p| (a.0 + p.x, a.1 + p.y));
            let (mx, my) = (sx / n, sy / n);
            let sxx: f64 = s.iter().map(|p| (p.x - mx) * (p.x - mx)).sum();
            let sxy: f64 = s.iter().map(|p| (p.x - mx) * (p.y - my)).sum();
            if sxx > 1e-12 {
                let a = sxy / sxx;
                out.push((a, my - a * mx));
            }
        }
        fn residual_sq(&self, m: &(f64, f64), p: &Vector2<f64>) -> f64 {
            let r = p.y - (m.0 * p.x + m.1);
            r * r
        }
    }

    #[test]
    fn splitmix_is_uniform_enough_and_repeatable() {
        let mut a = SplitMix64::new(7);
        let mut b = SplitMix64::new(7);
        let mut counts = [0usize; 10];
        for _ in 0..100_000 {
            let x = a.below(10);
            assert_eq!(x, b.below(10));
            counts[x] += 1;
        }
        // Binomial(1e5, 0.1) has sd ~95; 5 sd either side.
        for c in counts {
            assert!((c as i64 - 10_000).abs() < 500, "{counts:?}");
        }
    }

    #[test]
    fn ransac_line_with_half_outliers_recovers_inliers() {
        let mut rng = SplitMix64::new(1);
        let mut pts = Vec::new();
        let mut truth = Vec::new();
        for i in 0..200 {
            let x = rng.unit_f64() * 10.0;
            if i % 2 == 0 {
                pts.push(Vector2::new(x, 2.0 * x + 1.0 + (rng.unit_f64() - 0.5) * 0.02));
                truth.push(true);
            } else {
                pts.push(Vector2::new(x, rng.unit_f64() * 40.0 - 10.0));
                truth.push(false);
            }
        }
        let opts = RansacOptions { max_error: 0.05, ..Default::default() };
        let rep = ransac(&LineEstimator, &pts, &opts).expect("a line");
        assert!((rep.model.0 - 2.0).abs() < 1e-2 && (rep.model.1 - 1.0).abs() < 5e-2, "{:?}", rep.model);
        let recovered = rep.inlier_mask.iter().zip(&truth).filter(|(a, b)| **a && **b).count();
        assert_eq!(recovered, 100);
        // Random outliers within 0.05 of the line: a handful at most.
        assert!(rep.num_inliers <= 104, "{}", rep.num_inliers);
        assert!(rep.local_optimisations >= 1);
        // Adaptive stopping: 50 % inliers, s = 2, p = 0.999 needs ~25 draws.
        assert!(rep.iterations < 200, "{}", rep.iterations);
        // Same seed, same answer.
        let again = ransac(&LineEstimator, &pts, &opts).expect("a line");
        assert_eq!(again.iterations, rep.iterations);
        assert_eq!(again.model, rep.model);
    }

    #[test]
    fn ransac_reports_too_few_and_bad_options() {
        let pts = [Vector2::new(0.0, 0.0)];
        let err = ransac(&LineEstimator, &pts, &RansacOptions::default()).unwrap_err();
        assert_eq!(err, RansacError::TooFewSamples { needed: 2, got: 1 });
        let opts = RansacOptions { confidence: 1.0, ..Default::default() };
        assert!(matches!(ransac(&LineEstimator, &pts, &opts), Err(RansacError::InvalidOptions(_))));
        // Duplicated points: every sample is degenerate.
        let same = [Vector2::new(1.0, 1.0); 10];
        assert_eq!(ransac(&LineEstimator, &same, &RansacOptions::default()).unwrap_err(), RansacError::NoModel);
    }

    #[test]
    fn every_solver_reports_duplicated_and_too_few_points_without_nan() {
        use super::essential::EssentialFivePoint;
        use super::fundamental::FundamentalEightPoint;
        use super::homography::HomographyFourPoint;
        use test_scenes::{two_view_scene, Structure};
        let scene = two_view_scene(9, 40, 0.0, 1.0, Structure::General);
        fn check<E: Estimator<Sample = Correspondence, Model = Matrix3<f64>>>(
            est: &E,
            name: &str,
            pts: &[Correspondence],
        ) {
            let opts = RansacOptions { max_error: 1e-2, max_iterations: 200, ..Default::default() };
            let few = ransac(est, &pts[..E::MIN_SAMPLES - 1], &opts);
            assert_eq!(
                few.unwrap_err(),
                RansacError::TooFewSamples { needed: E::MIN_SAMPLES, got: E::MIN_SAMPLES - 1 },
                "{name}"
            );
            // One point repeated: either no model, or a finite one.
            match ransac(est, &vec![pts[0]; 30], &opts) {
                Err(e) => assert_eq!(e, RansacError::NoModel, "{name}"),
                Ok(r) => assert!(r.model.iter().all(|v| v.is_finite()) && r.score.is_finite(), "{name}"),
            }
            // Two distinct points, each repeated: still degenerate for every solver.
            let pairs: Vec<Correspondence> = (0..30).map(|i| pts[i % 2]).collect();
            match ransac(est, &pairs, &opts) {
                Err(e) => assert_eq!(e, RansacError::NoModel, "{name}"),
                Ok(r) => assert!(r.model.iter().all(|v| v.is_finite()) && r.score.is_finite(), "{name}"),
            }
        }
        check(&FundamentalEightPoint, "F", &scene.pixels());
        check(&HomographyFourPoint, "H", &scene.pixels());
        check(&EssentialFivePoint, "E", &scene.normalised());
    }

    #[test]
    fn required_iterations_matches_formula() {
        // log(0.001)/log(1-0.5^8) = 1764.9
        assert_eq!(required_iterations(0.5, 8, 0.999, 100_000), 1765);
        assert_eq!(required_iterations(0.0, 8, 0.999, 500), 500);
        assert_eq!(required_iterations(1.0, 8, 0.999, 500), 1);
    }
}
