//! `instant3d reconstruct IMAGES_DIR --out OUT_DIR`: the native command's
//! logic, kept in the library so it is tested with it and the binary stays
//! one line. Reads the photos (skipping, with a line each, those it cannot
//! use), runs the sparse pipeline with a plain progress line per stage, and
//! writes the COLMAP model (text and binary), a coloured PLY,
//! transforms.json and report.json. Native only: it touches files and clocks.

use std::path::{Path, PathBuf};
use std::time::Instant;

use std::collections::BTreeMap;
use std::io::{IsTerminal, Write};

use super::pipeline::{image_features, reconstruct_from_features, Observer, PipelineImage, PipelineOptions, Stage};
use crate::error::{Error, Result};
use crate::features::pairs::PairStrategy;
use crate::geometry::reconstruction::ImageId;
use crate::geometry::{Camera, CameraModel, Reconstruction};
use crate::io::colmap::{write_model_dir, ModelFormat};
use crate::io::image::{intake, share_cameras, DecodedImage, GreyImage, IntakeOptions, DEFAULT_MAX_SIDE_PX};
use crate::io::json::Json;
use crate::io::ply::{points_of, write_ply};
use crate::io::transforms_json::write_transforms_json;

pub const USAGE: &str = "usage: instant3d reconstruct IMAGES_DIR --out OUT_DIR [--max-image-size PX] [--single-camera] [--seed N] [--max-features N] [--threads N] [--camera-model SIMPLE_PINHOLE|PINHOLE|SIMPLE_RADIAL|RADIAL|OPENCV] [--pairs auto|exhaustive|sequential:N|retrieval:N]";

/// Parsed arguments.
#[derive(Debug, Clone, PartialEq)]
pub struct ReconstructArgs {
    pub images_dir: PathBuf,
    pub out_dir: PathBuf,
    pub max_image_size: u32,
    pub single_camera: bool,
    pub seed: u64,
    pub max_features: usize,
    /// 0 = all cores.
    pub threads: usize,
    /// Every camera converted to this model (default: SIMPLE_RADIAL from intake).
    pub camera_model: Option<CameraModel>,
    pub pairs: PairStrategy,
}

fn usage_error(detail: &str) -> Error {
    Error::InvalidInput { detail: format!("{detail}\n{USAGE}") }
}

/// Parses the arguments after `reconstruct` (a leading `reconstruct` is skipped too).
pub fn parse_args(args: &[String]) -> Result<ReconstructArgs> {
    let mut args = args.iter().peekable();
    if args.peek().map(|a| a.as_str()) == Some("reconstruct") {
        args.next();
    }
    let mut images_dir = None;
    let mut out_dir = None;
    let mut parsed = ReconstructArgs {
        images_dir: PathBuf::new(),
        out_dir: PathBuf::new(),
        max_image_size: DEFAULT_MAX_SIDE_PX,
        single_camera: false,
        seed: PipelineOptions::default().mapper.random_seed,
        max_features: PipelineOptions::default().sift.max_features,
        threads: 0,
        camera_model: None,
        pairs: PairStrategy::Auto,
    };
    while let Some(arg) = args.next() {
        let mut value = |name: &str| args.next().cloned().ok_or_else(|| usage_error(&format!("{name} needs a value")));
        match arg.as_str() {
            "--out" => out_dir = Some(PathBuf::from(value("--out")?)),
            "--max-image-size" => {
                parsed.max_image_size = value("--max-image-size")?
                    .parse()
                    .map_err(|_| usage_error("--max-image-size takes a whole number of pixels"))?
            }
            "--seed" => {
                parsed.seed = value("--seed")?.parse().map_err(|_| usage_error("--seed takes a whole number"))?
            }
            "--max-features" => {
                parsed.max_features =
                    value("--max-features")?.parse().map_err(|_| usage_error("--max-features takes a whole number"))?
            }
            "--threads" => {
                parsed.threads = value("--threads")?
                    .parse()
                    .map_err(|_| usage_error("--threads takes a whole number (0 = all cores)"))?
            }
            "--camera-model" => {
                let name = value("--camera-model")?;
                parsed.camera_model = Some(
                    CameraModel::from_name(&name)
                        .ok_or_else(|| usage_error(&format!("unknown camera model {name}")))?,
                );
            }
            "--pairs" => parsed.pairs = parse_pairs(&value("--pairs")?)?,
            "--single-camera" => parsed.single_camera = true,
            other if other.starts_with("--") => return Err(usage_error(&format!("unknown option {other}"))),
            other if images_dir.is_none() => images_dir = Some(PathBuf::from(other)),
            other => return Err(usage_error(&format!("unexpected argument {other}"))),
        }
    }
    parsed.images_dir = images_dir.ok_or_else(|| usage_error("name the folder of photos"))?;
    parsed.out_dir = out_dir.ok_or_else(|| usage_error("name the output folder with --out"))?;
    Ok(parsed)
}

