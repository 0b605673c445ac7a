//! Real roots of a univariate polynomial of small degree, by Sturm sequences
//! and safeguarded Newton steps: the root finder of the 5-point solver's degree-10
//! polynomial (as Nister's solver and PoseLib's use), far cheaper than the
//! eigenvalues of a companion or action matrix.
//!
//! Coefficients are in ascending order (`c[i]` multiplies `x^i`).

/// The highest degree handled (the 5-point solver's).
pub const MAX_DEGREE: usize = 10;

/// A polynomial of degree at most [`MAX_DEGREE`], ascending coefficients.
#[derive(Clone, Copy, Debug)]
struct Poly {
    c: [f64; MAX_DEGREE + 1],
    degree: usize,
}

impl Poly {
    /// Leading coefficients below `1e-14` of the largest are dropped.
    fn new(coefficients: &[f64]) -> Option<Self> {
        if coefficients.is_empty() || coefficients.len() > MAX_DEGREE + 1 {
            return None;
        }
        let mut c = [0.0; MAX_DEGREE + 1];
        c[..coefficients.len()].copy_from_slice(coefficients);
        let scale = coefficients.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        if !(scale > 0.0 && scale.is_finite()) {
            return None;
        }
        let mut degree = coefficients.len() - 1;
        while degree > 0 && c[degree].abs() <= 1e-14 * scale {
            degree -= 1;
        }
        Some(Self { c, degree })
    }

    fn eval(&self, x: f64) -> f64 {
        self.c[..=self.degree].iter().rev().fold(0.0, |acc, &v| acc * x + v)
    }

    fn derivative(&self) -> Self {
        let mut c = [0.0; MAX_DEGREE + 1];
        for i in 1..=self.degree {
            c[i - 1] = i as f64 * self.c[i];
        }
        Self { c, degree: self.degree.saturating_sub(1) }
    }

    /// `-(self mod divisor)`, or `None` once the remainder vanishes (relative
    /// to `self`), which ends a Sturm sequence.
    fn negated_remainder(&self, divisor: &Self) -> Option<Self> {
        let mut r = self.c;
        let scale = self.c[..=self.degree].iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let lead = divisor.c[divisor.degree];
        let mut top = self.degree;
        while top >= divisor.degree {
            let q = r[top] / lead;
            for k in 0..=divisor.degree {
                r[top - divisor.degree + k] -= q * divisor.c[k];
            }
            r[top] = 0.0;
            if top == 0 {
                break;
            }
            top -= 1;
        }
        let len = divisor.degree; // the remainder has degree < divisor's
        let mut degree = len.checked_sub(1)?;
        while degree > 0 && r[degree].abs() <= 1e-14 * scale {
            degree -= 1;
        }
        if r[degree].abs() <= 1e-14 * scale {
            return None;
        }
        let mut c = [0.0; MAX_DEGREE + 1];
        for k in 0..=degree {
            c[k] = -r[k];
        }
        Some(Self { c, degree })
    }
}

/// A Sturm sequence: the polynomial, its derivative and the negated
/// remainders, at most `MAX_DEGREE + 1` of them.
struct Sturm {
    chain: [Poly; MAX_DEGREE + 1],
    len: usize,
}

impl Sturm {
    fn new(p: Poly) -> Self {
        let mut chain = [p; MAX_DEGREE + 1];
        let mut len = 1;
        if p.degree > 0 {
            chain[1] = p.derivative();
            len = 2;
            while len < chain.len() && chain[len - 1].degree > 0 {
                match chain[len - 2].negated_remainder(&chain[len - 1]) {
                    Some(next) => {
                        chain[len] = next;
                        len += 1;
                    }
                    None => break,
                }
            }
        }
        Self { chain, len }
    }

