//! The `instant3d match IMG_A IMG_B --json OUT` command as a library
//! function: both photos go through the same intake as the pipeline
//! (EXIF orientation, downscale to the working size), SIFT and the ratio +
//! mutual matcher run on the working copies, and the keypoints are written
//! in pixels of the ORIGINAL (upright) images, so the output can be scored
//! against a homography between the files as they are.

use std::path::{Path, PathBuf};

use super::{detect_and_describe, match_descriptors, MatchOptions, SiftFeatures, SiftOptions};
use crate::error::{Error, Result};
use crate::io::image::{intake, IntakeImage, IntakeOptions, DEFAULT_MAX_SIDE_PX};
use crate::io::json::Json;

pub const USAGE: &str = "usage: instant3d match IMG_A IMG_B --json OUT [--max-image-size PX] [--max-features N]";

/// Parsed arguments of `instant3d match`.
#[derive(Debug, Clone, PartialEq)]
pub struct MatchArgs {
    pub image_a: PathBuf,
    pub image_b: PathBuf,
    pub json: PathBuf,
    pub max_image_size: u32,
    pub max_features: usize,
}

pub fn parse_args(args: &[String]) -> Result<MatchArgs> {
    let bad = |detail: String| Error::InvalidInput { detail: format!("{detail}\n{USAGE}") };
    let mut positional = Vec::new();
    let mut json = None;
    let mut max_image_size = DEFAULT_MAX_SIDE_PX;
    let mut max_features = SiftOptions::default().max_features;
    let mut rest = args.iter();
    while let Some(arg) = rest.next() {
        let mut value = |name: &str| rest.next().cloned().ok_or_else(|| bad(format!("{name} needs a value")));
        match arg.as_str() {
            "--json" => json = Some(PathBuf::from(value("--json")?)),
            "--max-image-size" => {
                max_image_size = value("--max-image-size")?
                    .parse()
                    .map_err(|_| bad("--max-image-size needs a whole number of pixels".into()))?
            }
            "--max-features" => {
                max_features =
                    value("--max-features")?.parse().map_err(|_| bad("--max-features needs a whole number".into()))?
            }
            flag if flag.starts_with("--") => return Err(bad(format!("unknown option {flag}"))),
            path => positional.push(PathBuf::from(path)),
        }
    }
    let [image_a, image_b] =
        <[PathBuf; 2]>::try_from(positional).map_err(|p| bad(format!("expected two images, got {}", p.len())))?;
    let json = json.ok_or_else(|| bad("--json OUT is required".into()))?;
    Ok(MatchArgs { image_a, image_b, json, max_image_size, max_features })
}

/// One photo's features, with keypoints in original-image pixels.
struct Side {
    width: u32,
    height: u32,
    keypoints: Vec<[f64; 2]>,
    features: SiftFeatures,
}

/// Keypoint positions in pixels of the original image, with the centre of
/// the top-left pixel at (0, 0) (the convention of the Oxford homographies
/// and OpenCV). Working-copy keypoints use COLMAP's (0.5, 0.5) centre, so
/// the downscale is undone on continuous coordinates, then the half pixel.
fn to_original(image: &IntakeImage, features: &SiftFeatures) -> Vec<[f64; 2]> {
    let sx = image.original_width as f64 / image.grey.width as f64;
    let sy = image.original_height as f64 / image.grey.height as f64;
    features.keypoints.iter().map(|k| [k.x as f64 * sx - 0.5, k.y as f64 * sy - 0.5]).collect()
}

fn load(path: &Path, intake_options: &IntakeOptions, sift: &SiftOptions) -> Result<Side> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let image = intake(&path.display().to_string(), &bytes, intake_options)?;
    let grey = &image.grey;
    let features = detect_and_describe(grey.width as usize, grey.height as usize, &grey.pixels, sift)?;
    Ok(Side {
        width: image.original_width,
        height: image.original_height,
        keypoints: to_original(&image, &features),
        features,
    })
}

