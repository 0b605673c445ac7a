//! The field's parameters on the GPU and the hash-encoding kernels
//! (forward, backward with fixed-point atomics, fixed -> float).
//!
//! Fixed point: the backward pass adds `round(g * HASH_GRAD_SCALE)` as i32,
//! with `g` one sample's contribution to d loss / d entry, where the loss is
//! the trainer's mean squared error (the CPU's). At 2^24 one unit is 6e-8,
//! so each contribution is off by at most 3e-8 (round to nearest). An
//! entry's i32 sum holds +-128 (2^31 / 2^24) before it wraps; each
//! contribution is clamped to +-64 (2^30), so no single outlier can wrap it
//! alone. Mean-loss gradients of one step stay far below that. The parity
//! test measures the result against the CPU's f32 sums.

use super::{read, storage_buffer, storage_from, uniform_words, Launch, NerfKernels, WORKGROUP_SIZE};
use crate::error::{Error, Result};
use crate::gpu::GpuContext;
use crate::nerf::field::Field;
use crate::nerf::hash_grid::{HashGrid, FEATURES_PER_LEVEL};

/// Fixed-point scale of hash-table gradients (see the module doc).
pub const HASH_GRAD_SCALE: f32 = (1u32 << 24) as f32;
/// Levels the kernels' uniform block has room for (the CPU allows 32).
pub const MAX_LEVELS: usize = 32;
/// Widest encoding the MLP kernels hold per sample (32 levels x 2).
pub const MAX_ENCODING: usize = 64;

/// Per level: resolution, first entry, entries, dense flag, as the kernels read them.
pub fn level_table(grid: &HashGrid) -> Vec<[u32; 4]> {
    let hashed = 1u32 << grid.options.log2_table_size;
    let mut offset = 0u32;
    grid.resolutions()
        .iter()
        .zip(grid.dense_levels())
        .map(|(&res, dense)| {
            let size = if dense { (res + 1).pow(3) } else { hashed };
            let row = [res, offset, size, dense as u32];
            offset += size;
            row
        })
        .collect()
}

/// Where each part of the field sits in the flat parameter buffer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParamLayout {
    pub table_len: usize,
    pub density_offset: usize,
    pub colour_offset: usize,
    pub total: usize,
    pub encoding_dim: usize,
}

impl ParamLayout {
    pub fn of(field: &Field) -> Self {
        let table_len = field.grid.num_params();
        let density_offset = table_len;
        let colour_offset = density_offset + field.density.num_params();
        Self {
            table_len,
            density_offset,
            colour_offset,
            total: colour_offset + field.colour.num_params(),
            encoding_dim: field.grid.output_dim(),
        }
    }
}

/// The field's parameters flattened in [`ParamLayout`] order.
pub fn flatten_params(field: &Field) -> Vec<f32> {
    let mut out = Vec::with_capacity(ParamLayout::of(field).total);
    out.extend_from_slice(&field.grid.table);
    out.extend_from_slice(&field.density.weights);
    out.extend_from_slice(&field.colour.weights);
    out
}

/// Copies flat parameters (e.g. read back after training) into `field`.
pub fn unflatten_params(flat: &[f32], field: &mut Field) -> Result<()> {
    let layout = ParamLayout::of(field);
    if flat.len() != layout.total {
        return Err(Error::InvalidInput {
            detail: format!("{} parameters do not fit a field of {}", flat.len(), layout.total),
        });
    }
    field.grid.table.copy_from_slice(&flat[..layout.density_offset]);
    field.density.weights.copy_from_slice(&flat[layout.density_offset..layout.colour_offset]);
    field.colour.weights.copy_from_slice(&flat[layout.colour_offset..]);
    Ok(())
}

/// The field on the GPU: its layout, level table and buffers.
pub struct GpuField {
    pub layout: ParamLayout,
    pub levels: Vec<[u32; 4]>,
    pub params: wgpu::Buffer,
    pub grads: wgpu::Buffer,
    /// i32 fixed-point accumulator of the hash-table gradients.
    pub grad_fixed: wgpu::Buffer,
}

impl GpuField {
    pub fn upload(gpu: &GpuContext, field: &Field) -> Result<Self> {
        let layout = ParamLayout::of(field);
        if field.grid.options.levels > MAX_LEVELS || layout.encoding_dim > MAX_ENCODING {
            return Err(Error::InvalidInput {
                detail: format!(
                    "the GPU NeRF holds at most {MAX_LEVELS} levels; this grid has {}",
                    field.grid.options.levels
                ),
            });
        }
        if field.grid.options.log2_table_size > 24 {
            return Err(Error::InvalidInput {
                detail: "the GPU NeRF's hash table is at most 2^24 entries a level".into(),
            });
        }
        let params = storage_from(gpu, "nerf params", &flatten_params(field))?;
        let grads = storage_buffer(gpu, "nerf grads", layout.total as u64 * 4)?;
        let grad_fixed = storage_buffer(gpu, "nerf hash grads (fixed point)", layout.table_len as u64 * 4)?;
        Ok(Self { layout, levels: level_table(&field.grid), params, grads, grad_fixed })
    }

    /// The uniform block of the hash kernels: 4 words then 32 level rows.
    pub(crate) fn hash_uniform(&self, n_samples: u32, stride: u32, fourth: u32) -> Vec<u8> {
        let mut words = vec![n_samples, self.levels.len() as u32, stride, fourth];
        for l in 0..MAX_LEVELS {
            words.extend_from_slice(self.levels.get(l).unwrap_or(&[0; 4]));
        }
        uniform_words(&words)
    }

