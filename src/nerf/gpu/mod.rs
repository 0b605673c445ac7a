//! The NeRF on WebGPU (issue 8): the CPU reference of `nerf` mirrored
//! kernel by kernel in WGSL, each kernel with a launcher here and a parity
//! test against its CPU twin (tests/gpu_nerf.rs).
//!
//! Data lives in a few flat GPU buffers so that every kernel stays within
//! the limits every WebGPU adapter guarantees (`wgpu::Limits::default()`:
//! at most 8 storage buffers a stage, 128 MiB a binding, 16 KiB uniforms,
//! 16384 bytes of workgroup memory, 256 invocations a group):
//!
//! - `params`: every trainable float, hash table first, then the density
//!   and colour MLPs (the CPU [`crate::nerf::Field`] layout, concatenated);
//!   `grads` has the same layout, `moments` holds Adam's (m, v) pairs.
//! - per sample: a position (`vec4`, xyz), a record of what forward keeps
//!   for backward ([`mlp::RECORD_LEN`] floats), and a delta row of the
//!   backward pass ([`mlp::DELTA_LEN`] floats); per chunk of samples, a
//!   row of partial MLP weight gradients.
//! - per ray: origin/dir/background/target, a span of sample slots (first,
//!   count), an output row. A training step is compacted ([`compact`]): the
//!   sampler counts each ray's samples, a prefix sum gives each ray its
//!   first slot, and every per-sample kernel is dispatched indirectly over
//!   the live samples only (rounded up to whole weight-gradient chunks).
//! - the photos, resident as RGBA8 words: rays, pixels, jitter and
//!   backgrounds are drawn in WGSL by a counter-based generator ([`draws`]),
//!   so a step uploads nothing and the CPU reads its tallies every few steps.
//!
//! Hash-table gradients are scattered by many samples into the same
//! entries, and WGSL has no float atomics: [`field`] accumulates them as
//! i32 fixed point (see [`field::HASH_GRAD_SCALE`]) and converts once per
//! step. MLP weight gradients are reduced per weight, first within chunks
//! of samples and then over the chunks in order, which needs no atomics and
//! is deterministic. The MLP forward and backward stage their weights in
//! workgroup memory, a tile of 32 input rows at a time ([`mlp`]).

// Launchers take the buffers their kernel binds, one argument each.
#![allow(clippy::too_many_arguments)]

pub mod bench;
pub mod compact;
pub mod draws;
pub mod field;
pub mod limits;
pub mod march;
pub mod mlp;
pub mod optim;
pub mod trainer;

use crate::error::{Error, Result};
use crate::gpu::{dispatch_grid, shaders, upload_buffer, ErrorScope, GpuContext};

/// Invocations per workgroup of the NeRF kernels (within WebGPU's 256), but
/// for the one-workgroup scans, which say their own.
pub const WORKGROUP_SIZE: u32 = 64;

/// How a kernel is launched: over a count of invocations known when it is
/// recorded, or with workgroup counts the GPU wrote into a buffer (at this
/// byte offset) earlier in the same step.
#[derive(Clone, Copy)]
pub enum Launch<'a> {
    Threads(u32),
    Indirect(&'a wgpu::Buffer, u64),
}

/// A compiled compute kernel (entry point `main`, bindings 0.. of group 0).
pub struct Kernel {
    label: &'static str,
    pipeline: wgpu::ComputePipeline,
}

