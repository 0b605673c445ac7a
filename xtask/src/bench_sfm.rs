//! `cargo xtask bench sfm [--threads N] [--only SET,..] [--peers LIST]
//! [--timeout SECONDS]`: our reconstruct (release) and the SfM peers on the
//! same photos in the same run, same thread count: COLMAP 3.8 (apt:
//! feature_extractor, exhaustive_matcher, mapper), COLMAP 4.2 incremental and
//! global (pycolmap 4.2.1 in a venv the bench makes) and openmvg-sfm 0.1.0
//! (built here with Rust 1.97; the peers live in [`crate::bench_sfm_peers`]).
//! Every model is scored by `instant3d eval-sfm` against the dataset's
//! reference: temple-ring's measured gantry poses, fox's COLMAP poses from its
//! transforms.json, and the true cameras of `bench sfm-scale`'s rendered ring
//! (`ring200`; `ringN` renders an N-view ring instead). Wall time is measured
//! here, stage times come from each tool (ours: report.json), peak memory is
//! the largest resident set size from /usr/bin/time -v over a tool's
//! processes. A peer that cannot be installed, fails, or runs a step past
//! `--timeout` (no limit by default) is a row saying so.

use std::ffi::OsString;
use std::io::Read;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use crate::bench_sfm_peers::{self as peers, Outcome, Peer};
use crate::util::{root, Result};

/// One set of photos and the `instant3d eval-sfm` arguments after the model folder.
pub(crate) struct Dataset {
    pub name: String,
    /// Where the photos are (the bench links them into target/bench/sfm/NAME/images).
    source: PathBuf,
    reference: Vec<OsString>,
}

/// Every set `--only` can name; the default is all of them.
const SETS: &[&str] = &["temple-ring", "fox", "ring200"];

/// Size of the rendered ring's views (as in `bench sfm-scale`).
const RING_SIZE: &str = "1600x1200";

/// Largest image side all tools work at (ours: DEFAULT_MAX_SIDE_PX; COLMAP's default is 3200).
pub(crate) const MAX_IMAGE_SIZE: &str = "1600";
/// Features per image for all (ours: SiftOptions default; COLMAP's default is also 8192).
pub(crate) const MAX_FEATURES: &str = "8192";

fn dataset(name: &str, root: &Path, cli: &Path, threads: &str) -> Result<Dataset> {
    let data = root.join("../shared/data").join(name);
    let reference = |kind: &str, file: PathBuf, size: &str| -> Vec<OsString> {
        vec![kind.into(), file.into_os_string(), "--size".into(), size.into()]
    };
    let set = match name {
        "temple-ring" => Dataset {
            name: name.into(),
            source: data.clone(),
            reference: reference("--middlebury", data.join("templeR_par.txt"), "640x480"),
        },
        "fox" => Dataset {
            name: name.into(),
            source: data.join("images"),
            reference: reference("--transforms", data.join("transforms.json"), "1080x1920"),
        },
        ring if ring.strip_prefix("ring").and_then(|n| n.parse::<usize>().ok()).is_some_and(|n| n >= 2) => {
            let views = &ring[4..];
            // The same ring, cache and command as `bench sfm-scale --views N`.
            let dir = root.join("target/bench/sfm-scale").join(format!("ring-{views}-{RING_SIZE}"));
            let start = Instant::now();
            crate::util::run(Command::new(cli).arg("sample").arg(&dir).args([
                "--views",
                views,
                "--size",
                RING_SIZE,
                "--supersampling",
                "1",
                "--threads",
                threads,
            ]))?;
            println!("ring of {views} views at {RING_SIZE} ready in {} ({})", crate::util::secs(start), dir.display());
            Dataset {
                name: name.into(),
                source: dir.join("images"),
                reference: reference("--transforms", dir.join("transforms.json"), RING_SIZE),
            }
        }
        other => {
            return Err(format!(
                "bench sfm: no set {other:?}; --only takes a list of {SETS:?} or ringN (an N-view ring)"
            ))
        }
    };
    if !set.source.is_dir() {
        return Err(format!("missing benchmark data {}", set.source.display()));
    }
    Ok(set)
}

