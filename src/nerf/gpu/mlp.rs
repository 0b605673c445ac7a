//! The field's MLPs on the GPU: forward per sample (`nerf_mlp_forward`),
//! backward per sample to layer deltas and d loss / d encoding
//! (`nerf_mlp_backward`), and weight gradients summed over the batch in
//! two passes: per chunk of [`WEIGHT_CHUNK_LEN`] samples, one invocation per
//! output and block of 8 inputs (`nerf_mlp_weight_grad`), then the chunks
//! added in order (`nerf_mlp_weight_reduce`). The widths are instant-ngp's
//! and the CPU field's (density E x 64 x 16, colour 32 x 64 x 64 x 3); a
//! field of other shape is refused.
//!
//! Forward and backward are fused in workgroup memory: a group of 64
//! samples stages each layer's weights 32 input rows at a time (8 KiB; the
//! whole colour net, 25 KB, would not fit the downlevel 16352 bytes) and
//! every sample reads them from there, keeping its activations in private
//! arrays (64 floats a layer). A group with no live sample skips the network.

use super::field::{position_rows, record_backward as record_hash_backward, record_encode, GpuField, ParamLayout};
use super::{read, storage_buffer, storage_from, uniform_words, Launch, NerfKernels, WORKGROUP_SIZE};
use crate::error::{Error, Result};
use crate::gpu::{ErrorScope, GpuContext};
use crate::nerf::encoding::SH_DEGREE4_DIM;
use crate::nerf::field::{Field, DENSITY_FEATURES, HIDDEN_WIDTH};

/// Record of one sample (floats): sigma, rgb, density hidden (64), density
/// out (16), SH (16), colour hidden 1 (64), colour hidden 2 (64).
pub const RECORD_LEN: usize = 228;
pub const REC_SIGMA: usize = 0;
pub const REC_RGB: usize = 1;
pub const REC_DOUT: usize = 68;
/// Delta row of one sample (floats): d encoding (64 reserved), then each
/// layer's output delta: density hidden 64, density out 16, colour 64, 64, 3.
pub const DELTA_LEN: usize = 276;

/// Inputs each weight-gradient invocation sums for (its block of one layer).
const WEIGHT_GRAD_BLOCK: usize = 8;

/// Samples each chunk of the weight gradients sums over.
pub const WEIGHT_CHUNK_LEN: u32 = 1024;

/// Chunks of the weight gradients for `n` samples.
pub fn weight_chunks(n: u32) -> u32 {
    n.div_ceil(WEIGHT_CHUNK_LEN).max(1)
}

/// Bytes of the weight gradients' partial sums for `n` samples (one row of
/// every MLP weight per chunk).
pub fn weight_partials_bytes(layout: &ParamLayout, n: u32) -> u64 {
    weight_chunks(n) as u64 * (layout.total - layout.density_offset) as u64 * 4
}

/// Invocations of `nerf_mlp_weight_grad` per chunk: per layer, outputs x blocks of inputs.
fn weight_grad_invocations(encoding_dim: usize) -> u32 {
    let layers = [
        (encoding_dim, HIDDEN_WIDTH),
        (HIDDEN_WIDTH, DENSITY_FEATURES),
        (SH_DEGREE4_DIM + DENSITY_FEATURES, HIDDEN_WIDTH),
        (HIDDEN_WIDTH, HIDDEN_WIDTH),
        (HIDDEN_WIDTH, 3),
    ];
    layers.iter().map(|(i, o)| o * i.div_ceil(WEIGHT_GRAD_BLOCK)).sum::<usize>() as u32
}

/// Refuses fields whose network shape the kernels do not implement.
pub fn check_shape(field: &Field) -> Result<()> {
    let e = field.grid.output_dim();
    let ok = field.density.dims == [e, HIDDEN_WIDTH, DENSITY_FEATURES]
        && field.colour.dims == [SH_DEGREE4_DIM + DENSITY_FEATURES, HIDDEN_WIDTH, HIDDEN_WIDTH, 3]
        && e <= super::field::MAX_ENCODING;
    if ok {
        Ok(())
    } else {
        Err(Error::InvalidInput {
            detail: format!(
                "the GPU NeRF implements density {e}x64x16 and colour 32x64x64x3 networks, not {:?} and {:?}",
                field.density.dims, field.colour.dims
            ),
        })
    }
}

/// Where the forward finds each sample's view direction: row
/// `(s / divisor) * stride + row` of a `vec4` buffer.
#[derive(Debug, Clone, Copy)]
pub struct DirIndex {
    pub divisor: u32,
    pub stride: u32,
    pub row: u32,
}

impl DirIndex {
    /// One direction per sample.
    pub const PER_SAMPLE: Self = Self { divisor: 1, stride: 1, row: 0 };
}

