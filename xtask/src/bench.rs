//! `cargo xtask bench features`: our SIFT against COLMAP 3.8's on the same
//! images in the same run, scored by the same matcher and the same
//! homographies (the Oxford graffiti and boat sets in ../shared/data), with
//! both detectors' times on one thread. Prints the table; the figures go
//! into issue notes, not into tests.

use std::process::Command;
use std::time::Instant;

use crate::setup;
use crate::util::{root, run as run_cmd, which, Result};

/// Dumps COLMAP's keypoints (x, y) and descriptors from its database into
/// one `.feat` file per image: u32 count, count x 2 f32, count x 128 bytes.
const DUMP_COLMAP_FEATURES: &str = r#"
import os, sqlite3, struct, sys
db, out = sys.argv[1], sys.argv[2]
os.makedirs(out, exist_ok=True)
con = sqlite3.connect(db)
names = dict(con.execute("select image_id, name from images"))
keypoints = {i: (rows, cols, data) for i, rows, cols, data in con.execute("select image_id, rows, cols, data from keypoints")}
for i, rows, cols, data in con.execute("select image_id, rows, cols, data from descriptors"):
    krows, kcols, kdata = keypoints[i]
    assert rows == krows and cols == 128
    xy = b"".join(kdata[r * kcols * 4 : r * kcols * 4 + 8] for r in range(krows))
    stem = os.path.splitext(names[i])[0]
    with open(os.path.join(out, stem + ".feat"), "wb") as f:
        f.write(struct.pack("<I", rows) + xy + data)
"#;

const SETS: &[&str] = &["affine-graf", "affine-boat"];

pub fn run(args: &[String]) -> Result {
    match args.first().map(String::as_str) {
        Some("features") => features(),
        // Only the wasm line of `bench features` (temple-ring).
        Some("features-wasm") => features_wasm(),
        Some("page") => crate::bench_page::run(&args[1..]),
        Some("mesh") => crate::bench_mesh::run(),
        Some("sfm") => crate::bench_sfm::run(&args[1..]),
        Some("sfm-scale") => crate::bench_sfm_scale::run(&args[1..]),
        Some("nerf") if args[1..] == ["--gpu".to_string()] => crate::bench_nerf_gpu::run(),
        Some("nerf") => crate::bench_nerf::run(&args[1..]),
        _ => Err("usage: cargo xtask bench features|features-wasm|page|mesh|nerf | bench sfm [--threads N] [--only temple-ring,fox,ring200] [--peers ours,colmap38,colmap42,glomap,openmvg] [--timeout S] | bench sfm-scale [--views 200] [--size 1600x1200] [--counts 50,100,200] [--cli PATH] [--colmap]".into()),
    }
}

fn features() -> Result {
    setup::ensure_peers()?;
    let root = root();
    if which("python3").is_none() {
        return Err("python3 is needed to read COLMAP's feature database (its sqlite3 module)".into());
    }
    run_cmd(Command::new("cargo").args(["build", "--release", "--bin", "instant3d"]).current_dir(&root))?;
    let cli = root.join("target/release/instant3d");
    let work = root.join("target/bench/features");
    for set in SETS {
        let data = root.join("../shared/data").join(set);
        if !data.is_dir() {
            return Err(format!("missing benchmark data {}", data.display()));
        }
        let images = work.join(set).join("images");
        let _ = std::fs::remove_dir_all(work.join(set));
        std::fs::create_dir_all(&images).map_err(|e| e.to_string())?;
        for entry in std::fs::read_dir(&data).map_err(|e| e.to_string())?.flatten() {
            let name = entry.file_name().to_string_lossy().to_string();
            if name.starts_with("img") {
                std::fs::copy(entry.path(), images.join(&name)).map_err(|e| e.to_string())?;
            }
        }
        let database = work.join(set).join("colmap.db");
        let start = Instant::now();
        run_quiet(
            Command::new("colmap")
                .args(["feature_extractor", "--database_path"])
                .arg(&database)
                .arg("--image_path")
                .arg(&images)
                .args([
                    "--SiftExtraction.use_gpu",
                    "0",
                    "--SiftExtraction.num_threads",
                    "1",
                    "--ImageReader.single_camera",
                    "1",
                ])
                .env("QT_QPA_PLATFORM", "offscreen"),
        )?;
        let colmap_seconds = start.elapsed().as_secs_f64();
        let peer = work.join(set).join("colmap-features");
        run_cmd(Command::new("python3").arg("-c").arg(DUMP_COLMAP_FEATURES).arg(&database).arg(&peer))?;
        println!("\n{set}: COLMAP 3.8 feature_extractor took {colmap_seconds:.2} s for 6 images (1 thread, includes reading images and writing its database)");
        run_cmd(Command::new(&cli).arg("eval-features").arg(&data).arg("--peer").arg(&peer))?;
    }
    extraction_speed(&cli, &work)
}

