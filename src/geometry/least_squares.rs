//! The one Levenberg-Marquardt: the damping policy every refinement shares
//! ([`Damping`]: start, x0.1 on an accepted step, x10 on a rejected one,
//! within bounds), and the dense loop over a few parameters that point
//! triangulation, relative pose and PnP run on it. Bundle adjustment keeps
//! its own sparse (Schur complement) solve and uses the same [`Damping`]
//! by its gain-ratio rule (Nielsen's, as Ceres' LM), which knows the
//! model's predicted decrease.

use nalgebra::{SMatrix, SVector};

/// Levenberg-Marquardt's damping factor lambda and how it moves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Damping {
    pub lambda: f64,
    /// Lambda never falls below this after an accepted step.
    pub min: f64,
    /// Past this, no damping gives a decrease: a (local) minimum to rounding.
    pub max: f64,
    /// The next [`Damping::reject_growing`]'s multiplier.
    growth: f64,
}

impl Damping {
    /// Multiplier on lambda for a rejected step (its inverse for an accepted one).
    pub const FACTOR: f64 = 10.0;

    pub fn new(initial: f64, min: f64, max: f64) -> Self {
        Self { lambda: initial, min, max, growth: 2.0 }
    }

    /// Nielsen's rule for a step that lowered the cost by `gain` times what
    /// the quadratic model predicted: lambda *= max(1/3, 1 - (2 gain - 1)^3),
    /// so a step the model foresaw well damps less, a poor one more, with
    /// no rejected try to find out. A gain that is not positive and finite
    /// (a model predicting no decrease) falls back to [`Damping::accept`].
    pub fn accept_by_gain(&mut self, gain: f64) {
        self.growth = 2.0;
        if !(gain > 0.0 && gain.is_finite()) {
            self.accept();
            return;
        }
        let factor = (1.0 - (2.0 * gain - 1.0).powi(3)).max(1.0 / 3.0);
        self.lambda = (self.lambda * factor).max(self.min);
    }

    /// Nielsen's rejection: lambda times 2, then 4, 8, ... until a step is
    /// accepted.
    pub fn reject_growing(&mut self) {
        self.lambda *= self.growth;
        self.growth *= 2.0;
    }

    /// A step was accepted: trust the quadratic model more.
    pub fn accept(&mut self) {
        self.lambda = (self.lambda / Self::FACTOR).max(self.min);
    }

    /// A step failed (no decrease, or a singular system): damp harder.
    pub fn reject(&mut self) {
        self.lambda *= Self::FACTOR;
    }

    /// Lambda has grown past its bound: give up on this iteration.
    pub fn exhausted(&self) -> bool {
        self.lambda >= self.max
    }
}

/// When [`levenberg_marquardt`] stops early after an accepted step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tolerances {
    /// The cost fell by at most this fraction of itself.
    pub relative_cost: f64,
    /// The step's norm is at most `step * (step_scale_by_x ? 1 + |x| : 1)`.
    pub step: f64,
    pub step_scale_by_x: bool,
}

/// Tries with growing damping per iteration before giving up.
const TRIES_PER_ITERATION: usize = 10;

