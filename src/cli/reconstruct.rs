//! `instant3d reconstruct IMAGES_DIR --out OUT_DIR`: a thin front end over
//! the same [`Session`] the page drives. Reads the photos of a folder
//! (skipping, with a line each, those it cannot use), hands them to the
//! session as the page's pool of workers does (each photo prepared on its
//! own thread, taken in in name order), runs the session's reconstruction
//! with a plain progress line per stage from its events, and writes the
//! session's exports to a folder: the COLMAP model (text and binary), a
//! coloured PLY, transforms.json and report.json.

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::Args;

use crate::error::{Error, Result};
use crate::features::pairs::PairStrategy;
use crate::features::SiftOptions;
use crate::geometry::reconstruction::ImageId;
use crate::geometry::{CameraModel, Reconstruction};
use crate::io::colmap::{write_model_dir, ModelFormat};
use crate::io::image::{IntakeOptions, DEFAULT_MAX_SIDE_PX};
use crate::io::json::Json;
use crate::session::{CameraSharing, Progress, Session, SessionOptions};
use crate::sfm::mapper::PrincipalPointMode;
use crate::sfm::pipeline::PipelineOptions;

/// Structure-from-Motion on a folder of photos.
#[derive(Args, Debug, Clone, PartialEq)]
#[command(
    after_help = "Writes OUT_DIR/sparse (COLMAP text + binary), OUT_DIR/points.ply, OUT_DIR/transforms.json and OUT_DIR/report.json (what was registered, and why the rest was not); photos that form a separate group go to OUT_DIR/models/1, 2, ...\n\nCameras: photos with the same EXIF make, model and focal length and the same size share one camera; photos without EXIF share one per size. --single-camera and --camera-per-photo override that."
)]
pub struct ReconstructArgs {
    /// The folder of photos (its files, in name order; subfolders are not read).
    pub images_dir: PathBuf,
    /// The folder to write the model to.
    #[arg(long, value_name = "OUT_DIR")]
    pub out: PathBuf,
    /// Photos are reduced to at most this longest side before features are found.
    #[arg(long, value_name = "PX", default_value_t = DEFAULT_MAX_SIDE_PX)]
    pub max_image_size: u32,
    /// All photos come from one camera (one focal length and distortion for
    /// all, also where their EXIF differs); the photos must be of one size.
    #[arg(long, conflicts_with = "camera_per_photo")]
    pub single_camera: bool,
    /// Every photo gets a camera of its own (zoom lenses, mixed devices).
    #[arg(long)]
    pub camera_per_photo: bool,
    /// Seed of the mapper's random choices: the same seed repeats a run.
    #[arg(long, default_value_t = PipelineOptions::default().mapper.random_seed)]
    pub seed: u64,
    /// At most this many SIFT features a photo.
    #[arg(long, value_name = "N", default_value_t = SiftOptions::default().max_features)]
    pub max_features: usize,
    /// Threads for the per-photo and per-pair stages; 0 = all cores.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub threads: usize,
    /// Every camera in this model instead of SIMPLE_RADIAL.
    #[arg(long, value_name = "NAME", value_parser = parse_camera_model)]
    pub camera_model: Option<CameraModel>,
    /// Which photo pairs to match: auto, exhaustive, sequential:N (video frames,
    /// each with the next N) or retrieval:N (the N most similar by VLAD).
    #[arg(long, value_name = "STRATEGY", default_value = "auto", value_parser = parse_pairs)]
    pub pairs: PairStrategy,
    /// Whether bundle adjustment refines the principal point: auto (where the
    /// photos constrain it; report.json says why), fixed or refined.
    #[arg(long, value_name = "MODE", default_value = "auto", value_parser = parse_principal_point)]
    pub principal_point: PrincipalPointMode,
}

fn parse_principal_point(text: &str) -> std::result::Result<PrincipalPointMode, String> {
    match text {
        "auto" => Ok(PrincipalPointMode::Auto),
        "fixed" => Ok(PrincipalPointMode::Fixed),
        "refined" => Ok(PrincipalPointMode::Refined),
        _ => Err("takes auto, fixed or refined".into()),
    }
}

