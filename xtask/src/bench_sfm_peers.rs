//! The SfM peers of `cargo xtask bench sfm` beside ours and COLMAP 3.8:
//! COLMAP 4.2 incremental and global (pycolmap 4.2.1, run by
//! xtask/peers/colmap42.py from a venv made in target/bench/peers/venv) and
//! openmvg-sfm 0.1.0 (`cargo install openmvg-cli` with Rust 1.97 into
//! target/bench/peers/openmvg). Both are installed here when missing and
//! reused when present; one that cannot be installed is an `Err` the table
//! shows, never a stopped bench. COLMAP 4.2's two mappers share one
//! extraction + matching database, timed once and marked as shared.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use crate::bench_sfm::{timed, MAX_FEATURES, MAX_IMAGE_SIZE};
use crate::util::{output, which, Result};

/// The pinned versions this bench installs.
const PYCOLMAP: &str = "4.2.1";
const OPENMVG_CLI: &str = "0.1.0";
const OPENMVG_TOOLCHAIN: &str = "1.97";

/// A tool of the comparison, as `--peers` names it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub(crate) enum Peer {
    Ours,
    Colmap38,
    Colmap42,
    Glomap,
    Openmvg,
}

const ALL: [(Peer, &str); 5] = [
    (Peer::Ours, "ours"),
    (Peer::Colmap38, "colmap38"),
    (Peer::Colmap42, "colmap42"),
    (Peer::Glomap, "glomap"),
    (Peer::Openmvg, "openmvg"),
];

impl Peer {
    /// `--peers ours,colmap38,...` (None: all, in the table's order).
    pub(crate) fn parse_list(list: Option<&str>) -> Result<Vec<Peer>> {
        let Some(list) = list else { return Ok(ALL.iter().map(|(p, _)| *p).collect()) };
        let mut peers = Vec::new();
        for name in list.split(',').map(str::trim).filter(|n| !n.is_empty()) {
            let names: Vec<&str> = ALL.iter().map(|(_, n)| *n).collect();
            let peer = ALL
                .iter()
                .find(|(_, n)| *n == name)
                .map(|(p, _)| *p)
                .ok_or_else(|| format!("bench sfm: --peers takes a list of {names:?}, not {name:?}"))?;
            if !peers.contains(&peer) {
                peers.push(peer);
            }
        }
        Ok(peers)
    }

    pub(crate) fn label(self) -> &'static str {
        match self {
            Peer::Ours => "ours",
            Peer::Colmap38 => "COLMAP 3.8",
            Peer::Colmap42 => "COLMAP 4.2 incremental",
            Peer::Glomap => "COLMAP 4.2 global",
            Peer::Openmvg => "openmvg-sfm 0.1.0",
        }
    }
}

/// What one tool did on one dataset.
pub(crate) struct Outcome {
    /// (stage, wall seconds, reused from another tool's run rather than run for this one).
    pub stages: Vec<(String, f64, bool)>,
    pub wall: f64,
    pub peak_mib: f64,
    /// A COLMAP model folder eval-sfm reads (text or binary).
    pub model: PathBuf,
}

fn peers_dir(root: &Path) -> PathBuf {
    root.join("target/bench/peers")
}

/// Installs what `tools` need where missing; per tool, Ok or why it cannot run.
pub(crate) fn prepare(tools: &[Peer], root: &Path) -> HashMap<Peer, Result> {
    let mut ready = HashMap::new();
    if tools.contains(&Peer::Colmap38) {
        if let Err(why) = crate::setup::ensure_peers() {
            println!("bench sfm: setup did not finish ({why}); going on with what is installed");
        }
        let colmap = if which("colmap").is_some() {
            Ok(())
        } else {
            Err("COLMAP 3.8 not installed (Debian: apt-get install colmap)".to_string())
        };
        ready.insert(Peer::Colmap38, colmap);
    }
    if tools.contains(&Peer::Colmap42) || tools.contains(&Peer::Glomap) {
        let venv = ensure_venv(root).map(|_| ());
        if let Err(why) = &venv {
            println!("bench sfm: COLMAP 4.2 will be left out: {why}");
        }
        ready.insert(Peer::Colmap42, venv.clone());
        ready.insert(Peer::Glomap, venv);
    }
    if tools.contains(&Peer::Openmvg) {
        let openmvg = ensure_openmvg(root).map(|_| ());
        if let Err(why) = &openmvg {
            println!("bench sfm: openmvg-sfm will be left out: {why}");
        }
        ready.insert(Peer::Openmvg, openmvg);
    }
    ready
}