/// `--timeout SECONDS`: the longest one step (one process) of a tool may run; 0 is no limit.
static STEP_TIMEOUT_S: AtomicU64 = AtomicU64::new(0);

/// Runs `command` under /usr/bin/time -v; returns (wall seconds, peak RSS MiB).
/// Under `--timeout` a step that runs longer is stopped (its whole process
/// group: the tool under /usr/bin/time with it) and is an error saying so.
pub(crate) fn timed(command: &mut Command, log: &Path) -> Result<(f64, f64)> {
    let program = command.get_program().to_os_string();
    let args: Vec<_> = command.get_args().map(|a| a.to_os_string()).collect();
    let mut wrapped = Command::new("/usr/bin/time");
    wrapped.arg("-v").arg(&program).args(&args).env("QT_QPA_PLATFORM", "offscreen");
    for (key, value) in command.get_envs() {
        match value {
            Some(value) => wrapped.env(key, value),
            None => wrapped.env_remove(key),
        };
    }
    if let Some(dir) = command.get_current_dir() {
        wrapped.current_dir(dir);
    }
    wrapped.process_group(0).stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::piped());
    let start = Instant::now();
    let mut child = wrapped.spawn().map_err(|e| format!("could not start {command:?} under /usr/bin/time: {e}"))?;
    let drain = |pipe: Option<Box<dyn Read + Send>>| {
        std::thread::spawn(move || {
            let mut bytes = Vec::new();
            if let Some(mut pipe) = pipe {
                let _ = pipe.read_to_end(&mut bytes);
            }
            bytes
        })
    };
    let stdout = drain(child.stdout.take().map(|p| Box::new(p) as Box<dyn Read + Send>));
    let stderr = drain(child.stderr.take().map(|p| Box::new(p) as Box<dyn Read + Send>));
    let limit = STEP_TIMEOUT_S.load(Ordering::Relaxed);
    let mut stopped = false;
    let status = loop {
        if let Some(status) = child.try_wait().map_err(|e| e.to_string())? {
            break status;
        }
        if limit > 0 && !stopped && start.elapsed().as_secs() >= limit {
            stopped = true;
            let _ = Command::new("kill").args(["-TERM", "--", &format!("-{}", child.id())]).status();
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    let seconds = start.elapsed().as_secs_f64();
    let out = std::process::Output {
        status,
        stdout: stdout.join().unwrap_or_default(),
        stderr: stderr.join().unwrap_or_default(),
    };
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    let _ = std::fs::write(log, format!("{}\n{stderr}", String::from_utf8_lossy(&out.stdout)));
    if !out.status.success() {
        // Short enough for a table cell: "colmap mapper failed (exit status: 1); ... in target/bench/...".
        let base = |s: &std::ffi::OsStr| Path::new(s).file_name().unwrap_or(s).to_string_lossy().to_string();
        let what = [Some(base(&program)), args.first().map(|a| base(a))].into_iter().flatten().collect::<Vec<_>>();
        let shown = log.strip_prefix(root()).unwrap_or(log);
        if stopped {
            return Err(format!(
                "{} stopped at the --timeout of {limit} s; its output is in {}",
                what.join(" "),
                shown.display()
            ));
        }
        return Err(format!("{} failed ({}); its output is in {}", what.join(" "), out.status, shown.display()));
    }
    let peak_kib: f64 = stderr
        .lines()
        .find_map(|l| l.trim().strip_prefix("Maximum resident set size (kbytes):"))
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or(f64::NAN);
    Ok((seconds, peak_kib / 1024.0))
}

fn eval(cli: &Path, model: &Path, dataset: &Dataset) -> Result<String> {
    let out = Command::new(cli)
        .arg("eval-sfm")
        .arg(model)
        .args(&dataset.reference)
        .output()
        .map_err(|e| format!("could not run eval-sfm: {e}"))?;
    if !out.status.success() {
        return Err(format!("eval-sfm on {} failed: {}", model.display(), String::from_utf8_lossy(&out.stderr).trim()));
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

fn ours(cli: &Path, images: &Path, work: &Path, threads: &str) -> Result<Outcome> {
    let out = work.join("ours");
    let _ = std::fs::remove_dir_all(&out);
    let (wall, peak_mib) = timed(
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
    let report = std::fs::read_to_string(out.join("report.json")).unwrap_or_default();
    let stages = stage_seconds(&report).into_iter().map(|(name, s)| (name, s, false)).collect();
    Ok(Outcome { stages, wall, peak_mib, model: out.join("sparse") })
}

/// The `"seconds_per_stage": {"features": 1.5, ...}` object of our report.json,
/// in its order (xtask has no JSON dependency; the object is flat).
fn stage_seconds(report: &str) -> Vec<(String, f64)> {
    let Some(start) = report.find("\"seconds_per_stage\"") else { return Vec::new() };
    let rest = &report[start..];
    let (Some(open), Some(close)) = (rest.find('{'), rest.find('}')) else { return Vec::new() };
    rest[open + 1..close.max(open + 1)]
        .split(',')
        .filter_map(|entry| {
            let (key, value) = entry.split_once(':')?;
            Some((key.trim().trim_matches('"').to_string(), value.trim().parse().ok()?))
        })
        .collect()
}

/// COLMAP 3.8 as `bench sfm-scale --colmap` uses it: (wall seconds, peak MiB, text model).
pub(crate) fn colmap(images: &Path, work: &Path, threads: &str) -> Result<(f64, f64, PathBuf)> {
    colmap_outcome(images, work, threads).map(|o| (o.wall, o.peak_mib, o.model))
}

fn colmap_outcome(images: &Path, work: &Path, threads: &str) -> Result<Outcome> {
    let dir = work.join("colmap");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("sparse")).map_err(|e| e.to_string())?;
    let db = dir.join("database.db");
    let mut stages = Vec::new();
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
        stages.push((name.to_string(), s, false));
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
    let wall = stages.iter().map(|(_, s, _)| s).sum();
    Ok(Outcome { stages, wall, peak_mib: peak, model: text })
}

/// A row of the table: a tool's outcome and eval-sfm's line, or why there is none.
struct Row {
    dataset: String,
    count: usize,
    tool: Peer,
    result: Result<(Outcome, String)>,
}

pub fn run(args: &[String]) -> Result {
    let option = |name: &str| args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).cloned();
    let threads = option("--threads")
        .unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1).to_string());
    let only = option("--only").unwrap_or_else(|| SETS.join(","));
    let tools = Peer::parse_list(option("--peers").as_deref())?;
    if let Some(limit) = option("--timeout") {
        let limit: u64 = limit.parse().map_err(|_| "bench sfm: --timeout takes whole seconds".to_string())?;
        STEP_TIMEOUT_S.store(limit, Ordering::Relaxed);
    }
    let root = root();
    crate::util::run(Command::new("cargo").args(["build", "--release", "--bin", "instant3d"]).current_dir(&root))?;
    let cli = root.join("target/release/instant3d");
    // Install what is missing; a peer that cannot be had is reported in its rows.
    let ready = peers::prepare(&tools, &root);
    let mut rows = Vec::new();
    for name in only.split(',').map(str::trim).filter(|n| !n.is_empty()) {
        let dataset = dataset(name, &root, &cli, &threads)?;
        let work = root.join("target/bench/sfm").join(&dataset.name);
        let images = work.join("images");
        let count = image_folder(&dataset.source, &images)?;
        println!("{}: {count} images, {threads} threads", dataset.name);
        let mut pycolmap_features = None;
        for &tool in &tools {
            let result = match ready.get(&tool) {
                Some(Err(why)) => Err(why.clone()),
                _ => match tool {
                    Peer::Ours => ours(&cli, &images, &work, &threads),
                    Peer::Colmap38 => colmap_outcome(&images, &work, &threads),
                    Peer::Colmap42 | Peer::Glomap => {
                        peers::pycolmap(tool, &root, &images, &work, &threads, &mut pycolmap_features)
                    }
                    Peer::Openmvg => peers::openmvg(&root, &images, &work, &threads),
                },
            };
            let result = result.and_then(|outcome| {
                let score = eval(&cli, &outcome.model, &dataset)?;
                Ok((outcome, score))
            });
            // The machine may be shared: the 1-minute load average after each tool says how much.
            let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
            let load = load.split_whitespace().next().unwrap_or("?");
            match &result {
                Ok((o, score)) => {
                    println!("  {}: {:.1} s, peak {:.0} MiB, load {load}; {score}", tool.label(), o.wall, o.peak_mib)
                }
                Err(why) => println!("  {}: no result (load {load}): {why}", tool.label()),
            }
            rows.push(Row { dataset: dataset.name.clone(), count, tool, result });
        }
    }
    println!("\nversions: {}", peers::versions(&tools, &ready, &root).join("; "));
    print_table(&rows);
    Ok(())
}

