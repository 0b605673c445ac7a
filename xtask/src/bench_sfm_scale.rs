//! `cargo xtask bench sfm-scale [--views 200] [--size 1600x1200] [--counts 50,100,200]
//! [--threads 2] [--cli PATH] [--tag NAME] [--colmap]`: peak memory of
//! `instant3d reconstruct --max-image-size 1600` as the photo count grows,
//! measured, on honest data with exact cameras: the crate's own textured
//! scene rendered on a ring of `--views` cameras (supersampling 1; cached in
//! target/bench/sfm-scale/ring-VIEWS-SIZE, views already there are kept).
//! Each count takes every (views / count)-th view of that ring, so all
//! counts see the same scene. Per count: registered images, rotation error
//! against the true cameras after a similarity alignment (median, max;
//! `instant3d eval-sfm` on the ring's transforms.json), points, wall time
//! and the peak resident set size from /usr/bin/time -v. Above 150 photos
//! the pairs come from VLAD retrieval, so the pair count grows linearly.
//! `--cli` runs another build (e.g. a copy of an older binary) for a before
//! and after; `--colmap` adds COLMAP 3.8 at the largest count.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use crate::bench_sfm::timed;
use crate::util::{root, run as run_cmd, Result};

pub fn run(args: &[String]) -> Result {
    let option = |name: &str| args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).cloned();
    let bad = |what: &str| {
        format!("bench sfm-scale: {what}\nusage: cargo xtask bench sfm-scale [--views N] [--size WxH] [--counts A,B,..] [--threads N] [--cli PATH] [--tag NAME] [--colmap]")
    };
    let views: usize =
        option("--views").unwrap_or_else(|| "200".into()).parse().map_err(|_| bad("--views takes a whole number"))?;
    let size = option("--size").unwrap_or_else(|| "1600x1200".into());
    if size.split_once('x').and_then(|(w, h)| Some((w.parse::<u32>().ok()?, h.parse::<u32>().ok()?))).is_none() {
        return Err(bad("--size takes WxH"));
    }
    let default_counts = [views / 4, views / 2, views].map(|c| c.to_string()).join(",");
    let counts: Vec<usize> = option("--counts")
        .unwrap_or(default_counts)
        .split(',')
        .map(|c| c.trim().parse().map_err(|_| bad("--counts takes whole numbers separated by commas")))
        .collect::<Result<_>>()?;
    if let Some(c) = counts.iter().find(|c| **c < 2 || !views.is_multiple_of(**c)) {
        return Err(bad(&format!("{c} photos: each count must be at least 2 and divide --views {views}")));
    }
    let threads = option("--threads").unwrap_or_else(|| "2".into());
    let tag = option("--tag").unwrap_or_else(|| "current".into());
    let root = root();
    // The current build renders the ring; `--cli` only changes what reconstructs.
    run_cmd(Command::new("cargo").args(["build", "--release", "--bin", "instant3d"]).current_dir(&root))?;
    let current = root.join("target/release/instant3d");
    let cli = option("--cli").map_or_else(|| current.clone(), PathBuf::from);
    let work = root.join("target/bench/sfm-scale");
    let ring = work.join(format!("ring-{views}-{size}"));
    let start = Instant::now();
    run_cmd(Command::new(&current).arg("sample").arg(&ring).args([
        "--views",
        &views.to_string(),
        "--size",
        &size,
        "--supersampling",
        "1",
        "--threads",
        &threads,
    ]))?;
    println!("ring of {views} views at {size} ready in {} ({})", crate::util::secs(start), ring.display());
    let mut rows = Vec::new();
    for &count in &counts {
        let dir = work.join(format!("{tag}-{count}"));
        let images = subset(&ring, &dir, views / count)?;
        let out = dir.join("ours");
        let _ = std::fs::remove_dir_all(&out);
        println!("{count} photos, {threads} threads, {}", cli.display());
        let (seconds, peak) = timed(
            Command::new(&cli).arg("reconstruct").arg(&images).arg("--out").arg(&out).args([
                "--threads",
                &threads,
                "--max-image-size",
                "1600",
            ]),
            &dir.join("ours.log"),
        )?;
        let score = eval(&current, &out.join("sparse"), &dir, &size)?;
        println!("  {seconds:.1} s, peak {peak:.0} MiB; {score}");
        rows.push((count, "ours", seconds, peak, score));
    }
    if args.iter().any(|a| a == "--colmap") {
        crate::setup::ensure_peers()?;
        let count = *counts.iter().max().unwrap_or(&views);
        let dir = work.join(format!("{tag}-{count}"));
        let (seconds, peak, model) = crate::bench_sfm::colmap(&dir.join("images"), &dir, &threads)?;
        let score = eval(&current, &model, &dir, &size)?;
        println!("  COLMAP: {seconds:.1} s, peak {peak:.0} MiB; {score}");
        rows.push((count, "COLMAP 3.8", seconds, peak, score));
    }
    println!("\n| photos | tool | registered | median rot (deg) | max rot (deg) | points | wall (s) | peak (MiB) |");
    println!("|---|---|---|---|---|---|---|---|");
    for (count, tool, seconds, peak, score) in &rows {
        let get = |key: &str| {
            score
                .split_whitespace()
                .find_map(|kv| kv.strip_prefix(key).and_then(|v| v.strip_prefix('=')))
                .unwrap_or("?")
                .to_string()
        };
        println!(
            "| {count} | {tool} | {}/{count} | {} | {} | {} | {seconds:.1} | {peak:.0} |",
            get("registered"),
            get("median_rot_deg"),
            get("max_rot_deg"),
            get("points")
        );
    }
    Ok(())
}

/// `dir/images`: links to every `stride`-th view of the ring, and
/// `dir/transforms.json` linked to the ring's (eval-sfm keeps the frames
/// whose image is in the folder beside it, so the reference is the subset).
fn subset(ring: &Path, dir: &Path, stride: usize) -> Result<PathBuf> {
    let images = dir.join("images");
    let _ = std::fs::remove_dir_all(&images);
    std::fs::create_dir_all(&images).map_err(|e| format!("{}: {e}", images.display()))?;
    let mut names: Vec<String> = std::fs::read_dir(ring.join("images"))
        .map_err(|e| format!("{}: {e}", ring.display()))?
        .flatten()
        .map(|e| e.file_name().to_string_lossy().to_string())
        .filter(|n| n.ends_with(".png"))
        .collect();
    names.sort();
    for name in names.iter().step_by(stride) {
        std::os::unix::fs::symlink(ring.join("images").join(name), images.join(name)).map_err(|e| e.to_string())?;
    }
    let transforms = dir.join("transforms.json");
    let _ = std::fs::remove_file(&transforms);
    std::os::unix::fs::symlink(ring.join("transforms.json"), &transforms).map_err(|e| e.to_string())?;
    Ok(images)
}

fn eval(cli: &Path, model: &Path, dir: &Path, size: &str) -> Result<String> {
    let out = Command::new(cli)
        .arg("eval-sfm")
        .arg(model)
        .arg("--transforms")
        .arg(dir.join("transforms.json"))
        .args(["--size", size])
        .output()
        .map_err(|e| format!("could not run eval-sfm: {e}"))?;
    if !out.status.success() {
        return Err(format!("eval-sfm on {} failed: {}", model.display(), String::from_utf8_lossy(&out.stderr)));
    }
    Ok(String::from_utf8_lossy(&out.stdout).trim().to_string())
}
