//! The NeRF's WGSL kernels against their CPU twins in `instant3d::nerf`,
//! natively on lavapipe. Every test runs on a device created with wgpu's
//! *downlevel default* limits (4 storage buffers a stage, 16352 bytes of
//! workgroup memory, ...), so passing here also shows the kernels fit the
//! limits a browser's WebGPU guarantees. Without an adapter the tests skip
//! loudly, unless INSTANT3D_REQUIRE_GPU=1, where that is a failure.
#![cfg(not(target_arch = "wasm32"))]

use instant3d::gpu::{AdapterReport, GpuContext};
use instant3d::nerf::field::{view_encoding, Field, FieldOptions};
use instant3d::nerf::gpu::{self as nerf_gpu, NerfKernels};
use instant3d::nerf::hash_grid::HashGridOptions;
use instant3d::nerf::occupancy::{OccupancyGrid, OccupancyOptions};
use instant3d::nerf::render::{composite, composite_backward, march_ray, MarchOptions, Ray, RayScratch};
use instant3d::synthetic::rng::Rng;

/// A device on the default adapter limited to wgpu's downlevel defaults.
fn downlevel_gpu_or_skip(test: &str) -> Option<(GpuContext, NerfKernels)> {
    let required = std::env::var("INSTANT3D_REQUIRE_GPU").as_deref() == Ok("1");
    let full = match pollster::block_on(GpuContext::request()) {
        Ok(gpu) => gpu,
        Err(err) if required => panic!("{test}: INSTANT3D_REQUIRE_GPU=1 but {err} (install mesa-vulkan-drivers: `cargo xtask setup`)"),
        Err(err) => {
            eprintln!("SKIPPED {test}: {err}");
            return None;
        }
    };
    let limits = wgpu::Limits::downlevel_defaults();
    let (device, queue) = pollster::block_on(full.adapter.request_device(&wgpu::DeviceDescriptor { label: Some("downlevel"), required_limits: limits.clone(), ..Default::default() }))
        .expect("an adapter offers at least the downlevel defaults");
    let report = AdapterReport {
        max_buffer_size: limits.max_buffer_size,
        max_storage_buffer_binding_size: limits.max_storage_buffer_binding_size as u64,
        max_compute_workgroups_per_dimension: limits.max_compute_workgroups_per_dimension,
        ..full.report.clone()
    };
    eprintln!("{test}: running on {report} with downlevel default limits");
    let gpu = GpuContext { instance: full.instance, adapter: full.adapter, device, queue, report };
    let kernels = pollster::block_on(NerfKernels::new(&gpu)).expect("the NeRF kernels compile within downlevel limits");
    Some((gpu, kernels))
}

/// A small field with dense and hashed levels and table entries of order 1
/// (the 1e-4 init would hide interpolation errors).
fn test_field(seed: u64) -> Field {
    let options = FieldOptions { grid: HashGridOptions { levels: 8, log2_table_size: 12, base_resolution: 4, finest_resolution: 96 }, seed };
    let mut field = Field::new(&options).unwrap();
    let mut rng = Rng::new(seed + 100);
    for v in &mut field.grid.table {
        *v = rng.uniform(-1.0, 1.0) as f32;
    }
    field
}

fn random_points(n: usize, rng: &mut Rng) -> Vec<[f32; 3]> {
    let mut points: Vec<[f32; 3]> = (0..n).map(|_| [0; 3].map(|_| rng.next_f64() as f32)).collect();
    // The faces and corners of the cube, where clamping and the last cell matter.
    points.extend([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [1.0, 0.5, 0.0], [0.999_999, 1e-7, 0.5]]);
    points
}

fn random_dirs(n: usize, rng: &mut Rng) -> Vec<[f32; 3]> {
    (0..n)
        .map(|_| {
            let z = rng.uniform(-1.0, 1.0);
            let phi = rng.uniform(0.0, std::f64::consts::TAU);
            let r = (1.0 - z * z).sqrt();
            [(r * phi.cos()) as f32, (r * phi.sin()) as f32, z as f32]
        })
        .collect()
}

