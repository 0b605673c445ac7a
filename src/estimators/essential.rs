//! Essential matrix by the 5-point algorithm (Nister 2004).
//!
//! Five correspondences in normalised coordinates leave a 4-dimensional null
//! space `E = x X + y Y + z Z + W`. The ten cubic constraints `det E = 0` and
//! `2 E E^T E - tr(E E^T) E = 0` are written over the 20 monomials of degree
//! <= 3 in (x, y, z); Gauss-Jordan on the first ten columns (Nister's order)
//! leaves three equations `B(z) [x y 1]^T = 0` whose 3x3 matrix `B` has
//! polynomial entries in z. The real roots of `det B(z)`, degree 10, found
//! by Sturm sequences ([`super::polynomial`]), give z; x and y come from
//! `B(z)`'s null vector. With more than five points the null space is the
//! least-squares one, which is what local optimisation refits with.

use super::{epipolar_row, sampson_error_sq, Correspondence, Estimator, HomogeneousSystem9, Solutions};
use nalgebra::{Matrix3, SVD};

/// The 5-point estimator. Samples are in normalised image coordinates;
/// residual: squared Sampson distance in normalised units (divide a pixel
/// threshold by the focal length).
#[derive(Clone, Copy, Debug, Default)]
pub struct EssentialFivePoint;

impl Estimator for EssentialFivePoint {
    type Sample = Correspondence;
    type Model = Matrix3<f64>;
    const MIN_SAMPLES: usize = 5;

    fn fit(&self, samples: &[Correspondence], out: &mut Solutions<Matrix3<f64>>) {
        essential_five_point(samples, out);
    }

    fn residual_sq(&self, e: &Matrix3<f64>, c: &Correspondence) -> f64 {
        sampson_error_sq(e, c)
    }
}

/// Monomials of degree <= 3 in (x, y, z), in Nister's order: the ten
/// eliminated first, their last six `x^2 z, x^2, y^2 z, y^2, xyz, xy` in
/// pairs that differ by a factor z; then `x`, `y` and `1` each times
/// `z^2, z, 1` (with `z^3` before `z^2 z 1` for the constant).
const MONOMIALS: [[u8; 3]; 20] = [
    [3, 0, 0],
    [0, 3, 0],
    [2, 1, 0],
    [1, 2, 0],
    [2, 0, 1],
    [2, 0, 0],
    [0, 2, 1],
    [0, 2, 0],
    [1, 1, 1],
    [1, 1, 0],
    [1, 0, 2],
    [1, 0, 1],
    [1, 0, 0],
    [0, 1, 2],
    [0, 1, 1],
    [0, 1, 0],
    [0, 0, 3],
    [0, 0, 2],
    [0, 0, 1],
    [0, 0, 0],
];

/// A linear polynomial `a x + b y + c z + d`: `[a, b, c, d]`.
type Linear = [f64; 4];
/// Exponents of [`Linear`]'s terms.
const LINEAR: [[u8; 3]; 4] = [[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 0]];
/// A polynomial of degree <= 2 over `QUADRATIC`'s monomials.
type Quadratic = [f64; 10];
const QUADRATIC: [[u8; 3]; 10] =
    [[2, 0, 0], [1, 1, 0], [1, 0, 1], [0, 2, 0], [0, 1, 1], [0, 0, 2], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 0]];
/// A polynomial of degree <= 3 in (x, y, z), coefficients over `MONOMIALS`.
type Cubic = [f64; 20];

/// Where the product of term i of `terms` and linear term j lands among
/// `target`'s monomials (which must hold every such product).
const fn times_linear<const N: usize, const M: usize>(terms: [[u8; 3]; N], target: [[u8; 3]; M]) -> [[u8; 4]; N] {
    let mut table = [[0u8; 4]; N];
    let mut i = 0;
    while i < N {
        let mut j = 0;
        while j < 4 {
            let (a, b) = (terms[i], LINEAR[j]);
            let mut k = 0;
            while k < M {
                let t = target[k];
                if t[0] == a[0] + b[0] && t[1] == a[1] + b[1] && t[2] == a[2] + b[2] {
                    table[i][j] = k as u8;
                }
                k += 1;
            }
            j += 1;
        }
        i += 1;
    }
    table
}
const LINEAR_TIMES_LINEAR: [[u8; 4]; 4] = times_linear(LINEAR, QUADRATIC);
const QUADRATIC_TIMES_LINEAR: [[u8; 4]; 10] = times_linear(QUADRATIC, MONOMIALS);

