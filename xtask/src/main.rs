//! Every command a user or CI runs, in plain Rust: `cargo xtask setup`,
//! `build`, `serve`, `test`. Each prints what it does and exits non-zero
//! with a message a newcomer can act on.

mod bench;
mod bench_features_wasm;
mod bench_mesh;
mod bench_nerf;
mod bench_nerf_gpu;
mod bench_page;
mod bench_sfm;
mod bench_sfm_peers;
mod bench_sfm_scale;
mod build;
mod fuzz;
mod layers;
mod serve;
mod setup;
mod test;
mod util;

use std::process::ExitCode;

const USAGE: &str = "\
usage: cargo xtask <command>

  setup              install what building and testing need, where missing:
                     wasm32 target, wasm-bindgen-cli (the exact Cargo.lock version),
                     Chromium + chromedriver, lavapipe, the npm tools in web/ (the
                     benches that run COLMAP 3.8 install it themselves)
  build              release wasm build into web/pkg (wasm-bindgen, wasm-opt when present)
  serve [--port N]   build, then serve the app on http://127.0.0.1:N (default 8080)
        [--no-build]
  test               every test: the house rules (fmt, clippy, docs, layers), native,
                     wasm in headless Chromium with and without WebGPU, and the page
                     end to end; ends with `N passed, N failed`
    [--native]       only the native tests and doctests (two binaries at a time)
  layers             the layer rule of ARCHITECTURE.md: no upward `crate::` use, no
                     circle among one module's files
  fuzz               the fuzz targets in fuzz/ (share file, weights, COLMAP, PLY, glTF,
    [--minutes N]    transforms.json, JSON, EXIF, photos) under a 3.5 GiB cap, N minutes
    [--target NAME]  each (default 1); installs nightly and cargo-fuzz where missing
  bench features     our SIFT against COLMAP 3.8's on the Oxford graffiti and boat
                     sets: correct matches per pair with the same matcher, and times
  bench features-wasm  the wasm single-thread SIFT time alone (Node, the page's release build)
  bench page         the page's wall time on the temple-ring photos in headless Chromium
  bench mesh         iso-surface timing at 256^3, lego-400 mesh silhouette IoU, temple-ring cloud vs its box
  bench sfm          ours against COLMAP 3.8, COLMAP 4.2 incremental and global (pycolmap)
    [--threads N]    and openmvg-sfm, installed under target/bench/peers where missing, on
    [--only SET,..]  temple-ring, fox and ring200: registered, rotation error, pose AUC@5/10,
    [--peers LIST]   reprojection, points, seconds per stage, wall time, peak memory
    [--timeout S]    (--timeout: stop any one step after S seconds, reported as such)
  bench sfm-scale    peak memory of reconstruct at 1600 px on a rendered ring (true cameras):
    [--views 200]    50, 100 and 200 photos of it; registered, rotation error, points, wall,
    [--cli PATH]     peak MiB (--cli: another build for a before/after; --colmap: COLMAP too)
  bench nerf --gpu   the CPU and GPU NeRF trainers side by side on lego-400 (lavapipe without a GPU)
  bench nerf         CPU NeRF on lego-400 (2 threads): rays/s, samples/s, test PSNR/SSIM
                     over the 20 test views after 1, 2 and 5 minutes of training
";

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let result = match args.first().map(String::as_str) {
        Some("setup") => setup::run(),
        Some("build") => build::run().map(|_| ()),
        Some("serve") => serve::run(&args[1..]),
        Some("test") => test::run(&args[1..]),
        Some("layers") => layers::run(&args[1..]),
        Some("bench") => bench::run(&args[1..]),
        Some("fuzz") => fuzz::run(&args[1..]),
        Some("help") | Some("--help") | Some("-h") | None => {
            print!("{USAGE}");
            Ok(())
        }
        Some(other) => Err(format!("unknown command `{other}`\n\n{USAGE}")),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("error: {message}");
            ExitCode::FAILURE
        }
    }
}
