//! The browser suite: run by `cargo xtask test` in headless Chromium twice,
//! with WebGPU (SwiftShader) and without it, where the same tests drive the
//! CPU fallback. The runs differ only in the browser's flags, so one build
//! serves both: xtask tells the browser what to expect in its user agent
//! (`Instant3DExpectWebGPU/required` or `/absent`), and a run without that
//! mark fails rather than silently taking whatever it finds.
#![cfg(target_arch = "wasm32")]

mod common;

use instant3d::gpu::{grey, GpuContext};
use instant3d::session::{Event, Session};
use instant3d::view::{cpu_points, OrbitCamera};
use wasm_bindgen_test::*;

wasm_bindgen_test_configure!(run_in_browser);

/// The user agent's mark of what this run expects (see the module's doc).
const EXPECT_MARK: &str = "Instant3DExpectWebGPU/";

/// `required`, `absent`, or None when the browser was started without the mark.
fn expected_webgpu() -> Option<String> {
    let navigator = js_sys::Reflect::get(&js_sys::global(), &"navigator".into()).ok()?;
    let agent = js_sys::Reflect::get(&navigator, &"userAgent".into()).ok()?.as_string()?;
    let rest = &agent[agent.find(EXPECT_MARK)? + EXPECT_MARK.len()..];
    Some(rest.split_whitespace().next().unwrap_or("").to_string())
}

/// The GPU when this run expects one; None when it expects the CPU fallback.
async fn gpu_as_expected() -> Option<GpuContext> {
    let result = GpuContext::request().await;
    match (expected_webgpu().as_deref(), result) {
        (Some("absent"), Ok(gpu)) => panic!("this run expects no WebGPU, but got {}", gpu.report),
        (Some("absent"), Err(err)) => {
            assert_eq!(err.kind(), "gpu-unavailable");
            None
        }
        (_, Ok(gpu)) => Some(gpu),
        (Some("required"), Err(err)) => panic!("this run expects WebGPU: {err}"),
        (_, Err(_)) => None,
    }
}

#[wasm_bindgen_test]
async fn webgpu_presence_matches_the_run() {
    let expected = expected_webgpu();
    assert!(
        matches!(expected.as_deref(), Some("required" | "absent")),
        "the browser's user agent does not say whether this run expects WebGPU ({expected:?}): \
         run the suite with `cargo xtask test`, which starts Chromium with --user-agent=...{EXPECT_MARK}required or absent"
    );
    if let Some(gpu) = gpu_as_expected().await {
        assert_eq!(gpu.report.backend, "BrowserWebGpu", "{}", gpu.report);
    }
}

#[wasm_bindgen_test]
async fn grey_kernel_matches_cpu_twin_or_cpu_runs() {
    match gpu_as_expected().await {
        Some(gpu) => common::check_grey_parity(&gpu).await,
        None => {
            let rgba = [255, 255, 255, 255, 0, 0, 255, 0, 10, 20, 30, 255];
            let out = grey::rgba_to_grey_cpu(&rgba);
            assert!((out[0] - 1.0).abs() < 1e-6 && (out[1] - 0.114).abs() < 1e-6);
            assert!((out[2] - (0.299 * 10.0 + 0.587 * 20.0 + 0.114 * 30.0) / 255.0).abs() < 1e-6);
        }
    }
}

#[wasm_bindgen_test]
async fn point_splat_matches_cpu_twin_or_cpu_draws() {
    match gpu_as_expected().await {
        Some(gpu) => common::check_point_splat_parity(&gpu).await,
        None => {
            let cloud = common::random_cloud(2000, 3);
            let camera = OrbitCamera::framing(glam::Vec3::splat(-1.0), glam::Vec3::splat(1.0));
            let background = [0, 0, 0, 255];
            let rgba = cpu_points::render(&cloud, &camera.clip_from_world(1.0), 96, 96, 3.0, background);
            let covered = rgba.chunks_exact(4).filter(|px| *px != background).count();
            assert!(covered > 96 * 96 / 4, "the CPU renderer drew {covered} pixels");
        }
    }
}

#[wasm_bindgen_test]
async fn descriptor_matcher_matches_cpu_twin_or_cpu_matches() {
    match gpu_as_expected().await {
        Some(gpu) => common::check_matcher_parity(&gpu).await,
        None => {
            let (a, b) = common::matcher_inputs(200, 300, 5);
            let matches = instant3d::features::match_descriptors(&a, &b, &Default::default());
            // Two in three A descriptors are noisy copies of a B descriptor.
            assert!(matches.len() > 100, "{} matches", matches.len());
            assert!(matches.iter().all(|(i, _)| i % 3 != 2), "unrelated descriptors must not match");
        }
    }
}

#[wasm_bindgen_test]
async fn sift_matches_cpu_twin_or_cpu_detects() {
    match gpu_as_expected().await {
        Some(gpu) => common::check_sift_parity(&gpu).await,
        None => {
            let image = common::texture(128, 96, 17);
            let features =
                instant3d::features::detect_and_describe(128, 96, &image.data, &Default::default()).expect("CPU SIFT");
            assert!(features.len() > 50, "{} keypoints", features.len());
        }
    }
}

/// The wasm single-thread time of one 640x480 extraction (the CPU path the
/// page uses without WebGPU), printed for `cargo xtask bench features`'s note.
#[wasm_bindgen_test]
fn sift_single_thread_time() {
    let image = common::texture(640, 480, 23);
    let start = js_sys::Date::now();
    let features =
        instant3d::features::detect_and_describe(640, 480, &image.data, &Default::default()).expect("CPU SIFT");
    let seconds = (js_sys::Date::now() - start) / 1000.0;
    web_sys::console::log_1(&format!("sift_single_thread_time: {} features from 640x480 in {seconds:.2} s (wasm, one thread, this build's profile)", features.len()).into());
    assert!(features.len() > 1000, "{} features", features.len());
}