/// The first-row cofactor expansion of a 3x3 determinant: column, sign and
/// the two columns of its 2x2 minor (rows 1 and 2).
const FIRST_ROW_COFACTORS: [(usize, f64, usize, usize); 3] = [(0, 1.0, 1, 2), (1, -1.0, 0, 2), (2, 1.0, 0, 1)];

/// `out += scale * a * b`.
fn linear_times_linear(a: &Linear, b: &Linear, scale: f64, out: &mut Quadratic) {
    for i in 0..4 {
        let s = scale * a[i];
        for j in 0..4 {
            out[LINEAR_TIMES_LINEAR[i][j] as usize] += s * b[j];
        }
    }
}

/// `out += scale * a * b`.
fn quadratic_times_linear(a: &Quadratic, b: &Linear, scale: f64, out: &mut Cubic) {
    for i in 0..10 {
        let s = scale * a[i];
        for j in 0..4 {
            out[QUADRATIC_TIMES_LINEAR[i][j] as usize] += s * b[j];
        }
    }
}

/// Appends the essential matrices (unit Frobenius norm) consistent with five
/// or more normalised correspondences. Nothing for degenerate input.
pub fn essential_five_point(samples: &[Correspondence], out: &mut Solutions<Matrix3<f64>>) {
    if samples.len() < EssentialFivePoint::MIN_SAMPLES {
        return;
    }
    let mut system = HomogeneousSystem9::new();
    for c in samples {
        system.push(epipolar_row(&c.x1, &c.x2));
    }
    let Some(basis) = system.null_space::<4>() else {
        return;
    };
    let Some(m) = constraints(&basis) else {
        return;
    };
    // The constraints' largest coefficient: the scale of pivots and residuals.
    let scale = m.iter().flatten().fold(0.0f64, |a, v| a.max(v.abs()));
    let mut solutions = [(0.0, 0.0, 0.0); 10];
    let count = solve_by_polynomial(m, scale, &mut solutions);
    for &solution in &solutions[..count] {
        let (x, y, z) = polish(&m, scale, solution);
        let mut essential = Matrix3::zeros();
        for r in 0..3 {
            for c in 0..3 {
                let k = 3 * r + c;
                essential[(r, c)] = x * basis[0][k] + y * basis[1][k] + z * basis[2][k] + basis[3][k];
            }
        }
        let norm = essential.norm();
        if norm > 0.0 && norm.is_finite() {
            out.push(essential / norm);
        }
    }
}

/// The ten cubic constraints on `E = x X + y Y + z Z + W` (the null-space
/// basis, in that order), one row each over `MONOMIALS`; `None` when not finite.
fn constraints(basis: &[nalgebra::SVector<f64, 9>; 4]) -> Option<[Cubic; 10]> {
    // E_ij as a linear polynomial: x X + y Y + z Z + W.
    let e: [[Linear; 3]; 3] =
        std::array::from_fn(|r| std::array::from_fn(|c| std::array::from_fn(|t| basis[t][3 * r + c])));
    // The ten cubic constraints, one row each: det E first.
    let mut m = [[0.0f64; 20]; 10];
    for (c, sign, c1, c2) in FIRST_ROW_COFACTORS {
        let mut minor = [0.0; 10];
        linear_times_linear(&e[1][c1], &e[2][c2], 1.0, &mut minor);
        linear_times_linear(&e[1][c2], &e[2][c1], -1.0, &mut minor);
        quadratic_times_linear(&minor, &e[0][c], sign, &mut m[0]);
    }
    // Then 2 E E^T E - tr(E E^T) E, with E E^T's quadratics.
    let mut eet = [[[0.0f64; 10]; 3]; 3];
    for r in 0..3 {
        for c in 0..3 {
            for k in 0..3 {
                linear_times_linear(&e[r][k], &e[c][k], 1.0, &mut eet[r][c]);
            }
        }
    }
    let trace: Quadratic = std::array::from_fn(|i| eet[0][0][i] + eet[1][1][i] + eet[2][2][i]);
    for r in 0..3 {
        for c in 0..3 {
            let row = &mut m[1 + 3 * r + c];
            quadratic_times_linear(&trace, &e[r][c], -1.0, row);
            for k in 0..3 {
                quadratic_times_linear(&eet[r][k], &e[k][c], 2.0, row);
            }
        }
    }
    m.iter().flatten().all(|v| v.is_finite()).then_some(m)
}