pub fn record_forward(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    field: &GpuField,
    encoder: &mut wgpu::CommandEncoder,
    enc: &wgpu::Buffer,
    enc_stride: u32,
    dirs: &wgpu::Buffer,
    dir: DirIndex,
    record: &wgpu::Buffer,
    n: u32,
) {
    let uniform = forward_uniform(&field.layout, enc_stride, dir, n, false);
    kernels.mlp_forward.record(gpu, encoder, &uniform, &[&field.params, enc, dirs, record], n);
}

/// The forward kernel's uniform block.
fn forward_uniform(l: &ParamLayout, enc_stride: u32, dir: DirIndex, n: u32, density_only: bool) -> Vec<u8> {
    let (density, colour) = (l.density_offset as u32, l.colour_offset as u32);
    let words = [n, l.encoding_dim as u32, enc_stride, density, colour, dir.divisor, dir.stride, dir.row];
    let mut words = words.to_vec();
    words.push(density_only as u32);
    uniform_words(&words)
}

/// [`record_forward`] over a compacted batch: up to `n` samples, launched
/// over the live ones (`header`, [`super::compact`]), one direction (and dt)
/// a sample; with `density_only`, the density net alone, writing sigma.
pub fn record_forward_compacted(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    field: &GpuField,
    encoder: &mut wgpu::CommandEncoder,
    enc: &wgpu::Buffer,
    enc_stride: u32,
    dirs: &wgpu::Buffer,
    record: &wgpu::Buffer,
    n: u32,
    header: &wgpu::Buffer,
    density_only: bool,
) {
    let uniform = forward_uniform(&field.layout, enc_stride, DirIndex::PER_SAMPLE, n, density_only);
    let launch = Launch::Indirect(header, super::compact::MLP_ARGS);
    let buffers = [&field.params, enc, dirs, record];
    kernels.mlp_forward.record_launch(gpu, encoder, &uniform, &buffers, launch, WORKGROUP_SIZE);
}

/// Backward through both MLPs for `n` samples given d loss / d (sigma, rgb)
/// rows, then the weight gradients into `field.grads`, by way of
/// `partials` (at least [`weight_partials_bytes`] long).
pub fn record_backward(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    field: &GpuField,
    encoder: &mut wgpu::CommandEncoder,
    enc: &wgpu::Buffer,
    enc_stride: u32,
    record: &wgpu::Buffer,
    d_out: &wgpu::Buffer,
    deltas: &wgpu::Buffer,
    partials: &wgpu::Buffer,
    n: u32,
) {
    record_backward_launch(gpu, kernels, field, encoder, enc, enc_stride, record, d_out, deltas, partials, n, None);
}

/// [`record_backward`] over a compacted batch (`header`): every launch over
/// its live samples, the weight gradients over its chunks.
pub fn record_backward_launch(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    field: &GpuField,
    encoder: &mut wgpu::CommandEncoder,
    enc: &wgpu::Buffer,
    enc_stride: u32,
    record: &wgpu::Buffer,
    d_out: &wgpu::Buffer,
    deltas: &wgpu::Buffer,
    partials: &wgpu::Buffer,
    n: u32,
    header: Option<&wgpu::Buffer>,
) {
    use super::compact::{MLP_ARGS, WEIGHT_GRAD_ARGS};
    let l = field.layout;
    let per_chunk = weight_grad_invocations(l.encoding_dim);
    let chunks = weight_chunks(n);
    let (backward, weight_grad) = match header {
        Some(h) => (Launch::Indirect(h, MLP_ARGS), Launch::Indirect(h, WEIGHT_GRAD_ARGS)),
        None => (Launch::Threads(n), Launch::Threads(per_chunk * chunks)),
    };
    let uniform = uniform_words(&[n, l.encoding_dim as u32, l.density_offset as u32, l.colour_offset as u32]);
    let buffers = [&field.params, record, d_out, deltas];
    kernels.mlp_backward.record_launch(gpu, encoder, &uniform, &buffers, backward, WORKGROUP_SIZE);
    let n_weights = (l.total - l.density_offset) as u32;
    let uniform = uniform_words(&[n, l.encoding_dim as u32, enc_stride, WEIGHT_CHUNK_LEN, per_chunk, n_weights]);
    let buffers = [enc, record, deltas, partials];
    kernels.mlp_weight_grad.record_launch(gpu, encoder, &uniform, &buffers, weight_grad, WORKGROUP_SIZE);
    // Without a header the reduce binds `partials` there too, unread.
    let uniform = uniform_words(&[n_weights, chunks, l.density_offset as u32, header.is_some() as u32]);
    kernels.mlp_weight_reduce.record(
        gpu,
        encoder,
        &uniform,
        &[partials, &field.grads, header.unwrap_or(partials)],
        n_weights,
    );
}

