//! `cargo xtask bench nerf --gpu`: the CPU and the GPU NeRF trainer side by
//! side on ../shared/data/lego-400 (`instant3d nerf-compare`): the same
//! options, seed and training time each, samples/s and PSNR on the same
//! test views after a third, two thirds and all of it. Without a GPU
//! driver the GPU path runs on lavapipe, which shows it is correct, not
//! its speed; on a real card it shows the speed-up.

use std::process::Command;

use crate::util::{root, run as run_cmd, Result};

/// Training seconds per path.
const SECONDS: &str = "90";

pub fn run() -> Result {
    let root = root();
    let data = root.join("../shared/data/lego-400/transforms_train.json");
    if !data.is_file() {
        return Err(format!("missing benchmark data {} (see ../shared/data/README.md)", data.display()));
    }
    run_cmd(Command::new("cargo").args(["build", "--release", "--bin", "instant3d"]).current_dir(&root))?;
    let result = Command::new(root.join("target/release/instant3d"))
        .args(["nerf-compare"])
        .arg(&data)
        .args(["--seconds", SECONDS, "--max-side", "100", "--test-views", "4", "--rays", "256", "--threads", "2"])
        .env("XDG_RUNTIME_DIR", std::env::var("XDG_RUNTIME_DIR").unwrap_or_else(|_| "/tmp".into()))
        .output()
        .map_err(|e| format!("could not run target/release/instant3d: {e}"))?;
    if !result.status.success() {
        return Err(format!(
            "instant3d nerf-compare failed ({}): {}",
            result.status,
            String::from_utf8_lossy(&result.stderr).lines().last().unwrap_or("")
        ));
    }
    println!("\nlego-400, CPU then GPU, {SECONDS} s of training each, 100 px views:");
    print!("{}", String::from_utf8_lossy(&result.stdout));
    Ok(())
}
