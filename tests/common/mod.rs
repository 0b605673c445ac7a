//! Test bodies shared by the native tests (on lavapipe) and the browser
//! tests (on SwiftShader): each compares a GPU kernel with its CPU twin.
#![allow(dead_code)]

pub mod nerf_parity;

use instant3d::gpu::{grey, GpuContext};
use instant3d::view::{cpu_points, gpu_points, OrbitCamera, PointCloud};

/// f32 grey values on the GPU may differ from the CPU's by a few ULP at 1.0
/// (1.2e-7 each) because the driver may fuse multiply-adds.
pub const GREY_TOLERANCE: f32 = 1e-6;

/// Squares rasterised by the GPU and by the CPU twin agree except where a
/// square's edge falls within float error of a pixel centre; on these
/// scenes that is far under 0.5 % of the pixels.
/// Colours pass through the GPU as unorm8 -> f32 -> unorm8; SwiftShader
/// rounds some values one step differently (seen: 165 of 19200 pixels).
pub const SPLAT_CHANNEL_TOLERANCE: u8 = 1;

pub const SPLAT_MIN_AGREEMENT: f64 = 0.995;

/// The crate's seeded generator, with a unit-interval f32 for test data.
pub struct TestRng(instant3d::estimators::SplitMix64);

impl TestRng {
    pub fn new(seed: u64) -> Self {
        Self(instant3d::estimators::SplitMix64::new(seed))
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }
    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
}

pub fn random_rgba(pixels: usize, seed: u64) -> Vec<u8> {
    let mut rng = TestRng::new(seed);
    (0..pixels * 4).map(|_| rng.next_u64() as u8).collect()
}

/// The grey kernel equals its CPU twin on an odd-sized random image.
pub async fn check_grey_parity(gpu: &GpuContext) {
    let rgba = random_rgba(331 * 97, 7);
    let cpu = grey::rgba_to_grey_cpu(&rgba);
    let gpu_out = grey::rgba_to_grey_gpu(gpu, &rgba).await.expect("GPU grey conversion");
    assert_eq!(cpu.len(), gpu_out.len());
    let worst = cpu.iter().zip(&gpu_out).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    println!("grey parity: worst difference {worst}");
    assert!(worst <= GREY_TOLERANCE, "grey parity: worst difference {worst} > {GREY_TOLERANCE}");
}

/// A random cloud in a unit cube, at distinct depths.
pub fn random_cloud(count: usize, seed: u64) -> PointCloud {
    let mut rng = TestRng::new(seed);
    let mut cloud = PointCloud::default();
    for _ in 0..count {
        let p = glam::Vec3::new(rng.unit() * 2.0 - 1.0, rng.unit() * 2.0 - 1.0, rng.unit() * 2.0 - 1.0);
        let c = [(rng.unit() * 255.0) as u8, (rng.unit() * 255.0) as u8, (rng.unit() * 255.0) as u8, 255];
        cloud.push(p, c);
    }
    cloud
}

/// The point-splat render pipeline draws what its CPU twin draws.
pub async fn check_point_splat_parity(gpu: &GpuContext) {
    let cloud = random_cloud(4000, 11);
    let (width, height) = (160, 120);
    let camera = OrbitCamera::framing(glam::Vec3::splat(-1.0), glam::Vec3::splat(1.0));
    let clip_from_world = camera.clip_from_world(width as f32 / height as f32);
    let background = [10, 20, 30, 255];
    let cpu = cpu_points::render(&cloud, &clip_from_world, width, height, 3.0, background);
    let gpu_out = gpu_points::render_to_rgba(gpu, &cloud, &clip_from_world, width, height, 3.0, background)
        .await
        .expect("GPU point render");
    assert_eq!(cpu.len(), gpu_out.len());
    let pixels = (width * height) as usize;
    let close = |a: &[u8], b: &[u8]| a.iter().zip(b).all(|(x, y)| x.abs_diff(*y) <= SPLAT_CHANNEL_TOLERANCE);
    let same = cpu.chunks_exact(4).zip(gpu_out.chunks_exact(4)).filter(|(a, b)| close(a, b)).count();
    let covered = cpu.chunks_exact(4).filter(|px| *px != background).count();
    assert!(covered > pixels / 4, "the scene should cover much of the view, covered {covered} of {pixels}");
    let agreement = same as f64 / pixels as f64;
    let coverage_mismatch = cpu
        .chunks_exact(4)
        .zip(gpu_out.chunks_exact(4))
        .filter(|(a, b)| !close(a, b) && (*a == background || *b == background))
        .count();
    let summary = format!(
        "point splat parity: {same} of {pixels} pixels agree, {covered} covered, {coverage_mismatch} differ in coverage, {} in which point is in front or its colour",
        pixels - same - coverage_mismatch
    );
    println!("{summary}");
    assert!(agreement >= SPLAT_MIN_AGREEMENT, "{summary} ({agreement:.4})");
}

