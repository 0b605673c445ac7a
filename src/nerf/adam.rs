//! Adam (Kingma and Ba), the optimiser every trained value here steps with:
//! the field's parameters and the per-photo corrections, each tensor with
//! its own first and second moments.

/// Adam's betas and epsilon (the trainer's options hold them).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamSettings {
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
}

/// Adam's count `t` (from 1) for the step with 0-based index `step`,
/// saturating where `powi` takes no more.
pub fn count(step: usize) -> i32 {
    step.saturating_add(1).min(i32::MAX as usize) as i32
}

/// Adam's moments for one parameter tensor.
#[derive(Debug, Clone)]
pub struct Adam {
    m: Vec<f32>,
    v: Vec<f32>,
}

impl Adam {
    pub fn new(n: usize) -> Self {
        Self { m: vec![0.0; n], v: vec![0.0; n] }
    }

    /// One step of size `lr` on `params` along `grads`, the `t`-th (from 1)
    /// of these moments, bias-corrected.
    pub fn step(&mut self, params: &mut [f32], grads: &[f32], lr: f32, t: i32, settings: AdamSettings) {
        let lr_t = bias_corrected(lr, t, settings);
        update(params, grads, &mut self.m, &mut self.v, lr_t, settings);
    }

    /// [`Adam::step`] spread over the pool in runs of parameters (each
    /// parameter's update is its own, so the result is the same bits).
    pub fn step_parallel(&mut self, params: &mut [f32], grads: &[f32], lr: f32, t: i32, settings: AdamSettings) {
        let lr_t = bias_corrected(lr, t, settings);
        let mut runs: Vec<_> = params
            .chunks_mut(PARAMS_PER_TASK)
            .zip(grads.chunks(PARAMS_PER_TASK))
            .zip(self.m.chunks_mut(PARAMS_PER_TASK).zip(self.v.chunks_mut(PARAMS_PER_TASK)))
            .collect();
        crate::parallel::for_each_chunk_mut(&mut runs, 1, |_, run| {
            for ((p, g), (m, v)) in run.iter_mut() {
                update(p, g, m, v, lr_t, settings);
            }
        });
    }
}

/// Parameters each task of [`Adam::step_parallel`] updates.
const PARAMS_PER_TASK: usize = 1 << 16;

/// The step size of the `t`-th step, with both moments' bias corrections.
fn bias_corrected(lr: f32, t: i32, settings: AdamSettings) -> f32 {
    let (b1, b2) = (settings.beta1, settings.beta2);
    lr * (1.0 - b2.powi(t)).sqrt() / (1.0 - b1.powi(t))
}

fn update(params: &mut [f32], grads: &[f32], m: &mut [f32], v: &mut [f32], lr_t: f32, settings: AdamSettings) {
    let (b1, b2) = (settings.beta1, settings.beta2);
    for (((p, g), m), v) in params.iter_mut().zip(grads).zip(m).zip(v) {
        *m = b1 * *m + (1.0 - b1) * g;
        *v = b2 * *v + (1.0 - b2) * g * g;
        *p -= lr_t * *m / (v.sqrt() + settings.eps);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adam_first_step_moves_each_parameter_by_the_learning_rate() {
        let settings = AdamSettings { beta1: 0.9, beta2: 0.99, eps: 1e-15 };
        let mut adam = Adam::new(3);
        let mut params = vec![1.0f32, 1.0, 1.0];
        adam.step(&mut params, &[0.5, -2.0, 1e-6], 0.01, 1, settings);
        // With bias correction the first step is lr * g / |g| whatever |g| is (eps 1e-15).
        for (p, expected) in params.iter().zip([0.99f32, 1.01, 0.99]) {
            assert!((p - expected).abs() < 1e-5, "{p} vs {expected}");
        }
    }
}