fn print_table(rows: &[Row]) {
    println!("\n| dataset | tool | registered | median rot (deg) | max rot (deg) | AUC@5 | AUC@10 | reproj (px) | points | stage seconds | wall (s) | peak (MiB) |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    let registered = |score: &str| score_value(score, "registered").and_then(|v| v.parse::<usize>().ok());
    let mut shared = false;
    let mut datasets: Vec<&str> = rows.iter().map(|r| r.dataset.as_str()).collect();
    datasets.dedup();
    for name in datasets {
        let group: Vec<&Row> = rows.iter().filter(|r| r.dataset == name).collect();
        for row in &group {
            let count = row.count;
            match &row.result {
                Ok((o, score)) => {
                    let get = |key: &str| score_value(score, key).unwrap_or("?");
                    let stages: Vec<String> = o
                        .stages
                        .iter()
                        .map(|(stage, s, reused)| format!("{stage} {s:.1}{}", if *reused { "*" } else { "" }))
                        .collect();
                    shared |= o.stages.iter().any(|(_, _, reused)| *reused);
                    println!(
                        "| {name} | {} | {}/{count} | {} | {} | {} | {} | {} | {} | {} | {:.1} | {:.0} |",
                        row.tool.label(),
                        get("registered"),
                        get("median_rot_deg"),
                        get("max_rot_deg"),
                        get("auc5"),
                        get("auc10"),
                        get("reproj_px"),
                        get("points"),
                        stages.join(", "),
                        o.wall,
                        o.peak_mib
                    );
                }
                Err(why) => {
                    let why = why.lines().next().unwrap_or("failed").replace('|', "/");
                    println!("| {name} | {} | failed: {why} | | | | | | | | | |", row.tool.label());
                }
            }
        }
        // Our wall over the fastest peer that registers all but at most two photos.
        let ours = group.iter().find(|r| r.tool == Peer::Ours).and_then(|r| r.result.as_ref().ok());
        let fastest = group
            .iter()
            .filter(|r| r.tool != Peer::Ours)
            .filter_map(|r| r.result.as_ref().ok().map(|(o, score)| (r, o, registered(score))))
            .filter(|(r, _, reg)| reg.is_some_and(|n| n + 2 >= r.count))
            .min_by(|a, b| a.1.wall.total_cmp(&b.1.wall));
        match (ours, fastest) {
            (Some((o, _)), Some((r, peer, _))) => println!(
                "| {name} | ratio ours / {} (fastest peer with >= {}/{} registered) wall | | | | | | | | | {:.2} | |",
                r.tool.label(),
                r.count.saturating_sub(2),
                r.count,
                o.wall / peer.wall
            ),
            _ => println!("| {name} | ratio ours / fastest peer wall: no pair to compare | | | | | | | | | | |"),
        }
    }
    if shared {
        println!("\n* reused, not rerun: COLMAP 4.2 global maps the database (extraction + matching) of COLMAP 4.2 incremental; its wall and peak include those shared stages once.");
    }
}

/// The value of `key=` in eval-sfm's line.
fn score_value<'a>(score: &'a str, key: &str) -> Option<&'a str> {
    score.split_whitespace().find_map(|kv| kv.strip_prefix(key).and_then(|v| v.strip_prefix('=')))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stage_seconds_reads_the_report_in_order() {
        let report = "{\n  \"images\": 3,\n  \"seconds_per_stage\": {\n    \"features\": 1.5,\n    \"matching\": 20\n  },\n  \"seconds_total\": 22.0\n}";
        assert_eq!(stage_seconds(report), vec![("features".to_string(), 1.5), ("matching".to_string(), 20.0)]);
        assert!(stage_seconds("{}").is_empty());
    }
}
