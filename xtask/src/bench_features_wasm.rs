//! The wasm single-thread figure of `cargo xtask bench features`: the
//! release wasm32 build (the page's, SIMD included) with wasm-bindgen's
//! Node.js glue, timed in Node (V8, the engine Chromium runs the page on)
//! through the page's own per-photo call, `Engine.prepare_file` (decode,
//! intake at 1600 px, SIFT with the page's options), on one thread; and
//! the native CLI on the same photos, one thread, for the ratio.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::util::{root, run as run_cmd, which, Result};

/// Times `Engine.prepare_file` on each photo given; prints one JSON line.
const NODE_TIMER: &str = r#"
const fs = require("fs");
const path = require("path");
// With `node -e`, the arguments start at argv[1].
const [pkg, ...photos] = process.argv.slice(1);
const { Engine } = require(pkg);
const engine = new Engine(() => {});
const seconds = [];
let bytes = 0;
for (const photo of photos) {
  const data = fs.readFileSync(photo);
  const start = performance.now();
  bytes += engine.prepare_file(path.basename(photo), data).length;
  seconds.push((performance.now() - start) / 1000);
}
console.log(JSON.stringify({ seconds, entry_bytes: bytes }));
"#;

/// Photos timed (the first of the set, sorted): enough to let V8 tier up,
/// few enough to keep the bench short.
pub const PHOTOS: usize = 6;

/// Builds the wasm module, times it in Node on the first [`PHOTOS`] of
/// `photos`, then the native CLI on the same photos with one thread;
/// prints both and their ratio. Scratch files go under `work`.
pub fn time(cli: &Path, photos: &[PathBuf], work: &Path) -> Result {
    if which("node").is_none() {
        println!("    wasm, one thread: not timed (node is not on PATH)");
        return Ok(());
    }
    let photos = &photos[..photos.len().min(PHOTOS)];
    // Links to the timed photos only, for the native run.
    let photos_dir = work.join("wasm-images");
    let _ = std::fs::remove_dir_all(&photos_dir);
    std::fs::create_dir_all(&photos_dir).map_err(|e| e.to_string())?;
    for photo in photos {
        std::os::unix::fs::symlink(photo, photos_dir.join(photo.file_name().unwrap_or_default()))
            .map_err(|e| e.to_string())?;
    }
    let root = root();
    run_cmd(
        Command::new("cargo")
            .args(["build", "--release", "--lib", "--package", "instant3d", "--target", "wasm32-unknown-unknown"])
            .current_dir(&root),
    )?;
    let glue = work.join("wasm-node");
    let _ = std::fs::remove_dir_all(&glue);
    run_cmd(
        Command::new("wasm-bindgen")
            .args(["--target", "nodejs", "--no-typescript", "--out-dir"])
            .arg(&glue)
            .arg(root.join("target/wasm32-unknown-unknown/release/instant3d.wasm")),
    )?;
    let out = Command::new("node")
        .arg("-e")
        .arg(NODE_TIMER)
        .arg(glue.join("instant3d.js"))
        .args(photos)
        .output()
        .map_err(|e| format!("could not start node: {e}"))?;
    if !out.status.success() {
        return Err(format!(
            "the wasm timing in node failed:\n{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    let seconds = parse_seconds(&text).ok_or_else(|| format!("unexpected output from the node timer: {text}"))?;
    let wasm_total: f64 = seconds.iter().sum();
    let start = std::time::Instant::now();
    let native = crate::bench::output_of(Command::new(cli).arg("extract").arg(&photos_dir).args([
        "--threads",
        "1",
        "--max-image-size",
        "1600",
    ]))?;
    let native_total = start.elapsed().as_secs_f64();
    let shown: Vec<String> = seconds.iter().map(|s| format!("{s:.2}")).collect();
    println!(
        "    wasm, one thread (Node {}, the page's Engine.prepare_file: decode + intake + SIFT): {} photos in {wasm_total:.2} s, {:.2} s per photo (each: {} s)",
        crate::util::output("node", &["--version"]).unwrap_or_default(),
        seconds.len(),
        wasm_total / seconds.len().max(1) as f64,
        shown.join(", ")
    );
    println!(
        "    native, one thread, same photos (`instant3d extract --threads 1`): {native_total:.2} s; wasm/native {:.2} ({})",
        wasm_total / native_total,
        native.trim()
    );
    Ok(())
}

/// The `seconds` array of the timer's JSON line.
fn parse_seconds(text: &str) -> Option<Vec<f64>> {
    let start = text.find("\"seconds\":[")? + "\"seconds\":[".len();
    let end = start + text[start..].find(']')?;
    text[start..end].split(',').map(|v| v.trim().parse().ok()).collect()
}
