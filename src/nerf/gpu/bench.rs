//! A CLI-independent benchmark of the GPU trainer, for `cargo xtask bench
//! nerf --gpu` to call (the lead wires it): trains `steps` steps and reports
//! throughput and the per-stage times of a profiled last step.

use super::trainer::GpuTrainer;
use crate::error::Result;
use crate::gpu::GpuContext;
use crate::nerf::scene::SceneBox;
use crate::nerf::trainer::{TrainOptions, TrainView};

#[derive(Debug, Clone, PartialEq)]
pub struct BenchReport {
    pub adapter: String,
    pub steps: usize,
    /// Wall time of the steps after the first (which includes pipeline warm-up).
    pub seconds: f64,
    pub rays: usize,
    /// Samples the sampler placed (what the field was evaluated on).
    pub samples: usize,
    pub rays_per_second: f64,
    pub samples_per_second: f64,
    pub last_loss: f64,
    /// Seconds per stage of the last step, each stage waited for on its own.
    pub stages: Vec<(String, f64)>,
}

/// Trains `steps` (at least 2) steps on the GPU and measures them.
pub async fn bench(
    gpu: &GpuContext,
    options: &TrainOptions,
    scene: SceneBox,
    views: Vec<TrainView>,
    steps: usize,
) -> Result<BenchReport> {
    let steps = steps.max(2);
    let mut trainer = GpuTrainer::new(gpu, options, scene, views).await?;
    trainer.step().await?;
    let (mut rays, mut samples) = (0, 0);
    let start = now();
    for _ in 1..steps - 1 {
        let report = trainer.step().await?;
        rays += report.rays;
        samples += report.samples;
    }
    let mut seconds = now() - start;
    trainer.set_profiling(true);
    let profiled_start = now();
    let report = trainer.step().await?;
    seconds += now() - profiled_start;
    rays += report.rays;
    samples += report.samples;
    let last_loss = report.loss;
    let stages = trainer.last_profile().unwrap_or(&[]).iter().map(|(name, s)| (name.to_string(), *s)).collect();
    Ok(BenchReport {
        adapter: gpu.report.to_string(),
        steps,
        seconds,
        rays,
        samples,
        rays_per_second: rays as f64 / seconds.max(1e-9),
        samples_per_second: samples as f64 / seconds.max(1e-9),
        last_loss,
        stages,
    })
}

fn now() -> f64 {
    #[cfg(not(target_arch = "wasm32"))]
    {
        use std::sync::OnceLock;
        static START: OnceLock<std::time::Instant> = OnceLock::new();
        START.get_or_init(std::time::Instant::now).elapsed().as_secs_f64()
    }
    #[cfg(target_arch = "wasm32")]
    {
        0.0
    }
}
