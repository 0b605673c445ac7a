//! Sample compaction: a training step's live samples packed one after
//! another, so the per-sample kernels run over them and not over every
//! ray's worst case. The sampler counts each ray's samples, a one-workgroup
//! prefix sum (`nerf_batch_scan`) gives each ray its first slot and writes
//! the batch header, whose indirect dispatch arguments launch the encoding,
//! the MLPs and the weight gradients over the live samples (rounded up to
//! whole chunks of [`WEIGHT_CHUNK_LEN`], the padding marked dead by
//! `nerf_batch_tail`). Rays whose samples would overflow the buffers are
//! dropped, as instant-ngp drops them; the trainer sizes its batches so that
//! few are. `nerf_batch_stats` keeps the step's loss and sample tallies on
//! the GPU until the trainer reads them.

use super::mlp::WEIGHT_CHUNK_LEN;
use super::{read, storage_from, uniform_words, Launch, NerfKernels};
use crate::error::{Error, Result};
use crate::gpu::{ErrorScope, GpuContext};

/// A ray the scan dropped: its first slot.
pub const DROPPED: u32 = u32::MAX;
/// u32 words of the batch header.
pub const HEADER_WORDS: usize = 20;
/// Byte offsets of the indirect arguments in the header.
pub const HASH_ARGS: u64 = 16;
pub const MLP_ARGS: u64 = 32;
pub const WEIGHT_GRAD_ARGS: u64 = 48;
/// u32 words of the running tallies (squared error as f32 bits, samples,
/// rays traced, rays dropped, steps).
pub const STATS_WORDS: usize = 8;

/// What [`pack_spans`] (and the scan) decided for a batch.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Packed {
    /// Per ray: first slot (or [`DROPPED`]) and sample count.
    pub spans: Vec<[u32; 2]>,
    pub live: u32,
    /// `live` rounded up to whole chunks, at most the capacity.
    pub padded: u32,
    pub dropped: u32,
}

/// CPU twin of `nerf_batch_scan`: exclusive prefix sums of `counts`; a ray
/// that would end past `capacity` is dropped, and so is every ray after it
/// (their prefix is larger still).
pub fn pack_spans(counts: &[u32], capacity: u32) -> Packed {
    let (mut offset, mut live, mut dropped) = (0u64, 0u32, 0u32);
    let spans = counts
        .iter()
        .map(|&count| {
            let span = if offset + count as u64 <= capacity as u64 {
                live = live.max((offset + count as u64) as u32);
                [offset as u32, count]
            } else {
                dropped += 1;
                [DROPPED, 0]
            };
            offset += count as u64;
            span
        })
        .collect();
    let padded = (live.div_ceil(WEIGHT_CHUNK_LEN) * WEIGHT_CHUNK_LEN).min(capacity);
    Packed { spans, live, padded, dropped }
}

/// The most samples a step may hold: a multiple of [`WEIGHT_CHUNK_LEN`]
/// within the binding limit of the largest per-sample buffer (the backward
/// deltas, `bytes_per_sample`), and small enough that the encoding's
/// (sample, level) launch fits one dispatch dimension; `wish` at most.
pub fn sample_capacity(report: &crate::gpu::AdapterReport, bytes_per_sample: u64, levels: u32, wish: u64) -> u32 {
    let by_binding = report.max_storage_buffer_binding_size.min(report.max_buffer_size) / bytes_per_sample.max(1);
    let by_dispatch =
        report.max_compute_workgroups_per_dimension as u64 * super::WORKGROUP_SIZE as u64 / levels.max(1) as u64;
    let most = wish.min(by_binding).min(by_dispatch).min(u32::MAX as u64 / 2);
    ((most / WEIGHT_CHUNK_LEN as u64) * WEIGHT_CHUNK_LEN as u64).max(WEIGHT_CHUNK_LEN as u64) as u32
}

/// A storage buffer the GPU also reads launch sizes from.
pub fn header_buffer(gpu: &GpuContext, label: &str) -> wgpu::Buffer {
    gpu.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: (HEADER_WORDS * 4) as u64,
        usage: wgpu::BufferUsages::STORAGE
            | wgpu::BufferUsages::INDIRECT
            | wgpu::BufferUsages::COPY_SRC
            | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
}

