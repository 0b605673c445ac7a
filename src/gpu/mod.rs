//! GPU access through wgpu: WebGPU in the browser, Vulkan/Metal/DX12
//! natively. A [`GpuContext`] is requested once and handed to every kernel,
//! so tests can bring their own. When no adapter exists the request returns
//! [`Error::GpuUnavailable`] and callers take the CPU twin of each kernel.
//!
//! Shader sources are loaded in exactly one place, [`shaders`].

pub mod grey;
pub mod readback;
pub mod shaders;

use crate::error::{Error, Result};

/// What adapter we got, in words a user or a bug report can use.
#[derive(Debug, Clone, PartialEq)]
pub struct AdapterReport {
    pub name: String,
    pub backend: String,
    pub device_type: String,
    /// A software rasteriser (lavapipe, SwiftShader): correct but slow.
    pub is_software: bool,
    pub max_buffer_size: u64,
    pub max_storage_buffer_binding_size: u64,
    pub max_compute_workgroups_per_dimension: u32,
}

impl std::fmt::Display for AdapterReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let name = if self.name.is_empty() { "unnamed adapter" } else { &self.name };
        write!(
            f,
            "{name} ({}, {}{}), max buffer {} MiB",
            self.backend,
            self.device_type,
            if self.is_software { ", software" } else { "" },
            self.max_buffer_size >> 20
        )
    }
}

/// A device and queue plus what they are. Cheap to clone (wgpu handles are shared).
#[derive(Clone)]
pub struct GpuContext {
    pub instance: wgpu::Instance,
    pub adapter: wgpu::Adapter,
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub report: AdapterReport,
}

impl GpuContext {
    /// Requests the default adapter (honouring `WGPU_BACKEND` and friends
    /// natively) and a device with the adapter's own limits.
    pub async fn request() -> Result<Self> {
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        Self::request_with(instance).await
    }

    /// Like [`GpuContext::request`] on an instance the caller made (the web
    /// front end creates the surface from the same instance).
    pub async fn request_with(instance: wgpu::Instance) -> Result<Self> {
        let adapter = instance
            .request_adapter(&wgpu::RequestAdapterOptions {
                power_preference: wgpu::PowerPreference::HighPerformance,
                force_fallback_adapter: false,
                compatible_surface: None,
                apply_limit_buckets: false,
            })
            .await
            .map_err(|err| Error::GpuUnavailable { detail: err.to_string() })?;
        let info = adapter.get_info();
        let limits = adapter.limits();
        // Timestamps between kernels where the adapter has them (natively;
        // `bench nerf --gpu` profiles with them), nothing else optional.
        let timestamps = wgpu::Features::TIMESTAMP_QUERY | wgpu::Features::TIMESTAMP_QUERY_INSIDE_ENCODERS;
        let (device, queue) = adapter
            .request_device(&wgpu::DeviceDescriptor {
                label: Some("instant3d"),
                required_limits: limits.clone(),
                required_features: adapter.features() & timestamps,
                ..Default::default()
            })
            .await
            .map_err(|err| Error::GpuUnavailable { detail: format!("the adapter refused a device: {err}") })?;
        let is_software = info.device_type == wgpu::DeviceType::Cpu
            || ["llvmpipe", "lavapipe", "swiftshader"]
                .iter()
                .any(|soft| info.name.to_lowercase().contains(soft) || info.driver.to_lowercase().contains(soft));
        let report = AdapterReport {
            name: info.name.clone(),
            backend: format!("{:?}", info.backend),
            device_type: format!("{:?}", info.device_type),
            is_software,
            max_buffer_size: limits.max_buffer_size,
            max_storage_buffer_binding_size: limits.max_storage_buffer_binding_size as u64,
            max_compute_workgroups_per_dimension: limits.max_compute_workgroups_per_dimension,
        };
        log::info!(
            "GPU adapter: {} ({:?}, {:?}, software: {is_software})",
            report.name,
            info.backend,
            info.device_type
        );
        // Errors outside an ErrorScope would otherwise panic natively; log them instead.
        device.on_uncaptured_error(std::sync::Arc::new(|err| log_gpu_error(&err.to_string())));
        Ok(Self { instance, adapter, device, queue, report })
    }
}

/// Through `log`, which each front end routes (the page to the console, the CLI to stderr).
fn log_gpu_error(message: &str) {
    log::error!("instant3d GPU error: {message}");
}

/// Captures validation and out-of-memory errors of the GPU work between
/// [`ErrorScope::push`] and [`ErrorScope::check`], so a bad shader or an
/// oversized buffer comes back as [`Error::Gpu`] instead of a panic or a
/// silently wrong result.
pub struct ErrorScope {
    out_of_memory: wgpu::ErrorScopeGuard,
    validation: wgpu::ErrorScopeGuard,
}

