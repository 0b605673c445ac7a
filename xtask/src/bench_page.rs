//! `cargo xtask bench page [--only temple-ring|fox|sample] [--pairs primary]`:
//! the page's own wall time in headless Chromium (tests/e2e/bench-page.mjs),
//! from choosing the files to a finished model, per stage, with the
//! registered count and digests of the model, for the SfM table beside
//! COLMAP's native time. The default runs temple-ring (47 photos) and fox
//! (50 portrait JPEGs); `--pairs primary` keeps the per-pair stage in the
//! primary worker, to compare with the pool. `--nerf` lets the radiance
//! field train after SfM (CPU path) for `--minutes N` (default 10) and
//! prints the held-out PSNR at 2, 5 and 10 minutes of training (those
//! within N), at 5 minutes after the click (SfM included: what a visitor
//! waits) and at the end, with a screenshot of the NeRF view at rest once it has sharpened;
//! then the native CLI trains on the same photos for the same time and
//! threads and prints its own table ([`cli_beside`]). Builds and serves the
//! release page first.

use std::path::Path;
use std::process::Command;

use crate::util::{root, run as run_cmd, Result};
use crate::{build, serve, setup};

const DATASETS: &[&str] = &["temple-ring", "fox", "sample"];

pub fn run(args: &[String]) -> Result {
    let mut datasets = vec!["temple-ring".to_string(), "fox".to_string()];
    let mut query = "?nerf=off".to_string();
    let mut nerf_minutes: Option<f64> = None;
    let mut rest = args.iter();
    while let Some(arg) = rest.next() {
        match arg.as_str() {
            "--only" => {
                let name = rest
                    .next()
                    .filter(|n| DATASETS.contains(&n.as_str()))
                    .ok_or_else(|| format!("--only needs one of {}", DATASETS.join(", ")))?;
                datasets = vec![name.clone()];
            }
            "--pairs" => match rest.next().map(String::as_str) {
                Some("primary") => query.push_str("&pairs=primary"),
                Some("pool") => {}
                _ => return Err("--pairs needs pool (the default) or primary".into()),
            },
            "--nerf" => nerf_minutes = nerf_minutes.or(Some(10.0)),
            "--minutes" => {
                let minutes = rest
                    .next()
                    .and_then(|m| m.parse::<f64>().ok())
                    .filter(|m| *m > 0.0 && *m <= 120.0)
                    .ok_or("--minutes needs a number of minutes in (0, 120]")?;
                nerf_minutes = Some(minutes);
            }
            other => {
                return Err(format!(
                "bench page: unknown option `{other}` (options: --only {}, --pairs pool|primary, --nerf, --minutes N)",
                DATASETS.join("|")
            ))
            }
        }
    }
    if let Some(_minutes) = nerf_minutes {
        query = query.replace("nerf=off", "nerf=cpu");
    }
    setup::ensure()?;
    let root = root();
    build::build_pkg()?;
    let url = serve::spawn(root.clone())?;
    run_cmd(
        Command::new("node")
            .arg("tests/e2e/bench-page.mjs")
            .current_dir(&root)
            .env("INSTANT3D_URL", &url)
            .env("INSTANT3D_BENCH_DATASETS", datasets.join(","))
            .env("INSTANT3D_BENCH_QUERY", &query)
            .env("INSTANT3D_BENCH_NERF_MINUTES", nerf_minutes.map(|m| m.to_string()).unwrap_or_default()),
    )?;
    if let Some(minutes) = nerf_minutes {
        // The CLI after the page, not beside it: each has the cores to itself.
        run_cmd(Command::new("cargo").args(["build", "--release", "--bin", "instant3d"]).current_dir(&root))?;
        for name in &datasets {
            cli_beside(&root, name, minutes)?;
        }
    }
    Ok(())
}

/// The native CLI on the same photos as the page, for the same minutes of
/// training on all the cores (the page's pool is one worker a core): `instant3d
/// reconstruct`, then `instant3d nerf --page` (the page's CPU field, batch
/// and cascades) on photos downscaled to the page's 1024 px, scored on one
/// held-out photo at 2, 5 and 10 minutes (those within). `--page` holds out
/// the page's photo (the middle one), trains over the page's background and
/// prints the page's own score of it (its "page dB" column) beside the
/// full-size PSNR.
fn cli_beside(root: &Path, name: &str, minutes: f64) -> Result {
    let cli = root.join("target/release/instant3d");
    let work = root.join("target/bench/page").join(format!("{name}-cli"));
    let _ = std::fs::remove_dir_all(&work);
    std::fs::create_dir_all(&work).map_err(|e| format!("creating {}: {e}", work.display()))?;
    let photos = match name {
        "sample" => {
            run_cmd(Command::new(&cli).arg("sample").arg(work.join("sample")))?;
            work.join("sample/images")
        }
        "fox" => root.join("../shared/data/fox/images"),
        other => root.join("../shared/data").join(other),
    };
    let model = work.join("model");
    println!("bench page: {name} through the CLI: reconstruct");
    run_cmd(Command::new(&cli).arg("reconstruct").arg(&photos).arg("--out").arg(&model))?;
    // transforms.json names its photos images/NAME, beside it.
    let images = model.join("images");
    std::os::unix::fs::symlink(&photos, &images)
        .map_err(|e| format!("linking {} to {}: {e}", images.display(), photos.display()))?;
    let transforms = std::fs::read_to_string(model.join("transforms.json"))
        .map_err(|e| format!("reading {}/transforms.json: {e}", model.display()))?;
    let registered = transforms.matches("\"file_path\"").count();
    if registered < 2 {
        return Err(format!("bench page: the CLI registered {registered} photos of {name}; nothing to hold out"));
    }
    let seconds = minutes * 60.0;
    let marks: Vec<String> =
        [120.0, 300.0, 600.0].into_iter().filter(|&m| m < seconds).map(|m: f64| format!("{m}")).collect();
    println!(
        "bench page: {name} through the CLI: nerf --page for {seconds} s, the middle of {registered} photos held out"
    );
    let mut nerf = Command::new(&cli);
    nerf.arg("nerf")
        .arg(&model)
        .args(["--page", "--max-side", "1024", "--seconds", &format!("{seconds}")])
        .arg("--out")
        .arg(work.join("nerf"));
    if !marks.is_empty() {
        nerf.args(["--eval-at", &marks.join(",")]);
    }
    run_cmd(&mut nerf)
}