/// The page's matcher (wasm SIMD, 8-lane 16-bit dot products) gives the
/// portable loop's neighbours exactly: sizes off the four-wide step and
/// the block, bytes up to 255, exact ties; and it times both.
#[wasm_bindgen_test]
fn simd_matcher_gives_the_portable_neighbours_exactly() {
    use instant3d::features::matching::{nearest_neighbours, nearest_neighbours_portable};
    let bytes = |count: usize, seed: u64| -> Vec<u8> {
        let mut x = seed;
        (0..count * 128)
            .map(|_| {
                x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                (x >> 56) as u8
            })
            .collect()
    };
    let b = bytes(523, 4);
    let mut a = bytes(301, 3);
    a.extend_from_slice(&b[..128]);
    a.extend_from_slice(&b[..128]);
    let start = js_sys::Date::now();
    let fast = nearest_neighbours(&a, &b);
    let fast_ms = js_sys::Date::now() - start;
    let start = js_sys::Date::now();
    let portable = nearest_neighbours_portable(&a, &b);
    let portable_ms = js_sys::Date::now() - start;
    assert_eq!(fast, portable);
    assert_eq!((fast.0[301].best, fast.0[301].best_d2), (0, 0));
    assert_eq!(fast.1[0].best, 301, "the earlier of two equal candidates stays");
    web_sys::console::log_1(&format!("simd_matcher: 303 x 523 descriptors in {fast_ms:.1} ms, portable loop {portable_ms:.1} ms (this build's profile)").into());
}

#[wasm_bindgen_test]
fn session_decodes_in_the_browser_and_reports_bad_files() {
    let raster = image::RgbaImage::from_pixel(40, 30, image::Rgba([9, 8, 7, 255]));
    let mut png = std::io::Cursor::new(Vec::new());
    raster.write_to(&mut png, image::ImageFormat::Png).expect("encode PNG");
    let mut session = Session::new();
    assert!(matches!(session.add_image("a.png", png.get_ref()), Event::ImageDecoded { width: 40, height: 30, .. }));
    assert!(matches!(session.add_image("b.txt", b"hello"), Event::ImageRejected { .. }));
    assert_eq!(session.images().len(), 1);
}

/// The NeRF kernels' parity checks (tests/common/nerf_parity.rs) on the
/// browser's WebGPU; without WebGPU the page trains on the CPU path, which
/// the native suite and the page tests cover.
async fn nerf_parity_device() -> Option<(GpuContext, instant3d::nerf::gpu::NerfKernels)> {
    let gpu = gpu_as_expected().await?;
    let kernels = instant3d::nerf::gpu::NerfKernels::new(&gpu).await.expect("the NeRF kernels compile in the browser");
    Some((gpu, kernels))
}

macro_rules! nerf_parity_in_browser {
    ($($name:ident),* $(,)?) => {$(
        #[wasm_bindgen_test]
        async fn $name() {
            if let Some((gpu, kernels)) = nerf_parity_device().await {
                common::nerf_parity::$name(&gpu, &kernels).await;
            }
        }
    )*};
}

nerf_parity_in_browser!(
    hash_encoding_forward_and_fixed_point_backward_match_cpu,
    mlp_forward_and_backward_match_cpu,
    ray_generation_and_occupancy_sampler_match_cpu,
    ray_draws_match_cpu,
    batch_scan_matches_cpu,
    occupancy_draws_match_cpu,
    compositing_loss_and_backward_match_cpu,
    adam_matches_cpu,
    occupancy_update_matches_cpu,
    a_short_gpu_training_run_reaches_the_cpu_psnr,
);

#[path = "common/hostile.rs"]
mod hostile;

/// Issue 20's hostile files in the wasm build, where `usize` is 32 bits:
/// each gets the same refusal as natively, in bounded time (no trap, no
/// 4 GiB allocation, no march that never ends).
#[wasm_bindgen_test]
fn hostile_inputs_are_refused_by_name_in_wasm_as_natively() {
    let mut failures = Vec::new();
    for case in hostile::CASES {
        let started = js_sys::Date::now();
        match (case.run)() {
            Err(err) if err.kind() == case.kind && err.to_string().contains(case.words) => {}
            Err(err) => failures.push(format!(
                "{}: wanted {} with {:?}, got {}: {err}",
                case.name,
                case.kind,
                case.words,
                err.kind()
            )),
            Ok(()) => failures.push(format!("{}: accepted", case.name)),
        }
        let took_ms = js_sys::Date::now() - started;
        if took_ms > 20_000.0 {
            failures.push(format!("{}: took {took_ms} ms", case.name));
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} cases failed:\n{}",
        failures.len(),
        hostile::CASES.len(),
        failures.join("\n")
    );
    // (N + 1)^3 at N = 2047 is 2^33: a hashed level here too, not a wrapped "dense" one of 0 entries.
    let options = instant3d::nerf::hash_grid::HashGridOptions {
        levels: 2,
        log2_table_size: 24,
        base_resolution: 2047,
        finest_resolution: 2047,
    };
    assert_eq!(options.table_params(), 2 * 2 * (1 << 24));
    let mut session = Session::new();
    assert!(
        session.open_share("friend.instant3d", &hostile::good_share_file()).unwrap().radiance.is_some(),
        "the valid share file still opens"
    );
}