/// `auto`, `exhaustive`, `sequential:N` (video frames: each with the next N) or `retrieval:N` (N most similar by VLAD).
fn parse_pairs(text: &str) -> Result<PairStrategy> {
    let bad = || usage_error("--pairs takes auto, exhaustive, sequential:N or retrieval:N (N at least 1)");
    let count = |n: &str| n.parse::<usize>().ok().filter(|n| *n > 0).ok_or_else(bad);
    match text.split_once(':') {
        None if text == "auto" => Ok(PairStrategy::Auto),
        None if text == "exhaustive" => Ok(PairStrategy::Exhaustive),
        Some(("sequential", n)) => Ok(PairStrategy::Sequential { window: count(n)? }),
        Some(("retrieval", n)) => Ok(PairStrategy::Retrieval { neighbours: count(n)? }),
        _ => Err(bad()),
    }
}

fn io_error(path: &Path, err: std::io::Error) -> Error {
    Error::io(path, err)
}

/// [`run`] for a `main`: prints the error, exit status 2 for bad
/// arguments and 1 for a failed run.
pub fn main(args: &[String]) -> std::process::ExitCode {
    match run(args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("{err}");
            let usage = matches!(&err, Error::InvalidInput { detail } if detail.contains(USAGE));
            std::process::ExitCode::from(if usage { 2 } else { 1 })
        }
    }
}

/// Prints progress: a bar per stage on a terminal, a plain line per stage
/// (and per tenth of it) otherwise; sums the wall time spent in each stage.
struct Progress {
    terminal: bool,
    current: Option<(Stage, Instant)>,
    last_tenth: BTreeMap<Stage, usize>,
    seconds: BTreeMap<Stage, f64>,
    announced: std::collections::BTreeSet<Stage>,
}

impl Progress {
    fn new() -> Self {
        Self {
            terminal: std::io::stdout().is_terminal(),
            current: None,
            last_tenth: BTreeMap::new(),
            seconds: BTreeMap::new(),
            announced: Default::default(),
        }
    }

    fn finish_stage(&mut self) {
        if let Some((stage, since)) = self.current.take() {
            *self.seconds.entry(stage).or_default() += since.elapsed().as_secs_f64();
            if self.terminal {
                println!();
            }
        }
    }
}

impl Observer for Progress {
    fn stage(&mut self, stage: Stage, done: usize, total: usize) {
        if self.current.map(|(s, _)| s) != Some(stage) {
            self.finish_stage();
            self.current = Some((stage, Instant::now()));
            // Registration and bundle adjustment alternate; a plain log names each stage once.
            if !self.terminal && self.announced.insert(stage) {
                println!("{} ...", stage.name());
            }
        }
        if self.terminal {
            const WIDTH: usize = 30;
            let filled = (done * WIDTH).checked_div(total).unwrap_or(WIDTH).min(WIDTH);
            print!("\r{:<18} [{}{}] {done}/{total}", stage.name(), "#".repeat(filled), " ".repeat(WIDTH - filled));
            let _ = std::io::stdout().flush();
        } else if let Some(tenth) = (done * 10).checked_div(total) {
            let last = self.last_tenth.entry(stage).or_default();
            if tenth > *last && stage != Stage::BundleAdjustment {
                *last = tenth;
                println!("{}: {done}/{total}", stage.name());
            }
        }
    }

    fn new_model(&mut self, index: usize) {
        if index > 0 {
            self.finish_stage();
            println!("starting model {} on the images left over", index + 1);
        }
    }
}

