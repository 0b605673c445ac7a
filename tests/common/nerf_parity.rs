//! The NeRF kernels' parity checks against their CPU twins, shared by the
//! native suite (tests/gpu_nerf.rs, on lavapipe with WebGPU's default limits) and
//! the browser suite (tests/web.rs, on the browser's WebGPU): each takes a
//! device and the compiled kernels and asserts the stated tolerances.
#![allow(dead_code)]

use instant3d::gpu::GpuContext;
use instant3d::nerf::field::{view_encoding, Field, FieldOptions};
use instant3d::nerf::gpu::{self as nerf_gpu, NerfKernels};
use instant3d::nerf::hash_grid::{HashGridOptions, TableGrads};
use instant3d::nerf::occupancy::{OccupancyGrid, OccupancyOptions};
use instant3d::nerf::render::{composite, composite_backward, march_ray, MarchOptions, Ray, RayScratch};
use instant3d::synthetic::rng::Rng;

/// Seconds since it was made (the browser has no `Instant`).
struct Clock(f64);

impl Clock {
    fn now() -> Self {
        Clock(Self::millis())
    }
    fn seconds(&self) -> f64 {
        (Self::millis() - self.0) / 1000.0
    }
    #[cfg(not(target_arch = "wasm32"))]
    fn millis() -> f64 {
        use std::sync::OnceLock;
        static START: OnceLock<std::time::Instant> = OnceLock::new();
        START.get_or_init(std::time::Instant::now).elapsed().as_secs_f64() * 1000.0
    }
    #[cfg(target_arch = "wasm32")]
    fn millis() -> f64 {
        js_sys::Date::now()
    }
}

/// A small field with dense and hashed levels and table entries of order 1
/// (the 1e-4 init would hide interpolation errors).
fn test_field(seed: u64) -> Field {
    test_field_with_levels(seed, 8)
}

