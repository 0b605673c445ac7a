//! `cargo xtask setup`: installs what building and testing need, and only
//! what is missing, so it is quick (well under 2 s) when all is there.
//! `build`, `serve` and `test` run it first.

use std::process::Command;
use std::time::Instant;

use crate::util::{output, root, run as run_cmd, secs, which, Result};

/// Debian packages and why each is needed.
const APT_PACKAGES: &[(&str, &str)] = &[
    ("chromium", "headless browser for the wasm and page tests"),
    ("chromium-driver", "lets wasm-bindgen-test drive Chromium"),
    ("mesa-vulkan-drivers", "lavapipe, a CPU Vulkan driver, so GPU kernels are tested without a GPU"),
    ("libvulkan1", "the Vulkan loader"),
    ("libheif-examples", "heif-enc/heif-dec: the phone-photo test makes a HEIC with EXIF from a JPEG"),
    ("webp", "cwebp: the phone-photo test makes a WebP with an EXIF chunk"),
    ("libavif-bin", "avifenc: the phone-photo test makes an AVIF with an Exif item"),
    ("libimage-exiftool-perl", "exiftool: the phone-photo test checks and writes the EXIF the encoders carry over"),
    ("colmap", "COLMAP 3.8: tests/formats_colmap.rs has it read the models we write (26 MB, about 25 s to install)"),
];

pub fn run() -> Result {
    ensure()
}

/// Installs whatever is missing; prints one line per thing it had to do.
pub fn ensure() -> Result {
    let start = Instant::now();
    let mut done = Vec::new();
    ensure_wasm_target(&mut done)?;
    ensure_components(&mut done)?;
    ensure_wasm_bindgen_cli(&mut done)?;
    ensure_apt_packages(APT_PACKAGES, &mut done)?;
    ensure_npm_tools(&mut done)?;
    if done.is_empty() {
        println!("setup: everything is in place ({})", secs(start));
    } else {
        println!("setup: installed {} ({})", done.join(", "), secs(start));
    }
    Ok(())
}

/// rustfmt and clippy, which the test command's house rules run.
fn ensure_components(done: &mut Vec<String>) -> Result {
    let installed = output("rustup", &["component", "list", "--installed"])
        .ok_or("rustup is not on PATH: install Rust with rustup (https://rustup.rs) and run this again")?;
    for component in ["rustfmt", "clippy"] {
        if !installed.lines().any(|line| line.trim().starts_with(&format!("{component}-"))) {
            println!("setup: adding the {component} component");
            run_cmd(Command::new("rustup").args(["component", "add", component]))?;
            done.push(component.into());
        }
    }
    Ok(())
}

fn ensure_wasm_target(done: &mut Vec<String>) -> Result {
    let installed = output("rustup", &["target", "list", "--installed"])
        .ok_or("rustup is not on PATH: install Rust with rustup (https://rustup.rs) and run this again")?;
    if !installed.lines().any(|line| line.trim() == "wasm32-unknown-unknown") {
        println!("setup: adding the wasm32-unknown-unknown target");
        run_cmd(Command::new("rustup").args(["target", "add", "wasm32-unknown-unknown"]))?;
        done.push("wasm32 target".into());
    }
    Ok(())
}

/// The wasm-bindgen version Cargo.lock pins; the CLI must match it exactly.
pub fn locked_wasm_bindgen_version() -> Result<String> {
    let lock =
        std::fs::read_to_string(root().join("Cargo.lock")).map_err(|err| format!("reading Cargo.lock: {err}"))?;
    let mut lines = lock.lines();
    while let Some(line) = lines.next() {
        if line.trim() == "name = \"wasm-bindgen\"" {
            if let Some(version) = lines.next().and_then(|l| l.trim().strip_prefix("version = \"")) {
                return Ok(version.trim_end_matches('"').to_string());
            }
        }
    }
    Err("Cargo.lock does not pin wasm-bindgen; run `cargo generate-lockfile`".into())
}

fn ensure_wasm_bindgen_cli(done: &mut Vec<String>) -> Result {
    let want = locked_wasm_bindgen_version()?;
    let have = which("wasm-bindgen").and_then(|path| output(&path.to_string_lossy(), &["--version"]));
    let runner = which("wasm-bindgen-test-runner").is_some();
    if have.as_deref() == Some(&format!("wasm-bindgen {want}")) && runner {
        return Ok(());
    }
    println!(
        "setup: installing wasm-bindgen-cli {want} (found {}); this takes a few minutes once",
        have.as_deref().unwrap_or("none")
    );
    // Not `--locked`: one of the CLI's pinned transitive versions is not served
    // by this project's registry, and the unlocked build works.
    run_cmd(Command::new("cargo").args(["install", "wasm-bindgen-cli", "--version", &want, "--force"]))?;
    done.push(format!("wasm-bindgen-cli {want}"));
    Ok(())
}