impl Kernel {
    pub fn new(device: &wgpu::Device, label: &'static str, source: &str) -> Self {
        let module = shaders::module(device, label, source);
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(label),
            layout: None,
            module: &module,
            entry_point: Some("main"),
            compilation_options: Default::default(),
            cache: None,
        });
        Self { label, pipeline }
    }

    /// Records one dispatch covering `invocations` threads (flat index
    /// `id.x + id.y * num_workgroups.x * 64` in the kernel). `uniform` is
    /// uploaded as binding 0; `buffers` follow as bindings 1, 2, ...
    pub fn record(
        &self,
        gpu: &GpuContext,
        encoder: &mut wgpu::CommandEncoder,
        uniform: &[u8],
        buffers: &[&wgpu::Buffer],
        invocations: u32,
    ) {
        self.record_launch(gpu, encoder, uniform, buffers, Launch::Threads(invocations), WORKGROUP_SIZE);
    }

    /// [`Kernel::record`] for any [`Launch`], with `group_size` invocations a workgroup.
    pub fn record_launch(
        &self,
        gpu: &GpuContext,
        encoder: &mut wgpu::CommandEncoder,
        uniform: &[u8],
        buffers: &[&wgpu::Buffer],
        launch: Launch,
        group_size: u32,
    ) {
        let device = &gpu.device;
        let uniform = upload_buffer(device, &gpu.queue, self.label, uniform, wgpu::BufferUsages::UNIFORM);
        let mut entries = vec![wgpu::BindGroupEntry { binding: 0, resource: uniform.as_entire_binding() }];
        entries.extend(
            buffers
                .iter()
                .enumerate()
                .map(|(i, b)| wgpu::BindGroupEntry { binding: i as u32 + 1, resource: b.as_entire_binding() }),
        );
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(self.label),
            layout: &self.pipeline.get_bind_group_layout(0),
            entries: &entries,
        });
        let mut pass = encoder
            .begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some(self.label), timestamp_writes: None });
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, &bind_group, &[]);
        match launch {
            Launch::Threads(invocations) => {
                let groups = dispatch_grid(invocations, group_size, gpu.report.max_compute_workgroups_per_dimension);
                pass.dispatch_workgroups(groups.0, groups.1, 1);
            }
            Launch::Indirect(buffer, offset) => pass.dispatch_workgroups_indirect(buffer, offset),
        }
    }

    /// One dispatch, submitted and checked on its own (what parity tests use).
    pub async fn run(
        &self,
        gpu: &GpuContext,
        uniform: &[u8],
        buffers: &[&wgpu::Buffer],
        invocations: u32,
    ) -> Result<()> {
        let scope = ErrorScope::push(&gpu.device);
        let mut encoder =
            gpu.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some(self.label) });
        self.record(gpu, &mut encoder, uniform, buffers, invocations);
        gpu.queue.submit([encoder.finish()]);
        scope.check(self.label).await
    }
}

/// Every NeRF kernel, compiled once per device.
pub struct NerfKernels {
    pub hash_encode: Kernel,
    pub hash_backward: Kernel,
    pub fixed_to_float: Kernel,
    pub mlp_forward: Kernel,
    pub mlp_backward: Kernel,
    pub mlp_weight_grad: Kernel,
    pub mlp_weight_reduce: Kernel,
    pub ray_gen: Kernel,
    pub ray_draw: Kernel,
    pub sampler: Kernel,
    pub ray_terminate: Kernel,
    pub batch_scan: Kernel,
    pub batch_tail: Kernel,
    pub batch_stats: Kernel,
    pub composite_forward: Kernel,
    pub loss: Kernel,
    pub composite_backward: Kernel,
    pub adam: Kernel,
    pub density_max: Kernel,
    pub occupancy_decay: Kernel,
    pub occupancy_bits: Kernel,
    pub occupancy_points: Kernel,
}

