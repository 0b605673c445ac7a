//! Spherical-harmonics encoding of the viewing direction, degree 4 in
//! instant-ngp's counting (bands 0..=3, 16 coefficients): the colour network
//! sees the direction through these smooth basis functions, which lets a
//! small MLP model view-dependent shading. Real SH with the usual
//! normalisation constants; the direction must be unit length.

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
