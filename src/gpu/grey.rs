//! RGBA8 to grey: the first kernel, and the pattern every later one follows:
//! a CPU twin, a GPU launcher taking a [`GpuContext`], and a parity test.

use super::{dispatch_grid, output_buffer, readback, run_kernel, shaders, upload_buffer, GpuContext};
use crate::error::{Error, Result};

const WORKGROUP_SIZE: u32 = 64;

/// The CPU twin lives with the image types in `io` (photo intake makes grey
/// copies without a GPU); it is the exact formula of `shaders/rgba_to_grey.wgsl`.
pub use crate::io::image::{luma, rgba_to_grey as rgba_to_grey_cpu};

/// GPU version of [`rgba_to_grey_cpu`].
pub async fn rgba_to_grey_gpu(gpu: &GpuContext, rgba: &[u8]) -> Result<Vec<f32>> {
    if !rgba.len().is_multiple_of(4) || rgba.is_empty() {
        return Err(Error::InvalidInput { detail: format!("RGBA data of {} bytes is not whole pixels", rgba.len()) });
    }
    let count = (rgba.len() / 4) as u32;
    let out_size = count as u64 * 4;
    if out_size > gpu.report.max_storage_buffer_binding_size {
        return Err(Error::Gpu { detail: format!("an image of {count} pixels exceeds this GPU's buffer limit") });
    }
    let device = &gpu.device;
    let groups = dispatch_grid(count, WORKGROUP_SIZE, gpu.report.max_compute_workgroups_per_dimension);
    let params: [u32; 4] = [count, groups.0 * WORKGROUP_SIZE, 0, 0];
    let params_buffer =
        upload_buffer(device, &gpu.queue, "grey params", bytemuck::cast_slice(&params), wgpu::BufferUsages::UNIFORM);
    let input = upload_buffer(device, &gpu.queue, "grey input", rgba, wgpu::BufferUsages::STORAGE);
    let output = output_buffer(device, "grey output", out_size);
    run_kernel(gpu, "rgba_to_grey", shaders::RGBA_TO_GREY, &[&params_buffer, &input, &output], groups).await?;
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
