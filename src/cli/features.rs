//! `instant3d match`, `extract` and `eval-features`: SIFT on photos from
//! files. `match IMG_A IMG_B --json OUT`: both photos go through the same intake as the pipeline
//! (EXIF orientation, downscale to the working size), SIFT and the ratio +
//! mutual matcher run on the working copies, and the keypoints are written
//! in pixels of the ORIGINAL (upright) images, so the output can be scored
//! against a homography between the files as they are.

use std::path::{Path, PathBuf};

use clap::Args;

use crate::error::{Error, Result};
use crate::features::{detect_and_describe, match_descriptors, MatchOptions, SiftFeatures, SiftOptions};
use crate::io::image::{intake, IntakeImage, IntakeOptions, DEFAULT_MAX_SIDE_PX};
use crate::io::json::Json;

/// SIFT-match two photos.
#[derive(Args, Debug, Clone, PartialEq)]
pub struct MatchArgs {
    pub image_a: PathBuf,
    pub image_b: PathBuf,
    /// Where to write the sizes, keypoints and matches.
    #[arg(long, value_name = "OUT")]
    pub json: PathBuf,
    /// Photos are reduced to at most this longest side first.
    #[arg(long, value_name = "PX", default_value_t = DEFAULT_MAX_SIDE_PX)]
    pub max_image_size: u32,
    /// At most this many SIFT features a photo.
    #[arg(long, value_name = "N", default_value_t = SiftOptions::default().max_features)]
    pub max_features: usize,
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

/// Runs `match`; returns the summary line it prints.
pub fn run_match(args: &MatchArgs) -> Result<String> {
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

/// Time SIFT on every photo of a folder.
#[derive(Args, Debug, Clone, PartialEq)]
pub struct ExtractArgs {
    pub images_dir: PathBuf,
    /// Photos at once on the CPU; 0 = all cores.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub threads: usize,
    /// Run SIFT on the GPU, one photo after another.
    #[arg(long)]
    pub gpu: bool,
    /// Photos are reduced to at most this longest side first.
    #[arg(long, value_name = "PX", default_value_t = DEFAULT_MAX_SIDE_PX)]
    pub max_image_size: u32,
    /// At most this many SIFT features a photo.
    #[arg(long, value_name = "N", default_value_t = SiftOptions::default().max_features)]
    pub max_features: usize,
}

/// `instant3d extract IMAGES_DIR`: SIFT on every photo of a folder, timed
/// (decoding included), for the benchmark against COLMAP's
/// feature_extractor. On the CPU the photos are spread over `--threads`
/// workers, one photo each at a time, as COLMAP does; `--gpu` runs the GPU
/// path one photo after another. Returns the summary line.
pub fn extract(args: &ExtractArgs) -> Result<String> {
    let (dir, threads, use_gpu, max_side, max_features) =
        (&args.images_dir, args.threads, args.gpu, args.max_image_size, args.max_features);
    let intake_options = IntakeOptions { max_side_px: max_side };
    intake_options.check()?;
    let sift = SiftOptions { max_features, ..Default::default() };
    sift.check()?;
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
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
                pollster::block_on(crate::features::gpu_sift::detect_and_describe_gpu(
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

/// Score SIFT on an Oxford affine set.
#[derive(Args, Debug, Clone, PartialEq)]
pub struct EvalFeaturesArgs {
    /// The set: DIR/img1..6 (.png, .pgm, .ppm or .jpg) and DIR/H1to2p..H1to6p.
    pub dir: PathBuf,
    /// Also score another detector's features (PEER_DIR/imgK.feat: u32 count,
    /// count x (f32 x, f32 y), count x 128 bytes) with the same matcher.
    #[arg(long, value_name = "PEER_DIR")]
    pub peer: Option<PathBuf>,
    /// At most this many SIFT features a photo.
    #[arg(long, value_name = "N", default_value_t = SiftOptions::default().max_features)]
    pub max_features: usize,
}

/// Tolerance of a correct match (Mikolajczyk et al.'s protocol).
const EVAL_TOLERANCE_PX: f64 = 3.0;
/// Pairs where the peer finds fewer correct matches than this are not compared.
const EVAL_MIN_PEER_CORRECT: usize = 20;

struct FeatureSet {
    positions: Vec<(f32, f32)>,
    descriptors: Vec<u8>,
}

fn read_peer_features(path: &Path) -> Result<FeatureSet> {
    let file = path.display().to_string();
    let corrupt = |detail: String| Error::CorruptFile { file: file.clone(), detail };
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let count = u32::from_le_bytes(
        bytes
            .get(..4)
            .ok_or_else(|| corrupt("empty file".into()))?
            .try_into()
            .map_err(|_| corrupt("short header".into()))?,
    ) as usize;
    let sizes = count
        .checked_mul(8)
        .and_then(|xy| Some((4 + xy, 4usize.checked_add(xy)?.checked_add(count.checked_mul(128)?)?)));
    let Some((xy_end, total)) = sizes.filter(|(_, total)| bytes.len() == *total) else {
        return Err(corrupt(format!("{} bytes, not the size {count} features take", bytes.len())));
    };
    let _ = total;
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

/// `instant3d eval-features DIR [--peer PEER_DIR]`: prints a line per pair
/// and returns the verdict.
pub fn eval_features(args: &EvalFeaturesArgs) -> Result<String> {
    use crate::features::evaluation::{parse_homography, score_pair};
    let dir = &args.dir;
    // The detection time below is printed as one thread's (a pool of one).
    let one_thread = crate::parallel::Pool::new(1);
    let options = SiftOptions { max_features: args.max_features, ..SiftOptions::default() };
    options.check()?;
    let mut ours = Vec::new();
    let mut sizes = Vec::new();
    let mut detect_seconds = 0.0;
    for k in 1..=6 {
        let path = find_image(dir, &format!("img{k}")).ok_or_else(|| Error::Io {
            path: dir.display().to_string(),
            detail: format!("no img{k}.png/.pgm/.ppm/.jpg"),
        })?;
        let bytes = std::fs::read(&path).map_err(|e| Error::io(&path, e))?;
        let decoded = crate::io::image::decode(&path.display().to_string(), &bytes)?;
        let grey = crate::io::image::grey_from_rgba(&decoded);
        let start = std::time::Instant::now();
        let features = one_thread
            .install(|| detect_and_describe(grey.width as usize, grey.height as usize, &grey.pixels, &options))?;
        detect_seconds += start.elapsed().as_secs_f64();
        sizes.push((grey.width, grey.height));
        ours.push(FeatureSet {
            positions: features.keypoints.iter().map(|k| (k.x, k.y)).collect(),
            descriptors: features.descriptors,
        });
    }
    let peer: Option<Vec<FeatureSet>> = match &args.peer {
        None => None,
        Some(p) => Some((1..=6).map(|k| read_peer_features(&p.join(format!("img{k}.feat")))).collect::<Result<_>>()?),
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
        let text = std::fs::read_to_string(&h_path).map_err(|e| Error::io(&h_path, e))?;
        let h = parse_homography(&text).ok_or_else(|| Error::CorruptFile {
            file: h_path.display().to_string(),
            detail: "not a 3 x 3 homography".into(),
        })?;
        let score = |sets: &[FeatureSet]| {
            let matches = match_descriptors(&sets[0].descriptors, &sets[k - 1].descriptors, &MatchOptions::default());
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
    Ok(match (&peer, missed.is_empty()) {
        (None, _) => String::new(),
        (Some(_), true) => format!(
            "target met: at least the peer's correct matches on every pair where it has {EVAL_MIN_PEER_CORRECT} or more"
        ),
        (Some(_), false) => format!("target missed on pairs 1->{missed:?}"),
    })
}
