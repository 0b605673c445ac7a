//! RGBA8 to grey: the first kernel, and the pattern every later one follows:
//! a CPU twin, a GPU launcher taking a [`GpuContext`], and a parity test.

use super::{dispatch_grid, readback, shaders, upload_buffer, GpuContext};
use crate::error::{Error, Result};

const WORKGROUP_SIZE: u32 = 64;

/// One pixel's grey value; the exact formula of `shaders/rgba_to_grey.wgsl`.
#[inline]
pub fn luma(r: u8, g: u8, b: u8) -> f32 {
    (0.299 * r as f32 + 0.587 * g as f32 + 0.114 * b as f32) / 255.0
}

/// CPU twin: grey values of RGBA8 pixels (alpha ignored).
pub fn rgba_to_grey_cpu(rgba: &[u8]) -> Vec<f32> {
    rgba.chunks_exact(4).map(|px| luma(px[0], px[1], px[2])).collect()
}

/// GPU version of [`rgba_to_grey_cpu`].
pub async fn rgba_to_grey_gpu(gpu: &GpuContext, rgba: &[u8]) -> Result<Vec<f32>> {
    if rgba.len() % 4 != 0 || rgba.is_empty() {
        return Err(Error::InvalidInput { detail: format!("RGBA data of {} bytes is not whole pixels", rgba.len()) });
    }
    let count = (rgba.len() / 4) as u32;
    let out_size = count as u64 * 4;
    if out_size > gpu.report.max_storage_buffer_binding_size {
        return Err(Error::Gpu { detail: format!("an image of {count} pixels exceeds this GPU's buffer limit") });
    }
    let device = &gpu.device;
    let scope = super::ErrorScope::push(device);
    let (groups_x, groups_y) = dispatch_grid(count, WORKGROUP_SIZE, gpu.report.max_compute_workgroups_per_dimension);
    let params: [u32; 4] = [count, groups_x * WORKGROUP_SIZE, 0, 0];
    let params_buffer = upload_buffer(device, &gpu.queue, "grey params", bytemuck::cast_slice(&params), wgpu::BufferUsages::UNIFORM);
    let input = upload_buffer(device, &gpu.queue, "grey input", rgba, wgpu::BufferUsages::STORAGE);
    let output = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("grey output"),
        size: out_size,
        usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
        mapped_at_creation: false,
    });
    let module = shaders::module(device, "rgba_to_grey", shaders::RGBA_TO_GREY);
    let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some("rgba_to_grey"),
        layout: None,
        module: &module,
        entry_point: Some("main"),
        compilation_options: Default::default(),
        cache: None,
    });
    let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("rgba_to_grey"),
        layout: &pipeline.get_bind_group_layout(0),
        entries: &[
            wgpu::BindGroupEntry { binding: 0, resource: params_buffer.as_entire_binding() },
            wgpu::BindGroupEntry { binding: 1, resource: input.as_entire_binding() },
            wgpu::BindGroupEntry { binding: 2, resource: output.as_entire_binding() },
        ],
    });
    let mut encoder = device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("rgba_to_grey") });
    {
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("rgba_to_grey"), timestamp_writes: None });
        pass.set_pipeline(&pipeline);
        pass.set_bind_group(0, &bind_group, &[]);
        pass.dispatch_workgroups(groups_x, groups_y, 1);
    }
    gpu.queue.submit([encoder.finish()]);
    scope.check("RGBA to grey").await?;
    let bytes = readback::read_buffer(device, &gpu.queue, &output, out_size).await?;
    Ok(bytemuck::cast_slice(&bytes).to_vec())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn luma_of_white_black_and_primaries() {
        assert!((luma(255, 255, 255) - 1.0).abs() < 1e-6);
        assert_eq!(luma(0, 0, 0), 0.0);
        assert!((luma(255, 0, 0) - 0.299).abs() < 1e-6);
        assert!((luma(0, 0, 255) - 0.114).abs() < 1e-6);
    }
}