impl ErrorScope {
    pub fn push(device: &wgpu::Device) -> Self {
        let out_of_memory = device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let validation = device.push_error_scope(wgpu::ErrorFilter::Validation);
        Self { out_of_memory, validation }
    }

    /// Pops both scopes (innermost first); `what` names the work in the error.
    pub async fn check(self, what: &str) -> Result<()> {
        let validation = self.validation.pop().await;
        let out_of_memory = self.out_of_memory.pop().await;
        match validation.or(out_of_memory) {
            None => Ok(()),
            Some(err) => Err(Error::Gpu { detail: format!("{what}: {err}") }),
        }
    }
}

/// A buffer holding `contents`, uploaded through the queue. Used instead of
/// `create_buffer_init`: Chromium refuses `mappedAtCreation` buffers of a
/// few tens of KiB inside Web Workers ("too large for the implementation"),
/// while queue writes of any size work everywhere.
pub fn upload_buffer(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    label: &str,
    contents: &[u8],
    usage: wgpu::BufferUsages,
) -> wgpu::Buffer {
    let size = (contents.len() as u64).div_ceil(wgpu::COPY_BUFFER_ALIGNMENT).max(1) * wgpu::COPY_BUFFER_ALIGNMENT;
    let buffer = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size,
        usage: usage | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let aligned = contents.len() as u64 / wgpu::COPY_BUFFER_ALIGNMENT * wgpu::COPY_BUFFER_ALIGNMENT;
    if aligned > 0 {
        queue.write_buffer(&buffer, 0, &contents[..aligned as usize]);
    }
    if aligned < contents.len() as u64 {
        let mut tail = [0u8; wgpu::COPY_BUFFER_ALIGNMENT as usize];
        tail[..contents.len() - aligned as usize].copy_from_slice(&contents[aligned as usize..]);
        queue.write_buffer(&buffer, aligned, &tail);
    }
    buffer
}

/// A storage buffer of `size` bytes that a kernel writes and we read back.
pub fn output_buffer(device: &wgpu::Device, label: &str, size: u64) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: size.max(4),
        usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
        mapped_at_creation: false,
    })
}

/// Compiles `source`, binds `buffers` to bindings 0, 1, ... of group 0 in
/// order, and submits one dispatch of `groups`: the whole launch of a
/// single-pass kernel, under an [`ErrorScope`] that names it `label`.
pub async fn run_kernel(
    gpu: &GpuContext,
    label: &str,
    source: &str,
    buffers: &[&wgpu::Buffer],
    groups: (u32, u32),
) -> Result<()> {
    let device = &gpu.device;
    let scope = ErrorScope::push(device);
    let module = shaders::module(device, label, source);
    let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some(label),
        layout: None,
        module: &module,
        entry_point: Some("main"),
        compilation_options: Default::default(),
        cache: None,
    });
    let entries: Vec<wgpu::BindGroupEntry> = buffers
        .iter()
        .enumerate()
        .map(|(i, buffer)| wgpu::BindGroupEntry { binding: i as u32, resource: buffer.as_entire_binding() })
        .collect();
    let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some(label),
        layout: &pipeline.get_bind_group_layout(0),
        entries: &entries,
    });
    let mut encoder = device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some(label) });
    {
        let mut pass =
            encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some(label), timestamp_writes: None });
        pass.set_pipeline(&pipeline);
        pass.set_bind_group(0, &bind_group, &[]);
        pass.dispatch_workgroups(groups.0, groups.1, 1);
    }
    gpu.queue.submit([encoder.finish()]);
    scope.check(label).await
}

/// Splits `count` invocations of `workgroup_size` into a dispatch grid that
/// respects the per-dimension limit. Kernels recover the flat index as
/// `id.x + id.y * num_workgroups.x * workgroup_size`.
pub fn dispatch_grid(count: u32, workgroup_size: u32, max_per_dimension: u32) -> (u32, u32) {
    let groups = count.div_ceil(workgroup_size).max(1);
    if groups <= max_per_dimension {
        (groups, 1)
    } else {
        let y = groups.div_ceil(max_per_dimension);
        (groups.div_ceil(y), y)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dispatch_grid_covers_every_invocation_within_limits() {
        for &(count, max) in &[(1u32, 65535u32), (64, 65535), (65, 65535), (12_000_000, 65535), (1000, 4)] {
            let (x, y) = dispatch_grid(count, 64, max);
            assert!(x <= max && y <= max, "{count}: {x}x{y}");
            assert!((x as u64) * (y as u64) * 64 >= count as u64, "{count}: {x}x{y} too small");
        }
    }
}
