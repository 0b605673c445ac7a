//! The native command-line front end over the same library as the page.
//! Batch work and benchmarks run here; every message comes from the
//! library's typed errors, and a bad file never stops the others.

#[cfg(not(target_arch = "wasm32"))]
fn main() -> std::process::ExitCode {
    // wgpu reports shader and validation errors through `log`; warnings and
    // errors reach stderr by default, RUST_LOG=info (or debug) shows more.
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("warn")).init();
    cli::main()
}

#[cfg(target_arch = "wasm32")]
fn main() {}

#[cfg(not(target_arch = "wasm32"))]
mod cli {
    use std::path::{Path, PathBuf};
    use std::process::ExitCode;

    use instant3d::gpu::GpuContext;
    use instant3d::session::{Event, Session};

    const USAGE: &str = "\
usage: instant3d <command> [arguments]

  inspect PATH...   decode photos (files or folders) and report each one's size,
                    or why it cannot be used
  gpu               report the GPU adapter (or that the CPU fallback will be used)
  reconstruct IMAGES_DIR --out OUT_DIR [--single-camera] [--max-image-size N] [--threads N]
                    [--max-features N] [--seed N] [--camera-model NAME]
                    [--pairs auto|exhaustive|sequential:N|retrieval:N]
                    Structure-from-Motion: writes OUT_DIR/sparse (COLMAP text + binary),
                    OUT_DIR/points.ply, OUT_DIR/transforms.json, OUT_DIR/report.json
  nerf SCENE --out OUT_DIR [--seconds S | --steps N]
                    train the hash-grid NeRF on a transforms.json scene, render its test
                    views to OUT_DIR/test and write OUT_DIR/metrics.json (PSNR, SSIM)
  nerf-compare SCENE [--seconds S] [--max-side PX] [--test-views K] [--rays N]
                    the CPU and the GPU NeRF trainer on one scene for the same time,
                    scored on the same test views (bench nerf --gpu)
  mesh SCENE --out OUT_DIR [--seconds S] [--resolution R] [--faces N]
                    train the NeRF, then write its surface (mesh.ply/.obj/.glb), a dense
                    cloud (points.ply, points.glb with cameras) and the silhouette IoU
  sample OUT_DIR    write the built-in demo sample: rendered photos of a textured
                    scene (OUT_DIR/images) with their true cameras (OUT_DIR/sparse/0,
                    OUT_DIR/transforms.json)
  sample OUT_DIR --views N [--size WxH] [--supersampling S] [--threads T]
                    the same scene on a ring of N views (default 1600x1200, focal
                    0.875 x width), rendered straight to disk (bench sfm-scale)
  match IMG_A IMG_B --json OUT [--max-image-size PX] [--max-features N]
                    SIFT-match two photos; OUT holds both sizes, the keypoints in pixels
                    of the original images (top-left pixel centre at (0, 0)) and the matches
  extract IMAGES_DIR [--threads N] [--gpu] [--max-image-size PX] [--max-features N]
                    time SIFT on every photo of a folder (for `cargo xtask bench features`)
  eval-sfm MODEL_DIR (--middlebury PAR --size WxH | --transforms JSON)
                    score a COLMAP model against a reference (bench sfm)
  eval-features DIR [--peer PEER_DIR] [--max-features N]
                    score SIFT on an Oxford affine set (DIR/img1..6, DIR/H1to2p..H1to6p):
                    repeatability and correct matches within 3 px for pairs 1->k; with
                    --peer, also score another detector's features (PEER_DIR/imgK.feat:
                    u32 count, count x (f32 x, f32 y), count x 128 bytes) with the same matcher
