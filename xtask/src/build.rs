//! `cargo xtask build`: the release wasm build, wasm-bindgen's JS glue into
//! web/pkg (ignored by git), wasm-opt from npm's binaryen when present, and
//! the module's size raw and gzipped.

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use crate::setup;
use crate::util::{root, run as run_cmd, secs, Result};

/// Features the Rust toolchain's wasm32 target emits; wasm-opt must accept them.
const WASM_OPT_FEATURES: &[&str] = &[
    "--enable-simd",
    "--enable-bulk-memory",
    "--enable-nontrapping-float-to-int",
    "--enable-sign-ext",
    "--enable-mutable-globals",
    "--enable-reference-types",
    "--enable-multivalue",
];

/// Builds web/pkg and returns the path of the final .wasm.
pub fn run() -> Result<PathBuf> {
    setup::ensure()?;
    build_pkg()
}

/// The build itself, for callers that already ran setup.
pub fn build_pkg() -> Result<PathBuf> {
    let start = Instant::now();
    let wasm = build_unoptimised()?;
    optimise(&wasm, start)?;
    Ok(wasm)
}

/// The release build and wasm-bindgen's glue into web/pkg, not yet through
/// wasm-opt ([`optimise`]): the path of web/pkg's .wasm.
pub fn build_unoptimised() -> Result<PathBuf> {
    let root = root();
    run_cmd(
        Command::new("cargo")
            .args(["build", "--release", "--lib", "--package", "instant3d", "--target", "wasm32-unknown-unknown"])
            .current_dir(&root),
    )?;
    let built = root.join("target/wasm32-unknown-unknown/release/instant3d.wasm");
    let pkg = root.join("web/pkg");
    run_cmd(
        Command::new("wasm-bindgen")
            .args(["--target", "web", "--no-typescript", "--out-dir"])
            .arg(&pkg)
            .arg(&built)
            .current_dir(&root),
    )?;
    Ok(pkg.join("instant3d_bg.wasm"))
}

/// wasm-opt -O2 over web/pkg's module in place, then its size raw and
/// gzipped (with the time since `start`). npm's binaryen is itself wasm and
/// runs on one core: about 50 s on the 2-core machine, which `cargo xtask
/// test` spends beside the browser suites (they build their own module).
pub fn optimise(wasm: &std::path::Path, start: Instant) -> Result {
    let root = root();
    // Debian's binaryen (108) writes a module that crashes at start-up after
    // wasm-bindgen; only the pinned npm build is used.
    let wasm_opt = root.join("web/node_modules/.bin/wasm-opt");
    if wasm_opt.is_file() {
        let before = file_size(wasm);
        run_cmd(Command::new(&wasm_opt).arg("-O2").args(WASM_OPT_FEATURES).arg(wasm).arg("-o").arg(wasm))?;
        println!("build: wasm-opt -O2: {} -> {}", mib(before), mib(file_size(wasm)));
    } else {
        println!("build: wasm-opt not found (cargo xtask setup installs it); shipping the unoptimised module");
    }
    println!(
        "build: {} is {} raw, {} gzipped ({})",
        rel(wasm),
        mib(file_size(wasm)),
        mib(gzipped_size(wasm)),
        secs(start)
    );
    Ok(())
}

fn rel(path: &std::path::Path) -> String {
    path.strip_prefix(root()).unwrap_or(path).display().to_string()
}

fn file_size(path: &std::path::Path) -> u64 {
    std::fs::metadata(path).map(|m| m.len()).unwrap_or(0)
}

fn gzipped_size(path: &std::path::Path) -> u64 {
    Command::new("gzip").args(["-9", "-c"]).arg(path).output().map(|out| out.stdout.len() as u64).unwrap_or(0)
}

fn mib(bytes: u64) -> String {
    format!("{:.2} MiB", bytes as f64 / (1024.0 * 1024.0))
}