impl NerfKernels {
    /// Compiles every kernel; a shader the device rejects is an [`Error::Gpu`].
    pub async fn new(gpu: &GpuContext) -> Result<Self> {
        let scope = ErrorScope::push(&gpu.device);
        let d = &gpu.device;
        let kernels = Self {
            hash_encode: Kernel::new(d, "nerf_hash_encode", shaders::NERF_HASH_ENCODE),
            hash_backward: Kernel::new(d, "nerf_hash_backward", shaders::NERF_HASH_BACKWARD),
            fixed_to_float: Kernel::new(d, "nerf_fixed_to_float", shaders::NERF_FIXED_TO_FLOAT),
            mlp_forward: Kernel::new(d, "nerf_mlp_forward", shaders::NERF_MLP_FORWARD),
            mlp_backward: Kernel::new(d, "nerf_mlp_backward", shaders::NERF_MLP_BACKWARD),
            mlp_weight_grad: Kernel::new(d, "nerf_mlp_weight_grad", shaders::NERF_MLP_WEIGHT_GRAD),
            mlp_weight_reduce: Kernel::new(d, "nerf_mlp_weight_reduce", shaders::NERF_MLP_WEIGHT_REDUCE),
            ray_gen: Kernel::new(d, "nerf_ray_gen", shaders::NERF_RAY_GEN),
            ray_draw: Kernel::new(d, "nerf_ray_draw", shaders::NERF_RAY_DRAW),
            sampler: Kernel::new(d, "nerf_sampler", shaders::NERF_SAMPLER),
            ray_terminate: Kernel::new(d, "nerf_ray_terminate", shaders::NERF_RAY_TERMINATE),
            batch_scan: Kernel::new(d, "nerf_batch_scan", shaders::NERF_BATCH_SCAN),
            batch_tail: Kernel::new(d, "nerf_batch_tail", shaders::NERF_BATCH_TAIL),
            batch_stats: Kernel::new(d, "nerf_batch_stats", shaders::NERF_BATCH_STATS),
            composite_forward: Kernel::new(d, "nerf_composite_forward", shaders::NERF_COMPOSITE_FORWARD),
            loss: Kernel::new(d, "nerf_loss", shaders::NERF_LOSS),
            composite_backward: Kernel::new(d, "nerf_composite_backward", shaders::NERF_COMPOSITE_BACKWARD),
            adam: Kernel::new(d, "nerf_adam", shaders::NERF_ADAM),
            density_max: Kernel::new(d, "nerf_density_max", shaders::NERF_DENSITY_MAX),
            occupancy_decay: Kernel::new(d, "nerf_occupancy_decay", shaders::NERF_OCCUPANCY_DECAY),
            occupancy_bits: Kernel::new(d, "nerf_occupancy_bits", shaders::NERF_OCCUPANCY_BITS),
            occupancy_points: Kernel::new(d, "nerf_occupancy_points", shaders::NERF_OCCUPANCY_POINTS),
        };
        scope.check("compiling the NeRF kernels").await?;
        Ok(kernels)
    }
}

/// A storage buffer of `len` floats (zeroed), readable back.
pub fn storage_buffer(gpu: &GpuContext, label: &str, bytes: u64) -> Result<wgpu::Buffer> {
    check_binding_size(gpu, label, bytes)?;
    Ok(gpu.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: bytes.max(16).div_ceil(16) * 16,
        usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    }))
}

/// A storage buffer holding `data`, readable back.
pub fn storage_from<T: bytemuck::Pod>(gpu: &GpuContext, label: &str, data: &[T]) -> Result<wgpu::Buffer> {
    let bytes: &[u8] = bytemuck::cast_slice(data);
    check_binding_size(gpu, label, bytes.len() as u64)?;
    Ok(upload_buffer(&gpu.device, &gpu.queue, label, bytes, wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC))
}

fn check_binding_size(gpu: &GpuContext, label: &str, bytes: u64) -> Result<()> {
    if bytes > gpu.report.max_storage_buffer_binding_size {
        return Err(Error::Gpu {
            detail: format!(
                "the NeRF's {label} needs {} MiB but this GPU binds at most {} MiB; use a smaller hash table or batch",
                bytes >> 20,
                gpu.report.max_storage_buffer_binding_size >> 20
            ),
        });
    }
    Ok(())
}

/// Reads `count` values of `T` from the start of `buffer`.
pub async fn read<T: bytemuck::Pod>(gpu: &GpuContext, buffer: &wgpu::Buffer, count: usize) -> Result<Vec<T>> {
    let bytes = (count * std::mem::size_of::<T>()) as u64;
    let raw = crate::gpu::readback::read_buffer(&gpu.device, &gpu.queue, buffer, bytes.div_ceil(4) * 4).await?;
    Ok(bytemuck::cast_slice(&raw[..bytes as usize]).to_vec())
}

/// Packs a uniform block of u32 and f32 words (both 4 bytes), padded to 16 bytes.
pub(crate) fn uniform_words(words: &[u32]) -> Vec<u8> {
    let mut w = words.to_vec();
    while !w.len().is_multiple_of(4) {
        w.push(0);
    }
    bytemuck::cast_slice(&w).to_vec()
}