    /// Sign changes along the sequence at `x` (zeros skipped).
    fn sign_changes(&self, x: f64) -> u32 {
        let mut changes = 0;
        let mut last = 0.0f64;
        for p in &self.chain[..self.len] {
            let v = p.eval(x);
            if v != 0.0 {
                if last != 0.0 && (v > 0.0) != (last > 0.0) {
                    changes += 1;
                }
                last = v;
            }
        }
        changes
    }
}

/// Up to [`MAX_DEGREE`] roots, held inline: RANSAC calls the 5-point
/// solver thousands of times a pair and its loop must not allocate.
#[derive(Clone, Copy, Debug, Default)]
pub struct Roots {
    values: [f64; MAX_DEGREE],
    len: usize,
}

impl Roots {
    pub fn as_slice(&self) -> &[f64] {
        &self.values[..self.len]
    }

    /// A leaf of the Sturm search; there are never more than the degree.
    fn push(&mut self, root: f64) {
        if let Some(slot) = self.values.get_mut(self.len) {
            *slot = root;
            self.len += 1;
        }
    }
}

/// The distinct real roots of the polynomial with ascending `coefficients`,
/// in increasing order, each to about 1e-15 relative. A zero or non-finite
/// polynomial, or one of degree above [`MAX_DEGREE`], has none here.
pub fn real_roots(coefficients: &[f64]) -> Roots {
    let mut out = Roots::default();
    let Some(p) = Poly::new(coefficients) else {
        return out;
    };
    if p.degree == 0 {
        return out;
    }
    let lead = p.c[p.degree];
    // Fujiwara's bound, far tighter than Cauchy's: every root lies in
    // (-bound, bound); a hair wider so a root on it counts.
    let n = p.degree;
    let bound = 2.0001
        * (1..=n).fold(0.0f64, |m, i| {
            let ratio = (p.c[n - i] / lead).abs();
            m.max(if i == n { (ratio / 2.0).powf(1.0 / i as f64) } else { ratio.powf(1.0 / i as f64) })
        })
        + f64::MIN_POSITIVE;
    if !bound.is_finite() {
        return out;
    }
    let sturm = Sturm::new(p);
    // Intervals (lo, hi] with their sign-change counts, split until each holds one root.
    let mut stack = [(0.0, 0.0, 0u32, 0u32); 64];
    let mut depth = 1;
    stack[0] = (-bound, bound, sturm.sign_changes(-bound), sturm.sign_changes(bound));
    // Splits allowed in all: ample for ten roots, and an end to pathological cases.
    let mut splits = 0;
    while depth > 0 {
        depth -= 1;
        let (lo, hi, v_lo, v_hi) = stack[depth];
        let count = v_lo.saturating_sub(v_hi);
        if count == 0 {
            continue;
        }
        if count == 1 {
            if let Some(root) = bisect(&p, lo, hi) {
                out.push(root);
                continue;
            }
            // No sign change: a root of even multiplicity, narrowed by the counts.
        }
        let mid = 0.5 * (lo + hi);
        let narrow = hi - lo <= 1e-14 * (1.0 + mid.abs());
        if narrow || splits > 600 || depth + 2 > stack.len() {
            out.push(mid);
            continue;
        }
        splits += 1;
        let v_mid = sturm.sign_changes(mid);
        // The upper half first on the stack, so the lower is taken first.
        stack[depth] = (mid, hi, v_mid, v_hi);
        stack[depth + 1] = (lo, mid, v_lo, v_mid);
        depth += 2;
    }
    out.values[..out.len].sort_by(f64::total_cmp);
    out
}

