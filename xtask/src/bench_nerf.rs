//! `cargo xtask bench nerf`: trains the CPU NeRF on ../shared/data/lego-400
//! (release build, 2 threads, the CLI's defaults) for 5 minutes of training
//! time and evaluates on every test view that ships (r_0, r_10, .. r_190)
//! after 1, 2 and 5 minutes; evaluation time is not counted as training.
//! Prints the table (training seconds, steps, rays/s and samples/s so far,
//! mean test PSNR and SSIM on white); the per-view scores and the renders
//! are under target/bench/nerf/lego-400. Figures go into issue notes.

use std::process::Command;

use crate::util::{root, run as run_cmd, Result};

/// Training seconds at which the test views are scored; the last is the end of the run.
const CHECKPOINTS_S: [u32; 3] = [60, 120, 300];
/// The machine has two cores; so does the number quoted.
const THREADS: &str = "2";

pub fn run(args: &[String]) -> Result {
    if !args.is_empty() {
        return Err(format!("usage: cargo xtask bench nerf (no options; got {args:?})"));
    }
    let root = root();
    let data = root.join("../shared/data/lego-400/transforms_train.json");
    if !data.is_file() {
        return Err(format!("missing benchmark data {} (see ../shared/data/README.md)", data.display()));
    }
    run_cmd(Command::new("cargo").args(["build", "--release", "--bin", "instant3d"]).current_dir(&root))?;
    let out = root.join("target/bench/nerf/lego-400");
    let _ = std::fs::remove_dir_all(&out);
    let (last, earlier) = CHECKPOINTS_S.split_last().expect("checkpoints are listed");
    let eval_at: Vec<String> = earlier.iter().map(u32::to_string).collect();
    let result = Command::new(root.join("target/release/instant3d"))
        .arg("nerf")
        .arg(&data)
        .arg("--out")
        .arg(&out)
        .args(["--seconds", &last.to_string(), "--eval-at", &eval_at.join(","), "--threads", THREADS])
        .output()
        .map_err(|e| format!("could not run target/release/instant3d: {e}"))?;
    let log = out.join("train.log");
    let _ = std::fs::create_dir_all(&out);
    let _ = std::fs::write(&log, &result.stderr);
    if !result.status.success() {
        return Err(format!(
            "instant3d nerf failed ({}): {}",
            result.status,
            String::from_utf8_lossy(&result.stderr).lines().last().unwrap_or("")
        ));
    }
    println!("\nlego-400, {THREADS} threads, all test views that ship, composited on white (log: {}):", log.display());
    print!("{}", String::from_utf8_lossy(&result.stdout));
    Ok(())
}