/// Invocations of the weight gradients per chunk of samples (what the batch scan needs).
pub fn weight_grad_invocations_for(field: &GpuField) -> u32 {
    weight_grad_invocations(field.layout.encoding_dim)
}

/// The SH direction rows for per-sample directions.
fn dir_rows(dirs: &[[f32; 3]]) -> Vec<[f32; 4]> {
    position_rows(dirs)
}

/// GPU twin of [`Field::forward`] over many samples: `(sigma, rgb)` each.
pub async fn forward(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    field: &Field,
    points: &[[f32; 3]],
    dirs: &[[f32; 3]],
) -> Result<Vec<(f32, [f32; 3])>> {
    check_shape(field)?;
    let n = points.len();
    let gpu_field = GpuField::upload(gpu, field)?;
    let dim = field.grid.output_dim() as u32;
    let positions = storage_from(gpu, "nerf positions", &position_rows(points))?;
    let dir_buffer = storage_from(gpu, "nerf dirs", &dir_rows(dirs))?;
    let enc = storage_buffer(gpu, "nerf encoding", n as u64 * dim as u64 * 4)?;
    let record = storage_buffer(gpu, "nerf records", (n * RECORD_LEN * 4) as u64)?;
    let scope = ErrorScope::push(&gpu.device);
    let mut encoder = gpu.device.create_command_encoder(&Default::default());
    record_encode(gpu, kernels, &gpu_field, &mut encoder, &positions, &enc, n as u32, dim);
    record_forward(
        gpu,
        kernels,
        &gpu_field,
        &mut encoder,
        &enc,
        dim,
        &dir_buffer,
        DirIndex::PER_SAMPLE,
        &record,
        n as u32,
    );
    gpu.queue.submit([encoder.finish()]);
    scope.check("field forward").await?;
    let rec: Vec<f32> = read(gpu, &record, n * RECORD_LEN).await?;
    Ok(rec.chunks_exact(RECORD_LEN).map(|r| (r[REC_SIGMA], [r[REC_RGB], r[REC_RGB + 1], r[REC_RGB + 2]])).collect())
}

/// GPU twin of summing [`Field::backward`] over many samples: the flat
/// gradient (table, density, colour) for per-sample d loss / d sigma, d rgb.
pub async fn backward(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    field: &Field,
    points: &[[f32; 3]],
    dirs: &[[f32; 3]],
    d_out: &[[f32; 4]],
) -> Result<Vec<f32>> {
    check_shape(field)?;
    let n = points.len();
    if dirs.len() != n || d_out.len() != n {
        return Err(Error::InvalidInput {
            detail: format!("{n} points, {} directions and {} output gradients", dirs.len(), d_out.len()),
        });
    }
    let gpu_field = GpuField::upload(gpu, field)?;
    let dim = field.grid.output_dim() as u32;
    let positions = storage_from(gpu, "nerf positions", &position_rows(points))?;
    let dir_buffer = storage_from(gpu, "nerf dirs", &dir_rows(dirs))?;
    let d_out_buffer = storage_from(gpu, "nerf d out", d_out)?;
    let enc = storage_buffer(gpu, "nerf encoding", n as u64 * dim as u64 * 4)?;
    let record = storage_buffer(gpu, "nerf records", (n * RECORD_LEN * 4) as u64)?;
    let deltas = storage_buffer(gpu, "nerf deltas", (n * DELTA_LEN * 4) as u64)?;
    let partials = storage_buffer(gpu, "nerf weight partials", weight_partials_bytes(&gpu_field.layout, n as u32))?;
    let scope = ErrorScope::push(&gpu.device);
    let mut encoder = gpu.device.create_command_encoder(&Default::default());
    record_encode(gpu, kernels, &gpu_field, &mut encoder, &positions, &enc, n as u32, dim);
    record_forward(
        gpu,
        kernels,
        &gpu_field,
        &mut encoder,
        &enc,
        dim,
        &dir_buffer,
        DirIndex::PER_SAMPLE,
        &record,
        n as u32,
    );
    record_backward(
        gpu,
        kernels,
        &gpu_field,
        &mut encoder,
        &enc,
        dim,
        &record,
        &d_out_buffer,
        &deltas,
        &partials,
        n as u32,
    );
    record_hash_backward(gpu, kernels, &gpu_field, &mut encoder, &positions, &deltas, n as u32, DELTA_LEN as u32);
    gpu.queue.submit([encoder.finish()]);
    scope.check("field backward").await?;
    gpu_field.read_grads(gpu).await
}
