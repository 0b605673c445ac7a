//! `cargo xtask bench page [--only temple-ring|fox|sample] [--pairs primary]`:
//! the page's own wall time in headless Chromium (tests/e2e/bench-page.mjs),
//! from choosing the files to a finished model, per stage, with the
//! registered count and digests of the model, for the SfM table beside
//! COLMAP's native time. The default runs temple-ring (47 photos) and fox
//! (50 portrait JPEGs); `--pairs primary` keeps the per-pair stage in the
//! primary worker, to compare with the pool. `--nerf` lets the radiance
//! field train after SfM (CPU path) for `--minutes N` (default 10) and
//! prints the held-out PSNR at 2, 5 and 10 minutes (those within N) and at
//! the end, with a screenshot of the NeRF view at rest once it has sharpened.
//! Builds and serves the release page first.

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
    )
}