/// The root of `p` in `(lo, hi]` where `p` changes sign there: Newton steps
/// kept inside the shrinking bracket, bisection where a step would leave it,
/// to the last bits. `None` without a sign change (a root of even multiplicity).
fn bisect(p: &Poly, mut lo: f64, mut hi: f64) -> Option<f64> {
    let (f_lo, f_hi) = (p.eval(lo), p.eval(hi));
    if f_hi == 0.0 {
        return Some(hi);
    }
    if (f_lo > 0.0) == (f_hi > 0.0) {
        return None;
    }
    let lo_positive = f_lo > 0.0;
    let d = p.derivative();
    let mut x = 0.5 * (lo + hi);
    for _ in 0..128 {
        let f = p.eval(x);
        if f == 0.0 {
            return Some(x);
        }
        if (f > 0.0) == lo_positive {
            lo = x;
        } else {
            hi = x;
        }
        let newton = x - f / d.eval(x);
        let next = if newton > lo && newton < hi { newton } else { 0.5 * (lo + hi) };
        if (next - x).abs() <= 4.0 * f64::EPSILON * x.abs().max(f64::MIN_POSITIVE) || next <= lo || next >= hi {
            return Some(next.clamp(lo, hi));
        }
        x = next;
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Ascending coefficients of `lead * prod (x - r)`.
    fn from_roots(roots: &[f64], lead: f64) -> Vec<f64> {
        let mut c = vec![lead];
        for &r in roots {
            let mut next = vec![0.0; c.len() + 1];
            for (i, &v) in c.iter().enumerate() {
                next[i + 1] += v;
                next[i] -= r * v;
            }
            c = next;
        }
        c
    }

    fn roots_of(c: &[f64]) -> Vec<f64> {
        real_roots(c).as_slice().to_vec()
    }

    #[test]
    fn finds_every_real_root_of_degree_ten() {
        let truth = [-7.5, -2.0, -0.3, 0.001, 0.25, 1.0, 1.5, 3.0, 40.0, 1e3];
        let found = roots_of(&from_roots(&truth, 0.37));
        assert_eq!(found.len(), truth.len(), "{found:?}");
        for (f, t) in found.iter().zip(truth) {
            assert!((f - t).abs() < 1e-9 * (1.0 + t.abs()), "{f} against {t}");
        }
    }

    #[test]
    fn complex_pairs_have_no_real_root() {
        // (x^2 + 1)(x^2 + 4)(x - 2): one real root.
        let mut c = from_roots(&[2.0], 1.0);
        for s in [1.0, 4.0] {
            let mut next = vec![0.0; c.len() + 2];
            for (i, &v) in c.iter().enumerate() {
                next[i] += s * v;
                next[i + 2] += v;
            }
            c = next;
        }
        let found = roots_of(&c);
        assert_eq!(found.len(), 1);
        assert!((found[0] - 2.0).abs() < 1e-12);
        assert!(roots_of(&[1.0, 0.0, 1.0]).is_empty());
    }

    #[test]
    fn close_roots_are_told_apart_and_a_dropped_degree_is_handled() {
        let found = roots_of(&from_roots(&[1.0, 1.0 + 1e-6, -3.0], 2.0));
        assert_eq!(found.len(), 3, "{found:?}");
        assert!((found[1] - 1.0).abs() < 1e-9 && (found[2] - 1.0 - 1e-6).abs() < 1e-9);
        // A vanishing leading coefficient: 2x - 1 written at degree 3.
        assert_eq!(roots_of(&[-1.0, 2.0, 0.0, 1e-300]), vec![0.5]);
        // A double root is found once (no sign change, but Sturm counts it).
        let double = roots_of(&from_roots(&[0.5, 0.5, 2.0], 1.0));
        assert!(double.iter().any(|r| (r - 0.5).abs() < 1e-6) && double.iter().any(|r| (r - 2.0).abs() < 1e-12));
    }

    #[test]
    fn bad_coefficients_give_nothing() {
        assert!(roots_of(&[]).is_empty());
        assert!(roots_of(&[0.0; 5]).is_empty());
        assert!(roots_of(&[1.0, f64::NAN]).is_empty());
        assert!(roots_of(&[3.0]).is_empty());
        assert!(roots_of(&[1.0; 12]).is_empty());
    }
}