fn parse_camera_model(name: &str) -> std::result::Result<CameraModel, String> {
    CameraModel::from_name(name).ok_or_else(|| {
        let names: Vec<&str> = CameraModel::ALL.iter().map(|m| m.name()).collect();
        format!("unknown camera model {name}; one of {}", names.join(", "))
    })
}

/// `auto`, `exhaustive`, `sequential:N` or `retrieval:N` (N at least 1).
pub(crate) fn parse_pairs(text: &str) -> std::result::Result<PairStrategy, String> {
    let bad = || "takes auto, exhaustive, sequential:N or retrieval:N (N at least 1)".to_string();
    let count = |n: &str| n.parse::<usize>().ok().filter(|n| *n > 0).ok_or_else(bad);
    match text.split_once(':') {
        None if text == "auto" => Ok(PairStrategy::Auto),
        None if text == "exhaustive" => Ok(PairStrategy::Exhaustive),
        Some(("sequential", n)) => Ok(PairStrategy::Sequential { window: count(n)? }),
        Some(("retrieval", n)) => Ok(PairStrategy::Retrieval { neighbours: count(n)? }),
        _ => Err(bad()),
    }
}

impl ReconstructArgs {
    /// How the session takes the photos in: the page's defaults but for
    /// what the flags change, and no training copies (nothing trains here).
    pub fn session_options(&self) -> SessionOptions {
        SessionOptions {
            intake: IntakeOptions { max_side_px: self.max_image_size },
            sift: SiftOptions { max_features: self.max_features, ..SiftOptions::default() },
            cameras: if self.single_camera {
                CameraSharing::Single
            } else if self.camera_per_photo {
                CameraSharing::PerPhoto
            } else {
                CameraSharing::ByKey
            },
            camera_model: self.camera_model,
            keep_training_copies: false,
            ..SessionOptions::default()
        }
    }

    /// The pipeline the session runs: the page's, with the seed, threads and pairs given.
    pub fn pipeline_options(&self) -> PipelineOptions {
        let mut options = PipelineOptions::default();
        options.sift.max_features = self.max_features;
        options.mapper.random_seed = self.seed;
        options.num_threads = self.threads;
        options.pairs = self.pairs.clone();
        options.mapper.principal_point = self.principal_point;
        options
    }
}

/// The session's events as lines: a bar per stage on a terminal, a plain
/// line per stage (and per tenth of it) otherwise; sums the wall time spent
/// in each stage, in the order the stages first ran.
struct Printer {
    terminal: bool,
    current: Option<(String, Instant)>,
    last_tenth: Vec<(String, usize)>,
    seconds: Vec<(String, f64)>,
}

impl Printer {
    fn new() -> Self {
        Self { terminal: std::io::stdout().is_terminal(), current: None, last_tenth: Vec::new(), seconds: Vec::new() }
    }

    fn finish_stage(&mut self) {
        if let Some((stage, since)) = self.current.take() {
            let elapsed = since.elapsed().as_secs_f64();
            match self.seconds.iter_mut().find(|(s, _)| *s == stage) {
                Some((_, total)) => *total += elapsed,
                None => self.seconds.push((stage, elapsed)),
            }
            if self.terminal {
                println!();
            }
        }
    }
}

impl Progress for Printer {
    fn stage(&mut self, stage: &str, done: usize, total: usize) {
        if self.current.as_ref().map(|(s, _)| s.as_str()) != Some(stage) {
            let announced = self.seconds.iter().any(|(s, _)| s == stage);
            self.finish_stage();
            self.current = Some((stage.to_string(), Instant::now()));
            // Registration and bundle adjustment alternate; a plain log names each stage once.
            if !self.terminal && !announced {
                println!("{stage} ...");
            }
        }
        if self.terminal {
            const WIDTH: usize = 30;
            let filled = (done * WIDTH).checked_div(total).unwrap_or(WIDTH).min(WIDTH);
            print!("\r{stage:<18} [{}{}] {done}/{total}", "#".repeat(filled), " ".repeat(WIDTH - filled));
            let _ = std::io::stdout().flush();
        } else if let Some(tenth) = (done * 10).checked_div(total) {
            if stage == "bundle-adjustment" {
                return;
            }
            let last = match self.last_tenth.iter().position(|(s, _)| s == stage) {
                Some(i) => &mut self.last_tenth[i].1,
                None => {
                    self.last_tenth.push((stage.to_string(), 0));
                    &mut self.last_tenth.last_mut().expect("just pushed").1
                }
            };
            if tenth > *last {
                *last = tenth;
                println!("{stage}: {done}/{total}");
            }
        }
    }

