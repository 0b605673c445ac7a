//! Essential matrix by the 5-point algorithm (Nister 2004, in the action
//! matrix form of Stewenius, Engels, Nister 2006).
//!
//! Five correspondences in normalised coordinates leave a 4-dimensional null
//! space `E = x X + y Y + z Z + W`. The ten cubic constraints `det E = 0` and
//! `2 E E^T E - tr(E E^T) E = 0` are written over the 20 monomials of degree
//! <= 3 in (x, y, z); Gauss-Jordan on the ten cubic columns lets us read off
//! the 10x10 matrix of multiplication by x on the quotient basis
//! `[x^2 xy xz y^2 yz z^2 x y z 1]`, whose real eigenvalues / eigenvectors
//! are the (up to 10) solutions. With more than five points the null space is
//! the least-squares one, which is what local optimisation refits with.

use super::{epipolar_row, sampson_error_sq, Correspondence, Estimator, HomogeneousSystem9, Solutions};
use nalgebra::{Matrix3, SMatrix, SVector, Schur, SVD};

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

/// Monomials of degree <= 3 in (x, y, z): the ten cubics first (eliminated),
/// then the quotient basis.
const MONOMIALS: [[u8; 3]; 20] = [
    [3, 0, 0],
    [2, 1, 0],
    [2, 0, 1],
    [1, 2, 0],
    [1, 1, 1],
    [1, 0, 2],
    [0, 3, 0],
    [0, 2, 1],
    [0, 1, 2],
    [0, 0, 3],
    [2, 0, 0],
    [1, 1, 0],
    [1, 0, 1],
    [0, 2, 0],
    [0, 1, 1],
    [0, 0, 2],
    [1, 0, 0],
    [0, 1, 0],
    [0, 0, 1],
    [0, 0, 0],
];

const fn monomial_index() -> [[[u8; 4]; 4]; 4] {
    let mut table = [[[255u8; 4]; 4]; 4];
    let mut i = 0;
    while i < 20 {
        let e = MONOMIALS[i];
        table[e[0] as usize][e[1] as usize][e[2] as usize] = i as u8;
        i += 1;
    }
    table
}
const INDEX: [[[u8; 4]; 4]; 4] = monomial_index();

/// A polynomial of degree <= 3 in (x, y, z), coefficients over `MONOMIALS`.
type Poly = [f64; 20];

fn poly_mul(a: &Poly, b: &Poly) -> Poly {
    let mut out = [0.0; 20];
    for i in 0..20 {
        if a[i] == 0.0 {
            continue;
        }
        for j in 0..20 {
            if b[j] == 0.0 {
                continue;
            }
            let (ei, ej) = (MONOMIALS[i], MONOMIALS[j]);
            let (p, q, r) = (ei[0] + ej[0], ei[1] + ej[1], ei[2] + ej[2]);
            // Products here never exceed degree 3 (linear x quadratic at most).
            if p + q + r <= 3 {
                out[INDEX[p as usize][q as usize][r as usize] as usize] += a[i] * b[j];
            }
        }
    }
    out
}

