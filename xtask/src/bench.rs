//! `cargo xtask bench features`: our SIFT against COLMAP 3.8's on the same
//! images in the same run, scored by the same matcher and the same
//! homographies (the Oxford graffiti and boat sets in ../shared/data), with
//! both detectors' times on one thread. Prints the table; the figures go
//! into issue notes, not into tests.

use std::process::Command;
use std::time::Instant;

use crate::setup;
use crate::util::{root, run as run_cmd, which, Result};

/// Dumps COLMAP's keypoints (x, y) and descriptors from its database into
/// one `.feat` file per image: u32 count, count x 2 f32, count x 128 bytes.
const DUMP_COLMAP_FEATURES: &str = r#"
import os, sqlite3, struct, sys
db, out = sys.argv[1], sys.argv[2]
os.makedirs(out, exist_ok=True)
con = sqlite3.connect(db)
names = dict(con.execute("select image_id, name from images"))
keypoints = {i: (rows, cols, data) for i, rows, cols, data in con.execute("select image_id, rows, cols, data from keypoints")}
for i, rows, cols, data in con.execute("select image_id, rows, cols, data from descriptors"):
    krows, kcols, kdata = keypoints[i]
    assert rows == krows and cols == 128
    xy = b"".join(kdata[r * kcols * 4 : r * kcols * 4 + 8] for r in range(krows))
    stem = os.path.splitext(names[i])[0]
    with open(os.path.join(out, stem + ".feat"), "wb") as f:
        f.write(struct.pack("<I", rows) + xy + data)
"#;

const SETS: &[&str] = &["affine-graf", "affine-boat"];

pub fn run(args: &[String]) -> Result {
    match args.first().map(String::as_str) {
        Some("features") => features(),
        Some("nerf") => crate::bench_nerf::run(&args[1..]),
        _ => Err("usage: cargo xtask bench features | nerf".into()),
    }
}

fn features() -> Result {
    setup::ensure()?;
    let root = root();
    if which("python3").is_none() {
        return Err("python3 is needed to read COLMAP's feature database (its sqlite3 module)".into());
    }
    run_cmd(Command::new("cargo").args(["build", "--release", "--bin", "instant3d"]).current_dir(&root))?;
    let cli = root.join("target/release/instant3d");
    let work = root.join("target/bench/features");
    for set in SETS {
        let data = root.join("../shared/data").join(set);
        if !data.is_dir() {
            return Err(format!("missing benchmark data {}", data.display()));
        }
        let images = work.join(set).join("images");
        let _ = std::fs::remove_dir_all(work.join(set));
        std::fs::create_dir_all(&images).map_err(|e| e.to_string())?;
        for entry in std::fs::read_dir(&data).map_err(|e| e.to_string())?.flatten() {
            let name = entry.file_name().to_string_lossy().to_string();
            if name.starts_with("img") {
                std::fs::copy(entry.path(), images.join(&name)).map_err(|e| e.to_string())?;
            }
        }
        let database = work.join(set).join("colmap.db");
        let start = Instant::now();
        run_quiet(
            Command::new("colmap")
                .args(["feature_extractor", "--database_path"])
                .arg(&database)
                .arg("--image_path")
                .arg(&images)
                .args(["--SiftExtraction.use_gpu", "0", "--SiftExtraction.num_threads", "1", "--ImageReader.single_camera", "1"])
                .env("QT_QPA_PLATFORM", "offscreen"),
        )?;
        let colmap_seconds = start.elapsed().as_secs_f64();
        let peer = work.join(set).join("colmap-features");
        run_cmd(Command::new("python3").arg("-c").arg(DUMP_COLMAP_FEATURES).arg(&database).arg(&peer))?;
        println!("\n{set}: COLMAP 3.8 feature_extractor took {colmap_seconds:.2} s for 6 images (1 thread, includes reading images and writing its database)");
        run_cmd(Command::new(&cli).arg("eval-features").arg(&data).arg("--peer").arg(&peer))?;
    }
    Ok(())
}

/// Runs a chatty tool, showing its output only when it fails.
fn run_quiet(command: &mut Command) -> Result {
    let shown = format!("{command:?}");
    let out = command.output().map_err(|err| format!("could not start {shown}: {err}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!("{shown} failed:\n{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr)))
    }
}