/// Gauss-Jordan with partial pivoting on the first ten columns; `false`
/// when they are (numerically) dependent, a degenerate sample.
fn gauss_jordan(m: &mut [Cubic; 10], scale: f64) -> bool {
    if scale == 0.0 {
        return false;
    }
    /// Pivot below this (relative to the largest entry) means the ten cubics
    /// are dependent: a degenerate sample. Far above rounding (1e-16).
    const MIN_RELATIVE_PIVOT: f64 = 1e-12;
    for col in 0..10 {
        let (mut best, mut best_abs) = (col, 0.0);
        for (row, values) in m.iter().enumerate().skip(col) {
            if values[col].abs() > best_abs {
                best = row;
                best_abs = values[col].abs();
            }
        }
        if best_abs < MIN_RELATIVE_PIVOT * scale {
            return false;
        }
        m.swap(col, best);
        // Columns before `col` are already zero in the pivot row.
        let inverse = 1.0 / m[col][col];
        let mut pivot_row = m[col];
        for v in &mut pivot_row[col..] {
            *v *= inverse;
        }
        m[col] = pivot_row;
        for (row, values) in m.iter_mut().enumerate() {
            let f = values[col];
            if row != col && f != 0.0 {
                for (v, p) in values[col..].iter_mut().zip(&pivot_row[col..]) {
                    *v -= f * p;
                }
            }
        }
    }
    true
}

/// Nister's route: the real roots of `det B(z)` and `B(z)`'s null vector.
/// Writes up to ten `(x, y, z)` and returns how many.
fn solve_by_polynomial(mut m: [Cubic; 10], scale: f64, out: &mut [(f64, f64, f64); 10]) -> usize {
    if !gauss_jordan(&mut m, scale) {
        return 0;
    }
    // Row k now reads monomial_k + sum_j m[k][10 + j] monomial_(10 + j) = 0.
    // Each of rows 4..9 is x R_x(z) + y R_y(z) + R_1(z) plus its own monomial;
    // rows (4, 5), (6, 7), (8, 9) lead with monomials that differ by a factor z,
    // so row_a - z row_b leaves one equation in x, y and 1 (coefficients
    // ascending in z: R_x and R_y of degree 3, R_1 of degree 4).
    let part = |row: usize| -> ([f64; 3], [f64; 3], [f64; 4]) {
        let r = |j: usize| m[row][j];
        ([r(12), r(11), r(10)], [r(15), r(14), r(13)], [r(19), r(18), r(17), r(16)])
    };
    let minus_z_times = |a: &[f64], b: &[f64], out: &mut [f64]| {
        out.fill(0.0);
        out[..a.len()].copy_from_slice(a);
        for (k, v) in b.iter().enumerate() {
            out[k + 1] -= v;
        }
    };
    let mut b = [[[0.0f64; 5]; 3]; 3];
    for (i, (ra, rb)) in [(4, 5), (6, 7), (8, 9)].into_iter().enumerate() {
        let (ax, ay, a1) = part(ra);
        let (bx, by, b1) = part(rb);
        minus_z_times(&ax, &bx, &mut b[i][0][..4]);
        minus_z_times(&ay, &by, &mut b[i][1][..4]);
        minus_z_times(&a1, &b1, &mut b[i][2]);
    }
    // det B(z), degree <= 10, ascending.
    let cofactor = |r1: usize, c1: usize, r2: usize, c2: usize| -> [f64; 10] {
        let mut out = [0.0; 10];
        poly_mul_into(&b[r1][c1], &b[r2][c2], 1.0, &mut out);
        poly_mul_into(&b[r1][c2], &b[r2][c1], -1.0, &mut out);
        out
    };
    let mut det = [0.0f64; 11];
    for (c, sign, c1, c2) in FIRST_ROW_COFACTORS {
        poly_mul_into(&b[0][c], &cofactor(1, c1, 2, c2), sign, &mut det);
    }
    let mut count = 0;
    for &z in super::polynomial::real_roots(&det).as_slice() {
        let eval = |p: &[f64; 5]| p.iter().rev().fold(0.0, |acc, &v| acc * z + v);
        let rows: [nalgebra::Vector3<f64>; 3] =
            std::array::from_fn(|i| nalgebra::Vector3::new(eval(&b[i][0]), eval(&b[i][1]), eval(&b[i][2])));
        // The null vector of B(z): the largest cross product of two rows.
        let null = [rows[0].cross(&rows[1]), rows[0].cross(&rows[2]), rows[1].cross(&rows[2])]
            .into_iter()
            .max_by(|a, b| a.norm_squared().total_cmp(&b.norm_squared()))
            .unwrap_or_default();
        if !(null.z.abs() > 1e-12 * null.amax()) {
            continue;
        }
        if count < out.len() {
            out[count] = (null.x / null.z, null.y / null.z, z);
            count += 1;
        }
    }
    count
}

