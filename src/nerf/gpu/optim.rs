//! Adam and the occupancy-grid update on the GPU. Adam runs over the whole
//! flat parameter buffer at once (table and MLPs share beta, eps and the
//! learning rate, as on the CPU). The occupancy update keeps the CPU's
//! schedule; its cells and points are drawn on the GPU
//! ([`super::draws::record_occupancy_points`]) or, in the parity tests,
//! given; the GPU evaluates the density there, decays and maxes the values,
//! reduces the innermost cascade's mean and rebuilds the bits.

use super::field::{GpuField, MAX_LEVELS};
use super::{read, storage_buffer, storage_from, uniform_words, NerfKernels};
use crate::error::Result;
use crate::gpu::{ErrorScope, GpuContext};
use crate::nerf::field::Field;

/// Adam's bias-corrected step at step `t` (1-based), as the CPU computes it.
pub fn adam_step_size(lr: f32, beta1: f32, beta2: f32, t: i32) -> f32 {
    lr * (1.0 - beta2.powi(t)).sqrt() / (1.0 - beta1.powi(t))
}

pub fn record_adam(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    encoder: &mut wgpu::CommandEncoder,
    params: &wgpu::Buffer,
    moments: &wgpu::Buffer,
    grads: &wgpu::Buffer,
    count: u32,
    lr_t: f32,
    beta1: f32,
    beta2: f32,
    eps: f32,
) {
    let uniform = uniform_words(&[count, lr_t.to_bits(), beta1.to_bits(), beta2.to_bits(), eps.to_bits()]);
    kernels.adam.record(gpu, encoder, &uniform, &[params, moments, grads], count);
}

/// GPU twin of `Adam::step` for `steps` steps with the same gradients each
/// step: returns the parameters after them.
pub async fn adam(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    params: &[f32],
    grads: &[f32],
    lr: f32,
    betas: (f32, f32),
    eps: f32,
    steps: i32,
) -> Result<Vec<f32>> {
    let p = storage_from(gpu, "nerf params", params)?;
    let m = storage_buffer(gpu, "nerf moments", params.len() as u64 * 8)?;
    let g = storage_from(gpu, "nerf grads", grads)?;
    let scope = ErrorScope::push(&gpu.device);
    let mut encoder = gpu.device.create_command_encoder(&Default::default());
    for t in 1..=steps {
        record_adam(
            gpu,
            kernels,
            &mut encoder,
            &p,
            &m,
            &g,
            params.len() as u32,
            adam_step_size(lr, betas.0, betas.1, t),
            betas.0,
            betas.1,
            eps,
        );
    }
    gpu.queue.submit([encoder.finish()]);
    scope.check("adam").await?;
    read(gpu, &p, params.len()).await
}

/// The occupancy grid on the GPU: values (f32 per cell, cascade after
/// cascade as on the CPU), bits, mean.
pub struct GpuOccupancy {
    pub resolution: u32,
    pub cascades: u32,
    pub cells: u32,
    pub values: wgpu::Buffer,
    pub bits: wgpu::Buffer,
    pub stats: wgpu::Buffer,
}

impl GpuOccupancy {
    /// Every cell occupied, values zero (the CPU grid before its first update).
    pub fn new(gpu: &GpuContext, resolution: usize, cascades: usize) -> Result<Self> {
        let cells = resolution.pow(3) * cascades;
        let values = storage_buffer(gpu, "nerf occupancy values", cells as u64 * 4)?;
        let bits = storage_from(gpu, "nerf occupancy bits", &vec![u32::MAX; cells.div_ceil(32)])?;
        let stats = storage_buffer(gpu, "nerf occupancy mean", 16)?;
        Ok(Self { resolution: resolution as u32, cascades: cascades as u32, cells: cells as u32, values, bits, stats })
    }

    pub async fn read_bits(&self, gpu: &GpuContext) -> Result<Vec<u32>> {
        read(gpu, &self.bits, (self.cells as usize).div_ceil(32)).await
    }

    pub async fn read_values(&self, gpu: &GpuContext) -> Result<Vec<f32>> {
        read(gpu, &self.values, self.cells as usize).await
    }
}

/// Records one grid update: decay (unless `first`), density at `points`
/// (rows: xyz, cell index bits in w) maxed into their cells, then mean and bits.
pub fn record_occupancy_update(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    field: &GpuField,
    grid: &GpuOccupancy,
    encoder: &mut wgpu::CommandEncoder,
    points: &wgpu::Buffer,
    n_points: u32,
    step: f32,
    decay: Option<f32>,
    threshold: f32,
) {
    if let Some(decay) = decay {
        kernels.occupancy_decay.record(
            gpu,
            encoder,
            &uniform_words(&[grid.cells, decay.to_bits()]),
            &[&grid.values],
            grid.cells,
        );
    }
    let mut words = vec![n_points, field.levels.len() as u32, field.layout.density_offset as u32, step.to_bits()];
    for l in 0..MAX_LEVELS {
        words.extend_from_slice(field.levels.get(l).unwrap_or(&[0; 4]));
    }
    kernels.density_max.record(gpu, encoder, &uniform_words(&words), &[&field.params, points, &grid.values], n_points);
    kernels.occupancy_bits.record(
        gpu,
        encoder,
        &uniform_words(&[grid.cells, 0, threshold.to_bits(), grid.resolution]),
        &[&grid.values, &grid.stats, &grid.bits],
        64,
    );
    kernels.occupancy_bits.record(
        gpu,
        encoder,
        &uniform_words(&[grid.cells, 1, threshold.to_bits(), grid.resolution]),
        &[&grid.values, &grid.stats, &grid.bits],
        grid.cells.div_ceil(32),
    );
}

/// Rows for [`record_occupancy_update`]: each point (f32 bits) with its cell.
pub fn occupancy_points(cells: &[usize], points: &[[f32; 3]]) -> Vec<[u32; 4]> {
    cells.iter().zip(points).map(|(c, p)| [p[0].to_bits(), p[1].to_bits(), p[2].to_bits(), *c as u32]).collect()
}

/// GPU twin of a sequence of grid updates on a fixed field: each update is
/// (cells, points in them); the first starts from zero values (no decay).
/// Returns the final values and bits.
pub async fn occupancy_updates(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    field: &Field,
    resolution: usize,
    updates: &[(Vec<usize>, Vec<[f32; 3]>)],
    step: f32,
    decay: f32,
    threshold: f32,
) -> Result<(Vec<f32>, Vec<u32>)> {
    let gpu_field = GpuField::upload(gpu, field)?;
    let grid = GpuOccupancy::new(gpu, resolution, 1)?;
    let scope = ErrorScope::push(&gpu.device);
    let mut buffers = Vec::new();
    let mut encoder = gpu.device.create_command_encoder(&Default::default());
    for (i, (cells, points)) in updates.iter().enumerate() {
        let rows = storage_from(gpu, "nerf occupancy points", &occupancy_points(cells, points))?;
        record_occupancy_update(
            gpu,
            kernels,
            &gpu_field,
            &grid,
            &mut encoder,
            &rows,
            cells.len() as u32,
            step,
            (i > 0).then_some(decay),
            threshold,
        );
        buffers.push(rows);
    }
    gpu.queue.submit([encoder.finish()]);
    scope.check("occupancy update").await?;
    Ok((grid.read_values(gpu).await?, grid.read_bits(gpu).await?))
}
