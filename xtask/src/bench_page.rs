//! `cargo xtask bench page`: the page's own wall time on the temple-ring
//! photos in headless Chromium (tests/e2e/bench-temple.mjs), from choosing
//! the files to a finished model, for the SfM table beside COLMAP's native
//! time. Builds and serves the release page first.

use std::process::Command;

use crate::util::{root, run as run_cmd, Result};
use crate::{build, serve, setup};

pub fn run() -> Result {
    setup::ensure()?;
    let root = root();
    build::build_pkg()?;
    let url = serve::spawn(root.clone())?;
    run_cmd(Command::new("node").arg("tests/e2e/bench-temple.mjs").current_dir(&root).env("INSTANT3D_URL", &url))
}