fn poly_add(a: &Poly, b: &Poly, scale_b: f64) -> Poly {
    let mut out = *a;
    for i in 0..20 {
        out[i] += scale_b * b[i];
    }
    out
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
    // E_ij as a linear polynomial: x X + y Y + z Z + W.
    let (ix, iy, iz, i1) = (16, 17, 18, 19);
    let mut e: [[Poly; 3]; 3] = [[[0.0; 20]; 3]; 3];
    for r in 0..3 {
        for c in 0..3 {
            let k = 3 * r + c;
            e[r][c][ix] = basis[0][k];
            e[r][c][iy] = basis[1][k];
            e[r][c][iz] = basis[2][k];
            e[r][c][i1] = basis[3][k];
        }
    }
    // det E.
    let minor = |a: usize, b: usize, c: usize, d: usize| -> Poly {
        // e[1][a] e[2][b] - e[1][c] e[2][d]
        poly_add(&poly_mul(&e[1][a], &e[2][b]), &poly_mul(&e[1][c], &e[2][d]), -1.0)
    };
    let det = {
        let t0 = poly_mul(&e[0][0], &minor(1, 2, 2, 1));
        let t1 = poly_mul(&e[0][1], &minor(0, 2, 2, 0));
        let t2 = poly_mul(&e[0][2], &minor(0, 1, 1, 0));
        poly_add(&poly_add(&t0, &t1, -1.0), &t2, 1.0)
    };
    // E E^T (quadratics) and its trace.
    let mut eet: [[Poly; 3]; 3] = [[[0.0; 20]; 3]; 3];
    for r in 0..3 {
        for c in 0..3 {
            let mut acc = [0.0; 20];
            for k in 0..3 {
                acc = poly_add(&acc, &poly_mul(&e[r][k], &e[c][k]), 1.0);
            }
            eet[r][c] = acc;
        }
    }
    let trace = poly_add(&poly_add(&eet[0][0], &eet[1][1], 1.0), &eet[2][2], 1.0);
    let mut m = SMatrix::<f64, 10, 20>::zeros();
    for (col, v) in det.iter().enumerate() {
        m[(0, col)] = *v;
    }
    for r in 0..3 {
        for c in 0..3 {
            let mut acc = poly_mul(&trace, &e[r][c]);
            for v in acc.iter_mut() {
                *v = -*v;
            }
            for k in 0..3 {
                acc = poly_add(&acc, &poly_mul(&eet[r][k], &e[k][c]), 2.0);
            }
            for (col, v) in acc.iter().enumerate() {
                m[(1 + 3 * r + c, col)] = *v;
            }
        }
    }
    if !m.iter().all(|v| v.is_finite()) {
        return;
    }
    // Gauss-Jordan with partial pivoting on the ten cubic columns.
    let scale = m.amax();
    if scale == 0.0 {
        return;
    }
    /// Pivot below this (relative to the largest entry) means the ten cubics
    /// are dependent: a degenerate sample. Far above rounding (1e-16).
    const MIN_RELATIVE_PIVOT: f64 = 1e-12;
    for col in 0..10 {
        let (mut best, mut best_abs) = (col, 0.0);
        for row in col..10 {
            if m[(row, col)].abs() > best_abs {
                best = row;
                best_abs = m[(row, col)].abs();
            }
        }
        if best_abs < MIN_RELATIVE_PIVOT * scale {
            return;
        }
        m.swap_rows(col, best);
        let pivot = m[(col, col)];
        for j in 0..20 {
            m[(col, j)] /= pivot;
        }
        for row in 0..10 {
            if row != col {
                let f = m[(row, col)];
                if f != 0.0 {
                    for j in 0..20 {
                        m[(row, j)] -= f * m[(col, j)];
                    }
                }
            }
        }
    }
    // Row k now reads monomial_k + sum_j m[k][10 + j] basis_j = 0.
    // Multiplication by x on basis [x^2 xy xz y^2 yz z^2 x y z 1]:
    // x^3 x^2y x^2z xy^2 xyz xz^2 come from rows 0..5; x*x, x*y, x*z, x*1 are basis 0, 1, 2, 6.
    let mut action = SMatrix::<f64, 10, 10>::zeros();
    for row in 0..6 {
        for j in 0..10 {
            action[(row, j)] = -m[(row, 10 + j)];
        }
    }
    action[(6, 0)] = 1.0;
    action[(7, 1)] = 1.0;
    action[(8, 2)] = 1.0;
    action[(9, 6)] = 1.0;
    let Some(schur) = Schur::try_new(action, f64::EPSILON, 1000) else {
        return;
    };
    let eigenvalues = schur.complex_eigenvalues();
    /// An eigenvalue whose imaginary part is below this (relative) is taken as
    /// real; spurious ones only cost RANSAC a model to score.
    const MAX_RELATIVE_IMAG: f64 = 1e-6;
    for (i, lambda) in eigenvalues.iter().enumerate() {
        if lambda.im.abs() > MAX_RELATIVE_IMAG * (1.0 + lambda.re.abs()) {
            continue;
        }
        // Skip the second of a (numerically) repeated real pair.
        if eigenvalues.iter().take(i).any(|o| {
            (o.re - lambda.re).abs() < 1e-12 * (1.0 + lambda.re.abs())
                && o.im.abs() <= MAX_RELATIVE_IMAG * (1.0 + o.re.abs())
        }) {
            continue;
        }
        let shifted = action - SMatrix::<f64, 10, 10>::identity() * lambda.re;
        let Some((x, y, z)) = eigenvector_xyz(&shifted) else {
            continue;
        };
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

/// (x, y, z) of the eigenvector of the action matrix for one eigenvalue,
/// from `shifted` = action - lambda I: the basis ends in [.. x y z 1], so with
/// the last entry fixed to 1 the first nine rows are a 9x9 linear system (LU,
/// far cheaper than the SVD of the 10x10 it falls back to when singular).
fn eigenvector_xyz(shifted: &SMatrix<f64, 10, 10>) -> Option<(f64, f64, f64)> {
    let system: SMatrix<f64, 9, 9> = shifted.fixed_view::<9, 9>(0, 0).into_owned();
    let rhs: SVector<f64, 9> = -shifted.fixed_view::<9, 1>(0, 9).into_owned();
    if let Some(v) = system.lu().solve(&rhs).filter(|v| v.iter().all(|e| e.is_finite())) {
        return Some((v[6], v[7], v[8]));
    }
    let svd = SVD::try_new(*shifted, false, true, f64::EPSILON, 500)?;
    let v: SVector<f64, 10> = svd.v_t?.row(9).transpose();
    if v[9].abs() < 1e-12 * v.amax() {
        return None;
    }
    Some((v[6] / v[9], v[7] / v[9], v[8] / v[9]))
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