/// Descriptors for matcher tests: `count_b` random ones, of which the
/// first `count_a` reappear (noisy, shuffled) as A; plus unrelated ones in A.
pub fn matcher_inputs(count_a: usize, count_b: usize, seed: u64) -> (Vec<u8>, Vec<u8>) {
    const LEN: usize = instant3d::features::sift::DESCRIPTOR_LEN;
    let mut rng = TestRng::new(seed);
    let b: Vec<u8> = (0..count_b * LEN).map(|_| (rng.next_u64() % 120) as u8).collect();
    let mut a = Vec::with_capacity(count_a * LEN);
    for i in 0..count_a {
        if i % 3 == 2 {
            a.extend((0..LEN).map(|_| (rng.next_u64() % 120) as u8));
        } else {
            let source = (i * 7919) % count_b;
            a.extend(b[source * LEN..(source + 1) * LEN].iter().map(|&v| v + (rng.next_u64() % 6) as u8));
        }
    }
    (a, b)
}

/// The GPU matcher finds the same neighbours and the same matches as the CPU.
pub async fn check_matcher_parity(gpu: &GpuContext) {
    use instant3d::features::gpu_matching::{match_descriptors_gpu, nearest_neighbours_gpu};
    use instant3d::features::matching::nearest_neighbours;
    use instant3d::features::{match_descriptors, MatchOptions};
    // Sizes that are not multiples of the 64-wide tiles.
    let (a, b) = matcher_inputs(700, 901, 21);
    let (cpu_forward, _) = nearest_neighbours(&a, &b);
    let gpu_forward = nearest_neighbours_gpu(gpu, &a, &b).await.expect("GPU nearest neighbours");
    let same_neighbours = cpu_forward.iter().zip(&gpu_forward).filter(|(c, g)| c == g).count();
    assert_eq!(same_neighbours, cpu_forward.len(), "every nearest-neighbour entry agrees");
    let options = MatchOptions::default();
    let cpu = match_descriptors(&a, &b, &options);
    let gpu_matches = match_descriptors_gpu(gpu, &a, &b, &options).await.expect("GPU matching");
    println!("matcher parity: {} CPU matches, {} GPU matches, neighbours all equal", cpu.len(), gpu_matches.len());
    assert!(cpu.len() > 300, "the test data should give many matches, got {}", cpu.len());
    assert_eq!(cpu, gpu_matches, "matches agree exactly (integer arithmetic on both paths)");
    assert!(nearest_neighbours_gpu(gpu, &[], &b).await.expect("empty A").is_empty());
}

/// A smooth random texture in [0, 1] for feature tests.
pub fn texture(width: usize, height: usize, seed: u64) -> instant3d::features::Plane {
    use instant3d::features::Plane;
    let mut rng = TestRng::new(seed);
    let mut sum = Plane::new(width, height);
    for (sigma, amplitude) in [(1.5f32, 0.8f32), (3.0, 1.5), (6.0, 2.5)] {
        let layer = Plane::from_pixels(width, height, (0..width * height).map(|_| rng.unit()).collect()).blurred(sigma);
        sum.data.iter_mut().zip(&layer.data).for_each(|(s, l)| *s += amplitude * (l - 0.5));
    }
    sum.data.iter_mut().for_each(|v| *v = (0.5 + *v).clamp(0.0, 1.0));
    sum
}

/// Scale-space levels may differ by float rounding (fused multiply-adds on
/// some GPUs): a few ULP of values near 1 over a 20-tap blur.
pub const SCALE_SPACE_TOLERANCE: f32 = 1e-5;
/// A keypoint "equals" its twin within this distance (px) and orientation (rad).
pub const KEYPOINT_TOLERANCE_PX: f32 = 0.01;
pub const KEYPOINT_TOLERANCE_RAD: f32 = 1e-3;
/// ... and scale (relative).
pub const KEYPOINT_TOLERANCE_SCALE: f32 = 1e-3;
/// Twins' descriptor bytes may differ by this (exp/atan2 rounding moves a
/// histogram value across a quantisation step).
pub const DESCRIPTOR_TOLERANCE_BYTES: i32 = 2;

