//! `instant3d reconstruct IMAGES_DIR --out OUT_DIR`: the native command's
//! logic, kept in the library so it is tested with it and the binary stays
//! one line. Reads the photos (skipping, with a line each, those it cannot
//! use), runs the sparse pipeline with a plain progress line per stage, and
//! writes the COLMAP model (text and binary), a coloured PLY,
//! transforms.json and report.json. Native only: it touches files and clocks.

use std::path::{Path, PathBuf};
use std::time::Instant;

use super::pipeline::{reconstruct_images, PipelineImage, PipelineOptions};
use crate::error::{Error, Result};
use crate::io::colmap::{write_model_dir, ModelFormat};
use crate::io::image::{intake, share_cameras, IntakeOptions, DEFAULT_MAX_SIDE_PX};
use crate::io::json::Json;
use crate::io::ply::{points_of, write_ply};
use crate::io::transforms_json::write_transforms_json;

pub const USAGE: &str = "usage: instant3d reconstruct IMAGES_DIR --out OUT_DIR [--max-image-size PX] [--single-camera] [--seed N] [--max-features N]";

/// Parsed arguments.
#[derive(Debug, Clone, PartialEq)]
pub struct ReconstructArgs {
    pub images_dir: PathBuf,
    pub out_dir: PathBuf,
    pub max_image_size: u32,
    pub single_camera: bool,
    pub seed: u64,
    pub max_features: usize,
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
    let mut parsed = ReconstructArgs { images_dir: PathBuf::new(), out_dir: PathBuf::new(), max_image_size: DEFAULT_MAX_SIDE_PX, single_camera: false, seed: PipelineOptions::default().mapper.random_seed, max_features: PipelineOptions::default().sift.max_features };
    while let Some(arg) = args.next() {
        let mut value = |name: &str| args.next().cloned().ok_or_else(|| usage_error(&format!("{name} needs a value")));
        match arg.as_str() {
            "--out" => out_dir = Some(PathBuf::from(value("--out")?)),
            "--max-image-size" => parsed.max_image_size = value("--max-image-size")?.parse().map_err(|_| usage_error("--max-image-size takes a whole number of pixels"))?,
            "--seed" => parsed.seed = value("--seed")?.parse().map_err(|_| usage_error("--seed takes a whole number"))?,
            "--max-features" => parsed.max_features = value("--max-features")?.parse().map_err(|_| usage_error("--max-features takes a whole number"))?,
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

fn io_error(path: &Path, err: std::io::Error) -> Error {
    Error::Io { path: path.display().to_string(), detail: err.to_string() }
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

/// Runs the command; see [`USAGE`].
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
    let mut intakes = Vec::new();
    let mut skipped = Vec::new();
    for path in &entries {
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let result = std::fs::read(path).map_err(|e| io_error(path, e)).and_then(|bytes| intake(&name, &bytes, &intake_options));
        match result {
            Ok(image) => intakes.push(image),
            Err(err) => {
                println!("skipped {name}: {err}");
                skipped.push((name, err.to_string()));
            }
        }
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
    let images: Vec<PipelineImage> = intakes
        .into_iter()
        .zip(&assignment.camera_of_image)
        .map(|(image, camera_id)| PipelineImage { name: image.name, camera_id: *camera_id, grey: image.grey, rgba: image.rgba })
        .collect();
    let mut options = PipelineOptions::default();
    options.sift.max_features = args.max_features;
    options.mapper.random_seed = args.seed;
    let mut stage_times: Vec<(String, f64)> = Vec::new();
    let mut stage_start = Instant::now();
    let mut current: Option<String> = None;
    let (recon, report, _) = reconstruct_images(&assignment.cameras, &images, &options, &mut |stage| {
        if let Some(previous) = current.take() {
            let seconds = stage_start.elapsed().as_secs_f64();
            println!("{previous}: {seconds:.1} s");
            stage_times.push((previous, seconds));
        }
        println!("{stage} ...");
        stage_start = Instant::now();
        current = Some(stage.to_string());
    })?;
    if let Some(previous) = current.take() {
        let seconds = stage_start.elapsed().as_secs_f64();
        println!("{previous}: {seconds:.1} s");
        stage_times.push((previous, seconds));
    }
    let sparse = args.out_dir.join("sparse");
    write_model_dir(&recon, &sparse, ModelFormat::Text)?;
    write_model_dir(&recon, &sparse, ModelFormat::Binary)?;
    let write = |name: &str, bytes: &[u8]| -> Result<()> {
        let path = args.out_dir.join(name);
        std::fs::write(&path, bytes).map_err(|e| io_error(&path, e))
    };
    write("points.ply", &write_ply(&points_of(&recon)))?;
    write("transforms.json", write_transforms_json(&recon, "images/")?.as_bytes())?;
    let name_of = |id: u32| images.get(id as usize - 1).map(|im| im.name.clone()).unwrap_or_default();
    let total = started.elapsed().as_secs_f64();
    let report_json = Json::object([
        ("images", Json::Number(images.len() as f64)),
        ("files_skipped", Json::Number(skipped.len() as f64)),
        ("registered_images", Json::Number(report.mapper.num_registered as f64)),
        ("points", Json::Number(report.mapper.num_points as f64)),
        ("mean_reprojection_error_px", Json::Number(report.mapper.mean_reprojection_error_px)),
        ("verified_pairs", Json::Number(report.num_verified_pairs as f64)),
        ("unregistered", Json::Array(report.mapper.unregistered.iter().map(|(id, why)| Json::object([("image", Json::String(name_of(*id))), ("reason", Json::String(why.clone()))])).collect())),
        ("skipped", Json::Array(skipped.iter().map(|(name, why)| Json::object([("image", Json::String(name.clone())), ("reason", Json::String(why.clone()))])).collect())),
        ("seconds_per_stage", Json::object(stage_times.iter().map(|(stage, s)| (stage.clone(), Json::Number(*s))))),
        ("seconds_total", Json::Number(total)),
    ]);
    write("report.json", report_json.to_pretty_string().as_bytes())?;
    println!(
        "registered {} of {} images, {} points, mean reprojection error {:.3} px, {:.1} s; wrote {}",
        report.mapper.num_registered,
        images.len(),
        report.mapper.num_points,
        report.mapper.mean_reprojection_error_px,
        total,
        args.out_dir.display()
    );
    for (id, why) in &report.mapper.unregistered {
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
        let args = parse_args(&strings(&["reconstruct", "photos", "--out", "model", "--single-camera", "--seed", "7", "--max-image-size", "800"])).unwrap();
        assert_eq!(args.images_dir, PathBuf::from("photos"));
        assert_eq!(args.out_dir, PathBuf::from("model"));
        assert!(args.single_camera);
        assert_eq!((args.seed, args.max_image_size), (7, 800));
    }

    #[test]
    fn bad_arguments_say_what_to_do() {
        for bad in [&["photos"][..], &["--out", "x"], &["photos", "--out"], &["photos", "--out", "x", "--bogus"], &["photos", "--out", "x", "--seed", "many"]] {
            let err = parse_args(&strings(bad)).unwrap_err();
            assert!(err.to_string().contains("usage: instant3d reconstruct"), "{err}");
        }
        let missing = run(&strings(&["/nonexistent/instant3d-photos", "--out", "/tmp/x"])).unwrap_err();
        assert_eq!(missing.kind(), "io");
        assert_eq!(main(&strings(&["photos"])), std::process::ExitCode::from(2));
        assert_eq!(main(&strings(&["/nonexistent/instant3d-photos", "--out", "/tmp/x"])), std::process::ExitCode::from(1));
    }
}