/// Gauss-Newton on the ten constraints for a root the degree-10 route left
/// loose (cancellation in `det B(z)` costs a few roots in a hundred several
/// digits); a root that already satisfies them is returned as it is, and a
/// step that does not lower the residual is not taken.
fn polish(m: &[Cubic; 10], scale: f64, root: (f64, f64, f64)) -> (f64, f64, f64) {
    // Each monomial's value and gradient at (x, y, z).
    let terms = |(x, y, z): (f64, f64, f64)| -> [(f64, [f64; 3]); 20] {
        let powers = |v: f64| [1.0, v, v * v, v * v * v];
        let (px, py, pz) = (powers(x), powers(y), powers(z));
        std::array::from_fn(|j| {
            let [a, b, c] = MONOMIALS[j].map(usize::from);
            let d = |p: &[f64; 4], e: usize| if e == 0 { 0.0 } else { e as f64 * p[e - 1] };
            (px[a] * py[b] * pz[c], [d(&px, a) * py[b] * pz[c], px[a] * d(&py, b) * pz[c], px[a] * py[b] * d(&pz, c)])
        })
    };
    let residual = |t: &[(f64, [f64; 3]); 20]| -> [f64; 10] {
        std::array::from_fn(|k| m[k].iter().zip(t).map(|(c, (v, _))| c * v).sum())
    };
    let norm = |r: &[f64; 10]| r.iter().map(|v| v * v).sum::<f64>();
    let mut best = root;
    let mut t = terms(best);
    let mut r = residual(&t);
    let mut best_norm = norm(&r);
    // Constraints this close to zero are at rounding already.
    let magnitude = 1.0 + best.0.abs().max(best.1.abs()).max(best.2.abs()).powi(3);
    for _ in 0..3 {
        if !(best_norm.sqrt() > 1e-10 * scale * magnitude) {
            break;
        }
        let mut normal = nalgebra::Matrix3::<f64>::zeros();
        let mut rhs = nalgebra::Vector3::<f64>::zeros();
        for k in 0..10 {
            let mut g = nalgebra::Vector3::<f64>::zeros();
            for (c, (_, grad)) in m[k].iter().zip(&t) {
                g += nalgebra::Vector3::from(*grad) * *c;
            }
            normal += g * g.transpose();
            rhs -= g * r[k];
        }
        let Some(step) = normal.lu().solve(&rhs) else {
            break;
        };
        let next = (best.0 + step.x, best.1 + step.y, best.2 + step.z);
        let next_t = terms(next);
        let next_r = residual(&next_t);
        let next_norm = norm(&next_r);
        if !(next_norm < best_norm) {
            break;
        }
        (best, t, r, best_norm) = (next, next_t, next_r, next_norm);
    }
    best
}