/// Levenberg-Marquardt over `P` parameters: `normal_equations(x)` gives
/// J^T J and J^T r at `x`, `cost(x)` the sum of squared residuals. Each
/// iteration solves (J^T J + lambda (1 + diag J^T J)) step = -J^T r by
/// Cholesky, with up to ten tries of growing damping, and takes the first
/// step that lowers the cost. Stops after `max_iterations`, when no try
/// lowers the cost, or at `tolerances`. Returns the final parameters and
/// cost; a start whose cost is not finite comes back unchanged.
pub fn levenberg_marquardt<const P: usize>(
    initial: SVector<f64, P>,
    max_iterations: usize,
    tolerances: Tolerances,
    cost: impl Fn(&SVector<f64, P>) -> f64,
    normal_equations: impl Fn(&SVector<f64, P>) -> (SMatrix<f64, P, P>, SVector<f64, P>),
) -> (SVector<f64, P>, f64) {
    let mut x = initial;
    let mut current = cost(&x);
    if !current.is_finite() {
        return (x, current);
    }
    let mut damping = Damping::new(1e-3, 1e-12, f64::INFINITY);
    for _ in 0..max_iterations {
        let (jtj, jtr) = normal_equations(&x);
        let mut stepped = false;
        for _ in 0..TRIES_PER_ITERATION {
            let mut damped = jtj;
            for p in 0..P {
                damped[(p, p)] += damping.lambda * (1.0 + jtj[(p, p)]);
            }
            let Some(step) = damped.cholesky().map(|c| c.solve(&(-jtr))) else {
                damping.reject();
                continue;
            };
            let candidate = x + step;
            let c = cost(&candidate);
            if c < current {
                let step_bound = tolerances.step * if tolerances.step_scale_by_x { 1.0 + x.norm() } else { 1.0 };
                let converged = current - c <= tolerances.relative_cost * current || step.norm() <= step_bound;
                x = candidate;
                current = c;
                damping.accept();
                stepped = true;
                if converged {
                    return (x, current);
                }
                break;
            }
            damping.reject();
        }
        if !stepped {
            break;
        }
    }
    (x, current)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix2, Vector2};

    /// Rosenbrock's valley as residuals (1 - x, 10 (y - x^2)): minimum 0 at (1, 1).
    #[test]
    fn finds_the_rosenbrock_minimum_from_a_far_start() {
        let residual = |v: &Vector2<f64>| Vector2::new(1.0 - v.x, 10.0 * (v.y - v.x * v.x));
        let cost = |v: &Vector2<f64>| residual(v).norm_squared();
        let normal = |v: &Vector2<f64>| {
            let j = Matrix2::new(-1.0, 0.0, -20.0 * v.x, 10.0);
            (j.transpose() * j, j.transpose() * residual(v))
        };
        let tol = Tolerances { relative_cost: 1e-15, step: 1e-15, step_scale_by_x: false };
        let (x, c) = levenberg_marquardt(Vector2::new(-1.2, 1.0), 200, tol, cost, normal);
        assert!((x - Vector2::new(1.0, 1.0)).norm() < 1e-6 && c < 1e-12, "{x} {c}");
        // A start with an infinite cost comes back as it was.
        let (y, c) = levenberg_marquardt(Vector2::new(0.5, 0.5), 10, tol, |_| f64::INFINITY, normal);
        assert_eq!(y, Vector2::new(0.5, 0.5));
        assert!(c.is_infinite());
    }

    #[test]
    fn damping_moves_by_ten_within_its_bounds() {
        let mut d = Damping::new(1e-4, 1e-12, 1e16);
        d.accept();
        assert_eq!(d.lambda, 1e-5);
        for _ in 0..20 {
            d.reject();
        }
        // 1e-5 x 10^20 = 1e15: still below the bound of 1e16.
        assert!(!d.exhausted() && (d.lambda / 1e15 - 1.0).abs() < 1e-9, "{}", d.lambda);
        d.reject();
        d.reject();
        assert!(d.exhausted());
        let mut low = Damping::new(1e-12, 1e-12, 1e16);
        low.accept();
        assert_eq!(low.lambda, 1e-12);
    }

    #[test]
    fn damping_by_gain_follows_nielsen() {
        let mut d = Damping::new(1.0, 1e-12, 1e16);
        // A step the model foresaw exactly: a third; half of it: unchanged;
        // a poor one (gain 0.1): 1 - (-0.8)^3 = 1.512.
        d.accept_by_gain(1.0);
        assert!((d.lambda - 1.0 / 3.0).abs() < 1e-15, "{}", d.lambda);
        d.accept_by_gain(0.5);
        assert!((d.lambda - 1.0 / 3.0).abs() < 1e-15, "{}", d.lambda);
        d.accept_by_gain(0.1);
        assert!((d.lambda - 1.512 / 3.0).abs() < 1e-12, "{}", d.lambda);
        // Rejections grow it x2, x4, x8; an accepted step resets that.
        let start = d.lambda;
        d.reject_growing();
        d.reject_growing();
        d.reject_growing();
        assert!((d.lambda / start - 64.0).abs() < 1e-12, "{}", d.lambda / start);
        d.accept_by_gain(0.5);
        d.reject_growing();
        assert!((d.lambda / start - 128.0).abs() < 1e-12, "{}", d.lambda / start);
        // No predicted decrease: the fixed-factor rule.
        d.accept_by_gain(f64::NAN);
        assert!((d.lambda / start - 12.8).abs() < 1e-12, "{}", d.lambda / start);
    }
}
