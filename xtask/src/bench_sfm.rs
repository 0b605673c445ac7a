//! `cargo xtask bench sfm [--threads N] [--only SET]`: our reconstruct
//! (release) and COLMAP 3.8 (feature_extractor, exhaustive_matcher, mapper;
//! CPU, same thread count) on the same images in the same run, each scored
//! by `instant3d eval-sfm` against the dataset's reference: temple-ring's
//! measured gantry poses, fox's COLMAP poses from its transforms.json.
//! Wall time is measured here; peak memory is the child's maximum resident
//! set size from /usr/bin/time -v (the largest over COLMAP's three steps).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use crate::util::{root, which, Result};

struct Dataset {
    name: &'static str,
    /// Image folder inside ../shared/data/<name>.
    images: &'static str,
    /// Arguments of `instant3d eval-sfm` after the model folder (paths relative to the dataset).
    reference: &'static [&'static str],
}

const DATASETS: &[Dataset] = &[
    Dataset { name: "temple-ring", images: "", reference: &["--middlebury", "templeR_par.txt", "--size", "640x480"] },
    Dataset { name: "fox", images: "images", reference: &["--transforms", "transforms.json", "--size", "1080x1920"] },
];

/// Largest image side both tools work at (ours: DEFAULT_MAX_SIDE_PX; COLMAP's default is 3200).
const MAX_IMAGE_SIZE: &str = "1600";
/// Features per image for both (ours: SiftOptions default; COLMAP's default is also 8192).
const MAX_FEATURES: &str = "8192";

struct Run {
    seconds: f64,
    peak_mib: f64,
    score: String,
}

/// Runs `command` under /usr/bin/time -v; returns (wall seconds, peak RSS MiB).
pub(crate) fn timed(command: &mut Command, log: &Path) -> Result<(f64, f64)> {
    let program = command.get_program().to_os_string();
    let args: Vec<_> = command.get_args().map(|a| a.to_os_string()).collect();
    let mut wrapped = Command::new("/usr/bin/time");
    wrapped.arg("-v").arg(program).args(args).env("QT_QPA_PLATFORM", "offscreen");
    let start = Instant::now();
    let out = wrapped.output().map_err(|e| format!("could not start {command:?} under /usr/bin/time: {e}"))?;
    let seconds = start.elapsed().as_secs_f64();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    let _ = std::fs::write(log, format!("{}\n{stderr}", String::from_utf8_lossy(&out.stdout)));
    if !out.status.success() {
        return Err(format!("{command:?} failed; its output is in {}", log.display()));
    }
    let peak_kib: f64 = stderr
        .lines()
        .find_map(|l| l.trim().strip_prefix("Maximum resident set size (kbytes):"))
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or(f64::NAN);
    Ok((seconds, peak_kib / 1024.0))
}

fn eval(cli: &Path, model: &Path, data: &Path, dataset: &Dataset) -> Result<String> {
    let mut command = Command::new(cli);
    command.arg("eval-sfm").arg(model);
    for (i, a) in dataset.reference.iter().enumerate() {
        if i % 2 == 1 && dataset.reference[i - 1] != "--size" {
            command.arg(data.join(a));
        } else {
            command.arg(a);
        }
    }
    let out = command.output().map_err(|e| format!("could not run eval-sfm: {e}"))?;
    if !out.status.success() {
        return Err(format!("eval-sfm on {} failed: {}", model.display(), String::from_utf8_lossy(&out.stderr)));
    }
    Ok(String::from_utf8_lossy(&out.stdout).trim().to_string())
}

/// A folder of links to the dataset's images only (COLMAP would try the text files too).
fn image_folder(source: &Path, target: &Path) -> Result<usize> {
    let _ = std::fs::remove_dir_all(target);
    std::fs::create_dir_all(target).map_err(|e| e.to_string())?;
    let mut count = 0;
    for entry in std::fs::read_dir(source).map_err(|e| format!("{}: {e}", source.display()))?.flatten() {
        let name = entry.file_name().to_string_lossy().to_string();
        let lower = name.to_lowercase();
        if lower.ends_with(".png") || lower.ends_with(".jpg") || lower.ends_with(".jpeg") {
            std::os::unix::fs::symlink(entry.path(), target.join(&name)).map_err(|e| e.to_string())?;
            count += 1;
        }
    }
    Ok(count)
}

fn ours(cli: &Path, images: &Path, work: &Path, threads: &str) -> Result<(f64, f64, PathBuf)> {
    let out = work.join("ours");
    let _ = std::fs::remove_dir_all(&out);
    let (s, m) = timed(
        Command::new(cli).arg("reconstruct").arg(images).arg("--out").arg(&out).args([
            "--single-camera",
            "--threads",
            threads,
            "--max-image-size",
            MAX_IMAGE_SIZE,
            "--max-features",
            MAX_FEATURES,
        ]),
        &work.join("ours.log"),
    )?;
    Ok((s, m, out.join("sparse")))
}

