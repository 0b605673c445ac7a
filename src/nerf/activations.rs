//! The two output activations of the field, with their derivatives, kept in
//! one place so the trainer, the renderer and the gradient checks agree:
//! truncated exp for density (instant-ngp's: `exp` forward, and a backward
//! whose exponent is clamped so one large pre-activation cannot blow up the
//! step) and the logistic sigmoid for colour.

/// The exponent is clamped to this in the backward pass of [`trunc_exp`]
/// and in the forward pass as well, so that densities stay finite in f32
/// (exp(15) ~ 3.3e6; instant-ngp clamps the backward at 15).
pub const TRUNC_EXP_LIMIT: f32 = 15.0;

/// Density from its pre-activation.
#[inline]
pub fn trunc_exp(x: f32) -> f32 {
    x.clamp(-TRUNC_EXP_LIMIT, TRUNC_EXP_LIMIT).exp()
}

/// d trunc_exp / dx as the trainer uses it: `exp(clamp(x))`, never zero, so a
/// density stuck at the clamp still learns.
#[inline]
pub fn trunc_exp_backward(x: f32) -> f32 {
    x.clamp(-TRUNC_EXP_LIMIT, TRUNC_EXP_LIMIT).exp()
}

#[inline]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// d sigmoid / dx written with the forward value `y = sigmoid(x)`.
#[inline]
pub fn sigmoid_backward_from_output(y: f32) -> f32 {
    y * (1.0 - y)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Central difference step: the activations are smooth with derivatives
    /// of order 1..exp(3) on the points checked, so truncation error is
    /// ~h^2 = 1e-6 relative and f32 roundoff ~1e-7 / h = 1e-4 relative.
    const FD_STEP: f32 = 1e-2;
    /// Relative agreement of analytic and central-difference derivatives
    /// (observed ~3e-4 at that step; a wrong formula is off by O(1)).
    const FD_REL_TOL: f32 = 2e-3;

    fn central(f: impl Fn(f64) -> f64, x: f32) -> f32 {
        let h = FD_STEP as f64;
        ((f(x as f64 + h) - f(x as f64 - h)) / (2.0 * h)) as f32
    }

    #[test]
    fn trunc_exp_derivative_matches_finite_differences_inside_the_clamp() {
        for x in [-3.0f32, -0.5, 0.0, 0.7, 3.0] {
            let numeric = central(|x| (x as f32).clamp(-TRUNC_EXP_LIMIT, TRUNC_EXP_LIMIT).exp() as f64, x);
            let analytic = trunc_exp_backward(x);
            assert!((analytic - numeric).abs() <= FD_REL_TOL * analytic.abs(), "x {x}: {analytic} vs {numeric}");
            assert!((trunc_exp(x) - x.exp()).abs() <= 1e-6 * x.exp());
        }
        // Outside the clamp the forward is flat but the backward still pushes.
        assert_eq!(trunc_exp(40.0), TRUNC_EXP_LIMIT.exp());
        assert!(trunc_exp_backward(40.0) > 0.0);
    }

    #[test]
    fn sigmoid_derivative_matches_finite_differences() {
        for x in [-4.0f32, -1.0, 0.0, 0.3, 2.5] {
            let numeric = central(|x| 1.0 / (1.0 + (-x).exp()), x);
            let analytic = sigmoid_backward_from_output(sigmoid(x));
            assert!((analytic - numeric).abs() <= FD_REL_TOL * analytic.abs(), "x {x}: {analytic} vs {numeric}");
        }
        assert!((sigmoid(0.0) - 0.5).abs() < 1e-7);
    }
}
