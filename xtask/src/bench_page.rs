//! `cargo xtask bench page [--only temple-ring|fox|sample] [--pairs primary]`:
//! the page's own wall time in headless Chromium (tests/e2e/bench-page.mjs),
//! from choosing the files to a finished model, per stage, with the
//! registered count and digests of the model, for the SfM table beside
//! COLMAP's native time. The default runs temple-ring (47 photos) and fox
//! (50 portrait JPEGs); `--pairs primary` keeps the per-pair stage in the
//! primary worker, to compare with the pool. Builds and serves the release
//! page first.

use std::process::Command;

use crate::util::{root, run as run_cmd, Result};
use crate::{build, serve, setup};

const DATASETS: &[&str] = &["temple-ring", "fox", "sample"];

pub fn run(args: &[String]) -> Result {
    let mut datasets = vec!["temple-ring".to_string(), "fox".to_string()];
    let mut query = "?nerf=off".to_string();
    let mut rest = args.iter();
    while let Some(arg) = rest.next() {
        match arg.as_str() {
            "--only" => {
                let name = rest.next().filter(|n| DATASETS.contains(&n.as_str())).ok_or_else(|| format!("--only needs one of {}", DATASETS.join(", ")))?;
                datasets = vec![name.clone()];
            }
            "--pairs" => match rest.next().map(String::as_str) {
                Some("primary") => query.push_str("&pairs=primary"),
                Some("pool") => {}
                _ => return Err("--pairs needs pool (the default) or primary".into()),
            },
            other => return Err(format!("bench page: unknown option `{other}` (options: --only {}, --pairs pool|primary)", DATASETS.join("|"))),
        }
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
            .env("INSTANT3D_BENCH_QUERY", &query),
    )
}