pub(crate) fn colmap(images: &Path, work: &Path, threads: &str) -> Result<(f64, f64, PathBuf)> {
    let dir = work.join("colmap");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("sparse")).map_err(|e| e.to_string())?;
    let db = dir.join("database.db");
    let mut seconds = 0.0;
    let mut peak: f64 = 0.0;
    let steps: Vec<(&str, Command)> = vec![
        ("feature_extractor", {
            let mut c = Command::new("colmap");
            c.arg("feature_extractor").arg("--database_path").arg(&db).arg("--image_path").arg(images).args([
                "--ImageReader.single_camera",
                "1",
                "--ImageReader.camera_model",
                "SIMPLE_RADIAL",
                "--SiftExtraction.use_gpu",
                "0",
                "--SiftExtraction.num_threads",
                threads,
                "--SiftExtraction.max_image_size",
                MAX_IMAGE_SIZE,
                "--SiftExtraction.max_num_features",
                MAX_FEATURES,
            ]);
            c
        }),
        ("exhaustive_matcher", {
            let mut c = Command::new("colmap");
            c.arg("exhaustive_matcher").arg("--database_path").arg(&db).args([
                "--SiftMatching.use_gpu",
                "0",
                "--SiftMatching.num_threads",
                threads,
            ]);
            c
        }),
        ("mapper", {
            let mut c = Command::new("colmap");
            c.arg("mapper")
                .arg("--database_path")
                .arg(&db)
                .arg("--image_path")
                .arg(images)
                .arg("--output_path")
                .arg(dir.join("sparse"))
                .args(["--Mapper.num_threads", threads]);
            c
        }),
    ];
    for (name, mut command) in steps {
        let (s, m) = timed(&mut command, &dir.join(format!("{name}.log")))?;
        println!("  COLMAP {name}: {s:.1} s, peak {m:.0} MiB");
        seconds += s;
        peak = peak.max(m);
    }
    // The largest model COLMAP wrote (sparse/0, sparse/1, ...), as text.
    let mut best: Option<(u64, PathBuf)> = None;
    for entry in std::fs::read_dir(dir.join("sparse")).map_err(|e| e.to_string())?.flatten() {
        let size = std::fs::metadata(entry.path().join("images.bin")).map(|m| m.len()).unwrap_or(0);
        if best.as_ref().is_none_or(|b| size > b.0) {
            best = Some((size, entry.path()));
        }
    }
    let model = best.ok_or("COLMAP's mapper wrote no model")?.1;
    let text = dir.join("model-txt");
    std::fs::create_dir_all(&text).map_err(|e| e.to_string())?;
    crate::util::run(
        Command::new("colmap")
            .arg("model_converter")
            .arg("--input_path")
            .arg(&model)
            .arg("--output_path")
            .arg(&text)
            .args(["--output_type", "TXT"])
            .env("QT_QPA_PLATFORM", "offscreen"),
    )?;
    Ok((seconds, peak, text))
}

pub fn run(args: &[String]) -> Result {
    let option = |name: &str| args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).cloned();
    let threads = option("--threads")
        .unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1).to_string());
    let only = option("--only");
    crate::setup::ensure_peers()?;
    if which("colmap").is_none() {
        return Err("COLMAP is needed for the comparison: install COLMAP 3.8 (Debian: apt-get install colmap)".into());
    }
    let root = root();
    crate::util::run(Command::new("cargo").args(["build", "--release", "--bin", "instant3d"]).current_dir(&root))?;
    let cli = root.join("target/release/instant3d");
    let mut table = Vec::new();
    for dataset in DATASETS.iter().filter(|d| only.as_deref().is_none_or(|o| o == d.name)) {
        let data = root.join("../shared/data").join(dataset.name);
        if !data.is_dir() {
            return Err(format!("missing benchmark data {}", data.display()));
        }
        let work = root.join("target/bench/sfm").join(dataset.name);
        let images = work.join("images");
        let count = image_folder(&data.join(dataset.images), &images)?;
        println!("{}: {count} images, {threads} threads", dataset.name);
        let (s, m, model) = ours(&cli, &images, &work, &threads)?;
        let ours_run = Run { seconds: s, peak_mib: m, score: eval(&cli, &model, &data, dataset)? };
        println!("  ours: {s:.1} s, peak {m:.0} MiB; {}", ours_run.score);
        let (s, m, model) = colmap(&images, &work, &threads)?;
        let colmap_run = Run { seconds: s, peak_mib: m, score: eval(&cli, &model, &data, dataset)? };
        println!("  COLMAP: {s:.1} s, peak {m:.0} MiB; {}", colmap_run.score);
        table.push((dataset.name, count, ours_run, colmap_run));
    }
    println!("\n| dataset | tool | registered | median rot (deg) | max rot (deg) | AUC@5 | AUC@10 | reproj (px) | points | wall (s) | peak (MiB) |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    for (name, count, ours_run, colmap_run) in &table {
        for (tool, r) in [("ours", ours_run), ("COLMAP 3.8", colmap_run)] {
            let get = |key: &str| {
                r.score
                    .split_whitespace()
                    .find_map(|kv| kv.strip_prefix(key).and_then(|v| v.strip_prefix('=')))
                    .unwrap_or("?")
                    .to_string()
            };
            println!(
                "| {name} | {tool} | {}/{count} | {} | {} | {} | {} | {} | {} | {:.1} | {:.0} |",
                get("registered"),
                get("median_rot_deg"),
                get("max_rot_deg"),
                get("auc5"),
                get("auc10"),
                get("reproj_px"),
                get("points"),
                r.seconds,
                r.peak_mib
            );
        }
        println!("| {name} | ratio ours/COLMAP wall | | | | | | | | {:.2} | |", ours_run.seconds / colmap_run.seconds);
    }
    Ok(())
}