/// The same camera in another model, keeping focal length and principal
/// point; new distortion terms start at zero.
fn with_model(camera: &Camera, model: CameraModel) -> Camera {
    let f = camera.focal_px();
    let (cx, cy) = match camera.model {
        CameraModel::SimplePinhole | CameraModel::SimpleRadial | CameraModel::Radial => {
            (camera.params[1], camera.params[2])
        }
        CameraModel::Pinhole | CameraModel::Opencv => (camera.params[2], camera.params[3]),
    };
    let params = match model {
        CameraModel::SimplePinhole => vec![f, cx, cy],
        CameraModel::Pinhole => vec![f, f, cx, cy],
        CameraModel::SimpleRadial => vec![f, cx, cy, 0.0],
        CameraModel::Radial => vec![f, cx, cy, 0.0, 0.0],
        CameraModel::Opencv => vec![f, f, cx, cy, 0.0, 0.0, 0.0, 0.0],
    };
    Camera { model, params, ..camera.clone() }
}

/// A photo's file name must survive into the model: COLMAP's text files end
/// a name at whitespace, and a name that is not UTF-8 would be stored as
/// U+FFFD and no longer match its file. Such photos are skipped up front,
/// with the reason, instead of failing the run after SfM.
fn usable_name(path: &Path) -> Result<()> {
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
    Ok(())
}