fn python(root: &Path) -> PathBuf {
    peers_dir(root).join("venv/bin/python")
}

fn pycolmap_version(root: &Path) -> Option<String> {
    let python = python(root);
    let out = Command::new(&python)
        .args(["-c", "import pycolmap; print(pycolmap.__version__, '|', pycolmap.COLMAP_version)"])
        .output()
        .ok()?;
    out.status.success().then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

/// The venv with pycolmap 4.2.1 (CPU wheels), made or repaired when it does not import.
fn ensure_venv(root: &Path) -> Result<PathBuf> {
    let python = python(root);
    if pycolmap_version(root).is_some_and(|v| v.starts_with(&format!("{PYCOLMAP} "))) {
        return Ok(python);
    }
    let venv = peers_dir(root).join("venv");
    println!("bench sfm: installing pycolmap {PYCOLMAP} into {}", venv.display());
    if !python.is_file() {
        crate::util::run(Command::new("python3").arg("-m").arg("venv").arg(&venv))
            .map_err(|e| format!("could not make the venv (Debian: apt-get install python3-venv): {e}"))?;
    }
    let mut pip = Command::new(venv.join("bin/pip"));
    pip.args(["install", "--disable-pip-version-check", &format!("pycolmap=={PYCOLMAP}")]);
    if Path::new("/opt/wheels").is_dir() {
        pip.args(["--find-links", "/opt/wheels"]);
    }
    crate::util::run(&mut pip).map_err(|e| format!("pip could not install pycolmap {PYCOLMAP}: {e}"))?;
    match pycolmap_version(root) {
        Some(v) if v.starts_with(&format!("{PYCOLMAP} ")) => Ok(python),
        other => Err(format!("pycolmap {PYCOLMAP} does not import from {} (got {other:?})", venv.display())),
    }
}

fn openmvg_bin(root: &Path) -> PathBuf {
    peers_dir(root).join("openmvg/bin/openmvg-sfm")
}

/// openmvg-sfm, built once with its own toolchain (about 10 minutes on 2 cores).
fn ensure_openmvg(root: &Path) -> Result<PathBuf> {
    let bin = openmvg_bin(root);
    if bin.is_file() {
        return Ok(bin);
    }
    let toolchains = output("rustup", &["toolchain", "list"])
        .ok_or("rustup is not on PATH; openmvg-cli needs Rust 1.97 from rustup")?;
    if !toolchains.lines().any(|l| l.starts_with(&format!("{OPENMVG_TOOLCHAIN}-")) || l.starts_with(OPENMVG_TOOLCHAIN))
    {
        println!("bench sfm: installing Rust {OPENMVG_TOOLCHAIN} for openmvg-cli");
        crate::util::run(Command::new("rustup").args([
            "toolchain",
            "install",
            OPENMVG_TOOLCHAIN,
            "--profile",
            "minimal",
        ]))
        .map_err(|e| format!("could not install Rust {OPENMVG_TOOLCHAIN}: {e}"))?;
    }
    let dir = peers_dir(root).join("openmvg");
    let log = peers_dir(root).join("openmvg-install.log");
    std::fs::create_dir_all(peers_dir(root)).map_err(|e| e.to_string())?;
    println!(
        "bench sfm: building openmvg-cli {OPENMVG_CLI} into {} (about 10 minutes once on 2 cores; log in {})",
        dir.display(),
        log.display()
    );
    let file = std::fs::File::create(&log).map_err(|e| format!("{}: {e}", log.display()))?;
    let err = file.try_clone().map_err(|e| e.to_string())?;
    // The outer `cargo xtask` sets these for itself; the install must use its own toolchain and target dir.
    let status = Command::new("rustup")
        .args(["run", OPENMVG_TOOLCHAIN, "cargo", "install", "openmvg-cli", "--version", OPENMVG_CLI])
        .arg("--root")
        .arg(&dir)
        .env_remove("CARGO_TARGET_DIR")
        .env_remove("RUSTUP_TOOLCHAIN")
        .env_remove("CARGO")
        .env_remove("RUSTC")
        .stdout(file)
        .stderr(err)
        .status()
        .map_err(|e| format!("could not start cargo install: {e}"))?;
    if !status.success() || !bin.is_file() {
        let text = std::fs::read_to_string(&log).unwrap_or_default();
        let tail: Vec<&str> = text.lines().rev().take(5).collect::<Vec<_>>().into_iter().rev().collect();
        return Err(format!("cargo install openmvg-cli {OPENMVG_CLI} failed ({status}): {}", tail.join(" / ")));
    }
    Ok(bin)
}

/// Versions really used, for the line above the table.
pub(crate) fn versions(tools: &[Peer], ready: &HashMap<Peer, Result>, root: &Path) -> Vec<String> {
    let ok = |p: Peer| tools.contains(&p) && ready.get(&p).is_some_and(|r| r.is_ok());
    let mut lines = Vec::new();
    if ok(Peer::Colmap38) {
        let out = Command::new("colmap").arg("-h").env("QT_QPA_PLATFORM", "offscreen").output();
        let text = out.map(|o| String::from_utf8_lossy(&o.stdout).to_string()).unwrap_or_default();
        lines.push(
            text.lines().map(str::trim).find(|l| !l.is_empty()).unwrap_or("colmap (version unknown)").to_string(),
        );
    }
    if ok(Peer::Colmap42) || ok(Peer::Glomap) {
        let v = pycolmap_version(root).unwrap_or_default();
        lines.push(format!("pycolmap {}", v.replace(" | ", " (") + ")"));
    }
    if ok(Peer::Openmvg) {
        let v = output(&openmvg_bin(root).display().to_string(), &["--version"]).unwrap_or_default();
        lines.push(if v.is_empty() { format!("openmvg-cli {OPENMVG_CLI}") } else { v });
    }
    lines
}

/// The `key=value` pairs of the script's `colmap42 ...` line in `log`.
fn script_line(log: &Path) -> HashMap<String, f64> {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    let line = text.lines().rev().find(|l| l.starts_with("colmap42 ")).unwrap_or("");
    line.split_whitespace()
        .filter_map(|kv| kv.split_once('=').and_then(|(k, v)| Some((k.to_string(), v.parse().ok()?))))
        .collect()
}

/// COLMAP 4.2's extraction + matching, done once per dataset for both mappers.
pub(crate) struct Features {
    by: Peer,
    extraction_s: f64,
    matching_s: f64,
    wall: f64,
    peak_mib: f64,
    db: PathBuf,
}

/// COLMAP 4.2 incremental (`Peer::Colmap42`) or global (`Peer::Glomap`):
/// the shared features (made here the first time), then the mapper.
pub(crate) fn pycolmap(
    tool: Peer,
    root: &Path,
    images: &Path,
    work: &Path,
    threads: &str,
    features: &mut Option<Result<Features>>,
) -> Result<Outcome> {
    let script = root.join("xtask/peers/colmap42.py");
    let python = python(root);
    if features.is_none() {
        let dir = work.join("colmap42-features");
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
        let db = dir.join("database.db");
        let log = dir.join("features.log");
        let run = timed(
            Command::new(&python).arg(&script).arg("features").arg(&db).arg(images).args([
                threads,
                MAX_IMAGE_SIZE,
                MAX_FEATURES,
            ]),
            &log,
        )
        .and_then(|(wall, peak_mib)| {
            let line = script_line(&log);
            let get = |k: &str| line.get(k).copied().ok_or(format!("no {k} in {}", log.display()));
            Ok(Features {
                by: tool,
                extraction_s: get("extraction_s")?,
                matching_s: get("matching_s")?,
                wall,
                peak_mib,
                db,
            })
        });
        if let Ok(f) = &run {
            println!(
                "  COLMAP 4.2 extraction {:.1} s, matching {:.1} s, peak {:.0} MiB",
                f.extraction_s, f.matching_s, f.peak_mib
            );
        }
        *features = Some(run);
    }
    let f = match features.as_ref().expect("made above") {
        Ok(f) => f,
        Err(why) => return Err(why.clone()),
    };
    let (mode, name) =
        if tool == Peer::Glomap { ("global", "colmap42-global") } else { ("incremental", "colmap42-incremental") };
    let dir = work.join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
    // Each mapper reads its own copy: the global one may write to the database.
    let db = dir.join("database.db");
    std::fs::copy(&f.db, &db).map_err(|e| format!("copying {}: {e}", f.db.display()))?;
    let model = dir.join("model-txt");
    let log = dir.join("mapping.log");
    let (wall, peak) =
        timed(Command::new(&python).arg(&script).arg(mode).arg(&db).arg(images).arg(threads).arg(&model), &log)?;
    let mapping_s = script_line(&log).get("mapping_s").copied().unwrap_or(wall);
    let shared = f.by != tool;
    Ok(Outcome {
        stages: vec![
            ("extraction".into(), f.extraction_s, shared),
            ("matching".into(), f.matching_s, shared),
            ("mapping".into(), mapping_s, false),
        ],
        wall: f.wall + wall,
        peak_mib: f.peak_mib.max(peak),
        model,
    })
}

/// openmvg-sfm's whole pipeline (SIFT, one shared camera), its COLMAP text export scored.
pub(crate) fn openmvg(root: &Path, images: &Path, work: &Path, threads: &str) -> Result<Outcome> {
    let dir = work.join("openmvg");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
    let out = dir.join("out");
    let log = dir.join("openmvg.log");
    let (wall, peak_mib) = timed(
        Command::new(openmvg_bin(root))
            .arg(images)
            .args(["--detector", "sift", "--share-intrinsics", "--max-dimension", MAX_IMAGE_SIZE])
            .args(["--colmap", "--no-progress", "--output"])
            .arg(&out)
            .env("RAYON_NUM_THREADS", threads),
        &log,
    )?;
    // Only the three model files, so eval-sfm reads exactly what was exported.
    let sparse = out.join("colmap/sparse/0");
    let model = dir.join("model-txt");
    std::fs::create_dir_all(&model).map_err(|e| e.to_string())?;
    for name in ["cameras.txt", "images.txt", "points3D.txt"] {
        std::fs::copy(sparse.join(name), model.join(name))
            .map_err(|e| format!("openmvg-sfm wrote no {}: {e}", sparse.join(name).display()))?;
    }
    let stages = openmvg_stages(&std::fs::read_to_string(&log).unwrap_or_default());
    let stages = if stages.is_empty() { vec![("total".to_string(), wall, false)] } else { stages };
    Ok(Outcome { stages, wall, peak_mib, model })
}

/// The two stage times openmvg-sfm prints on its last summary line,
/// "...: 47/47 cameras, 5012 landmarks, 9.81s frontend + 6.02s reconstruction"
/// (frontend: SIFT, matching and verification, tracks; it times no finer).
fn openmvg_stages(log: &str) -> Vec<(String, f64, bool)> {
    for line in log.lines().rev() {
        let Some(i) = line.find("s frontend + ") else { continue };
        let frontend = line[..i].rsplit(' ').next().and_then(|v| v.parse::<f64>().ok());
        let rest = &line[i + "s frontend + ".len()..];
        let reconstruction = rest.strip_suffix("s reconstruction").and_then(|v| v.trim().parse::<f64>().ok());
        if let (Some(f), Some(r)) = (frontend, reconstruction) {
            return vec![("frontend".into(), f, false), ("reconstruction".into(), r, false)];
        }
    }
    Vec::new()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn openmvg_summary_line_gives_two_stages() {
        let log = "incremental: 47/47 cameras, 5012 landmarks, 9.81s frontend + 6.02s reconstruction\nPLY: x";
        let stages = openmvg_stages(log);
        assert_eq!(stages, vec![("frontend".into(), 9.81, false), ("reconstruction".into(), 6.02, false)]);
        assert!(openmvg_stages("error: no").is_empty());
    }

    #[test]
    fn peers_list_parses_and_rejects_unknown_names() {
        assert_eq!(Peer::parse_list(Some("ours, glomap,ours")).unwrap(), vec![Peer::Ours, Peer::Glomap]);
        assert_eq!(Peer::parse_list(None).unwrap().len(), 5);
        assert!(Peer::parse_list(Some("colmap39")).is_err());
    }
}