/// Records the scan over `n_rays` spans (counts in, first slots out) into `header`.
pub fn record_scan(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    encoder: &mut wgpu::CommandEncoder,
    spans: &wgpu::Buffer,
    header: &wgpu::Buffer,
    n_rays: u32,
    capacity: u32,
    levels: u32,
    per_chunk: u32,
) {
    let uniform = uniform_words(&[n_rays, capacity, levels, per_chunk, WEIGHT_CHUNK_LEN]);
    kernels.batch_scan.record_launch(gpu, encoder, &uniform, &[spans, header], Launch::Threads(256), 256);
}

/// Records the padding's marking: dead positions and directions, zero gradients.
pub fn record_tail(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    encoder: &mut wgpu::CommandEncoder,
    header: &wgpu::Buffer,
    positions: &wgpu::Buffer,
    dirs: &wgpu::Buffer,
    d_samples: &wgpu::Buffer,
    capacity: u32,
) {
    kernels.batch_tail.record(
        gpu,
        encoder,
        &uniform_words(&[capacity]),
        &[header, positions, dirs, d_samples],
        WEIGHT_CHUNK_LEN,
    );
}

/// Records the step's tallies into `stats`.
pub fn record_stats(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    encoder: &mut wgpu::CommandEncoder,
    out: &wgpu::Buffer,
    header: &wgpu::Buffer,
    stats: &wgpu::Buffer,
    n_rays: u32,
) {
    kernels.batch_stats.record_launch(
        gpu,
        encoder,
        &uniform_words(&[n_rays]),
        &[out, header, stats],
        Launch::Threads(256),
        256,
    );
}

/// GPU twin of [`pack_spans`]: the scan on `counts`, read back with its header.
pub async fn scan(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    counts: &[u32],
    capacity: u32,
    levels: u32,
    per_chunk: u32,
) -> Result<(Packed, Vec<u32>)> {
    if counts.is_empty() || !capacity.is_multiple_of(WEIGHT_CHUNK_LEN) {
        return Err(Error::InvalidInput {
            detail: format!("a scan needs rays and a capacity in whole chunks of {WEIGHT_CHUNK_LEN}"),
        });
    }
    let rows: Vec<[u32; 2]> = counts.iter().map(|&c| [0, c]).collect();
    let spans = storage_from(gpu, "nerf spans", &rows)?;
    let header = header_buffer(gpu, "nerf batch header");
    let scope = ErrorScope::push(&gpu.device);
    let mut encoder = gpu.device.create_command_encoder(&Default::default());
    record_scan(gpu, kernels, &mut encoder, &spans, &header, counts.len() as u32, capacity, levels, per_chunk);
    gpu.queue.submit([encoder.finish()]);
    scope.check("the batch scan").await?;
    let spans: Vec<[u32; 2]> = read(gpu, &spans, counts.len()).await?;
    let words: Vec<u32> = read(gpu, &header, HEADER_WORDS).await?;
    Ok((Packed { spans, live: words[0], padded: words[1], dropped: words[2] }, words))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spans_pack_the_counts_and_drop_what_overflows() {
        let packed = pack_spans(&[3, 0, 5, 2], 1024);
        assert_eq!(packed.spans, vec![[0, 3], [3, 0], [3, 5], [8, 2]]);
        assert_eq!((packed.live, packed.padded, packed.dropped), (10, 1024, 0));
        // 600 + 500 > 1024: the second ray and every one after it are dropped.
        let packed = pack_spans(&[600, 500, 0, 10], 1024);
        assert_eq!(packed.spans, vec![[0, 600], [DROPPED, 0], [DROPPED, 0], [DROPPED, 0]]);
        assert_eq!((packed.live, packed.padded, packed.dropped), (600, 1024, 3));
        assert_eq!(pack_spans(&[0, 0], 2048).padded, 0);
        assert_eq!(pack_spans(&[1025], 4096).padded, 2048);
    }
}