/// `out += sign * a * b` for ascending univariate coefficients.
fn poly_mul_into(a: &[f64], b: &[f64], sign: f64, out: &mut [f64]) {
    for (i, &u) in a.iter().enumerate() {
        for (j, &v) in b.iter().enumerate() {
            if let Some(o) = out.get_mut(i + j) {
                *o += sign * u * v;
            }
        }
    }
}

/// The nearest essential matrix (singular values (1, 1, 0)).
pub fn project_to_essential(m: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    let svd = SVD::try_new(*m, true, true, f64::EPSILON, 200)?;
    let (u, v_t) = (svd.u?, svd.v_t?);
    let e = u * Matrix3::from_diagonal(&nalgebra::Vector3::new(1.0, 1.0, 0.0)) * v_t;
    Some(e / e.norm())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimators::test_scenes::{two_view_scene, Structure, FOCAL_PX};
    use crate::estimators::{ransac, skew, RansacOptions};

    fn true_essential(scene: &crate::estimators::test_scenes::TwoViewScene) -> Matrix3<f64> {
        let e = skew(&scene.cam2_from_cam1.translation.vector)
            * scene.cam2_from_cam1.rotation.to_rotation_matrix().matrix();
        e / e.norm()
    }

    #[test]
    fn five_point_finds_the_true_essential_on_clean_data() {
        for seed in 0..20 {
            let scene = two_view_scene(100 + seed, 5, 0.0, 0.0, Structure::General);
            let mut sols = Solutions::default();
            essential_five_point(&scene.normalised(), &mut sols);
            assert!(!sols.is_empty() && sols.len() <= 10, "seed {seed}: {} solutions", sols.len());
            let truth = true_essential(&scene);
            let best = sols.iter().map(|e| (e - truth).norm().min((e + truth).norm())).fold(f64::INFINITY, f64::min);
            // Round-off through null space, elimination and eigen-solve: 1e-6 is generous.
            assert!(best < 1e-6, "seed {seed}: nearest solution off by {best}");
            for e in sols.iter() {
                // Every solution satisfies the five constraints and the trace constraint.
                for c in scene.normalised() {
                    assert!(sampson_error_sq(&e, &c) < 1e-16);
                }
                // Singular values (1, 1, 0)/sqrt(2), sorted descending by SVD::new.
                let s = SVD::new(e, false, false).singular_values;
                assert!((s[0] - s[1]).abs() < 1e-6 && s[2] < 1e-6, "{s:?}");
            }
        }
    }

    #[test]
    fn ransac_essential_with_noise_and_outliers() {
        for (outliers, seed) in [(0.3, 31), (0.5, 32)] {
            let scene = two_view_scene(seed, 300, outliers, 1.0, Structure::General);
            // 2 px Sampson threshold, as for F, in normalised units.
            let opts = RansacOptions { max_error: 2.0 / FOCAL_PX, ..Default::default() };
            let rep = ransac(&EssentialFivePoint, &scene.normalised(), &opts).expect("E");
            let (recall, precision) = scene.recall_precision(&rep.inlier_mask);
            assert!(recall > 0.85 && precision > 0.95, "outliers {outliers}: recall {recall} precision {precision}");
            let truth = true_essential(&scene);
            let diff = (rep.model - truth).norm().min((rep.model + truth).norm());
            // E is unit-norm; 1 px noise on 200 points at f = 800 moves it by ~1e-2.
            assert!(diff < 0.03, "outliers {outliers}: |E - E_true| = {diff}");
        }
    }

    #[test]
    fn degenerate_samples_give_no_models() {
        let scene = two_view_scene(7, 5, 0.0, 0.0, Structure::General);
        let c = scene.normalised();
        let mut sols = Solutions::default();
        essential_five_point(&c[..4], &mut sols);
        assert!(sols.is_empty());
        essential_five_point(&[c[0]; 5], &mut sols);
        for e in sols.iter() {
            assert!(e.iter().all(|v| v.is_finite()));
        }
    }
}
