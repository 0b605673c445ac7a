//! Spherical-harmonics encoding of the viewing direction, degree 4 in
//! instant-ngp's counting (bands 0..=3, 16 coefficients): the colour network
//! sees the direction through these smooth basis functions, which lets a
//! small MLP model view-dependent shading. Real SH with the usual
//! normalisation constants; the direction must be unit length. The
//! backward pass (for pose refinement) differentiates the polynomials.

/// Coefficients of the degree-4 encoding (bands l = 0..=3).
pub const SH_DEGREE4_DIM: usize = 16;

/// Real spherical harmonics of `dir` (unit length) for bands 0..=3.
pub fn sh_degree4(dir: [f32; 3]) -> [f32; SH_DEGREE4_DIM] {
    let [x, y, z] = dir;
    let (xx, yy, zz) = (x * x, y * y, z * z);
    let (xy, yz, xz) = (x * y, y * z, x * z);
    [
        0.282_094_8,
        -0.488_602_5 * y,
        0.488_602_5 * z,
        -0.488_602_5 * x,
        1.092_548_4 * xy,
        -1.092_548_4 * yz,
        0.315_391_57 * (3.0 * zz - 1.0),
        -1.092_548_4 * xz,
        0.546_274_2 * (xx - yy),
        -0.590_043_6 * y * (3.0 * xx - yy),
        2.890_611_4 * xy * z,
        -0.457_045_8 * y * (5.0 * zz - 1.0),
        0.373_176_3 * z * (5.0 * zz - 3.0),
        -0.457_045_8 * x * (5.0 * zz - 1.0),
        1.445_305_7 * z * (xx - yy),
        -0.590_043_6 * x * (xx - 3.0 * yy),
    ]
}

/// d loss / d direction, given d loss / d [`sh_degree4`] at `dir`: the
/// polynomials' derivatives (a direction moved along the sphere, as a
/// rotation moves it, needs no renormalisation term to first order).
pub fn sh_degree4_backward(dir: [f32; 3], d_sh: &[f32; SH_DEGREE4_DIM]) -> [f32; 3] {
    let [x, y, z] = dir;
    let (xx, yy, zz) = (x * x, y * y, z * z);
    let (c1, c2, c3, c4, c5) = (0.488_602_5f32, 1.092_548_4f32, 0.315_391_57f32, 0.546_274_2f32, 0.590_043_6f32);
    let (c6, c7, c8, c9) = (2.890_611_4f32, 0.457_045_8f32, 0.373_176_3f32, 1.445_305_7f32);
    // Rows: d Y_i / d (x, y, z).
    let jacobian: [[f32; 3]; SH_DEGREE4_DIM] = [
        [0.0, 0.0, 0.0],
        [0.0, -c1, 0.0],
        [0.0, 0.0, c1],
        [-c1, 0.0, 0.0],
        [c2 * y, c2 * x, 0.0],
        [0.0, -c2 * z, -c2 * y],
        [0.0, 0.0, 6.0 * c3 * z],
        [-c2 * z, 0.0, -c2 * x],
        [2.0 * c4 * x, -2.0 * c4 * y, 0.0],
        [-6.0 * c5 * x * y, -3.0 * c5 * (xx - yy), 0.0],
        [c6 * y * z, c6 * x * z, c6 * x * y],
        [0.0, -c7 * (5.0 * zz - 1.0), -10.0 * c7 * y * z],
        [0.0, 0.0, c8 * (15.0 * zz - 3.0)],
        [-c7 * (5.0 * zz - 1.0), 0.0, -10.0 * c7 * x * z],
        [2.0 * c9 * x * z, -2.0 * c9 * y * z, c9 * (xx - yy)],
        [-3.0 * c5 * (xx - yy), 6.0 * c5 * x * y, 0.0],
    ];
    let mut out = [0f32; 3];
    for (row, d) in jacobian.iter().zip(d_sh) {
        for axis in 0..3 {
            out[axis] += row[axis] * d;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::rng::Rng;

    /// Monte-Carlo orthonormality over this many uniform directions has
    /// standard error ~ 1 / sqrt(n) times the basis' spread (~2), so ~0.01.
    const MC_SAMPLES: usize = 40_000;
    /// Five standard errors of that estimate; a wrong constant or a swapped
    /// band breaks orthonormality by 0.1 or more.
    const ORTHONORMAL_TOL: f64 = 0.06;

    /// Each coefficient is a cubic at most: a central difference of 1e-2 is
    /// off by h^2 / 6 times its third derivative (< 12), summed over 16
    /// coefficients, ~1e-3 at worst, and f32 rounding adds ~1e-4; a wrong
    /// factor or sign is off by far more at most directions.
    #[test]
    fn the_direction_gradient_matches_finite_differences() {
        let mut rng = Rng::new(5);
        let eval = |d: [f64; 3], w: &[f32; SH_DEGREE4_DIM]| -> f64 {
            let sh = sh_degree4(d.map(|v| v as f32));
            sh.iter().zip(w).map(|(s, w)| *s as f64 * *w as f64).sum()
        };
        for _ in 0..20 {
            let dir = [0; 3].map(|_| rng.uniform(-1.0, 1.0));
            let w: [f32; SH_DEGREE4_DIM] = [0; SH_DEGREE4_DIM].map(|_| rng.uniform(-1.0, 1.0) as f32);
            let analytic = sh_degree4_backward(dir.map(|v| v as f32), &w);
            for a in 0..3 {
                let (mut plus, mut minus) = (dir, dir);
                plus[a] += 1e-2;
                minus[a] -= 1e-2;
                let numeric = (eval(plus, &w) - eval(minus, &w)) / 2e-2;
                assert!(
                    (analytic[a] as f64 - numeric).abs() < 3e-3,
                    "axis {a} at {dir:?}: {} vs {numeric}",
                    analytic[a]
                );
            }
        }
    }

    #[test]
    fn the_basis_is_orthonormal_on_the_sphere() {
        let mut rng = Rng::new(3);
        let mut gram = [[0.0f64; SH_DEGREE4_DIM]; SH_DEGREE4_DIM];
        for _ in 0..MC_SAMPLES {
            let z = rng.uniform(-1.0, 1.0);
            let phi = rng.uniform(0.0, std::f64::consts::TAU);
            let r = (1.0 - z * z).sqrt();
            let sh = sh_degree4([(r * phi.cos()) as f32, (r * phi.sin()) as f32, z as f32]);
            for i in 0..SH_DEGREE4_DIM {
                for j in 0..SH_DEGREE4_DIM {
                    gram[i][j] += sh[i] as f64 * sh[j] as f64;
                }
            }
        }
        let area = 4.0 * std::f64::consts::PI / MC_SAMPLES as f64;
        for i in 0..SH_DEGREE4_DIM {
            for j in 0..SH_DEGREE4_DIM {
                let expected = if i == j { 1.0 } else { 0.0 };
                assert!((gram[i][j] * area - expected).abs() < ORTHONORMAL_TOL, "<Y{i}, Y{j}> = {}", gram[i][j] * area);
            }
        }
    }
}