/// Runs the command; see [`USAGE`].
///
/// Memory: each photo is decoded, reduced to its features (keypoints,
/// colours at them, descriptors: about 160 bytes a feature, 1.3 MB at 8192)
/// and its pixels dropped before the next is read on that thread, so at
/// most `--threads` decoded photos are held at once. What does not grow
/// with the count is SIFT's working set on each thread: about 6 float
/// planes of the 2x-upsampled photo (~185 MB at 1600x1200), which the
/// allocator holds on to for about 100 MB more. Measured with
/// `cargo xtask bench sfm-scale` on a rendered 1600x1200 ring with 2
/// threads (~3,900 features a photo): 50 photos peak at 566 MiB over the
/// whole run; 200 photos peak at 681 MiB by the end of feature extraction
/// (the later stages at 200 were not measured).
pub fn run(args: &[String]) -> Result<()> {
    let args = parse_args(args)?;
    let started = Instant::now();
    let mut entries: Vec<PathBuf> = std::fs::read_dir(&args.images_dir)
        .map_err(|e| io_error(&args.images_dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file())
        .collect();
    entries.sort();
    let intake_options = IntakeOptions { max_side_px: args.max_image_size };
    intake_options.check()?;
    let mut options = PipelineOptions::default();
    options.sift.max_features = args.max_features;
    options.mapper.random_seed = args.seed;
    options.num_threads = args.threads;
    options.pairs = args.pairs.clone();
    let threads = crate::parallel::resolve(args.threads);
    let mut progress = Progress::new();
    progress.stage(Stage::Features, 0, entries.len());
    let sift = options.sift.clone();
    let per_file = crate::parallel::map_index_observed(
        threads,
        entries.len(),
        |i| {
            let path = &entries[i];
            let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            let result = usable_name(path)
                .and_then(|()| std::fs::read(path).map_err(|e| io_error(path, e)))
                .and_then(|bytes| intake(&name, &bytes, &intake_options))
                .and_then(|mut image| {
                    // The pixels move into the pipeline's image (no copy) and go with it;
                    // `image` keeps the sizes for camera sharing.
                    let grey =
                        std::mem::replace(&mut image.grey, GreyImage { width: 0, height: 0, pixels: Vec::new() });
                    let rgba = DecodedImage {
                        width: image.rgba.width,
                        height: image.rgba.height,
                        rgba: std::mem::take(&mut image.rgba.rgba),
                    };
                    let (features, mapper_image) =
                        image_features(&PipelineImage { name: name.clone(), camera_id: 0, grey, rgba }, &sift)?;
                    Ok((image, features, mapper_image))
                });
            (name, result)
        },
        &mut |done| progress.stage(Stage::Features, done, entries.len()),
    );
    let mut intakes = Vec::new();
    let mut extracted = Vec::new();
    let mut skipped = Vec::new();
    for (name, result) in per_file {
        match result {
            Ok((image, features, mapper_image)) => {
                intakes.push(image);
                extracted.push((features, mapper_image));
            }
            Err(err) => skipped.push((name, err.to_string())),
        }
    }
    progress.finish_stage();
    for (name, err) in &skipped {
        println!("skipped {name}: {err}");
    }
    println!("read {} images ({} skipped) in {:.1} s", intakes.len(), skipped.len(), started.elapsed().as_secs_f64());
    let mut assignment = share_cameras(&intakes);
    if args.single_camera {
        let first = assignment.cameras.values().next().cloned();
        if let Some(camera) = first {
            assignment.cameras = [(1, camera)].into_iter().collect();
            assignment.camera_of_image.iter_mut().for_each(|id| *id = 1);
        }
    }
    if let Some(model) = args.camera_model {
        assignment.cameras.values_mut().for_each(|c| *c = with_model(c, model));
    }
    let mut features = BTreeMap::new();
    let mut mapper_images = BTreeMap::new();
    for (i, ((mut f, mut m), camera_id)) in extracted.into_iter().zip(&assignment.camera_of_image).enumerate() {
        f.camera_id = *camera_id;
        m.camera_id = *camera_id;
        features.insert(i as ImageId + 1, f);
        mapper_images.insert(i as ImageId + 1, m);
    }
    let names: Vec<String> = intakes.iter().map(|im| im.name.clone()).collect();
    drop(intakes);
    let outcome = reconstruct_from_features(&assignment.cameras, &features, &mapper_images, &options, &mut progress);
    progress.finish_stage();
    let result = match outcome {
        Ok(result) if !result.models.is_empty() => result,
        // Nothing placed: report.json still says, photo by photo, why.
        other => {
            let reasons: Vec<(String, String)> = match &other {
                Ok(result) => (1..=names.len() as ImageId)
                    .map(|id| {
                        let why = result.report.unregistered.iter().find(|(u, _)| **u == id).map(|(_, why)| why.clone());
                        let why = why.unwrap_or_else(|| {
                            format!("no model could start: {} of {} photo pairs passed the two-view check; take photos that overlap more, with texture", result.report.num_verified_pairs, result.report.num_pairs)
                        });
                        (names[id as usize - 1].clone(), why)
                    })
                    .collect(),
                Err(err) => names.iter().map(|name| (name.clone(), err.to_string())).collect(),
            };
            let pairs = |list: &[(String, String)]| {
                Json::Array(
                    list.iter()
                        .map(|(name, why)| {
                            Json::object([("image", Json::String(name.clone())), ("reason", Json::String(why.clone()))])
                        })
                        .collect(),
                )
            };
            let report_json = Json::object([
                ("images", Json::Number(names.len() as f64)),
                ("files_skipped", Json::Number(skipped.len() as f64)),
                ("registered_images", Json::Number(0.0)),
                ("models", Json::Array(Vec::new())),
                ("unregistered", pairs(&reasons)),
                ("skipped", pairs(&skipped)),
                ("seconds_total", Json::Number(started.elapsed().as_secs_f64())),
            ]);
            std::fs::create_dir_all(&args.out_dir).map_err(|e| io_error(&args.out_dir, e))?;
            let path = args.out_dir.join("report.json");
            std::fs::write(&path, report_json.to_pretty_string()).map_err(|e| io_error(&path, e))?;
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
    };
    let report = &result.report;
    let recon = result
        .models
        .first()
        .cloned()
        .unwrap_or_else(|| Reconstruction { cameras: assignment.cameras.clone(), ..Reconstruction::new() });
    let sparse = args.out_dir.join("sparse");
    write_model_dir(&recon, &sparse, ModelFormat::Text)?;
    write_model_dir(&recon, &sparse, ModelFormat::Binary)?;
    // Further models (images that form a separate group) beside the largest.
    for (k, model) in result.models.iter().enumerate().skip(1) {
        let dir = args.out_dir.join("models").join(k.to_string());
        write_model_dir(model, &dir, ModelFormat::Text)?;
        write_model_dir(model, &dir, ModelFormat::Binary)?;
    }
    let write = |name: &str, bytes: &[u8]| -> Result<()> {
        let path = args.out_dir.join(name);
        std::fs::write(&path, bytes).map_err(|e| io_error(&path, e))
    };
    write("points.ply", &write_ply(&points_of(&recon)))?;
    write("transforms.json", write_transforms_json(&recon, "images/")?.as_bytes())?;
    let name_of = |id: u32| names.get(id as usize - 1).cloned().unwrap_or_default();
    let total = started.elapsed().as_secs_f64();
    let first = &report.mapper;
    let report_json = Json::object([
        ("images", Json::Number(names.len() as f64)),
        ("files_skipped", Json::Number(skipped.len() as f64)),
        ("registered_images", Json::Number(first.num_registered as f64)),
        ("points", Json::Number(first.num_points as f64)),
        ("mean_reprojection_error_px", Json::Number(first.mean_reprojection_error_px)),
        ("pairs", Json::Number(report.num_pairs as f64)),
        ("verified_pairs", Json::Number(report.num_verified_pairs as f64)),
        ("models", Json::Array(result.models.iter().map(|m| Json::Number(m.images.len() as f64)).collect())),
        ("threads", Json::Number(threads as f64)),
        (
            "unregistered",
            Json::Array(
                report
                    .unregistered
                    .iter()
                    .map(|(id, why)| {
                        Json::object([("image", Json::String(name_of(*id))), ("reason", Json::String(why.clone()))])
                    })
                    .collect(),
            ),
        ),
        (
            "skipped",
            Json::Array(
                skipped
                    .iter()
                    .map(|(name, why)| {
                        Json::object([("image", Json::String(name.clone())), ("reason", Json::String(why.clone()))])
                    })
                    .collect(),
            ),
        ),
        (
            "seconds_per_stage",
            Json::object(progress.seconds.iter().map(|(stage, s)| (stage.name().to_string(), Json::Number(*s)))),
        ),
        ("seconds_total", Json::Number(total)),
    ]);
    write("report.json", report_json.to_pretty_string().as_bytes())?;
    for (stage, seconds) in &progress.seconds {
        println!("{}: {seconds:.1} s", stage.name());
    }
    println!(
        "registered {} of {} images in {} model(s), {} points, mean reprojection error {:.3} px, {:.1} s; wrote {}",
        first.num_registered,
        names.len(),
        result.models.len(),
        first.num_points,
        first.mean_reprojection_error_px,
        total,
        args.out_dir.display()
    );
    for (id, why) in &report.unregistered {
        println!("not registered {}: {why}", name_of(*id));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn strings(args: &[&str]) -> Vec<String> {
        args.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn parses_the_documented_arguments() {
        let args = parse_args(&strings(&[
            "reconstruct",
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
        ]))
        .unwrap();
        assert_eq!((args.threads, args.camera_model), (3, Some(CameraModel::Pinhole)));
        assert_eq!(
            parse_args(&strings(&["photos", "--out", "m", "--pairs", "sequential:5"])).unwrap().pairs,
            PairStrategy::Sequential { window: 5 }
        );
        assert_eq!(args.images_dir, PathBuf::from("photos"));
        assert_eq!(args.out_dir, PathBuf::from("model"));
        assert!(args.single_camera);
        assert_eq!((args.seed, args.max_image_size), (7, 800));
    }

    #[test]
    fn bad_arguments_say_what_to_do() {
        for bad in [
            &["photos"][..],
            &["--out", "x"],
            &["photos", "--out"],
            &["photos", "--out", "x", "--bogus"],
            &["photos", "--out", "x", "--seed", "many"],
            &["photos", "--out", "x", "--camera-model", "FISHEYE9"],
            &["photos", "--out", "x", "--pairs", "sequential:0"],
        ] {
            let err = parse_args(&strings(bad)).unwrap_err();
            assert!(err.to_string().contains("usage: instant3d reconstruct"), "{err}");
        }
        let missing = run(&strings(&["/nonexistent/instant3d-photos", "--out", "/tmp/x"])).unwrap_err();
        assert_eq!(missing.kind(), "io");
        assert_eq!(main(&strings(&["photos"])), std::process::ExitCode::from(2));
        assert_eq!(
            main(&strings(&["/nonexistent/instant3d-photos", "--out", "/tmp/x"])),
            std::process::ExitCode::from(1)
        );
    }
}
