//! `cargo xtask bench mesh`: the iso-surface stages timed natively at
//! 256^3 on an analytic surface (no NeRF in the way), then the whole
//! lego-400 run: train the CPU NeRF, extract its mesh at 256^3, and score
//! the mesh's silhouettes at the 20 test cameras against the test images'
//! alpha masks (IoU). Prints both summaries; OUT_DIRs are under
//! target/bench/mesh.

use std::process::Command;

use crate::util::{root, run as run_cmd, Result};

/// Training time for the IoU run: a few minutes on two cores.
const LEGO_TRAIN_SECONDS: &str = "180";

pub fn run() -> Result {
    let root = root();
    let lego = root.join("../shared/data/lego-400");
    if !lego.join("transforms_train.json").is_file() {
        return Err(format!("missing benchmark data {} (transforms_train.json)", lego.display()));
    }
    run_cmd(Command::new("cargo").args(["build", "--release", "--bin", "instant3d"]).current_dir(&root))?;
    let cli = root.join("target/release/instant3d");
    let work = root.join("target/bench/mesh");
    let analytic = work.join("analytic");
    let lego_out = work.join("lego-400");
    run_cmd(Command::new(&cli).args(["mesh", "--analytic", "--resolution", "256", "--out"]).arg(&analytic))?;
    run_cmd(Command::new(&cli).arg("mesh").arg(&lego).args(["--seconds", LEGO_TRAIN_SECONDS, "--resolution", "256", "--out"]).arg(&lego_out))?;
    println!("bench mesh: meshes, previews and report.json in {}", work.display());
    Ok(())
}
