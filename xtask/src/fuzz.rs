//! `cargo xtask fuzz [--minutes N | --seconds N] [--target NAME]`: runs the
//! cargo-fuzz targets in fuzz/ (one per reader of outside bytes) with a
//! memory cap standing in for the browser tab (3.5 GiB), each from its seed
//! corpus in fuzz/corpus/<target>/ (files the project wrote). New inputs go to
//! fuzz/corpus-found/ and crashes to fuzz/artifacts/, both ignored by git: a
//! crash found becomes a regression test in tests/hostile_inputs.rs.
//! `cargo xtask test` runs a short pass (`--seconds N`, see `test::fuzz_step`). Ends with a
//! `test result:` line (one pass per clean target) that the test driver counts.

use std::process::Command;
use std::time::Instant;

use crate::util::{root, secs, Result};

pub const TARGETS: &[&str] =
    &["share", "weights", "colmap_binary", "colmap_text", "ply", "transforms", "json", "exif", "glb", "image"];
/// The tab: a wasm32 instance addresses 4 GiB; the cap leaves room for the page.
const MEMORY_CAP_MB: u32 = 3584;
/// One input taking longer than this is a hang (the march settings that never ended).
const INPUT_TIMEOUT_S: u32 = 10;

pub fn run(args: &[String]) -> Result {
    let mut seconds = 60u64;
    let mut only: Option<String> = None;
    let mut args = args.iter();
    while let Some(arg) = args.next() {
        let mut number = |what: &str| -> Result<u64> {
            args.next().and_then(|v| v.parse().ok()).ok_or_else(|| format!("fuzz: {what} takes a whole number"))
        };
        match arg.as_str() {
            "--minutes" => seconds = number("--minutes")? * 60,
            "--seconds" => seconds = number("--seconds")?,
            "--target" => only = Some(args.next().cloned().ok_or("fuzz: --target takes a name")?),
            other => return Err(format!("fuzz: unknown option `{other}` (--minutes N, --seconds N, --target NAME)")),
        }
    }
    let targets: Vec<&str> = match &only {
        Some(name) if TARGETS.contains(&name.as_str()) => vec![name.as_str()],
        Some(name) => return Err(format!("fuzz: no target `{name}`; the targets are {}", TARGETS.join(", "))),
        None => TARGETS.to_vec(),
    };
    fuzz(&targets, seconds)
}

fn fuzz(targets: &[&str], seconds: u64) -> Result {
    let start = Instant::now();
    crate::setup::ensure_fuzz_tools()?;
    let fuzz_dir = root().join("fuzz");
    let build = Instant::now();
    crate::util::run(Command::new("cargo").args(["+nightly", "fuzz", "build", "-O"]).current_dir(&fuzz_dir))?;
    println!("fuzz: built {} targets ({})", TARGETS.len(), secs(build));
    let mut passed = 0;
    let mut failed = Vec::new();
    for target in targets {
        let found = fuzz_dir.join("corpus-found").join(target);
        let artifacts = fuzz_dir.join("artifacts").join(target);
        let _ = std::fs::create_dir_all(&found);
        let _ = std::fs::create_dir_all(&artifacts);
        let seeds = fuzz_dir.join("corpus").join(target);
        let output = Command::new("cargo")
            .args(["+nightly", "fuzz", "run", "-O", target])
            .arg(&found)
            .arg(&seeds)
            .arg("--")
            .arg(format!("-max_total_time={seconds}"))
            .arg(format!("-rss_limit_mb={MEMORY_CAP_MB}"))
            .arg(format!("-malloc_limit_mb={MEMORY_CAP_MB}"))
            .arg(format!("-timeout={INPUT_TIMEOUT_S}"))
            .arg(format!("-artifact_prefix={}/", artifacts.display()))
            .arg("-print_final_stats=1")
            .current_dir(&fuzz_dir)
            .output()
            .map_err(|err| format!("fuzz: could not start cargo fuzz: {err}"))?;
        let log = String::from_utf8_lossy(&output.stderr);
        let runs = log
            .lines()
            .find_map(|l| l.strip_prefix("stat::number_of_executed_units:"))
            .map(|n| n.trim().to_string())
            .unwrap_or_else(|| "?".into());
        let peak = log
            .lines()
            .find_map(|l| l.strip_prefix("stat::peak_rss_mb:"))
            .map(|n| n.trim().to_string())
            .unwrap_or_else(|| "?".into());
        if output.status.success() {
            passed += 1;
            println!("fuzz {target}: clean, {runs} inputs in {seconds} s, peak RSS {peak} MB");
        } else {
            let tail: Vec<&str> = log.lines().rev().take(40).collect::<Vec<_>>().into_iter().rev().collect();
            println!(
                "fuzz {target}: FAILED after {runs} inputs (crash input in {}):\n{}",
                artifacts.display(),
                tail.join("\n")
            );
            failed.push(*target);
        }
    }
    println!("fuzz: {} targets, {seconds} s each, {}", targets.len(), secs(start));
    println!(
        "test result: {}. {passed} passed; {} failed; 0 ignored",
        if failed.is_empty() { "ok" } else { "FAILED" },
        failed.len()
    );
    if failed.is_empty() {
        Ok(())
    } else {
        Err(format!("fuzz: {} found a crash: make each input in fuzz/artifacts/ a regression test", failed.join(", ")))
    }
}
