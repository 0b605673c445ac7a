//! Every GPU kernel against its CPU twin, natively (lavapipe in CI).
//! Without an adapter these tests skip loudly, unless INSTANT3D_REQUIRE_GPU=1
//! (set by `cargo xtask test`), where a missing adapter is a failure.
#![cfg(not(target_arch = "wasm32"))]

mod common;

use instant3d::gpu::GpuContext;

fn gpu_or_skip(test: &str) -> Option<GpuContext> {
    match pollster::block_on(GpuContext::request()) {
        Ok(gpu) => {
            eprintln!("{test}: running on {}", gpu.report);
            Some(gpu)
        }
        Err(err) if std::env::var("INSTANT3D_REQUIRE_GPU").as_deref() == Ok("1") => {
            panic!("{test}: INSTANT3D_REQUIRE_GPU=1 but {err} (install mesa-vulkan-drivers: `cargo xtask setup`)")
        }
        Err(err) => {
            eprintln!("SKIPPED {test}: {err}");
            None
        }
    }
}

#[test]
fn grey_kernel_matches_cpu_twin() {
    if let Some(gpu) = gpu_or_skip("grey_kernel_matches_cpu_twin") {
        pollster::block_on(common::check_grey_parity(&gpu));
    }
}

#[test]
fn point_splat_matches_cpu_twin() {
    if let Some(gpu) = gpu_or_skip("point_splat_matches_cpu_twin") {
        pollster::block_on(common::check_point_splat_parity(&gpu));
    }
}

#[test]
fn descriptor_matcher_matches_cpu_twin() {
    if let Some(gpu) = gpu_or_skip("descriptor_matcher_matches_cpu_twin") {
        pollster::block_on(common::check_matcher_parity(&gpu));
    }
}

#[test]
fn a_broken_kernel_is_a_reported_error_not_a_panic() {
    if let Some(gpu) = gpu_or_skip("a_broken_kernel_is_a_reported_error_not_a_panic") {
        let scope = instant3d::gpu::ErrorScope::push(&gpu.device);
        let _module = instant3d::gpu::shaders::module(
            &gpu.device,
            "broken",
            "@compute @workgroup_size(1) fn main() { let active = 1u; }",
        );
        let err = pollster::block_on(scope.check("a broken kernel")).unwrap_err();
        assert_eq!(err.kind(), "gpu");
        assert!(err.to_string().contains("a broken kernel"), "{err}");
        // The device still works afterwards.
        pollster::block_on(common::check_grey_parity(&gpu));
    }
}

#[test]
fn sift_scale_space_matches_cpu_twin() {
    if let Some(gpu) = gpu_or_skip("sift_scale_space_matches_cpu_twin") {
        pollster::block_on(common::check_sift_parity(&gpu));
    }
}