fn features_wasm() -> Result {
    setup::ensure_peers()?;
    let root = root();
    run_cmd(Command::new("cargo").args(["build", "--release", "--bin", "instant3d"]).current_dir(&root))?;
    let data = root.join("../shared/data/temple-ring");
    let mut photos: Vec<std::path::PathBuf> = std::fs::read_dir(&data)
        .map_err(|e| format!("{}: {e}", data.display()))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "png"))
        .collect();
    photos.sort();
    println!("temple-ring:");
    crate::bench_features_wasm::time(
        &root.join("target/release/instant3d"),
        &photos,
        &root.join("target/bench/features-wasm"),
    )
}

/// Photo sets timed for extraction speed: (name, folder of photos, photos
/// the GPU path runs on: lavapipe is a CPU rasteriser, about 2 minutes per
/// fox photo).
const SPEED_SETS: &[(&str, &str, usize)] = &[("temple-ring", "temple-ring", 3), ("fox", "fox/images", 1)];

/// SIFT extraction time on the temple-ring and fox photos: ours
/// (`instant3d extract`) against COLMAP's feature_extractor on the CPU with
/// the same threads, the same working size (1600 px) and both upsampling
/// the first octave; then our GPU path on a few photos.
fn extraction_speed(cli: &std::path::Path, work: &std::path::Path) -> Result {
    let threads = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1).to_string();
    println!("\nextraction speed, {threads} threads, working size 1600 px, 8192 features:");
    for &(name, folder, gpu_photos) in SPEED_SETS {
        let data = root().join("../shared/data").join(folder);
        if !data.is_dir() {
            return Err(format!("missing benchmark data {}", data.display()));
        }
        let mut photos: Vec<std::path::PathBuf> = std::fs::read_dir(&data)
            .map_err(|e| e.to_string())?
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|e| e == "png" || e == "jpg"))
            .collect();
        photos.sort();
        // Links to the photos only, so neither tool sees the other files.
        let images = work.join(name).join("images");
        let _ = std::fs::remove_dir_all(work.join(name));
        std::fs::create_dir_all(&images).map_err(|e| e.to_string())?;
        for photo in &photos {
            std::os::unix::fs::symlink(photo, images.join(photo.file_name().unwrap_or_default()))
                .map_err(|e| e.to_string())?;
        }
        let database = work.join(name).join("colmap.db");
        let start = Instant::now();
        run_quiet(
            Command::new("colmap")
                .args(["feature_extractor", "--database_path"])
                .arg(&database)
                .arg("--image_path")
                .arg(&images)
                .args([
                    "--SiftExtraction.use_gpu",
                    "0",
                    "--SiftExtraction.num_threads",
                    &threads,
                    "--SiftExtraction.max_image_size",
                    "1600",
                ])
                .args(["--ImageReader.single_camera", "1"])
                .env("QT_QPA_PLATFORM", "offscreen"),
        )?;
        let colmap_seconds = start.elapsed().as_secs_f64();
        let start = Instant::now();
        let ours = output_of(Command::new(cli).arg("extract").arg(&images).args([
            "--threads",
            &threads,
            "--max-image-size",
            "1600",
        ]))?;
        let our_seconds = start.elapsed().as_secs_f64();
        println!("  {name}: {} photos; COLMAP 3.8 {colmap_seconds:.2} s, ours {our_seconds:.2} s: ours/COLMAP {:.2} (target <= 0.5)", photos.len(), our_seconds / colmap_seconds);
        println!("    ours: {}", ours.trim());
        let gpu_dir = work.join(name).join("gpu-images");
        std::fs::create_dir_all(&gpu_dir).map_err(|e| e.to_string())?;
        for photo in photos.iter().take(gpu_photos) {
            std::os::unix::fs::symlink(photo, gpu_dir.join(photo.file_name().unwrap_or_default()))
                .map_err(|e| e.to_string())?;
        }
        match output_of(Command::new(cli).arg("extract").arg(&gpu_dir).args(["--gpu", "--max-image-size", "1600"])) {
            Ok(line) => println!("    GPU path on its first {gpu_photos} photos: {}", line.trim()),
            Err(err) => println!("    GPU path not timed: {err}"),
        }
        // The page upsamples photos under 1024 px, as `extract` always does:
        // on temple-ring the wasm run does the same work as the native one.
        if name == "temple-ring" {
            if let Err(err) = crate::bench_features_wasm::time(cli, &photos, &work.join(name)) {
                println!("    wasm, one thread: not timed: {err}");
            }
        }
    }
    Ok(())
}

/// Runs a command and returns its stdout, or its output as the error.
pub(crate) fn output_of(command: &mut Command) -> std::result::Result<String, String> {
    let shown = format!("{command:?}");
    let out = command.output().map_err(|err| format!("could not start {shown}: {err}"))?;
    if out.status.success() {
        Ok(String::from_utf8_lossy(&out.stdout).to_string())
    } else {
        Err(format!(
            "{shown} failed:\n{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        ))
    }
}

/// Runs a chatty tool, showing its output only when it fails.
fn run_quiet(command: &mut Command) -> Result {
    let shown = format!("{command:?}");
    let out = command.output().map_err(|err| format!("could not start {shown}: {err}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "{shown} failed:\n{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        ))
    }
}