    fn model(&mut self, _model: &Reconstruction, _newest: Option<ImageId>) {}

    fn new_model(&mut self, index: usize) {
        if index > 0 {
            self.finish_stage();
            println!("starting model {} on the images left over", index + 1);
        }
    }
}

/// A photo's file name must survive into the model: COLMAP's text files end
/// a name at whitespace, and a name that is not UTF-8 would be stored as
/// U+FFFD and no longer match its file. Such photos are skipped up front,
/// with the reason, instead of failing the run after SfM.
fn usable_name(path: &Path) -> Result<&str> {
    let name = path.file_name().unwrap_or_default();
    let Some(text) = name.to_str() else {
        return Err(Error::InvalidInput {
            detail: format!(
                "the file name {name:?} is not valid UTF-8, so the model could not name it; rename the file"
            ),
        });
    };
    if text.chars().any(|c| c.is_whitespace() || c.is_control()) {
        return Err(Error::InvalidInput { detail: format!("the file name {text:?} has a space or control character, which COLMAP model files cannot hold; rename it (e.g. with _ for spaces)") });
    }
    Ok(text)
}

/// The photos of `args.images_dir` taken into a session with `args`'
/// options, as the page's pool takes them: each prepared (decoded, SIFT) on
/// one of `--threads` threads, then added in name order; a file that cannot
/// be used is recorded with its reason.
///
/// Memory: each photo is reduced to its features (keypoints, colours at
/// them, descriptors: about 160 bytes a feature, 1.3 MB at 8192) and a
/// 48 px thumbnail as it is prepared, so at most `--threads` decoded photos
/// are held at once; no training copies are kept.
pub fn load_photos(args: &ReconstructArgs, progress: &mut dyn Progress) -> Result<Session> {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(&args.images_dir)
        .map_err(|e| Error::io(&args.images_dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file())
        .collect();
    entries.sort();
    let options = args.session_options();
    options.intake.check()?;
    let mut session = Session::with_options(options);
    let threads = crate::parallel::resolve(args.threads);
    progress.stage("features", 0, entries.len());
    let prepared = {
        let session = &session;
        crate::parallel::map_index_observed(
            threads,
            entries.len(),
            |i| {
                let path = &entries[i];
                let lossy = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
                let entry = usable_name(path).and_then(|name| {
                    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
                    session.prepare_image(name, &bytes)
                });
                (lossy, entry)
            },
            &mut |done| progress.stage("features", done, entries.len()),
        )
    };
    for (name, entry) in prepared {
        match entry {
            Ok(entry) => session.add_entry(entry),
            Err(err) => session.reject(&name, err),
        };
    }
    Ok(session)
}

/// Runs the command: prints progress and returns the closing summary.
pub fn run(args: &ReconstructArgs) -> Result<String> {
    let started = Instant::now();
    let mut printer = Printer::new();
    let mut session = load_photos(args, &mut printer)?;
    printer.finish_stage();
    for (_, err) in session.rejected() {
        println!("skipped {err}");
    }
    let names: Vec<String> = session.images().iter().map(|im| im.name.clone()).collect();
    if args.single_camera {
        let mut sizes: Vec<(u32, u32)> = session.images().iter().map(|im| im.working_size).collect();
        sizes.sort();
        sizes.dedup();
        if sizes.len() > 1 {
            return Err(Error::InvalidInput {
                detail: format!(
                    "--single-camera: these photos come in {} sizes ({}), so they cannot share one camera; leave the flag out (photos share a camera per size and EXIF camera)",
                    sizes.len(),
                    sizes.iter().map(|(w, h)| format!("{w}x{h}")).collect::<Vec<_>>().join(", ")
                ),
            });
        }
    }
    println!(
        "read {} images ({} skipped) in {:.1} s",
        names.len(),
        session.rejected().len(),
        started.elapsed().as_secs_f64()
    );
    let threads = crate::parallel::resolve(args.threads);
    let outcome = session.reconstruct(&args.pipeline_options(), &mut printer).map(|_| ());
    printer.finish_stage();
    std::fs::create_dir_all(&args.out).map_err(|e| Error::io(&args.out, e))?;
    let write = |name: &str, bytes: &[u8]| -> Result<PathBuf> {
        let path = args.out.join(name);
        std::fs::write(&path, bytes).map_err(|e| Error::io(&path, e))?;
        Ok(path)
    };
    let clock = |printer: &Printer| {
        [
            ("threads".to_string(), Json::Number(threads as f64)),
            (
                "seconds_per_stage".to_string(),
                Json::object(printer.seconds.iter().map(|(stage, s)| (stage.clone(), Json::Number(*s)))),
            ),
            ("seconds_total".to_string(), Json::Number(started.elapsed().as_secs_f64())),
        ]
    };
    let reason_list = |list: &[(String, String)]| {
        Json::Array(
            list.iter()
                .map(|(name, why)| {
                    Json::object([("image", Json::String(name.clone())), ("reason", Json::String(why.clone()))])
                })
                .collect(),
        )
    };
    let skipped: Vec<(String, String)> =
        session.rejected().iter().map(|(name, err)| (name.clone(), err.to_string())).collect();
    let placed = outcome.is_ok() && session.model().is_some_and(|m| !m.recon.images.is_empty());
    if !placed {
        // Nothing placed: report.json still says, photo by photo, why.
        let (report, reasons) = match (&outcome, session.model()) {
            (Ok(()), Some(model)) => (session.report()?, model.unregistered.clone()),
            _ => {
                let why = outcome.as_ref().err().map_or_else(|| "no model".to_string(), |e| e.to_string());
                let reasons: Vec<(String, String)> = names.iter().map(|n| (n.clone(), why.clone())).collect();
                let report = Json::object([
                    ("images", Json::Number(names.len() as f64)),
                    ("files_skipped", Json::Number(skipped.len() as f64)),
                    ("registered_images", Json::Number(0.0)),
                    ("models", Json::Number(0.0)),
                    ("unregistered", reason_list(&reasons)),
                    ("skipped", reason_list(&skipped)),
                ]);
                (report, reasons)
            }
        };
        let path = write("report.json", with_entries(report, clock(&printer)).to_pretty_string().as_bytes())?;
        for (name, why) in reasons.iter().chain(&skipped) {
            println!("not registered {name}: {why}");
        }
        return Err(Error::InvalidInput {
            detail: format!(
                "no photo could be placed ({} read, {} skipped); {} says why for each",
                names.len(),
                skipped.len(),
                path.display()
            ),
        });
    }
    let model = session.model().expect("placed");
    write_model_dir(&model.recon, &args.out.join("sparse"), ModelFormat::Text)?;
    write_model_dir(&model.recon, &args.out.join("sparse"), ModelFormat::Binary)?;
    // Further models (images that form a separate group) beside the largest.
    for (k, other) in model.other_models.iter().enumerate() {
        let dir = args.out.join("models").join((k + 1).to_string());
        write_model_dir(other, &dir, ModelFormat::Text)?;
        write_model_dir(other, &dir, ModelFormat::Binary)?;
    }
    write("points.ply", &session.export_ply()?)?;
    write("transforms.json", session.export_transforms_json()?.as_bytes())?;
    write("report.json", with_entries(session.report()?, clock(&printer)).to_pretty_string().as_bytes())?;
    for (stage, seconds) in &printer.seconds {
        println!("{stage}: {seconds:.1} s");
    }
    for (name, why) in &model.unregistered {
        println!("not registered {name}: {why}");
    }
    let first = &model.report.mapper;
    Ok(format!(
        "registered {} of {} images in {} model(s), {} points, mean reprojection error {:.3} px, {:.1} s; wrote {}",
        model.recon.images.len(),
        names.len(),
        1 + model.other_models.len(),
        model.recon.points3d.len(),
        first.mean_reprojection_error_px,
        started.elapsed().as_secs_f64(),
        args.out.display()
    ))
}

/// `report` (an object) with `entries` added at its end.
fn with_entries(report: Json, entries: impl IntoIterator<Item = (String, Json)>) -> Json {
    match report {
        Json::Object(mut fields) => {
            fields.extend(entries);
            Json::Object(fields)
        }
        other => other,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::{parse, Command};

    fn args(list: &[&str]) -> std::result::Result<ReconstructArgs, clap::Error> {
        let argv = ["instant3d", "reconstruct"].iter().chain(list);
        match parse(argv)?.command {
            Command::Reconstruct(args) => Ok(args),
            other => panic!("parsed as {other:?}"),
        }
    }

    #[test]
    fn parses_the_documented_arguments() {
        let parsed = args(&[
            "photos",
            "--out",
            "model",
            "--single-camera",
            "--seed",
            "7",
            "--max-image-size",
            "800",
            "--threads",
            "3",
            "--camera-model",
            "PINHOLE",
            "--pairs",
            "sequential:5",
        ])
        .unwrap();
        assert_eq!((parsed.threads, parsed.camera_model), (3, Some(CameraModel::Pinhole)));
        assert_eq!(parsed.pairs, PairStrategy::Sequential { window: 5 });
        assert_eq!((&parsed.images_dir, &parsed.out), (&PathBuf::from("photos"), &PathBuf::from("model")));
        assert!(parsed.single_camera && !parsed.camera_per_photo);
        assert_eq!((parsed.seed, parsed.max_image_size), (7, 800));
        assert_eq!(parsed.session_options().cameras, CameraSharing::Single);
        // The defaults are the page's.
        let plain = args(&["photos", "--out", "m"]).unwrap();
        let page = SessionOptions::default();
        let session = plain.session_options();
        assert_eq!((session.intake, session.sift, session.cameras), (page.intake, page.sift, page.cameras));
        assert_eq!(plain.pipeline_options(), PipelineOptions::default());
        assert_eq!(
            args(&["p", "--out", "m", "--camera-per-photo"]).unwrap().session_options().cameras,
            CameraSharing::PerPhoto
        );
    }

    #[test]
    fn bad_arguments_are_refused_and_help_is_not_an_error() {
        use clap::error::ErrorKind;
        for bad in [
            &["photos"][..],
            &["--out", "x"],
            &["photos", "--out"],
            &["photos", "--out", "x", "--bogus"],
            &["photos", "--out", "x", "--single-camra"],
            &["photos", "--out", "x", "--seed", "many"],
            &["photos", "--out", "x", "--threads", "1.5"],
            &["photos", "--out", "x", "--camera-model", "FISHEYE9"],
            &["photos", "--out", "x", "--pairs", "sequential:0"],
            &["photos", "--out", "x", "--single-camera", "--camera-per-photo"],
        ] {
            let err = args(bad).unwrap_err();
            assert_ne!(err.kind(), ErrorKind::DisplayHelp, "{bad:?}");
            assert_eq!(err.exit_code(), 2, "{bad:?}: {err}");
        }
        let help = args(&["--help"]).unwrap_err();
        assert_eq!((help.kind(), help.exit_code()), (ErrorKind::DisplayHelp, 0));
        assert!(help.to_string().contains("--single-camera"), "{help}");
        let missing = run(&args(&["/nonexistent/instant3d-photos", "--out", "/tmp/x"]).unwrap()).unwrap_err();
        assert_eq!((missing.kind(), crate::cli::exit_code(&missing)), ("io", 3));
    }

    /// `--single-camera` on photos of two sizes is refused before SfM
    /// (one camera has one size), with exit status 2; without the flag the
    /// same photos are read (and found unplaceable: they are flat grey).
    #[test]
    fn one_camera_for_photos_of_two_sizes_is_refused() {
        let dir = std::env::temp_dir().join(format!("instant3d-cli-sizes-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        image::DynamicImage::new_luma8(96, 64).save(dir.join("a.png")).unwrap();
        image::DynamicImage::new_luma8(64, 96).save(dir.join("b.png")).unwrap();
        let out = dir.join("out");
        let (photos, out) = (dir.to_str().unwrap(), out.to_str().unwrap());
        let err = run(&args(&[photos, "--out", out, "--single-camera", "--threads", "1"]).unwrap()).unwrap_err();
        assert!(err.to_string().contains("2 sizes"), "{err}");
        assert_eq!(crate::cli::exit_code(&err), 2);
        let err = run(&args(&[photos, "--out", out, "--threads", "1"]).unwrap()).unwrap_err();
        assert!(err.to_string().contains("no photo could be placed (2 read, 0 skipped)"), "{err}");
        std::fs::remove_dir_all(&dir).ok();
    }

    /// Poses and points of the two runs agree to this (the scene is a few units across).
    const SAME_MODEL_TOL: f64 = 1e-9;

    /// Item 1 of issue 21: the CLI is the page. The built-in sample as
    /// files through `instant3d reconstruct`, and as the page takes it
    /// (entries prepared from the decoded views, as the compute workers
    /// make them, into the primary's `Session::new()`, then the default
    /// pipeline), give the same model: the same photos registered under the
    /// same ids, the same points with the same tracks, and poses and
    /// positions equal to rounding (the binary model files store every f64
    /// as it is, so nothing is lost in the comparison).
    #[test]
    fn the_cli_and_the_page_give_the_same_model_for_the_sample() {
        let scene = crate::synthetic::render::demo_sample().unwrap();
        let dir = std::env::temp_dir().join(format!("instant3d-cli-page-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        crate::synthetic::render::write_sample_dir(&scene, &dir).unwrap();
        let out = dir.join("out");
        let images = dir.join("images");
        let summary = run(&args(&[images.to_str().unwrap(), "--out", out.to_str().unwrap()]).unwrap()).unwrap();
        assert!(summary.starts_with("registered"), "{summary}");
        let read = |name: &str| std::fs::read(out.join("sparse").join(name)).unwrap();
        let cli =
            crate::io::colmap::read_binary(&read("cameras.bin"), &read("images.bin"), &read("points3D.bin")).unwrap();

        // The page's model of the same photos (shared with the session's own
        // test, which takes them in as PNGs). The page's workers hand the
        // primary entries prepared from decoded photos, as bytes: those are
        // the session's own, so the model from them is this one.
        let run = crate::session::sample_run();
        assert_eq!(run.session.images().len(), scene.views.len());
        for (view, taken) in scene.views.iter().zip(run.session.images()) {
            let bytes = Session::new().prepare_decoded(&view.name, view.image.clone()).unwrap().to_bytes();
            assert!(bytes == taken.to_bytes(), "{}: a worker's entry differs from the session's own", view.name);
        }
        let page = &run.session.model().unwrap().recon;

        assert!(
            page.images.len() * 10 >= scene.views.len() * 9,
            "the page registered {} of {}",
            page.images.len(),
            scene.views.len()
        );
        assert_eq!(cli.cameras.len(), 1, "same-size photos without EXIF share one camera in both");
        assert_eq!(cli.cameras.values().next().unwrap().params, page.cameras.values().next().unwrap().params);
        let poses = |recon: &Reconstruction| -> Vec<(ImageId, String, [f64; 7])> {
            recon
                .images
                .iter()
                .map(|(id, im)| {
                    let q = im.cam_from_world.rotation.quaternion().coords;
                    let t = im.cam_from_world.translation;
                    (*id, im.name.clone(), [q.w, q.x, q.y, q.z, t.x, t.y, t.z])
                })
                .collect()
        };
        let (cli_poses, page_poses) = (poses(&cli), poses(page));
        let ids = |poses: &[(ImageId, String, [f64; 7])]| -> Vec<(ImageId, String)> {
            poses.iter().map(|(id, name, _)| (*id, name.clone())).collect()
        };
        assert_eq!(ids(&cli_poses), ids(&page_poses), "the same photos registered under the same ids");
        // Measured: every pose equal to the bit but one, whose components differ
        // by up to 3e-15 (last-bit rounding); a different model would differ by far more.
        for ((_, name, a), (_, _, b)) in cli_poses.iter().zip(&page_poses) {
            let worst = a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
            assert!(worst < SAME_MODEL_TOL, "{name}: {a:?} vs {b:?}");
        }
        assert_eq!(cli.points3d.len(), page.points3d.len());
        for (p, q) in cli.points3d.values().zip(page.points3d.values()) {
            assert!((p.xyz - q.xyz).norm() < SAME_MODEL_TOL, "{:?} vs {:?}", p.xyz, q.xyz);
            assert_eq!(p.track.len(), q.track.len());
        }
        let report = Json::parse(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
        assert_eq!(report.get("registered_images").and_then(Json::as_f64), Some(page.images.len() as f64));
        assert!(report.get("seconds_per_stage").and_then(|s| s.get("matching")).is_some(), "{report:?}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