fn test_field_with_levels(seed: u64, levels: usize) -> Field {
    let options = FieldOptions {
        grid: HashGridOptions { levels, log2_table_size: 12, base_resolution: 4, finest_resolution: 96 },
        seed,
    };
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

pub async fn hash_encoding_forward_and_fixed_point_backward_match_cpu(gpu: &GpuContext, kernels: &NerfKernels) {
    let field = test_field(1);
    assert!(field.grid.dense_levels().iter().any(|d| *d) && field.grid.dense_levels().iter().any(|d| !*d));
    let mut rng = Rng::new(2);
    let points = random_points(2000, &mut rng);
    let dim = field.grid.output_dim();
    let mut cpu = vec![0.0; points.len() * dim];
    for (p, row) in points.iter().zip(cpu.chunks_exact_mut(dim)) {
        field.grid.encode(*p, row);
    }
    let gpu_enc = nerf_gpu::field::encode(gpu, kernels, &field, &points).await.unwrap();
    let worst = worst_abs(&cpu, &gpu_enc);
    println!("hash encoding forward: worst difference {worst:e} over {} values", cpu.len());
    assert!(worst <= ENCODING_TOL, "hash encoding: worst difference {worst}");

    // Backward, at the scale of a training step's gradients (d loss / d
    // encoding of order 1e-4: the mean over a batch shrinks them), so the
    // fixed point's 6e-8 quantum is visible if it is too coarse.
    for magnitude in [1.0f32, 1e-4] {
        let d: Vec<f32> = (0..points.len() * dim).map(|_| rng.uniform(-1.0, 1.0) as f32 * magnitude).collect();
        let mut cpu_grads = TableGrads::new(field.grid.num_params());
        let mut abs_sums = TableGrads::new(field.grid.num_params());
        let d_abs: Vec<f32> = d.iter().map(|x| x.abs()).collect();
        for (i, p) in points.iter().enumerate() {
            field.grid.backward(*p, &d[i * dim..(i + 1) * dim], &mut cpu_grads);
            field.grid.backward(*p, &d_abs[i * dim..(i + 1) * dim], &mut abs_sums);
        }
        let (cpu_grad, abs_sum) = (cpu_grads.values(), abs_sums.values());
        let gpu_grad = nerf_gpu::field::encode_backward(gpu, kernels, &field, &points, &d).await.unwrap();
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
        let rel = worst / max_abs(cpu_grad);
        println!("hash backward at |d| ~ {magnitude:e}: worst difference {worst:e} ({rel:e} of the largest gradient), {:.2} of the tolerance", worst_excess);
        assert!(
            worst_excess <= 1.0,
            "hash backward at {magnitude}: worst difference {worst} exceeds the tolerance by {worst_excess}x"
        );
        // Relative to the largest gradient: f32 order effects at order-1
        // gradients (~1e-6); at 1e-4 the quantum (6e-8 against contributions
        // of ~1e-5) dominates, measured 1.9e-3.
        let rel_tol = if magnitude >= 1.0 { 1e-5 } else { 5e-3 };
        assert!(rel < rel_tol, "hash backward at {magnitude}: relative error {rel}");
    }
}

pub async fn mlp_forward_and_backward_match_cpu(gpu: &GpuContext, kernels: &NerfKernels) {
    // 8 levels (an encoding of 16), and 5 (10: not a whole number of the
    // weight-gradient kernel's blocks of 8 inputs).
    for levels in [8, 5] {
        check_mlp_parity(gpu, kernels, &test_field_with_levels(3, levels)).await;
    }
}

async fn check_mlp_parity(gpu: &GpuContext, kernels: &NerfKernels, field: &Field) {
    let (gpu, kernels) = (gpu.clone(), kernels);
    let mut rng = Rng::new(4);
    // 2,100 samples: three chunks of the weight gradients (the last partial)
    // and a last workgroup of 52.
    let points = random_points(2100, &mut rng);
    let dirs = random_dirs(points.len(), &mut rng);
    let mut record = vec![0.0; field.record_len()];
    let cpu: Vec<(f32, [f32; 3])> =
        points.iter().zip(&dirs).map(|(p, d)| field.forward(*p, &view_encoding(*d), &mut record)).collect();
    let gpu_out = nerf_gpu::mlp::forward(&gpu, kernels, field, &points, &dirs).await.unwrap();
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
    // Samples 128..320 (three whole workgroups) and every 7th have no
    // gradient, as unused slots do: the groups skip the network, the rest
    // mix live and dead samples.
    let d_out: Vec<[f32; 4]> = (0..points.len())
        .map(|i| {
            let row = [0; 4].map(|_| rng.uniform(-1.0, 1.0) as f32 * 1e-2);
            if (128..320).contains(&i) || i % 7 == 3 {
                [0.0; 4]
            } else {
                row
            }
        })
        .collect();
    let mut grads = field.zero_grads();
    for (i, (p, d)) in points.iter().zip(&dirs).enumerate() {
        field.forward(*p, &view_encoding(*d), &mut record);
        field.backward(*p, &record, d_out[i][0], [d_out[i][1], d_out[i][2], d_out[i][3]], &mut grads);
    }
    let gpu_grads = nerf_gpu::mlp::backward(&gpu, kernels, field, &points, &dirs, &d_out).await.unwrap();
    let layout = nerf_gpu::field::ParamLayout::of(field);
    for (name, cpu_part, gpu_part) in [
        ("table", grads.grid.values(), &gpu_grads[..layout.density_offset]),
        ("density MLP", &grads.density[..], &gpu_grads[layout.density_offset..layout.colour_offset]),
        ("colour MLP", &grads.colour[..], &gpu_grads[layout.colour_offset..]),
    ] {
        let worst = worst_abs(cpu_part, gpu_part);
        let scale = max_abs(cpu_part);
        println!("{name} gradient: worst difference {worst:e}, {:e} of the largest ({scale:e})", worst / scale);
        assert!(scale > 1e-4, "{name}: gradients too small to compare");
        // 2,100 samples summed in another order, each through 3-5 layers of
        // f32 sums: ~1e-5 of the largest; the table adds the fixed-point quantum.
        assert!(worst <= 1e-4 * scale, "{name}: worst difference {worst} against largest {scale}");
    }
}

fn ring_views(
    n: usize,
) -> (Vec<(instant3d::geometry::Camera, instant3d::geometry::Rigid3)>, instant3d::nerf::SceneBox) {
    let camera = instant3d::geometry::Camera::pinhole(40.0, 42.0, 16.5, 15.5, 32, 32);
    let centre = nalgebra::Vector3::new(0.2, -0.1, 0.3);
    let poses = instant3d::synthetic::scene::camera_ring(n, 3.0, 1.0, &centre);
    let scene = instant3d::nerf::SceneBox::new(centre, 2.5).unwrap();
    (poses.into_iter().map(|p| (camera.clone(), p)).collect(), scene)
}

pub async fn ray_generation_and_occupancy_sampler_match_cpu(gpu: &GpuContext, kernels: &NerfKernels) {
    let (views, scene) = ring_views(5);
    let rows: Vec<_> = views.iter().map(|(c, p)| nerf_gpu::march::view_rows(c, p, &scene).unwrap()).collect();
    let mut rng = Rng::new(5);
    let jobs: Vec<nerf_gpu::march::RayJob> = (0..500)
        .map(|_| nerf_gpu::march::RayJob {
            pixel: [rng.uniform(0.0, 32.0) as f32, rng.uniform(0.0, 32.0) as f32],
            view: rng.below(5) as u32,
            jitter: rng.next_f64() as f32,
            background: [0.0; 3],
            target: [0.0; 3],
        })
        .collect();
    let gpu_rays = nerf_gpu::march::generate_rays(gpu, kernels, &rows, &jobs).await.unwrap();
    let cpu_rays: Vec<Ray> = jobs
        .iter()
        .map(|j| {
            let (camera, pose) = &views[j.view as usize];
            scene.ray_through_pixel(camera, pose, nalgebra::Vector2::new(j.pixel[0] as f64, j.pixel[1] as f64))
        })
        .collect();
    let worst = cpu_rays
        .iter()
        .zip(&gpu_rays)
        .map(|(c, g)| worst_abs(&c.origin, &g.origin).max(worst_abs(&c.dir, &g.dir)))
        .fold(0.0, f32::max);
    println!("ray generation: worst difference {worst:e}");
    // f32 pinhole maths against the CPU's f64: a few ulp of order-1 values.
    assert!(worst <= 2e-6, "rays: worst difference {worst}");

    // A ball of density in a 32^3 occupancy grid; the sampler must skip the rest.
    let mut grid =
        OccupancyGrid::new(&OccupancyOptions { resolution: 32, warmup_steps: 1, ..Default::default() }).unwrap();
    let ball = |p: [f32; 3]| if p.iter().map(|x| (x - 0.5) * (x - 0.5)).sum::<f32>() < 0.09 { 50.0 } else { 0.0 };
    grid.maybe_update(0, &ball, 0.01, &mut rng, 1);
    let occupied = grid.occupied_fraction();
    assert!((0.05..0.3).contains(&occupied), "ball occupies {occupied}");
    let field = Field::new(&FieldOptions {
        grid: HashGridOptions { levels: 4, log2_table_size: 10, base_resolution: 4, finest_resolution: 32 },
        seed: 1,
    })
    .unwrap();
    let march =
        MarchOptions { step: 3f32.sqrt() / 128.0, max_samples: 300, min_transmittance: 1e-4, ..Default::default() };
    let jitters: Vec<f32> = jobs.iter().map(|j| j.jitter).collect();
    let (same, total, worst) = check_sampler(gpu, kernels, &field, &grid, &march, &cpu_rays, &jitters, 30).await;
    println!("sampler: {same} of {} rays with the same samples ({total} samples), worst position or step difference {worst:e}", cpu_rays.len());
    // Rays through the ball's middle take ~44 samples, most rays graze or miss it.
    assert!(total > 5 * cpu_rays.len(), "too few samples ({total}): the rays missed the ball");

    // With background: three cascades (the innermost a quarter of the cube)
    // and cone-angle steps, as `TrainOptions::with_aabb_scale` sets them: a
    // dense ball in the middle and a slab of density near one face.
    let options = OccupancyOptions { resolution: 32, cascades: 3, warmup_steps: 1, ..Default::default() };
    let mut grid = OccupancyGrid::new(&options).unwrap();
    let scene_density = |p: [f32; 3]| {
        let r2 = p.iter().map(|x| (x - 0.5) * (x - 0.5)).sum::<f32>();
        if r2 < 0.08 * 0.08 || p[0] < 0.15 {
            50.0
        } else {
            0.0
        }
    };
    grid.maybe_update(0, &scene_density, 0.01, &mut rng, 1);
    let march = MarchOptions {
        step: 3f32.sqrt() / 512.0,
        max_step: 3f32.sqrt() / 128.0,
        cone_angle: 1.0 / 256.0,
        max_samples: 600,
        min_transmittance: 1e-4,
        contraction: None,
        near: 0.0,
    };
    let (same, total, worst) = check_sampler(gpu, kernels, &field, &grid, &march, &cpu_rays, &jitters, 20).await;
    println!(
        "sampler with 3 cascades and cone steps: {same} of {} rays alike ({total} samples), worst difference {worst:e}",
        cpu_rays.len()
    );
    assert!(total > 5 * cpu_rays.len(), "too few samples ({total}) with cascades");

    // A near distance, with every other ray starting inside the ball in the
    // middle (a camera in the room): those start 0.1 out, a little before
    // they leave the ball, on the GPU as on the CPU.
    let near = MarchOptions { near: 0.1, ..march.clone() };
    let rays: Vec<Ray> = cpu_rays
        .iter()
        .enumerate()
        .map(
            |(i, r)| if i % 2 == 0 { Ray { origin: [0, 1, 2].map(|k| 0.5 - 0.05 * r.dir[k]), dir: r.dir } } else { *r },
        )
        .collect();
    let (same, total, worst) = check_sampler(gpu, kernels, &field, &grid, &near, &rays, &jitters, 20).await;
    println!(
        "sampler with a near distance: {same} of {} rays alike ({total} samples), worst difference {worst:e}",
        rays.len()
    );
    let mut scratch = RayScratch::default();
    // Without it those rays sample from their origin; with it not before 0.1.
    let (mut closer, mut first) = (0, f32::INFINITY);
    for (ray, jitter) in rays.iter().zip(&jitters).step_by(2) {
        march_ray(&field, &grid, ray, &march, *jitter, [0.0; 3], &mut scratch);
        closer += scratch.ts.first().is_some_and(|&t| t < 0.1) as usize;
        march_ray(&field, &grid, ray, &near, *jitter, [0.0; 3], &mut scratch);
        first = first.min(scratch.ts.first().copied().unwrap_or(f32::INFINITY));
    }
    assert!(
        first >= 0.1 && closer > 0,
        "with the near distance rays from inside start at {first}; without it {closer} start closer"
    );
}

/// Marches `rays` on the CPU and on the GPU (both sampler passes and the
/// scan): returns the rays sampled alike, the CPU's samples and the worst
/// position or step difference; asserts that nearly all agree and that
/// some ray takes more than `deep` samples and some none.
#[allow(clippy::too_many_arguments)]
async fn check_sampler(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    field: &Field,
    grid: &OccupancyGrid,
    march: &MarchOptions,
    rays: &[Ray],
    jitters: &[f32],
    deep: usize,
) -> (usize, usize, f32) {
    let spec = nerf_gpu::march::SampleSpec::new(march, &grid.options, march.max_samples as u32);
    let gpu_samples = nerf_gpu::march::sample(gpu, kernels, &spec, grid, rays, jitters).await.unwrap();
    let mut scratch = RayScratch::default();
    let (mut same, mut total_samples, mut worst) = (0, 0, 0.0f32);
    for ((ray, jitter), gpu_rows) in rays.iter().zip(jitters).zip(&gpu_samples) {
        let out = march_ray(field, grid, ray, march, *jitter, [0.0; 3], &mut scratch);
        // This field is nearly transparent, so the CPU never stops early and
        // both must take exactly the same samples.
        assert!(out.transmittance > march.min_transmittance);
        total_samples += scratch.positions.len();
        if scratch.positions.len() == gpu_rows.len() {
            same += 1;
            for ((c, dt), g) in scratch.positions.iter().zip(&scratch.dts).zip(gpu_rows) {
                worst = worst.max(worst_abs(c, &g[..3])).max((dt - g[3]).abs());
            }
        }
    }
    assert!(gpu_samples.iter().any(|s| s.len() > deep) && gpu_samples.iter().any(|s| s.is_empty()));
    // A skip that lands within f32 error of a cell face may differ; on these rays at most 1 % do.
    assert!(same as f64 >= 0.99 * rays.len() as f64, "only {same} of {} rays sampled alike", rays.len());
    assert!(worst <= 2e-5, "sample positions: worst difference {worst}");
    (same, total_samples, worst)
}

/// The GPU's ray draws (`nerf_ray_draw`) against their CPU twin
/// (`draws::draw_ray`, then `SceneBox::ray_through_pixel`): the same photo,
/// pixel, background and jitter bit for bit, and targets fetched from the
/// resident photos, with and without a fixed background.
pub async fn ray_draws_match_cpu(gpu: &GpuContext, kernels: &NerfKernels) {
    let (cameras, scene) = ring_views(4);
    let mut rng = Rng::new(21);
    let views: Vec<instant3d::nerf::TrainView> = cameras
        .iter()
        .enumerate()
        .map(|(i, (camera, pose))| {
            // Photos of different sizes (the camera scaled to each), alpha included.
            let (w, h) = (32 - 4 * i as u32, 32 - 2 * i as u32);
            let camera = camera.scaled(w as f64 / 32.0, w, h);
            let rgba = (0..w * h * 4).map(|_| rng.below(256) as u8).collect();
            instant3d::nerf::TrainView {
                camera,
                cam_from_world: *pose,
                image: instant3d::io::image::DecodedImage { width: w, height: h, rgba },
            }
        })
        .collect();
    let sizes: Vec<(u32, u32)> = views.iter().map(|v| (v.image.width, v.image.height)).collect();
    let texel = |v: usize, x: u32, y: u32| {
        let image = &views[v].image;
        let at = ((y * image.width + x) * 4) as usize;
        [image.rgba[at], image.rgba[at + 1], image.rgba[at + 2], image.rgba[at + 3]]
    };
    for (seed, step, background) in [(3u64, 0u32, None), (1 << 40 | 7, 12345, Some([0.25f32, 0.5, 1.0]))] {
        let n = 700;
        let gpu_rays =
            nerf_gpu::draws::draw_rays(gpu, kernels, &views, &scene, n, seed, step, background).await.unwrap();
        let (mut worst_ray, mut worst_target, mut seen) = (0.0f32, 0.0f32, [false; 4]);
        for (r, g) in gpu_rays.iter().enumerate() {
            let d = nerf_gpu::draws::draw_ray(seed, step, r as u32, &sizes, background, texel);
            seen[d.view as usize] = true;
            let view = &views[d.view as usize];
            let pixel = nalgebra::Vector2::new(d.pixel[0] as f64, d.pixel[1] as f64);
            let ray = scene.ray_through_pixel(&view.camera, &view.cam_from_world, pixel);
            assert_eq!(g[0][3], d.jitter, "ray {r}: jitter");
            assert_eq!(&g[2][..3], &d.background, "ray {r}: background");
            worst_ray = worst_ray.max(worst_abs(&ray.origin, &g[0][..3])).max(worst_abs(&ray.dir, &g[1][..3]));
            worst_target = worst_target.max(worst_abs(&d.target, &g[3][..3]));
        }
        println!("ray draws (seed {seed}, step {step}): worst ray difference {worst_ray:e}, target {worst_target:e}");
        assert!(seen.iter().all(|s| *s), "every photo is drawn from: {seen:?}");
        assert!(worst_ray <= 2e-6, "rays: worst difference {worst_ray}");
        assert!(worst_target <= 1e-6, "targets: worst difference {worst_target}");
    }
}

/// The batch scan (`nerf_batch_scan`) against `compact::pack_spans`: the
/// same first slots, drops and header, including the indirect arguments.
pub async fn batch_scan_matches_cpu(gpu: &GpuContext, kernels: &NerfKernels) {
    use nerf_gpu::compact::{pack_spans, scan};
    let mut rng = Rng::new(22);
    for (n, most, capacity) in [(1000usize, 40u64, 64 * 1024u32), (3000, 200, 128 * 1024), (7, 0, 1024)] {
        let counts: Vec<u32> = (0..n).map(|_| if most == 0 { 0 } else { rng.below(most + 1) as u32 }).collect();
        let (levels, per_chunk) = (16, 1176);
        let (gpu_packed, header) = scan(gpu, kernels, &counts, capacity, levels, per_chunk).await.unwrap();
        let cpu = pack_spans(&counts, capacity);
        assert_eq!(gpu_packed, cpu, "{n} rays of up to {most} samples into {capacity}");
        let chunks = cpu.padded / 1024;
        assert_eq!(&header[4..7], &[cpu.padded * levels / 64, 1, 1]);
        assert_eq!(&header[8..11], &[cpu.padded / 64, 1, 1]);
        assert_eq!(&header[12..15], &[(per_chunk * chunks).div_ceil(64), 1, 1]);
        assert_eq!(header[16], chunks);
        println!("scan of {n} rays: {} live samples, padded {}, {} dropped", cpu.live, cpu.padded, cpu.dropped);
    }
    // The second case overflows its capacity on purpose.
    let counts: Vec<u32> = (0..3000).map(|i| 50 + (i % 7) as u32).collect();
    let (gpu_packed, _) = scan(gpu, kernels, &counts, 64 * 1024, 16, 1176).await.unwrap();
    assert_eq!(gpu_packed, pack_spans(&counts, 64 * 1024));
    assert!(gpu_packed.dropped > 1000 && gpu_packed.live <= 64 * 1024);
}

/// The occupancy update's draws on the GPU (`nerf_occupancy_points`)
/// against `draws::occupancy_points`: the same cells and points, for a full
/// update and a partial one (uniform cells and cells among the occupied),
/// over two cascades, whose covered cells are skipped.
pub async fn occupancy_draws_match_cpu(gpu: &GpuContext, kernels: &NerfKernels) {
    use nerf_gpu::draws::{draw_occupancy_points, occupancy_points, UpdateCells, SKIP};
    let options = OccupancyOptions { resolution: 8, cascades: 2, ..Default::default() };
    let cells = 2 * 8 * 8 * 8;
    let mut rng = Rng::new(23);
    // About one cell in five occupied, none where the inner cascade covers
    // the outer one (the grid never sets those).
    let covered = |c: usize| c >= 512 && [c % 8, c / 8 % 8, c / 64 % 8].iter().all(|k| (2..6).contains(k));
    let mut bits = vec![0u32; cells / 32];
    for c in 0..cells {
        if rng.chance(0.2) && !covered(c) {
            bits[c / 32] |= 1 << (c % 32);
        }
    }
    for (update, which) in [(0u32, UpdateCells::All), (5, UpdateCells::Partial(300))] {
        let gpu_rows = draw_occupancy_points(gpu, kernels, 99, update, which, &options, &bits).await.unwrap();
        let cpu_rows = occupancy_points(99, update, which, &options, &bits);
        assert_eq!(gpu_rows.len(), cpu_rows.len());
        let mut worst = 0.0f32;
        for (g, c) in gpu_rows.iter().zip(&cpu_rows) {
            assert_eq!(g[3], c[3], "{which:?}: cells differ");
            let (gp, cp) = (g.map(f32::from_bits), c.map(f32::from_bits));
            worst = worst.max(worst_abs(&gp[..3], &cp[..3]));
        }
        let skipped = cpu_rows.iter().filter(|r| r[3] == SKIP).count();
        println!(
            "occupancy draws {which:?}: {} rows, {skipped} skipped, worst point difference {worst:e}",
            cpu_rows.len()
        );
        assert!(worst <= 1e-6, "points: worst difference {worst}");
        match which {
            // The outer cascade's middle (4^3 cells) is covered by the inner one.
            UpdateCells::All => assert_eq!(skipped, 64),
            UpdateCells::Partial(n) => {
                let among = &cpu_rows[n as usize..];
                assert!(among.iter().all(|r| r[3] != SKIP && bits[r[3] as usize / 32] >> (r[3] % 32) & 1 == 1));
            }
        }
    }
}

pub async fn compositing_loss_and_backward_match_cpu(gpu: &GpuContext, kernels: &NerfKernels) {
    let mut rng = Rng::new(6);
    let n_rays = 300;
    let march = MarchOptions { step: 0.05, max_samples: 48, min_transmittance: 1e-4, ..Default::default() };
    let occupancy = OccupancyOptions { resolution: 2, ..Default::default() };
    let spec = nerf_gpu::march::SampleSpec::new(&march, &occupancy, 48);
    // Every third ray is nearly opaque, so compositing must stop where the CPU marcher does.
    let samples: Vec<Vec<(f32, [f32; 3])>> = (0..n_rays)
        .map(|r| {
            let n = rng.below(49) as usize;
            let max_sigma = if r % 3 == 0 { 400.0 } else { 20.0 };
            (0..n).map(|_| (rng.uniform(0.0, max_sigma) as f32, [0; 3].map(|_| rng.next_f64() as f32))).collect()
        })
        .collect();
    let backgrounds: Vec<[f32; 3]> = (0..n_rays).map(|_| [0; 3].map(|_| rng.next_f64() as f32)).collect();
    let targets: Vec<[f32; 3]> = (0..n_rays).map(|_| [0; 3].map(|_| rng.next_f64() as f32)).collect();
    let gpu_out = nerf_gpu::march::composite(gpu, kernels, &spec, &samples, &backgrounds, &targets).await.unwrap();
    // The termination pass (`nerf_ray_terminate`) counts the samples compositing uses.
    let with_dt: Vec<Vec<(f32, f32)>> =
        samples.iter().map(|r| r.iter().map(|(s, _)| (*s, spec.step)).collect()).collect();
    let gpu_used = nerf_gpu::march::terminate(gpu, kernels, &spec, &with_dt).await.unwrap();
    let scale = 2.0 / (3.0 * n_rays as f32);
    let (mut worst_c, mut worst_d, mut stopped) = (0.0f32, 0.0f32, 0);
    for r in 0..n_rays {
        // The CPU marcher's rule: take a sample only while T > min_transmittance.
        let mut t = 1.0f32;
        let mut used = 0;
        for (sigma, _) in &samples[r] {
            if t <= spec.min_transmittance {
                break;
            }
            t *= (-sigma * spec.step).exp();
            used += 1;
        }
        stopped += (used < samples[r].len()) as usize;
        assert_eq!(gpu_used[r] as usize, used, "ray {r}: samples used");
        assert_eq!(nerf_gpu::march::samples_used(&with_dt[r], spec.min_transmittance) as usize, used);
        let sigmas: Vec<f32> = samples[r][..used].iter().map(|s| s.0).collect();
        let rgbs: Vec<[f32; 3]> = samples[r][..used].iter().map(|s| s.1).collect();
        let dts = vec![spec.step; used];
        let out = composite(&sigmas, &rgbs, &dts, backgrounds[r]);
        let diff = [0, 1, 2].map(|k| out.rgb[k] - targets[r][k]);
        let sq: f32 = diff.iter().map(|d| d * d).sum();
        let d_rgb = diff.map(|d| d * scale);
        let (mut d_sigmas, mut d_rgbs) = (vec![0.0; used], vec![[0.0; 3]; used]);
        composite_backward(&sigmas, &rgbs, &dts, &out, d_rgb, &mut d_sigmas, &mut d_rgbs);
        let g = &gpu_out[r];
        worst_c = worst_c
            .max(worst_abs(&out.rgb, &g.rgb))
            .max((out.transmittance - g.transmittance).abs())
            .max((sq - g.squared_error).abs());
        worst_d = worst_d.max(worst_abs(&d_rgb, &g.d_rgb) / scale);
        for i in 0..samples[r].len() {
            let cpu_row = if i < used { [d_sigmas[i], d_rgbs[i][0], d_rgbs[i][1], d_rgbs[i][2]] } else { [0.0; 4] };
            worst_d = worst_d.max(worst_abs(&cpu_row, &g.d_samples[i]) / scale);
        }
    }
    println!("compositing: worst colour/T/loss difference {worst_c:e}, worst gradient difference {worst_d:e} (in units of the loss scale); {stopped} rays stopped early");
    assert!(stopped >= n_rays / 6, "only {stopped} rays stopped early");
    // Up to 48 products of exp in f32: ~1e-6 on values of order 1.
    assert!(worst_c <= 5e-6, "colour: {worst_c}");
    assert!(worst_d <= 2e-5, "gradients: {worst_d}");
}

/// The CPU trainer's Adam (src/nerf/trainer.rs `Adam::step`, private there), line for line.
fn cpu_adam(params: &mut [f32], m: &mut [f32], v: &mut [f32], grads: &[f32], lr: f32, t: i32) {
    let (b1, b2, eps) = (0.9f32, 0.99f32, 1e-15f32);
    let lr_t = lr * (1.0 - b2.powi(t)).sqrt() / (1.0 - b1.powi(t));
    for i in 0..params.len() {
        m[i] = b1 * m[i] + (1.0 - b1) * grads[i];
        v[i] = b2 * v[i] + (1.0 - b2) * grads[i] * grads[i];
        params[i] -= lr_t * m[i] / (v[i].sqrt() + eps);
    }
}

pub async fn adam_matches_cpu(gpu: &GpuContext, kernels: &NerfKernels) {
    let mut rng = Rng::new(7);
    let n = 5000;
    let params: Vec<f32> = (0..n).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
    // Gradients over eight orders of magnitude, and some exact zeros.
    let grads: Vec<f32> = (0..n)
        .map(|i| if i % 50 == 0 { 0.0 } else { (rng.uniform(-1.0, 1.0) * 10f64.powf(rng.uniform(-8.0, 0.0))) as f32 })
        .collect();
    let (mut cpu, mut m, mut v) = (params.clone(), vec![0.0; n], vec![0.0; n]);
    for t in 1..=3 {
        cpu_adam(&mut cpu, &mut m, &mut v, &grads, 1e-2, t);
    }
    let gpu_params = nerf_gpu::optim::adam(gpu, kernels, &params, &grads, 1e-2, (0.9, 0.99), 1e-15, 3).await.unwrap();
    let worst = worst_abs(&cpu, &gpu_params);
    let moved = worst_abs(&params, &cpu);
    println!("adam: worst difference {worst:e} after 3 steps that moved parameters by up to {moved:e}");
    assert!(moved > 0.02, "Adam did not move the parameters");
    // Each step moves by ~lr = 1e-2 with f32 sqrt/div error ~1e-7 relative.
    assert!(worst <= 1e-6, "adam: worst difference {worst}");
}

pub async fn occupancy_update_matches_cpu(gpu: &GpuContext, kernels: &NerfKernels) {
    let field = test_field(8);
    let resolution = 16;
    let cells = resolution * resolution * resolution;
    // A step that puts the median optical thickness at the threshold, so
    // about half the cells are occupied and bits can differ either way.
    let mut probe = Rng::new(9);
    let mut densities: Vec<f32> = (0..400).map(|_| field.density_at([0; 3].map(|_| probe.next_f64() as f32))).collect();
    densities.sort_by(f32::total_cmp);
    let step = 0.01 / densities[200];
    let options = OccupancyOptions {
        resolution,
        warmup_steps: 1,
        update_interval: 1,
        cells_per_update: 700,
        decay: 0.6,
        threshold: 0.01,
        ..Default::default()
    };
    let mut grid = OccupancyGrid::new(&options).unwrap();
    let density = |p: [f32; 3]| field.density_at(p);
    let seed = 10;
    let mut cpu_rng = Rng::new(seed);
    // The same draws as `maybe_update`, replayed: a full pass, then two partial updates.
    let mut draws = Rng::new(seed);
    let point_in = |c: usize, rng: &mut Rng| {
        [c % resolution, c / resolution % resolution, c / (resolution * resolution)]
            .map(|k| ((k as f64 + rng.next_f64()) / resolution as f64) as f32)
    };
    let mut updates = Vec::new();
    let all: Vec<usize> = (0..cells).collect();
    let points = all.iter().map(|c| point_in(*c, &mut draws)).collect();
    updates.push((all, points));
    grid.maybe_update(0, &density, step, &mut cpu_rng, 1);
    let after_full = grid.occupied_fraction();
    for step_index in 1..3 {
        let occupied: Vec<usize> = (0..cells).filter(|c| grid.is_occupied_cell(*c)).collect();
        let mut chosen: Vec<usize> =
            (0..options.cells_per_update).map(|_| draws.below(cells as u64) as usize).collect();
        chosen.extend((0..options.cells_per_update).map(|_| occupied[draws.below(occupied.len() as u64) as usize]));
        let points = chosen.iter().map(|c| point_in(*c, &mut draws)).collect();
        updates.push((chosen, points));
        assert!(grid.maybe_update(step_index, &density, step, &mut cpu_rng, 1));
    }
    let (values, bits) = nerf_gpu::optim::occupancy_updates(
        gpu,
        kernels,
        &field,
        resolution,
        &updates,
        step,
        options.decay,
        options.threshold,
    )
    .await
    .unwrap();
    let gpu_occupied = |c: usize| bits[c / 32] >> (c % 32) & 1 == 1;
    let agree = (0..cells).filter(|c| gpu_occupied(*c) == grid.is_occupied_cell(*c)).count();
    let fraction = grid.occupied_fraction();
    println!("occupancy: {agree} of {cells} cells agree; occupied {after_full:.3} after the full pass, {fraction:.3} after two partial updates; values up to {:e}", max_abs(&values));
    assert!(
        (0.2..0.8).contains(&after_full) && fraction < after_full,
        "the update did not decay anything ({after_full} -> {fraction})"
    );
    // A value within f32 error of the threshold may fall either side.
    assert!(agree >= cells - 2, "only {agree} of {cells} cells agree");
}

// ---- A short training run on both paths (issue 8: within 0.5 dB) ----

pub mod sphere {
    //! The tiny scene of tests/nerf_train.rs: a sphere coloured by its
    //! normal over a transparent background, 12 views of 40x40 on a ring.
    use instant3d::geometry::{Camera, Rigid3};
    use instant3d::io::image::DecodedImage;
    use nalgebra::{Vector2, Vector3};

    pub const SIDE_PX: u32 = 40;
    const FOCAL_PX: f64 = 50.0;
    const RADIUS: f64 = 0.8;

    pub fn camera() -> Camera {
        Camera::pinhole(FOCAL_PX, FOCAL_PX, SIDE_PX as f64 / 2.0, SIDE_PX as f64 / 2.0, SIDE_PX, SIDE_PX)
    }

    pub fn render(camera: &Camera, cam_from_world: &Rigid3) -> DecodedImage {
        let world_from_cam = cam_from_world.inverse();
        let origin = world_from_cam.translation;
        let mut rgba = Vec::new();
        for y in 0..camera.height {
            for x in 0..camera.width {
                let (mut sum, mut cover) = ([0.0f64; 3], 0.0);
                for sy in 0..3 {
                    for sx in 0..3 {
                        let pixel =
                            Vector2::new(x as f64 + (sx as f64 + 0.5) / 3.0, y as f64 + (sy as f64 + 0.5) / 3.0);
                        let dir = world_from_cam.transform_vector(&camera.ray_from_img(&pixel));
                        let b = origin.dot(&dir);
                        let disc = b * b - (origin.norm_squared() - RADIUS * RADIUS);
                        if disc > 0.0 {
                            let n: Vector3<f64> = (origin + dir * (-b - disc.sqrt())) / RADIUS;
                            for (s, nk) in sum.iter_mut().zip(n.iter()) {
                                *s += 0.5 + 0.4 * nk;
                            }
                            cover += 1.0;
                        }
                    }
                }
                for s in sum {
                    rgba.push(if cover > 0.0 { (s / cover * 255.0).round() as u8 } else { 0 });
                }
                rgba.push((cover / 9.0 * 255.0).round() as u8);
            }
        }
        DecodedImage { width: camera.width, height: camera.height, rgba }
    }
}

/// `n` photos of the sphere from a ring around it (radius 2.6, height 1.2).
pub fn sphere_views(n: usize) -> Vec<instant3d::nerf::TrainView> {
    instant3d::synthetic::scene::camera_ring(n, 2.6, 1.2, &nalgebra::Vector3::zeros())
        .into_iter()
        .map(|cam_from_world| instant3d::nerf::TrainView {
            camera: sphere::camera(),
            cam_from_world,
            image: sphere::render(&sphere::camera(), &cam_from_world),
        })
        .collect()
}

pub fn sphere_options() -> instant3d::nerf::TrainOptions {
    instant3d::nerf::TrainOptions {
        field: FieldOptions {
            grid: HashGridOptions { levels: 8, log2_table_size: 14, base_resolution: 4, finest_resolution: 96 },
            seed: 5,
        },
        march: MarchOptions { step: 3f32.sqrt() / 40.0, ..Default::default() },
        occupancy: OccupancyOptions {
            resolution: 32,
            warmup_steps: 4,
            update_interval: 2,
            cells_per_update: 2048,
            ..Default::default()
        },
        rays_per_batch: 128,
        threads: 2,
        seed: 11,
        ..Default::default()
    }
}

/// Steps both trainers take. lavapipe needs ~3-4 s a GPU step for these 128
/// rays x 45 sample slots on this shared machine, so the run is short: both
/// gain ~2 dB over the untrained field (observed CPU 15.23, GPU 15.22 dB).
const SPHERE_STEPS: usize = 8;
/// Issue 8: the GPU path reaches the CPU's PSNR within this.
const PSNR_PARITY_DB: f64 = 0.5;

pub async fn a_short_gpu_training_run_reaches_the_cpu_psnr(gpu: &GpuContext, _kernels: &NerfKernels) {
    use instant3d::nerf::eval::{psnr, render_view, RgbImage};
    use instant3d::nerf::{SceneBox, Trainer};
    let origin = nalgebra::Vector3::zeros();
    let views = sphere_views(12);
    let scene = SceneBox::new(origin, 2.0).unwrap();
    let held_out = instant3d::synthetic::scene::camera_ring(12, 2.6, 1.5, &origin)[0]
        * instant3d::geometry::Rigid3::new(
            nalgebra::UnitQuaternion::from_axis_angle(&nalgebra::Vector3::z_axis(), std::f64::consts::PI / 12.0),
            nalgebra::Vector3::zeros(),
        );
    let truth = RgbImage::from_rgba_over(&sphere::render(&sphere::camera(), &held_out), [1.0; 3]);
    let options = sphere_options();
    // Both fields are rendered by the same CPU renderer through an all-occupied
    // grid, so the score compares the fields and nothing else.
    let mut everywhere = OccupancyGrid::new(&OccupancyOptions { resolution: 8, ..Default::default() }).unwrap();
    everywhere.set_all(1.0);
    let score = |field: &Field| {
        let image = render_view(
            field,
            &everywhere,
            &scene,
            &sphere::camera(),
            &held_out,
            sphere::SIDE_PX,
            sphere::SIDE_PX,
            [1.0; 3],
            &options.march,
            2,
        )
        .unwrap();
        psnr(&image, &truth).unwrap()
    };

    let start = Clock::now();
    let mut cpu = Trainer::new(&options, scene, views.clone()).unwrap();
    let untrained = score(&cpu.field);
    let mut cpu_samples = 0;
    for _ in 0..SPHERE_STEPS {
        cpu_samples += cpu.step().samples;
    }
    let cpu_seconds = start.seconds();
    let cpu_psnr = score(&cpu.field);

    let start = Clock::now();
    let mut trainer = nerf_gpu::trainer::GpuTrainer::new(gpu, &options, scene, views).await.unwrap();
    let (mut gpu_samples, mut first_loss, mut last_loss) = (0, f64::NAN, f64::NAN);
    for i in 0..SPHERE_STEPS {
        let t0 = Clock::now();
        trainer.set_profiling(i == SPHERE_STEPS - 1);
        let report = trainer.step().await.unwrap();
        if i == SPHERE_STEPS - 1 {
            println!("last GPU step: {:.2} s, stages {:?}", t0.seconds(), trainer.last_profile());
        }
        gpu_samples += report.samples;
        if i == 0 {
            first_loss = report.loss;
        }
        last_loss = report.loss;
    }
    let gpu_seconds = start.seconds();
    let gpu_field = trainer.download_field().await.unwrap();
    let gpu_psnr = score(&gpu_field);
    // The same view rendered on the GPU, through the GPU's occupancy grid.
    let gpu_image =
        trainer.render_view(&sphere::camera(), &held_out, sphere::SIDE_PX, sphere::SIDE_PX, [1.0; 3]).await.unwrap();
    let gpu_render_psnr = psnr(&gpu_image, &truth).unwrap();
    let occupied = trainer.occupied_fraction().await.unwrap();
    println!(
        "sphere, {SPHERE_STEPS} steps: CPU {cpu_psnr:.2} dB in {cpu_seconds:.1} s ({:.0} samples/s); GPU {gpu_psnr:.2} dB in {gpu_seconds:.1} s ({:.0} samples/s, loss {first_loss:.4} -> {last_loss:.4}, occupied {occupied:.3}); untrained {untrained:.2} dB",
        cpu_samples as f64 / cpu_seconds,
        gpu_samples as f64 / gpu_seconds
    );
    assert!(cpu_psnr > untrained + 1.5, "the CPU run did not learn ({untrained:.2} -> {cpu_psnr:.2} dB)");
    assert!((gpu_psnr - cpu_psnr).abs() <= PSNR_PARITY_DB, "GPU {gpu_psnr:.2} dB vs CPU {cpu_psnr:.2} dB");
    // Every cell is still occupied after so few steps, so the GPU render
    // takes the CPU render's samples: the images agree to f32 rounding.
    println!("GPU render of the held-out view: {gpu_render_psnr:.3} dB, CPU render of the GPU field {gpu_psnr:.3} dB");
    if occupied == 1.0 {
        let cpu_image = render_view(
            &gpu_field,
            &everywhere,
            &scene,
            &sphere::camera(),
            &held_out,
            sphere::SIDE_PX,
            sphere::SIDE_PX,
            [1.0; 3],
            &options.march,
            2,
        )
        .unwrap();
        let worst = worst_abs(&cpu_image.rgb, &gpu_image.rgb);
        println!("GPU vs CPU render: worst pixel difference {worst:e}");
        assert!(worst <= 1e-4, "renders differ by {worst}");
    }
    assert!(
        (gpu_render_psnr - gpu_psnr).abs() <= 0.05,
        "GPU render {gpu_render_psnr:.3} dB vs CPU render {gpu_psnr:.3} dB of the same field"
    );
    let cpu_occupied = cpu.occupancy.occupied_fraction();
    assert!((occupied - cpu_occupied).abs() < 0.02, "occupied: GPU {occupied}, CPU {cpu_occupied}");
}

/// Background cascades on the GPU path (issue 18): the sphere's ring in a
/// cube twice the object's box, with `with_aabb_scale`'s two cascades and
/// cone-angle steps, trains on the GPU (the loss falls, the held-out view
/// gains), the occupancy grid it keeps has both cascades, and the GPU's
/// renders through the whole grid and through the innermost cascade only
/// (the page's orbit view) match the CPU renderer on the downloaded field
/// and grid.
pub async fn cascaded_gpu_training_learns_and_renders_like_the_cpu(gpu: &GpuContext, _kernels: &NerfKernels) {
    use instant3d::nerf::eval::{psnr, render_view, RgbImage};
    use instant3d::nerf::SceneBox;
    let origin = nalgebra::Vector3::zeros();
    let views = sphere_views(12);
    let scene = SceneBox::new(origin, 4.0).unwrap();
    let held_out = instant3d::synthetic::scene::camera_ring(12, 2.6, 1.5, &origin)[3];
    let truth = RgbImage::from_rgba_over(&sphere::render(&sphere::camera(), &held_out), [1.0; 3]);
    let mut options = sphere_options().with_aabb_scale(2.0);
    assert_eq!(options.occupancy.cascades, 2);
    assert!(options.march.cone_angle > 0.0);
    // Small enough for lavapipe: 32^3 cells a cascade, 128 rays a step.
    options.occupancy.resolution = 32;
    options.occupancy.full_updates = 1;
    options.occupancy.cells_per_update = 2048;
    options.rays_per_batch = 128;
    options.samples_per_batch = 0;
    let mut trainer = nerf_gpu::trainer::GpuTrainer::new(gpu, &options, scene, views).await.unwrap();
    let render = |model: &instant3d::nerf::weights::Model, grid: &OccupancyGrid| {
        render_view(
            &model.field,
            grid,
            &scene,
            &sphere::camera(),
            &held_out,
            sphere::SIDE_PX,
            sphere::SIDE_PX,
            [1.0; 3],
            &options.march,
            2,
        )
        .unwrap()
    };
    let untrained = psnr(
        &trainer.render_view(&sphere::camera(), &held_out, sphere::SIDE_PX, sphere::SIDE_PX, [1.0; 3]).await.unwrap(),
        &truth,
    )
    .unwrap();
    let first = trainer.steps(4).await.unwrap();
    let last = trainer.steps(6).await.unwrap();
    let model = trainer.snapshot().await.unwrap();
    assert_eq!(model.occupancy.cascades(), 2);
    let whole =
        trainer.render_view(&sphere::camera(), &held_out, sphere::SIDE_PX, sphere::SIDE_PX, [1.0; 3]).await.unwrap();
    let inner = trainer
        .render_view_innermost(&sphere::camera(), &held_out, sphere::SIDE_PX, sphere::SIDE_PX, [1.0; 3])
        .await
        .unwrap();
    let cpu_whole = render(&model, &model.occupancy);
    let cpu_inner = render(&model, &model.occupancy.innermost_only());
    let (worst_whole, worst_inner) = (worst_abs(&whole.rgb, &cpu_whole.rgb), worst_abs(&inner.rgb, &cpu_inner.rgb));
    let trained = psnr(&whole, &truth).unwrap();
    println!(
        "cascaded GPU run, {} steps: loss {:.4} -> {:.4}, held-out {untrained:.2} -> {trained:.2} dB; occupied {:.3}; GPU vs CPU render worst difference {worst_whole:e} (whole grid), {worst_inner:e} (innermost cascade)",
        trainer.steps_done(),
        first.loss,
        last.loss,
        model.occupancy.occupied_fraction()
    );
    assert!(last.loss < first.loss, "the cascaded GPU run did not learn: loss {} -> {}", first.loss, last.loss);
    assert!(trained > untrained + 1.0, "held-out {untrained:.2} -> {trained:.2} dB");
    // The marcher can differ only where a skip lands within f32 error of a cell face.
    assert!(worst_whole <= 1e-3 && worst_inner <= 1e-3, "renders differ: {worst_whole} {worst_inner}");
}