fn points(keypoints: &[[f64; 2]]) -> Json {
    // Thousandths of a pixel are plenty and keep the file short.
    let round = |v: f64| (v * 1000.0).round() / 1000.0;
    Json::Array(
        keypoints.iter().map(|p| Json::Array(vec![Json::Number(round(p[0])), Json::Number(round(p[1]))])).collect(),
    )
}

/// Runs the command; returns the summary line it prints.
pub fn run(args: &[String]) -> Result<String> {
    let args = parse_args(args)?;
    let intake_options = IntakeOptions { max_side_px: args.max_image_size };
    intake_options.check()?;
    let sift = SiftOptions { max_features: args.max_features, ..Default::default() };
    sift.check()?;
    let a = load(&args.image_a, &intake_options, &sift)?;
    let b = load(&args.image_b, &intake_options, &sift)?;
    let matches = match_descriptors(&a.features.descriptors, &b.features.descriptors, &MatchOptions::default());
    let size = |side: &Side| {
        Json::object([("width", Json::Number(side.width as f64)), ("height", Json::Number(side.height as f64))])
    };
    let json = Json::object([
        ("image_a", size(&a)),
        ("image_b", size(&b)),
        ("keypoints_a", points(&a.keypoints)),
        ("keypoints_b", points(&b.keypoints)),
        (
            "matches",
            Json::Array(
                matches
                    .iter()
                    .map(|&(i, j)| Json::Array(vec![Json::Number(i as f64), Json::Number(j as f64)]))
                    .collect(),
            ),
        ),
    ]);
    std::fs::write(&args.json, json.to_compact_string() + "\n").map_err(|e| Error::io(&args.json, e))?;
    Ok(format!(
        "{} and {} keypoints, {} matches; wrote {}",
        a.keypoints.len(),
        b.keypoints.len(),
        matches.len(),
        args.json.display()
    ))
}

pub const EXTRACT_USAGE: &str =
    "usage: instant3d extract IMAGES_DIR [--threads N] [--gpu] [--max-image-size PX] [--max-features N]";