    pub async fn read_params(&self, gpu: &GpuContext) -> Result<Vec<f32>> {
        read(gpu, &self.params, self.layout.total).await
    }

    pub async fn read_grads(&self, gpu: &GpuContext) -> Result<Vec<f32>> {
        read(gpu, &self.grads, self.layout.total).await
    }
}

/// Records the hash encoding of `n` positions (`vec4` rows) into `enc`
/// (rows of `enc_stride` floats, the `L * 2` features first).
pub fn record_encode(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    field: &GpuField,
    encoder: &mut wgpu::CommandEncoder,
    positions: &wgpu::Buffer,
    enc: &wgpu::Buffer,
    n: u32,
    enc_stride: u32,
) {
    let launch = Launch::Threads(n * field.levels.len() as u32);
    record_encode_launch(gpu, kernels, field, encoder, positions, enc, n, enc_stride, launch);
}

/// [`record_encode`] for up to `n` samples, launched as `launch` says (a
/// compacted batch: indirectly, over its live samples).
pub fn record_encode_launch(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    field: &GpuField,
    encoder: &mut wgpu::CommandEncoder,
    positions: &wgpu::Buffer,
    enc: &wgpu::Buffer,
    n: u32,
    enc_stride: u32,
    launch: Launch,
) {
    let uniform = field.hash_uniform(n, enc_stride, 0);
    kernels.hash_encode.record_launch(gpu, encoder, &uniform, &[&field.params, positions, enc], launch, WORKGROUP_SIZE);
}

/// Records the table backward for `n` samples whose d loss / d encoding
/// starts each `d_stride`-float row of `deltas`, accumulating in
/// `field.grad_fixed`, then the conversion into the start of `field.grads`.
pub fn record_backward(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    field: &GpuField,
    encoder: &mut wgpu::CommandEncoder,
    positions: &wgpu::Buffer,
    deltas: &wgpu::Buffer,
    n: u32,
    d_stride: u32,
) {
    let launch = Launch::Threads(n * field.levels.len() as u32);
    record_backward_launch(gpu, kernels, field, encoder, positions, deltas, n, d_stride, launch);
}

/// [`record_backward`] launched as `launch` says.
pub fn record_backward_launch(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    field: &GpuField,
    encoder: &mut wgpu::CommandEncoder,
    positions: &wgpu::Buffer,
    deltas: &wgpu::Buffer,
    n: u32,
    d_stride: u32,
    launch: Launch,
) {
    let uniform = field.hash_uniform(n, d_stride, HASH_GRAD_SCALE.to_bits());
    let buffers = [positions, deltas, &field.grad_fixed];
    kernels.hash_backward.record_launch(gpu, encoder, &uniform, &buffers, launch, WORKGROUP_SIZE);
    let convert = uniform_words(&[field.layout.table_len as u32, (1.0 / HASH_GRAD_SCALE).to_bits()]);
    kernels.fixed_to_float.record(
        gpu,
        encoder,
        &convert,
        &[&field.grad_fixed, &field.grads],
        field.layout.table_len as u32,
    );
}

/// Positions as the kernels read them (`vec4`, w unused).
pub fn position_rows(points: &[[f32; 3]]) -> Vec<[f32; 4]> {
    points.iter().map(|p| [p[0], p[1], p[2], 0.0]).collect()
}

/// GPU twin of [`HashGrid::encode`] over many points (rows of `L * 2`).
pub async fn encode(gpu: &GpuContext, kernels: &NerfKernels, field: &Field, points: &[[f32; 3]]) -> Result<Vec<f32>> {
    let gpu_field = GpuField::upload(gpu, field)?;
    let dim = field.grid.output_dim();
    let positions = storage_from(gpu, "nerf positions", &position_rows(points))?;
    let enc = storage_buffer(gpu, "nerf encoding", (points.len() * dim * 4) as u64)?;
    let scope = crate::gpu::ErrorScope::push(&gpu.device);
    let mut encoder = gpu.device.create_command_encoder(&Default::default());
    record_encode(gpu, kernels, &gpu_field, &mut encoder, &positions, &enc, points.len() as u32, dim as u32);
    gpu.queue.submit([encoder.finish()]);
    scope.check("hash encoding").await?;
    read(gpu, &enc, points.len() * dim).await
}

/// GPU twin of summing [`HashGrid::backward`] over many points:
/// d loss / d table given per-point d loss / d encoding (rows of `L * 2`).
pub async fn encode_backward(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    field: &Field,
    points: &[[f32; 3]],
    d_encoding: &[f32],
) -> Result<Vec<f32>> {
    let dim = field.grid.output_dim();
    if d_encoding.len() != points.len() * dim {
        return Err(Error::InvalidInput {
            detail: format!("{} encoding gradients for {} points of {dim} features", d_encoding.len(), points.len()),
        });
    }
    let gpu_field = GpuField::upload(gpu, field)?;
    let positions = storage_from(gpu, "nerf positions", &position_rows(points))?;
    let deltas = storage_from(gpu, "nerf d encoding", d_encoding)?;
    let scope = crate::gpu::ErrorScope::push(&gpu.device);
    let mut encoder = gpu.device.create_command_encoder(&Default::default());
    record_backward(gpu, kernels, &gpu_field, &mut encoder, &positions, &deltas, points.len() as u32, dim as u32);
    gpu.queue.submit([encoder.finish()]);
    scope.check("hash encoding backward").await?;
    let grads = gpu_field.read_grads(gpu).await?;
    Ok(grads[..gpu_field.layout.table_len].to_vec())
}

/// Floats per table entry (the kernels assume 2).
const _: () = assert!(FEATURES_PER_LEVEL == 2);