";

    pub fn main() -> ExitCode {
        let args: Vec<String> = std::env::args().skip(1).collect();
        match args.first().map(String::as_str) {
            Some("inspect") if args.len() > 1 => inspect(&args[1..]),
            Some("gpu") => gpu(),
            Some("sample") if args.len() == 2 => sample(Path::new(&args[1])),
            Some("sample") if args.len() > 2 => sample_ring(&args[1..]),
            Some("reconstruct") => instant3d::sfm::cli::main(&args[1..]),
            Some("nerf") if args.len() > 1 => match instant3d::nerf::cli::run(&args[1..]) {
                Ok(summary) => {
                    println!("{summary}");
                    ExitCode::SUCCESS
                }
                Err(err) => {
                    eprintln!("{err}");
                    ExitCode::FAILURE
                }
            },
            Some("nerf-compare") if args.len() > 1 => instant3d::nerf::gpu::compare::run(&args[1..]).map_or_else(
                |e| {
                    eprintln!("{e}");
                    ExitCode::FAILURE
                },
                |s| {
                    print!("{s}");
                    ExitCode::SUCCESS
                },
            ),
            Some("mesh") if args.len() > 1 => instant3d::mesh::cli::run(&args[1..]).map_or_else(
                |e| {
                    eprintln!("{e}");
                    ExitCode::FAILURE
                },
                |s| {
                    println!("{s}");
                    ExitCode::SUCCESS
                },
            ),
            Some("eval-features") if args.len() > 1 => eval_features(&args[1..]),
            Some("match") => instant3d::features::cli::main(&args[1..]),
            Some("extract") => instant3d::features::cli::extract_main(&args[1..]),
            Some("eval-sfm") => instant3d::sfm::evaluation::run(&args[1..]).map_or_else(
                |e| {
                    eprintln!("{e}");
                    ExitCode::FAILURE
                },
                |line| {
                    println!("{line}");
                    ExitCode::SUCCESS
                },
            ),
            Some("--help") | Some("-h") | Some("help") => {
                print!("{USAGE}");
                ExitCode::SUCCESS
            }
            _ => {
                eprint!("{USAGE}");
                ExitCode::from(2)
            }
        }
    }

    /// Files under `paths`, folders expanded one level deep in name order.
    fn files_in(paths: &[String]) -> Vec<PathBuf> {
        let mut files = Vec::new();
        for path in paths.iter().map(Path::new) {
            if path.is_dir() {
                let mut entries: Vec<PathBuf> = std::fs::read_dir(path)
                    .map(|dir| dir.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.is_file()).collect())
                    .unwrap_or_default();
                entries.sort();
                files.extend(entries);
            } else {
                files.push(path.to_path_buf());
            }
        }
        files
    }

    fn inspect(paths: &[String]) -> ExitCode {
        let mut session = Session::new();
        for path in files_in(paths) {
            let name = path.display().to_string();
            match std::fs::read(&path) {
                Ok(bytes) => match session.add_image(&name, &bytes) {
                    Event::ImageDecoded { width, height, features, .. } => {
                        println!("{name}: {width} x {height}, {features} features")
                    }
                    Event::ImageRejected { message, .. } => eprintln!("skipped {message}"),
                    // A photo's intake reports only the two above; the others are the pipeline's.
                    other => eprintln!("{name}: {}", other.to_json().to_compact_string()),
                },
                Err(err) => eprintln!("skipped {name}: cannot read it ({err})"),
            }
        }
        println!("{} usable, {} skipped", session.images().len(), session.rejected().len());
        if session.images().is_empty() {
            ExitCode::FAILURE
        } else {
            ExitCode::SUCCESS
        }
    }

    /// Tolerance of a correct match (Mikolajczyk et al.'s protocol).
    const EVAL_TOLERANCE_PX: f64 = 3.0;
    /// Pairs where the peer finds fewer correct matches than this are not compared.
    const EVAL_MIN_PEER_CORRECT: usize = 20;

    struct FeatureSet {
        positions: Vec<(f32, f32)>,
        descriptors: Vec<u8>,
    }

    fn read_peer_features(path: &Path) -> Result<FeatureSet, String> {
        let bytes = std::fs::read(path).map_err(|err| format!("{}: {err}", path.display()))?;
        let count =
            u32::from_le_bytes(bytes.get(..4).ok_or("empty file")?.try_into().map_err(|_| "short header")?) as usize;
        let (xy_end, total) = (4 + count * 8, 4 + count * 8 + count * 128);
        if bytes.len() != total {
            return Err(format!("{}: {} bytes, expected {total} for {count} features", path.display(), bytes.len()));
        }
        let positions = bytes[4..xy_end]
            .chunks_exact(8)
            .map(|c| {
                (
                    f32::from_le_bytes(c[..4].try_into().unwrap_or_default()),
                    f32::from_le_bytes(c[4..].try_into().unwrap_or_default()),
                )
            })
            .collect();
        Ok(FeatureSet { positions, descriptors: bytes[xy_end..].to_vec() })
    }

    fn find_image(dir: &Path, stem: &str) -> Option<PathBuf> {
        ["png", "pgm", "ppm", "jpg"].iter().map(|ext| dir.join(format!("{stem}.{ext}"))).find(|p| p.is_file())
    }

    fn eval_features(args: &[String]) -> ExitCode {
        use instant3d::features::evaluation::{parse_homography, score_pair};
        use instant3d::features::{detect_and_describe, match_descriptors, MatchOptions, SiftOptions};
        let dir = PathBuf::from(&args[0]);
        // The detection time below is printed as one thread's (a pool of one).
        let one_thread = instant3d::parallel::Pool::new(1);
        let mut peer_dir = None;
        let mut options = SiftOptions::default();
        let mut rest = args[1..].iter();
        while let Some(arg) = rest.next() {
            match (arg.as_str(), rest.next()) {
                ("--peer", Some(p)) => peer_dir = Some(PathBuf::from(p)),
                ("--max-features", Some(n)) => match n.parse() {
                    Ok(n) => options.max_features = n,
                    Err(_) => return usage_error("--max-features needs a number"),
                },
                _ => return usage_error(&format!("unexpected argument {arg}")),
            }
        }
        let mut ours = Vec::new();
        let mut sizes = Vec::new();
        let mut detect_seconds = 0.0;
        for k in 1..=6 {
            let Some(path) = find_image(&dir, &format!("img{k}")) else {
                eprintln!("{}: no img{k}.png/.pgm/.ppm/.jpg", dir.display());
                return ExitCode::FAILURE;
            };
            let decoded = match std::fs::read(&path)
                .map_err(|e| e.to_string())
                .and_then(|b| instant3d::io::image::decode(&path.display().to_string(), &b).map_err(|e| e.to_string()))
            {
                Ok(d) => d,
                Err(err) => {
                    eprintln!("{err}");
                    return ExitCode::FAILURE;
                }
            };
            let grey = instant3d::io::image::grey_from_rgba(&decoded);
            let start = std::time::Instant::now();
            let features = match one_thread
                .install(|| detect_and_describe(grey.width as usize, grey.height as usize, &grey.pixels, &options))
            {
                Ok(f) => f,
                Err(err) => {
                    eprintln!("{err}");
                    return ExitCode::FAILURE;
                }
            };
            detect_seconds += start.elapsed().as_secs_f64();
            sizes.push((grey.width, grey.height));
            ours.push(FeatureSet {
                positions: features.keypoints.iter().map(|k| (k.x, k.y)).collect(),
                descriptors: features.descriptors,
            });
        }
        let peer: Option<Vec<FeatureSet>> = match &peer_dir {
            None => None,
            Some(p) => match (1..=6).map(|k| read_peer_features(&p.join(format!("img{k}.feat")))).collect() {
                Ok(sets) => Some(sets),
                Err(err) => {
                    eprintln!("{err}");
                    return ExitCode::FAILURE;
                }
            },
        };
        println!(
            "{}: ours {} features in img1, detection {detect_seconds:.2} s for 6 images (1 thread)",
            dir.display(),
            ours[0].positions.len()
        );
        if let Some(peer) = &peer {
            println!("{}: peer {} features in img1", dir.display(), peer[0].positions.len());
        }
        let mut missed = Vec::new();
        for k in 2..=6 {
            let h_path = dir.join(format!("H1to{k}p"));
            let Some(h) = std::fs::read_to_string(&h_path).ok().and_then(|t| parse_homography(&t)) else {
                eprintln!("{}: not a readable homography", h_path.display());
                return ExitCode::FAILURE;
            };
            let score = |sets: &[FeatureSet]| {
                let matches =
                    match_descriptors(&sets[0].descriptors, &sets[k - 1].descriptors, &MatchOptions::default());
                score_pair(&sets[0].positions, &sets[k - 1].positions, &matches, &h, sizes[k - 1], EVAL_TOLERANCE_PX)
            };
            let mine = score(&ours);
            let mut line = format!(
                "  1->{k}: ours {:5} correct of {:5} matches, repeatability {:5.1} %",
                mine.correct_matches,
                mine.matches,
                100.0 * mine.repeatability
            );
            if let Some(peer) = &peer {
                let theirs = score(peer);
                line += &format!(
                    " | peer {:5} correct of {:5}, repeatability {:5.1} % | ours/peer {:.2}",
                    theirs.correct_matches,
                    theirs.matches,
                    100.0 * theirs.repeatability,
                    mine.correct_matches as f64 / theirs.correct_matches.max(1) as f64
                );
                if theirs.correct_matches >= EVAL_MIN_PEER_CORRECT && mine.correct_matches < theirs.correct_matches {
                    missed.push(k);
                }
            }
            println!("{line}");
        }
        if peer.is_some() {
            if missed.is_empty() {
                println!("target met: at least the peer's correct matches on every pair where it has {EVAL_MIN_PEER_CORRECT} or more");
            } else {
                println!("target missed on pairs 1->{missed:?}");
            }
        }
        ExitCode::SUCCESS
    }

    fn usage_error(message: &str) -> ExitCode {
        eprintln!("{message}\n\n{USAGE}");
        ExitCode::from(2)
    }

    fn sample(dir: &Path) -> ExitCode {
        // The same sample as the page's "Try the sample".
        let written = instant3d::synthetic::render::demo_sample().and_then(|scene| {
            instant3d::synthetic::render::write_sample_dir(&scene, dir)?;
            Ok(scene.views.len())
        });
        match written {
            Ok(views) => {
                println!("wrote {views} views with their true cameras to {}", dir.display());
                ExitCode::SUCCESS
            }
            Err(err) => {
                eprintln!("{err}");
                ExitCode::FAILURE
            }
        }
    }

    fn sample_ring(args: &[String]) -> ExitCode {
        let option = |name: &str| args.iter().position(|a| a == name).and_then(|i| args.get(i + 1));
        let number = |name: &str, default: usize| option(name).map_or(Some(default), |v| v.parse().ok());
        let size = option("--size").map_or(Some((1600, 1200)), |s| {
            s.split_once('x').and_then(|(w, h)| Some((w.parse().ok()?, h.parse().ok()?)))
        });
        let (Some(views), Some((width, height)), Some(supersampling), Some(threads)) =
            (number("--views", 0), size, number("--supersampling", 1), number("--threads", 1))
        else {
            return usage_error("sample: --views, --supersampling and --threads take whole numbers, --size takes WxH");
        };
        if views == 0 {
            return usage_error("sample: name the number of views with --views N");
        }
        let options = instant3d::synthetic::render::RenderOptions {
            width,
            height,
            num_views: views,
            focal_px: 0.875 * width as f64,
            supersampling: supersampling as u32,
            ..Default::default()
        };
        let dir = Path::new(&args[0]);
        match instant3d::synthetic::render::write_ring_dir(&options, dir, threads) {
            Ok(()) => {
                println!("wrote {views} views of {width}x{height} with their true cameras to {}", dir.display());
                ExitCode::SUCCESS
            }
            Err(err) => {
                eprintln!("{err}");
                ExitCode::FAILURE
            }
        }
    }

    fn gpu() -> ExitCode {
        match pollster::block_on(GpuContext::request()) {
            Ok(gpu) => {
                println!("GPU: {}", gpu.report);
                ExitCode::SUCCESS
            }
            Err(err) => {
                println!("{err}");
                ExitCode::SUCCESS
            }
        }
    }
}
