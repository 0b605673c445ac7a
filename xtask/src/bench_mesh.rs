//! `cargo xtask bench mesh`: the iso-surface stages timed natively at
//! 256^3 on an analytic surface (no NeRF in the way), then the whole
//! lego-400 run: train the CPU NeRF, extract its mesh at 256^3, and score
//! the mesh's silhouettes at the 20 test cameras against the test images'
//! alpha masks (IoU). Then temple-ring (issue 10 item 4): our SfM
//! reconstruction of the 47 photos (made once, reused while its model is
//! there), the NeRF trained on it, its dense cloud moved into the
//! Middlebury frame by the similarity of the camera centres and compared
//! with the object's published bounding box (share inside, inside +10%,
//! 1-99% extent per axis), with points_view.png to look at. Prints the
//! summaries; OUT_DIRs are under target/bench/mesh.

use std::process::Command;

use crate::util::{root, run as run_cmd, Result};

/// Training time for the IoU run: a few minutes on two cores.
const LEGO_TRAIN_SECONDS: &str = "180";
/// Training time for the temple-ring cloud.
const TEMPLE_TRAIN_SECONDS: &str = "180";
/// templeRing's tight bounding box, as its README.txt states it.
const TEMPLE_BOX: &str = "-0.023121,-0.038009,-0.091940,0.078626,0.121636,-0.017395";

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
    run_cmd(
        Command::new(&cli)
            .arg("mesh")
            .arg(&lego)
            .args(["--seconds", LEGO_TRAIN_SECONDS, "--resolution", "256", "--out"])
            .arg(&lego_out),
    )?;
    run_temple(&cli, &root.join("../shared/data/temple-ring"), &work.join("temple-ring"))?;
    println!("bench mesh: meshes, previews and report.json in {}", work.display());
    Ok(())
}

/// temple-ring: reconstruct (unless done), train, dense cloud against the published box.
fn run_temple(cli: &std::path::Path, data: &std::path::Path, work: &std::path::Path) -> Result {
    let par = data.join("templeR_par.txt");
    if !par.is_file() {
        return Err(format!("missing benchmark data {} (templeR_par.txt)", data.display()));
    }
    let recon = work.join("recon");
    if !recon.join("sparse/cameras.bin").is_file() {
        run_cmd(Command::new(cli).arg("reconstruct").arg(data).args(["--threads", "2", "--out"]).arg(&recon))?;
    }
    // reconstruct's transforms.json names images/NAME beside it; the photos stay where they are.
    let images = recon.join("images");
    if !images.exists() {
        std::os::unix::fs::symlink(data.canonicalize().map_err(|e| format!("{}: {e}", data.display()))?, &images)
            .map_err(|e| format!("could not link {}: {e}", images.display()))?;
    }
    run_cmd(
        Command::new(cli)
            .arg("mesh")
            .arg(&recon)
            .args(["--seconds", TEMPLE_TRAIN_SECONDS, "--threads", "2", "--align-middlebury"])
            .arg(&par)
            // The photos' backdrop is black: a fixed black background lets rays that see it stay empty.
            .args(["--reference-box", TEMPLE_BOX, "--background", "0,0,0", "--out"])
            .arg(work.join("nerf")),
    )
}
