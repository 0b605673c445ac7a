//! Descriptor matching on the GPU (`shaders/match_descriptors.wgsl`): the
//! nearest-neighbour search runs there in both directions, then the ratio
//! test and mutual check run on the CPU exactly as for the CPU twin
//! ([`super::matching::nearest_neighbours`]). The arithmetic is exact
//! integer, so both paths give the same matches.

use super::matching::{matches_from_neighbours, MatchOptions, Nearest};
use super::sift::DESCRIPTOR_LEN;
use crate::error::{Error, Result};
use crate::gpu::{output_buffer, readback, run_kernel, shaders, upload_buffer, GpuContext};

const WORKGROUP_SIZE: u32 = 64;

/// Nearest and second-nearest neighbour in `b` of each descriptor of `a`.
pub async fn nearest_neighbours_gpu(gpu: &GpuContext, a: &[u8], b: &[u8]) -> Result<Vec<Nearest>> {
    if !a.len().is_multiple_of(DESCRIPTOR_LEN) || !b.len().is_multiple_of(DESCRIPTOR_LEN) {
        return Err(Error::InvalidInput { detail: format!("descriptor bytes must be multiples of {DESCRIPTOR_LEN}") });
    }
    let (count_a, count_b) = ((a.len() / DESCRIPTOR_LEN) as u32, (b.len() / DESCRIPTOR_LEN) as u32);
    if count_a == 0 {
        return Ok(Vec::new());
    }
    if count_b == 0 {
        return Ok(vec![super::matching::NO_NEIGHBOUR; count_a as usize]);
    }
    let groups = count_a.div_ceil(WORKGROUP_SIZE);
    if groups > gpu.report.max_compute_workgroups_per_dimension {
        return Err(Error::Gpu { detail: format!("{count_a} descriptors exceed one dispatch on this GPU") });
    }
    let device = &gpu.device;
    let params: [u32; 4] = [count_a, count_b, 0, 0];
    let params_buffer =
        upload_buffer(device, &gpu.queue, "match params", bytemuck::cast_slice(&params), wgpu::BufferUsages::UNIFORM);
    let a_buffer = upload_buffer(device, &gpu.queue, "match descriptors a", a, wgpu::BufferUsages::STORAGE);
    let b_buffer = upload_buffer(device, &gpu.queue, "match descriptors b", b, wgpu::BufferUsages::STORAGE);
    let out_size = count_a as u64 * 16;
    let output = output_buffer(device, "match nearest", out_size);
    run_kernel(
        gpu,
        "match_descriptors",
        shaders::MATCH_DESCRIPTORS,
        &[&params_buffer, &a_buffer, &b_buffer, &output],
        (groups, 1),
    )
    .await?;
    let bytes = readback::read_buffer(device, &gpu.queue, &output, out_size).await?;
    let words: &[u32] = bytemuck::cast_slice(&bytes);
    Ok(words.chunks_exact(4).map(|w| Nearest { best: w[0], best_d2: w[1], second_d2: w[2] }).collect())
}

/// GPU version of [`super::match_descriptors`].
pub async fn match_descriptors_gpu(
    gpu: &GpuContext,
    a: &[u8],
    b: &[u8],
    options: &MatchOptions,
) -> Result<Vec<(u32, u32)>> {
    let forward = nearest_neighbours_gpu(gpu, a, b).await?;
    let backward = if options.mutual { nearest_neighbours_gpu(gpu, b, a).await? } else { Vec::new() };
    Ok(matches_from_neighbours(&forward, &backward, options))
}