/// What the benchmarks need: [`ensure`] already installs their apt peer,
/// COLMAP 3.8 (a test runs it too).
pub fn ensure_peers() -> Result {
    ensure()
}

fn missing_apt_packages(packages: &[(&'static str, &str)]) -> Vec<&'static str> {
    let names: Vec<&str> = packages.iter().map(|(name, _)| *name).collect();
    let out = Command::new("dpkg-query").args(["-W", "-f", "${Package} ${db:Status-Status}\\n"]).args(&names).output();
    let listed = out.map(|o| String::from_utf8_lossy(&o.stdout).to_string()).unwrap_or_default();
    names.into_iter().filter(|name| !listed.lines().any(|line| line == format!("{name} installed"))).collect()
}

fn ensure_apt_packages(packages: &[(&'static str, &str)], done: &mut Vec<String>) -> Result {
    if which("dpkg-query").is_none() {
        // Not Debian: say what is needed and trust the user's own package manager.
        let tools = ["chromium", "chromedriver", "colmap"];
        let missing: Vec<_> = tools.iter().filter(|t| which(t).is_none()).collect();
        if !missing.is_empty() {
            return Err(format!("not a Debian system and {missing:?} are not on PATH; install Chromium, chromedriver, a Vulkan driver (lavapipe) and COLMAP 3.8"));
        }
        return Ok(());
    }
    let missing = missing_apt_packages(packages);
    if missing.is_empty() {
        return Ok(());
    }
    let explain: Vec<String> = packages
        .iter()
        .filter(|(name, _)| missing.contains(name))
        .map(|(name, why)| format!("  {name}: {why}"))
        .collect();
    let is_root = output("id", &["-u"]).as_deref() == Some("0");
    if !is_root {
        return Err(format!(
            "these Debian packages are missing:\n{}\ninstall them with:\n  sudo apt-get install -y {}",
            explain.join("\n"),
            missing.join(" ")
        ));
    }
    println!("setup: installing {} with apt-get", missing.join(" "));
    run_cmd(Command::new("apt-get").args(["update", "-qq"]))?;
    run_cmd(
        Command::new("apt-get").args(["install", "-y", "-qq"]).args(&missing).env("DEBIAN_FRONTEND", "noninteractive"),
    )?;
    done.extend(missing.iter().map(|name| name.to_string()));
    Ok(())
}

/// playwright-core (page tests) and binaryen's wasm-opt, pinned in web/package-lock.json.
fn ensure_npm_tools(done: &mut Vec<String>) -> Result {
    let web = root().join("web");
    let have = ["playwright-core", "binaryen"]
        .iter()
        .all(|pkg| web.join("node_modules").join(pkg).join("package.json").is_file());
    if have {
        return Ok(());
    }
    if which("npm").is_none() {
        return Err("npm is not on PATH: install Node.js 18 or later (Debian: apt-get install -y nodejs npm)".into());
    }
    println!("setup: installing the npm tools in web/ (playwright-core, binaryen)");
    run_cmd(Command::new("npm").args(["ci", "--no-audit", "--no-fund", "--loglevel=error"]).current_dir(&web))?;
    done.push("npm tools".into());
    Ok(())
}

/// Nightly Rust and cargo-fuzz, for `cargo xtask fuzz` and the short fuzz
/// pass of `cargo xtask test` (not part of [`ensure`]: building needs neither).
/// Measured on this project's 2-core machine: cargo-fuzz installs in 83 s.
pub fn ensure_fuzz_tools() -> Result {
    let start = Instant::now();
    let mut done = Vec::new();
    let toolchains = output("rustup", &["toolchain", "list"])
        .ok_or("rustup is not on PATH: install Rust with rustup (https://rustup.rs)")?;
    if !toolchains.lines().any(|line| line.starts_with("nightly")) {
        println!("setup: installing the nightly toolchain (cargo-fuzz needs it)");
        run_cmd(Command::new("rustup").args(["toolchain", "install", "nightly", "--profile", "minimal"]))?;
        done.push("nightly toolchain");
    }
    if which("cargo-fuzz").is_none() {
        println!("setup: installing cargo-fuzz; this takes about a minute and a half once");
        run_cmd(Command::new("cargo").args(["install", "cargo-fuzz"]))?;
        done.push("cargo-fuzz");
    }
    if !done.is_empty() {
        println!("setup: installed {} ({})", done.join(", "), secs(start));
    }
    Ok(())
}