/// `instant3d extract IMAGES_DIR`: SIFT on every photo of a folder, timed
/// (decoding included), for the benchmark against COLMAP's
/// feature_extractor. On the CPU the photos are spread over `--threads`
/// workers, one photo each at a time, as COLMAP does; `--gpu` runs the GPU
/// path one photo after another. Returns the summary line.
pub fn extract(args: &[String]) -> Result<String> {
    let bad = |detail: String| Error::InvalidInput { detail: format!("{detail}\n{EXTRACT_USAGE}") };
    let mut dir = None;
    let (mut threads, mut use_gpu, mut max_side, mut max_features) =
        (0usize, false, DEFAULT_MAX_SIDE_PX, SiftOptions::default().max_features);
    let mut rest = args.iter();
    while let Some(arg) = rest.next() {
        let mut number = |name: &str| -> Result<usize> {
            rest.next().and_then(|v| v.parse().ok()).ok_or_else(|| bad(format!("{name} needs a whole number")))
        };
        match arg.as_str() {
            "--threads" => threads = number("--threads")?,
            "--gpu" => use_gpu = true,
            "--max-image-size" => max_side = number("--max-image-size")? as u32,
            "--max-features" => max_features = number("--max-features")?,
            flag if flag.starts_with("--") => return Err(bad(format!("unknown option {flag}"))),
            path if dir.is_none() => dir = Some(PathBuf::from(path)),
            extra => return Err(bad(format!("unexpected argument {extra}"))),
        }
    }
    let dir = dir.ok_or_else(|| bad("IMAGES_DIR is required".into()))?;
    let intake_options = IntakeOptions { max_side_px: max_side };
    intake_options.check()?;
    let sift = SiftOptions { max_features, ..Default::default() };
    sift.check()?;
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .map_err(|e| Error::io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_file()
                && p.extension().is_some_and(|e| {
                    ["png", "jpg", "jpeg", "pgm", "ppm"].contains(&e.to_string_lossy().to_lowercase().as_str())
                })
        })
        .collect();
    files.sort();
    let started = std::time::Instant::now();
    let one = |path: &PathBuf| -> Result<usize> {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        let image = intake(&path.display().to_string(), &bytes, &intake_options)?;
        Ok(detect_and_describe(image.grey.width as usize, image.grey.height as usize, &image.grey.pixels, &sift)?.len())
    };
    let counts: Vec<usize> = if use_gpu {
        let gpu = pollster::block_on(crate::gpu::GpuContext::request())?;
        let mut counts = Vec::new();
        for path in &files {
            let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
            let image = intake(&path.display().to_string(), &bytes, &intake_options)?;
            let g = &image.grey;
            counts.push(
                pollster::block_on(super::gpu_sift::detect_and_describe_gpu(
                    &gpu,
                    g.width as usize,
                    g.height as usize,
                    &g.pixels,
                    &sift,
                ))?
                .len(),
            );
        }
        counts
    } else {
        // Photos and each photo's rows share one pool of `threads`.
        crate::parallel::with_threads(threads, || crate::parallel::map(&files, one))
            .into_iter()
            .collect::<Result<_>>()?
    };
    let seconds = started.elapsed().as_secs_f64();
    let total: usize = counts.iter().sum();
    let how = if use_gpu { "GPU".to_string() } else { format!("CPU, {} threads", crate::parallel::resolve(threads)) };
    Ok(format!(
        "extracted {total} features from {} photos in {seconds:.2} s ({how}); mean {:.0} per photo",
        counts.len(),
        total as f64 / counts.len().max(1) as f64
    ))
}

/// [`run`] for a `main`: prints the summary or the error; exit status 2
/// for bad arguments, 1 for a failed run.
pub fn main(args: &[String]) -> std::process::ExitCode {
    report(run(args))
}

/// [`extract`] for a `main`.
pub fn extract_main(args: &[String]) -> std::process::ExitCode {
    report(extract(args))
}

fn report(result: Result<String>) -> std::process::ExitCode {
    match result {
        Ok(summary) => {
            println!("{summary}");
            std::process::ExitCode::SUCCESS
        }
        Err(err) => {
            eprintln!("{err}");
            let usage = matches!(&err, Error::InvalidInput { detail } if detail.contains(USAGE) || detail.contains(EXTRACT_USAGE));
            std::process::ExitCode::from(if usage { 2 } else { 1 })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn strings(args: &[&str]) -> Vec<String> {
        args.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn arguments_parse_and_mistakes_are_usage_errors() {
        let parsed = parse_args(&strings(&["a.png", "b.jpg", "--json", "out.json", "--max-features", "500"])).unwrap();
        assert_eq!(
            (parsed.image_a.to_str(), parsed.image_b.to_str(), parsed.max_features),
            (Some("a.png"), Some("b.jpg"), 500)
        );
        assert_eq!(parsed.max_image_size, DEFAULT_MAX_SIDE_PX);
        for bad in [
            &["a.png", "--json", "o"][..],
            &["a", "b"],
            &["a", "b", "--json"],
            &["a", "b", "--json", "o", "--max-features", "x"],
            &["a", "b", "--json", "o", "--fast"],
        ] {
            let err = parse_args(&strings(bad)).unwrap_err();
            assert!(err.to_string().contains(USAGE), "{bad:?}: {err}");
        }
        assert_eq!(main(&strings(&["a"])), std::process::ExitCode::from(2));
        assert_eq!(
            main(&strings(&["/nonexistent/a.png", "/nonexistent/b.png", "--json", "/tmp/x.json"])),
            std::process::ExitCode::from(1)
        );
    }
}
