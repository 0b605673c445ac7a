//! The NeRF's WGSL kernels against their CPU twins in `instant3d::nerf`,
//! natively on lavapipe (the checks are in tests/common/nerf_parity.rs, which
//! the browser suite runs too). Every test runs on a device created with
//! WebGPU's default limits (`wgpu::Limits::default()`: 8 storage buffers a
//! stage, 128 MiB a binding, 16384 bytes of workgroup memory, ...), what
//! every WebGPU adapter guarantees, so passing here also shows the kernels
//! fit any browser's WebGPU. Without an adapter the tests skip
//! loudly, unless INSTANT3D_REQUIRE_GPU=1, where that is a failure.
#![cfg(not(target_arch = "wasm32"))]

mod common;

use common::nerf_parity::{self, sphere_options};
use instant3d::gpu::{AdapterReport, GpuContext};
use instant3d::nerf::gpu::{self as nerf_gpu, NerfKernels};
use instant3d::nerf::hash_grid::HashGridOptions;

/// A device on the default adapter limited to WebGPU's defaults.
fn webgpu_gpu_or_skip(test: &str) -> Option<(GpuContext, NerfKernels)> {
    let required = std::env::var("INSTANT3D_REQUIRE_GPU").as_deref() == Ok("1");
    let full = match pollster::block_on(GpuContext::request()) {
        Ok(gpu) => gpu,
        Err(err) if required => {
            panic!("{test}: INSTANT3D_REQUIRE_GPU=1 but {err} (install mesa-vulkan-drivers: `cargo xtask setup`)")
        }
        Err(err) => {
            eprintln!("SKIPPED {test}: {err}");
            return None;
        }
    };
    let limits = wgpu::Limits::default();
    let (device, queue) = pollster::block_on(full.adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some("webgpu defaults"),
        required_limits: limits.clone(),
        ..Default::default()
    }))
    .expect("an adapter offers at least WebGPU's defaults");
    let report = AdapterReport {
        max_buffer_size: limits.max_buffer_size,
        max_storage_buffer_binding_size: limits.max_storage_buffer_binding_size,
        max_compute_workgroups_per_dimension: limits.max_compute_workgroups_per_dimension,
        ..full.report.clone()
    };
    eprintln!("{test}: running on {report} with WebGPU's default limits");
    let gpu = GpuContext { instance: full.instance, adapter: full.adapter, device, queue, report };
    let kernels = pollster::block_on(NerfKernels::new(&gpu)).expect("the NeRF kernels compile within WebGPU's limits");
    Some((gpu, kernels))
}

#[test]
fn hash_encoding_forward_and_fixed_point_backward_match_cpu() {
    let Some((gpu, kernels)) = webgpu_gpu_or_skip("hash_encoding_forward_and_fixed_point_backward_match_cpu") else {
        return;
    };
    pollster::block_on(nerf_parity::hash_encoding_forward_and_fixed_point_backward_match_cpu(&gpu, &kernels));
}

#[test]
fn mlp_forward_and_backward_match_cpu() {
    let Some((gpu, kernels)) = webgpu_gpu_or_skip("mlp_forward_and_backward_match_cpu") else { return };
    pollster::block_on(nerf_parity::mlp_forward_and_backward_match_cpu(&gpu, &kernels));
}

#[test]
fn ray_generation_and_occupancy_sampler_match_cpu() {
    let Some((gpu, kernels)) = webgpu_gpu_or_skip("ray_generation_and_occupancy_sampler_match_cpu") else { return };
    pollster::block_on(nerf_parity::ray_generation_and_occupancy_sampler_match_cpu(&gpu, &kernels));
}

#[test]
fn ray_draws_match_cpu() {
    let Some((gpu, kernels)) = webgpu_gpu_or_skip("ray_draws_match_cpu") else { return };
    pollster::block_on(nerf_parity::ray_draws_match_cpu(&gpu, &kernels));
}