fn worst_abs(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

fn max_abs(a: &[f32]) -> f32 {
    a.iter().fold(0.0f32, |m, x| m.max(x.abs()))
}

/// Interpolating 8 entries of order 1: f32 rounding (and fused
/// multiply-adds on the GPU) leave differences of a few 1e-7.
const ENCODING_TOL: f32 = 2e-6;

#[test]
fn hash_encoding_forward_and_fixed_point_backward_match_cpu() {
    let Some((gpu, kernels)) = downlevel_gpu_or_skip("hash_encoding_forward_and_fixed_point_backward_match_cpu") else { return };
    let field = test_field(1);
    assert!(field.grid.dense_levels().iter().any(|d| *d) && field.grid.dense_levels().iter().any(|d| !*d));
    let mut rng = Rng::new(2);
    let points = random_points(2000, &mut rng);
    let dim = field.grid.output_dim();
    let mut cpu = vec![0.0; points.len() * dim];
    for (p, row) in points.iter().zip(cpu.chunks_exact_mut(dim)) {
        field.grid.encode(*p, row);
    }
    let gpu_enc = pollster::block_on(nerf_gpu::field::encode(&gpu, &kernels, &field, &points)).unwrap();
    let worst = worst_abs(&cpu, &gpu_enc);
    println!("hash encoding forward: worst difference {worst:e} over {} values", cpu.len());
    assert!(worst <= ENCODING_TOL, "hash encoding: worst difference {worst}");

    // Backward, at the scale of a training step's gradients (d loss / d
    // encoding of order 1e-4: the mean over a batch shrinks them), so the
    // fixed point's 6e-8 quantum is visible if it is too coarse.
    for magnitude in [1.0f32, 1e-4] {
        let d: Vec<f32> = (0..points.len() * dim).map(|_| rng.uniform(-1.0, 1.0) as f32 * magnitude).collect();
        let mut cpu_grad = vec![0.0; field.grid.num_params()];
        let mut abs_sum = vec![0.0f32; field.grid.num_params()];
        let d_abs: Vec<f32> = d.iter().map(|x| x.abs()).collect();
        for (i, p) in points.iter().enumerate() {
            field.grid.backward(*p, &d[i * dim..(i + 1) * dim], &mut cpu_grad);
            field.grid.backward(*p, &d_abs[i * dim..(i + 1) * dim], &mut abs_sum);
        }
        let gpu_grad = pollster::block_on(nerf_gpu::field::encode_backward(&gpu, &kernels, &field, &points, &d)).unwrap();
        let touched = cpu_grad.iter().filter(|g| **g != 0.0).count();
        assert!(touched > 5000, "only {touched} entries touched");
        // Per entry: f32 summation-order error ~1e-6 of the sum of |contributions|,
        // plus at most half a quantum (3e-8) per contribution (<= ~50 here).
        let mut worst_excess = 0.0f32;
        let mut worst = 0.0f32;
        for i in 0..cpu_grad.len() {
            let diff = (cpu_grad[i] - gpu_grad[i]).abs();
            let allowed = 2e-6 * abs_sum[i] + 50.0 * 0.5 / nerf_gpu::field::HASH_GRAD_SCALE;
            worst = worst.max(diff);
            worst_excess = worst_excess.max(diff / allowed);
        }
        let rel = worst / max_abs(&cpu_grad);
        println!("hash backward at |d| ~ {magnitude:e}: worst difference {worst:e} ({rel:e} of the largest gradient), {:.2} of the tolerance", worst_excess);
        assert!(worst_excess <= 1.0, "hash backward at {magnitude}: worst difference {worst} exceeds the tolerance by {worst_excess}x");
        // Relative to the largest gradient: f32 order effects at order-1
        // gradients (~1e-6); at 1e-4 the quantum (6e-8 against contributions
        // of ~1e-5) dominates, measured 1.9e-3.
        let rel_tol = if magnitude >= 1.0 { 1e-5 } else { 5e-3 };
        assert!(rel < rel_tol, "hash backward at {magnitude}: relative error {rel}");
    }
}

#[test]
fn mlp_forward_and_backward_match_cpu() {
    let Some((gpu, kernels)) = downlevel_gpu_or_skip("mlp_forward_and_backward_match_cpu") else { return };
    let field = test_field(3);
    let mut rng = Rng::new(4);
    let points = random_points(600, &mut rng);
    let dirs = random_dirs(points.len(), &mut rng);
    let mut record = vec![0.0; field.record_len()];
    let cpu: Vec<(f32, [f32; 3])> = points.iter().zip(&dirs).map(|(p, d)| field.forward(*p, &view_encoding(*d), &mut record)).collect();
    let gpu_out = pollster::block_on(nerf_gpu::mlp::forward(&gpu, &kernels, &field, &points, &dirs)).unwrap();
    let (mut worst_sigma, mut worst_rgb) = (0.0f32, 0.0f32);
    for ((cs, crgb), (gs, grgb)) in cpu.iter().zip(&gpu_out) {
        worst_sigma = worst_sigma.max((cs - gs).abs() / cs.max(1e-3));
        worst_rgb = worst_rgb.max(worst_abs(crgb, grgb));
    }
    println!("MLP forward: sigma worst relative difference {worst_sigma:e}, rgb worst {worst_rgb:e}");
    // Sums of 32-64 products of order 1 in f32: ~1e-6 relative; through exp
    // (log-density of order 1-5) that stays ~1e-5 relative.
    assert!(worst_sigma <= 2e-5, "sigma: {worst_sigma}");
    assert!(worst_rgb <= 2e-6, "rgb: {worst_rgb}");
    // Densities and colours vary, so the check is not on a constant.
    assert!(cpu.iter().map(|c| c.0).fold(0.0f32, f32::max) > 2.0 * cpu.iter().map(|c| c.0).fold(f32::MAX, f32::min));

    // Backward through both MLPs and the hash encoding, summed over samples.
    let d_out: Vec<[f32; 4]> = (0..points.len()).map(|_| [0; 4].map(|_| rng.uniform(-1.0, 1.0) as f32 * 1e-2)).collect();
    let mut grads = field.zero_grads();
    for (i, (p, d)) in points.iter().zip(&dirs).enumerate() {
        field.forward(*p, &view_encoding(*d), &mut record);
        field.backward(*p, &record, d_out[i][0], [d_out[i][1], d_out[i][2], d_out[i][3]], &mut grads);
    }
    let gpu_grads = pollster::block_on(nerf_gpu::mlp::backward(&gpu, &kernels, &field, &points, &dirs, &d_out)).unwrap();
    let layout = nerf_gpu::field::ParamLayout::of(&field);
    for (name, cpu_part, gpu_part) in [
        ("table", &grads.grid[..], &gpu_grads[..layout.density_offset]),
        ("density MLP", &grads.density[..], &gpu_grads[layout.density_offset..layout.colour_offset]),
        ("colour MLP", &grads.colour[..], &gpu_grads[layout.colour_offset..]),
    ] {
        let worst = worst_abs(cpu_part, gpu_part);
        let scale = max_abs(cpu_part);
        println!("{name} gradient: worst difference {worst:e}, {:e} of the largest ({scale:e})", worst / scale);
        assert!(scale > 1e-4, "{name}: gradients too small to compare");
        // 600 samples summed in another order, each through 3-5 layers of
        // f32 sums: ~1e-5 of the largest; the table adds the fixed-point quantum.
        assert!(worst <= 1e-4 * scale, "{name}: worst difference {worst} against largest {scale}");
    }
}