/// The GPU scale space equals the CPU one, and SIFT on it finds the same keypoints.
pub async fn check_sift_parity(gpu: &GpuContext) {
    use instant3d::features::gpu_sift::{build_scale_space_gpu, detect_and_describe_gpu};
    use instant3d::features::sift::{build_scale_space_cpu, plan_scale_space};
    use instant3d::features::{detect_and_describe, match_descriptors, MatchOptions, Plane, SiftFeatures, SiftOptions};
    let (w, h) = (160, 120);
    let image = texture(w, h, 17);
    let options = SiftOptions::default();
    let plan = plan_scale_space(w, h, &image.data, &options);
    let cpu_space = build_scale_space_cpu(&plan);
    let gpu_space = build_scale_space_gpu(gpu, &plan).await.expect("GPU scale space");
    assert_eq!(cpu_space.gaussians.len(), gpu_space.gaussians.len(), "octaves");
    let mut worst = 0f32;
    for (cpu_octave, gpu_octave) in
        cpu_space.gaussians.iter().chain(&cpu_space.dogs).zip(gpu_space.gaussians.iter().chain(&gpu_space.dogs))
    {
        assert_eq!(cpu_octave.len(), gpu_octave.len());
        for (c, g) in cpu_octave.iter().zip(gpu_octave) {
            assert_eq!((c.width, c.height), (g.width, g.height));
            worst = c.data.iter().zip(&g.data).map(|(a, b)| (a - b).abs()).fold(worst, f32::max);
        }
    }
    assert!(worst <= SCALE_SPACE_TOLERANCE, "scale space differs by {worst}");
    let cpu = detect_and_describe(w, h, &image.data, &options).expect("CPU SIFT");
    let gpu_features = detect_and_describe_gpu(gpu, w, h, &image.data, &options).await.expect("GPU SIFT");
    // Twins: the GPU keypoint nearest in position and orientation.
    let twin_of = |c: &instant3d::features::Keypoint| {
        gpu_features.keypoints.iter().position(|g| {
            (c.x - g.x).hypot(c.y - g.y) <= KEYPOINT_TOLERANCE_PX
                && (c.scale / g.scale - 1.0).abs() <= KEYPOINT_TOLERANCE_SCALE
                && (c.orientation - g.orientation).abs() <= KEYPOINT_TOLERANCE_RAD
        })
    };
    let twins: Vec<Option<usize>> = cpu.keypoints.iter().map(twin_of).collect();
    let twin_count = twins.iter().flatten().count();
    // Descriptors of twins: bytes differ by rounding at most.
    let mut worst_byte = 0i32;
    let mut close = 0usize;
    for (i, twin) in twins.iter().enumerate() {
        if let Some(j) = twin {
            let d = cpu
                .descriptor(i)
                .iter()
                .zip(gpu_features.descriptor(*j))
                .map(|(&a, &b)| (a as i32 - b as i32).abs())
                .max()
                .unwrap_or(0);
            worst_byte = worst_byte.max(d);
            close += usize::from(d <= DESCRIPTOR_TOLERANCE_BYTES);
        }
    }
    println!(
        "SIFT parity: scale space within {worst:e}; {twin_count} of {} CPU keypoints have a GPU twin ({} GPU keypoints); {close} twins' descriptors within {DESCRIPTOR_TOLERANCE_BYTES} (worst byte difference {worst_byte})",
        cpu.len(),
        gpu_features.len()
    );
    assert!(cpu.len() > 100, "the texture should give many keypoints, got {}", cpu.len());
    assert!(twin_count as f64 >= 0.99 * cpu.len() as f64, "{twin_count} of {} keypoints agree", cpu.len());
    assert!((gpu_features.len() as f64 - cpu.len() as f64).abs() <= 0.01 * cpu.len() as f64 + 1.0);
    assert!(close as f64 >= 0.99 * twin_count as f64, "{close} of {twin_count} twins' descriptors agree");

    // Matches: the image against itself shifted by (5, 3) px and brightened,
    // matched on each path; at least 99 % of the CPU's matches are the GPU's
    // (compared by keypoint position, since indices may differ).
    let shifted = Plane::from_pixels(
        w,
        h,
        (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w).saturating_sub(5), (i / w).saturating_sub(3));
                (image.data[y * w + x] * 0.9 + 0.08).min(1.0)
            })
            .collect(),
    );
    let cpu_b = detect_and_describe(w, h, &shifted.data, &options).expect("CPU SIFT");
    let gpu_b = detect_and_describe_gpu(gpu, w, h, &shifted.data, &options).await.expect("GPU SIFT");
    let options_m = MatchOptions::default();
    let as_points = |a: &SiftFeatures, b: &SiftFeatures| -> Vec<[f32; 4]> {
        match_descriptors(&a.descriptors, &b.descriptors, &options_m)
            .iter()
            .map(|&(i, j)| {
                let (p, q) = (a.keypoints[i as usize], b.keypoints[j as usize]);
                [p.x, p.y, q.x, q.y]
            })
            .collect()
    };
    let cpu_matches = as_points(&cpu, &cpu_b);
    let gpu_matches = as_points(&gpu_features, &gpu_b);
    let same = cpu_matches
        .iter()
        .filter(|m| gpu_matches.iter().any(|g| (0..4).all(|k| (m[k] - g[k]).abs() <= KEYPOINT_TOLERANCE_PX)))
        .count();
    let correct = cpu_matches.iter().filter(|m| ((m[0] + 5.0 - m[2]).hypot(m[1] + 3.0 - m[3])) <= 1.0).count();
    println!("SIFT match parity: {same} of {} CPU matches are GPU matches ({} GPU matches); {correct} CPU matches within 1 px of the true shift", cpu_matches.len(), gpu_matches.len());
    assert!(
        cpu_matches.len() > 50 && correct as f64 >= 0.9 * cpu_matches.len() as f64,
        "{correct} of {} matches are right",
        cpu_matches.len()
    );
    assert!(same as f64 >= 0.99 * cpu_matches.len() as f64, "{same} of {} matches agree", cpu_matches.len());
}