#[test]
fn batch_scan_matches_cpu() {
    let Some((gpu, kernels)) = webgpu_gpu_or_skip("batch_scan_matches_cpu") else { return };
    pollster::block_on(nerf_parity::batch_scan_matches_cpu(&gpu, &kernels));
}

#[test]
fn occupancy_draws_match_cpu() {
    let Some((gpu, kernels)) = webgpu_gpu_or_skip("occupancy_draws_match_cpu") else { return };
    pollster::block_on(nerf_parity::occupancy_draws_match_cpu(&gpu, &kernels));
}

#[test]
fn compositing_loss_and_backward_match_cpu() {
    let Some((gpu, kernels)) = webgpu_gpu_or_skip("compositing_loss_and_backward_match_cpu") else { return };
    pollster::block_on(nerf_parity::compositing_loss_and_backward_match_cpu(&gpu, &kernels));
}

#[test]
fn adam_matches_cpu() {
    let Some((gpu, kernels)) = webgpu_gpu_or_skip("adam_matches_cpu") else { return };
    pollster::block_on(nerf_parity::adam_matches_cpu(&gpu, &kernels));
}

#[test]
fn occupancy_update_matches_cpu() {
    let Some((gpu, kernels)) = webgpu_gpu_or_skip("occupancy_update_matches_cpu") else { return };
    pollster::block_on(nerf_parity::occupancy_update_matches_cpu(&gpu, &kernels));
}

#[test]
fn a_short_gpu_training_run_reaches_the_cpu_psnr() {
    let Some((gpu, kernels)) = webgpu_gpu_or_skip("a_short_gpu_training_run_reaches_the_cpu_psnr") else { return };
    pollster::block_on(nerf_parity::a_short_gpu_training_run_reaches_the_cpu_psnr(&gpu, &kernels));
}

#[test]
fn cascaded_gpu_training_learns_and_renders_like_the_cpu() {
    let Some((gpu, kernels)) = webgpu_gpu_or_skip("cascaded_gpu_training_learns_and_renders_like_the_cpu") else {
        return;
    };
    pollster::block_on(nerf_parity::cascaded_gpu_training_learns_and_renders_like_the_cpu(&gpu, &kernels));
}

#[test]
fn the_adapter_gets_a_table_that_fits_and_the_bench_reports_throughput() {
    use instant3d::nerf::SceneBox;
    let Some((gpu, _)) = webgpu_gpu_or_skip("the_adapter_gets_a_table_that_fits_and_the_bench_reports_throughput")
    else {
        return;
    };
    // The full adapter's limits, and the WebGPU-default device's (what every browser guarantees).
    let full = pollster::block_on(GpuContext::request()).unwrap();
    let wish = HashGridOptions { log2_table_size: 19, ..Default::default() };
    for (name, report) in [("adapter", &full.report), ("WebGPU default", &gpu.report)] {
        let choice = nerf_gpu::limits::choose_table_size(report, &wish, 512 << 20).unwrap();
        println!("table for the {name} limits ({report}): {choice}");
        assert!(choice.largest_binding <= report.max_storage_buffer_binding_size);
        assert!(choice.log2_table_size >= 17, "{choice}");
    }
    let origin = nalgebra::Vector3::zeros();
    let views = nerf_parity::sphere_views(6);
    let options = instant3d::nerf::TrainOptions { rays_per_batch: 64, ..sphere_options() };
    let report =
        pollster::block_on(nerf_gpu::bench::bench(&gpu, &options, SceneBox::new(origin, 2.0).unwrap(), views, 3))
            .unwrap();
    println!(
        "GPU bench on {}: {:.0} samples/s, {:.0} rays/s over {} steps, stages {:?}",
        report.adapter, report.samples_per_second, report.rays_per_second, report.steps, report.stages
    );
    assert_eq!(report.rays, 2 * 64);
    assert!(report.samples > 0 && report.samples_per_second > 0.0 && report.last_loss.is_finite());
    assert_eq!(report.stages.len(), nerf_gpu::trainer::STAGES.len());
}
