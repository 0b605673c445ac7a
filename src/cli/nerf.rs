//! `instant3d nerf SCENE --out OUT_DIR [--seconds S | --steps N]`. SCENE is a
//! transforms.json (instant-ngp, or NeRF-synthetic with
//! transforms_test.json beside it for evaluation) or a folder holding one
//! (the output of `instant3d reconstruct`, whose `sparse/0` points bound
//! the scene when present). Frames whose image is missing are skipped with
//! one line saying how many. Training prints progress (step, loss,
//! samples/s) to stderr; the test views are rendered to OUT_DIR/test/*.png
//! on white (the NeRF-synthetic protocol), and OUT_DIR/metrics.json gets
//! `psnr`, `ssim`, `steps`, `seconds`, `samples_per_second`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::Args;

use crate::error::{Error, Result};
use crate::geometry::Camera;
use crate::io::image::{decode, DecodedImage};
use crate::io::json::Json;
use crate::io::transforms_json::read_transforms_json;
use crate::nerf::eval::{psnr, psnr_colour_fitted, ssim, RgbImage};
use crate::nerf::scene::SceneBox;
use crate::nerf::trainer::{CorrectionKinds, TrainOptions, TrainView, Trainer};

/// Training time when neither `--seconds` nor `--steps` is given.
const DEFAULT_SECONDS: f64 = 60.0;
/// Images are box-downscaled by an integer factor to at most this side
/// (fox is 1080x1920; lego-400 stays as it is).
const DEFAULT_MAX_SIDE_PX: u32 = 800;
/// Progress goes to stderr every this many steps.
const PROGRESS_EVERY: usize = 20;
/// Evaluation background: white, as NeRF-synthetic scores are reported.
const WHITE: [f32; 3] = [1.0; 3];

/// Train the hash-grid NeRF on a transforms.json scene.
#[derive(Args, Debug, Clone, PartialEq)]
pub struct NerfArgs {
    /// A transforms.json, or a folder holding one (the output of `reconstruct`).
    pub scene: PathBuf,
    /// The folder for test/*.png and metrics.json.
    #[arg(long, value_name = "OUT_DIR")]
    pub out: PathBuf,
    /// Training time (60 s when neither this nor --steps is given).
    #[arg(long, value_name = "S", value_parser = super::non_negative, conflicts_with = "steps")]
    pub seconds: Option<f64>,
    /// Training steps instead of a time.
    #[arg(long, value_name = "N")]
    pub steps: Option<usize>,
    /// Images are box-downscaled by a whole factor to at most this side.
    #[arg(long, value_name = "PX", default_value_t = DEFAULT_MAX_SIDE_PX, value_parser = clap::value_parser!(u32).range(8..))]
    pub max_side: u32,
    /// Test views scored (all when absent).
    #[arg(long, value_name = "K")]
    pub test_views: Option<usize>,
    /// Every K-th training frame is held out for evaluation (scenes without transforms_test.json).
    #[arg(long, value_name = "K", value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(2..))]
    pub hold_out: Option<usize>,
    /// Training times (seconds) at which to score as well, comma-separated.
    #[arg(long, value_name = "S1,S2,..", value_delimiter = ',', value_parser = super::non_negative)]
    pub eval_at: Vec<f64>,
    /// Novel views rendered after training, between training cameras.
    #[arg(long, value_name = "K", default_value_t = 0)]
    pub novel_views: usize,
    /// Samples a step aims at (0 = fixed rays); the scene's default when absent.
    #[arg(long, value_name = "N")]
    pub batch_samples: Option<usize>,
    /// CPU threads; 0 = all cores.
    #[arg(long, value_name = "T", default_value_t = 0)]
    pub threads: usize,
    /// Seed of the field's initial weights and the ray sampling.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Train as the page's CPU path does (its field, batch, sample budget
    /// and occupancy cascades, in a cube 4 times the scene's box), to set
    /// the page's in-browser rate beside a native one.
    #[arg(long)]
    pub page: bool,
    /// Share of each step's rays drawn where the photos' error is high
    /// (error-guided sampling, 0..1; 0 = uniform).
    #[arg(long, value_name = "SHARE", default_value_t = 0.0, value_parser = super::unit_share)]
    pub error_guided: f32,
    /// Learn a per-photo appearance code (a gain and an offset per colour
    /// channel), for photos that differ in exposure and white balance.
    #[arg(long)]
    pub appearance: bool,
    /// Refine each training photo's pose (a small rotation and shift) while
    /// the field trains, from step 200.
    #[arg(long)]
    pub refine_poses: bool,
    /// Contract unbounded space into the field's cube (mip-NeRF 360's
    /// contraction) instead of nesting occupancy cascades.
    #[arg(long, conflicts_with = "page")]
    pub contract: bool,
    /// Entries a level of the hash table, as a power of two (instant-ngp's
    /// log2_hashmap_size); the scene's default when absent (the page's 15
    /// with --page, else 17).
    #[arg(long, value_name = "LOG2", value_parser = clap::value_parser!(u32).range(12..=22))]
    pub table_log2: Option<u32>,
}

/// Box-downscales by `factor` (1 = unchanged), averaging colour weighted by alpha.
fn downscale(image: DecodedImage, factor: u32) -> DecodedImage {
    if factor <= 1 {
        return image;
    }
    let (w, h) = (image.width / factor, image.height / factor);
    let mut rgba = Vec::with_capacity((w * h * 4) as usize);
    for y in 0..h {
        for x in 0..w {
            let mut sum = [0u32; 4];
            for dy in 0..factor {
                for dx in 0..factor {
                    let i = (((y * factor + dy) * image.width + x * factor + dx) * 4) as usize;
                    for (s, v) in sum.iter_mut().zip(&image.rgba[i..i + 4]) {
                        *s += *v as u32;
                    }
                }
            }
            let n = factor * factor;
            rgba.extend(sum.map(|s| ((s + n / 2) / n) as u8));
        }
    }
    DecodedImage { width: w, height: h, rgba }
}

/// The frames of one transforms file whose images exist, as training views.
pub(crate) fn load_views(
    json_path: &Path,
    max_side: u32,
    log: &mut Vec<String>,
) -> Result<(Vec<TrainView>, Vec<String>, String)> {
    let text = std::fs::read_to_string(json_path).map_err(|e| Error::io(json_path, e))?;
    let file_name = json_path.display().to_string();
    let base = json_path.parent().unwrap_or(Path::new("."));
    let root = Json::parse(&text)
        .map_err(|e| Error::CorruptFile { file: file_name.clone(), detail: format!("not valid JSON at {e}") })?;
    let paths: Vec<String> = root
        .get("frames")
        .and_then(Json::as_array)
        .unwrap_or(&[])
        .iter()
        .filter_map(|f| f.get("file_path").and_then(Json::as_str).map(str::to_string))
        .collect();
    // NeRF-synthetic paths have no extension; try ".png" when the bare path is not a file.
    let resolve = |p: &str| -> Option<PathBuf> {
        let direct = base.join(p);
        if direct.is_file() {
            return Some(direct);
        }
        let png = base.join(format!("{p}.png"));
        png.is_file().then_some(png)
    };
    let first = paths.iter().find_map(|p| resolve(p)).ok_or_else(|| Error::InvalidInput {
        detail: format!("{file_name}: none of its {} frames' images exist next to it", paths.len()),
    })?;
    let bytes = std::fs::read(&first).map_err(|e| Error::io(&first, e))?;
    let size = decode(&first.display().to_string(), &bytes)?;
    let dataset = read_transforms_json(&file_name, &text, Some((size.width, size.height)))?;
    let mut views = Vec::new();
    let mut names = Vec::new();
    let mut missing = 0;
    for frame in &dataset.frames {
        let Some(path) = resolve(&frame.file_path) else {
            missing += 1;
            continue;
        };
        let bytes = std::fs::read(&path).map_err(|e| Error::io(&path, e))?;
        let image = decode(&path.display().to_string(), &bytes)?;
        let mut camera: Camera = frame.intrinsics.to_camera();
        if (camera.width, camera.height) != (image.width, image.height) {
            camera = camera.scaled(image.width as f64 / camera.width as f64, image.width, image.height);
        }
        let factor = image.width.max(image.height).div_ceil(max_side).max(1);
        let image = downscale(image, factor);
        let camera = camera.scaled(1.0 / factor as f64, image.width, image.height);
        names.push(path.file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or_default());
        views.push(TrainView { camera, cam_from_world: frame.cam_from_world(), image });
    }
    if missing > 0 {
        log.push(format!(
            "{file_name}: skipped {missing} of {} frames whose image file is missing",
            dataset.frames.len()
        ));
    }
    Ok((views, names, text))
}

/// Mean PSNR and SSIM over `views`, rendering each at its own size on white;
/// when `out_dir` is given the renders are written there as PNG.
fn evaluate(trainer: &Trainer, views: &[TrainView], names: &[String], out_dir: Option<&Path>) -> Result<(f64, f64)> {
    let (mut total_psnr, mut total_ssim, mut total_fitted) = (0.0, 0.0, 0.0);
    for (view, name) in views.iter().zip(names) {
        let (w, h) = (view.image.width, view.image.height);
        let image = trainer.render_over(&view.camera, &view.cam_from_world, w, h, WHITE)?;
        let truth = RgbImage::from_rgba_over(&view.image, WHITE);
        let (view_psnr, view_ssim) = (psnr(&image, &truth)?, ssim(&image, &truth)?);
        let fitted = psnr_colour_fitted(&image, &truth)?;
        eprintln!("  {name}: PSNR {view_psnr:.2} dB, SSIM {view_ssim:.3}; {fitted:.2} dB on its right half with its colour fitted on the left");
        total_psnr += view_psnr;
        total_ssim += view_ssim;
        total_fitted += fitted;
        if let Some(dir) = out_dir {
            // The render, and the photo it is scored against beside it (as PNG, on white).
            for (path, picture) in
                [(dir.join(format!("{name}.png")), &image), (dir.join(format!("{name}.truth.png")), &truth)]
            {
                std::fs::write(&path, crate::synthetic::render::encode_png(&picture.to_rgba8())?)
                    .map_err(|e| Error::io(&path, e))?;
            }
        }
    }
    let n = views.len().max(1) as f64;
    if !views.is_empty() {
        eprintln!("  mean: PSNR {:.2} dB; {:.2} dB colour-fitted (right halves)", total_psnr / n, total_fitted / n);
    }
    Ok((total_psnr / n, total_ssim / n))
}

/// One evaluation during or after training.
#[derive(Debug, Clone, Copy)]
struct Checkpoint {
    seconds: f64,
    steps: usize,
    rays_per_second: f64,
    samples_per_second: f64,
    psnr: f64,
    ssim: f64,
    /// With `--page`: the page's own score of its held-out view (its
    /// scoring size, over the backdrop training held), else NaN.
    page_psnr: f64,
}

impl Checkpoint {
    fn json(&self) -> Json {
        let metric = |v: f64| if v.is_finite() { Json::from(v) } else { Json::Null };
        Json::object([
            ("seconds", Json::from(self.seconds)),
            ("steps", Json::from(self.steps as f64)),
            ("rays_per_second", Json::from(self.rays_per_second)),
            ("samples_per_second", Json::from(self.samples_per_second)),
            ("psnr", metric(self.psnr)),
            ("ssim", metric(self.ssim)),
            ("page_psnr", metric(self.page_psnr)),
        ])
    }

    fn row(&self) -> String {
        format!(
            "{:>9.0} {:>7} {:>9.0} {:>11.0} {:>9.2} {:>7.3} {:>9.2}",
            self.seconds,
            self.steps,
            self.rays_per_second,
            self.samples_per_second,
            self.psnr,
            self.ssim,
            self.page_psnr
        )
    }
}

const TABLE_HEADER: &str = "train s   steps    rays/s   samples/s  PSNR dB    SSIM   page dB";

/// Runs the command; returns the summary it also writes to metrics.json:
/// a table with one row per `--eval-at` checkpoint and one for the end
/// (training time only; evaluation is not counted), then a line of totals.
pub fn run(args: &NerfArgs) -> Result<String> {
    let mut log = Vec::new();
    let json_path = if args.scene.is_dir() { args.scene.join("transforms.json") } else { args.scene.clone() };
    let (mut train_views, mut train_names, text) = load_views(&json_path, args.max_side, &mut log)?;
    // A reconstruct folder's transforms.json has no aabb_scale: bound it by
    // its SfM points (sparse/0) or cameras; dataset files by instant-ngp's rule.
    let root = Json::parse(&text).ok();
    let ngp_style = root.as_ref().is_some_and(|r| r.get("aabb_scale").is_some() || r.get("fl_x").is_none());
    let scene = if ngp_style {
        SceneBox::from_transforms_json(&json_path.display().to_string(), &text)?
    } else {
        let points = sfm_points_beside(&json_path);
        let poses: Vec<_> = train_views.iter().map(|v| v.cam_from_world).collect();
        SceneBox::from_cameras_and_points(&poses, &points)?
    };
    let test_path = json_path.with_file_name("transforms_test.json");
    let (mut test_views, mut test_names) = if test_path.is_file() && test_path != json_path {
        let (v, n, _) = load_views(&test_path, args.max_side, &mut log)?;
        (v, n)
    } else {
        (Vec::new(), Vec::new())
    };
    if let Some(k) = args.hold_out {
        // Frames k-1, 2k-1, ... leave training and join the test views.
        let mut kept = (Vec::new(), Vec::new());
        for (i, (view, name)) in train_views.into_iter().zip(train_names).enumerate() {
            if (i + 1) % k == 0 {
                test_views.push(view);
                test_names.push(name);
            } else {
                kept.0.push(view);
                kept.1.push(name);
            }
        }
        (train_views, train_names) = kept;
        log.push(format!("held out every {k}th frame for evaluation: {}", test_names.join(", ")));
    }
    let page_held_out = crate::session::radiance::held_out_index(train_views.len());
    if let Some(middle) = page_held_out.filter(|_| args.page && args.hold_out.is_none() && test_views.is_empty()) {
        // The photo the page holds out (radiance_inputs_of).
        test_views.push(train_views.remove(middle));
        test_names.push(train_names.remove(middle));
        log.push(format!("held out the middle photo, as the page does: {}", test_names[0]));
    }
    let _ = train_names;
    if let Some(k) = args.test_views {
        test_views.truncate(k);
        test_names.truncate(k);
    }
    for line in &log {
        eprintln!("{line}");
    }
    let (mut options, scene) = if args.page {
        let page = crate::session::radiance::page_cpu_train_options();
        let cube = SceneBox::new(scene.centre, scene.side * crate::session::radiance::PAGE_AABB_SCALE)?;
        // A gradient chunk a thread, as the page cuts a step in a share a worker.
        let chunks = crate::parallel::resolve(args.threads);
        // The page's background: a plain backdrop at the photos' borders held fixed, else random.
        let images: Vec<&DecodedImage> = train_views.iter().map(|v| &v.image).collect();
        let background = crate::session::radiance::border_backdrop(&images);
        eprintln!("{}", crate::session::radiance::backdrop_note(background));
        (TrainOptions { threads: args.threads, seed: args.seed, gradient_chunks: chunks, background, ..page }, cube)
    } else {
        let aabb_scale = scene_aabb_scale(&text);
        let options =
            if args.contract { TrainOptions::contracted(aabb_scale) } else { TrainOptions::for_scene(aabb_scale) };
        (TrainOptions { threads: args.threads, seed: args.seed, ..options }, scene)
    };
    if let Some(n) = args.batch_samples {
        options.samples_per_batch = n;
    }
    if let Some(log2) = args.table_log2 {
        options.field.grid.log2_table_size = log2;
    }
    options.error_guided_share = args.error_guided;
    options.corrections = CorrectionKinds { appearance: args.appearance, poses: args.refine_poses };
    let mut trainer = Trainer::new(&options, scene, train_views)?;
    eprintln!(
        "training on {} views, {} test views, scene cube side {:.3} at {:?}, {} occupancy cascade(s)",
        trainer.views().len(),
        test_views.len(),
        scene.side,
        scene.centre.as_slice(),
        trainer.occupancy.cascades()
    );
    let seconds_limit = args.seconds.unwrap_or(if args.steps.is_some() { f64::INFINITY } else { DEFAULT_SECONDS });
    let steps_limit = args.steps.unwrap_or(usize::MAX);
    let mut trained_seconds = 0.0;
    let (mut samples, mut rays) = (0usize, 0usize);
    let mut eval_at = args.eval_at.clone();
    eval_at.sort_by(f64::total_cmp);
    let mut checkpoints = Vec::new();
    let mut window = (Instant::now(), 0usize);
    let page_score = |trainer: &Trainer| -> Result<f64> {
        match test_views.first() {
            Some(view) if args.page => crate::session::radiance::page_score(trainer, view),
            _ => Ok(f64::NAN),
        }
    };
    let checkpoint =
        |trainer: &Trainer, seconds: f64, rays: usize, samples: usize, scores: (f64, f64, f64)| Checkpoint {
            seconds,
            steps: trainer.steps_done(),
            rays_per_second: rays as f64 / seconds.max(1e-9),
            samples_per_second: samples as f64 / seconds.max(1e-9),
            psnr: scores.0,
            ssim: scores.1,
            page_psnr: scores.2,
        };
    while trainer.steps_done() < steps_limit && trained_seconds < seconds_limit {
        let start = Instant::now();
        let report = trainer.step();
        trained_seconds += start.elapsed().as_secs_f64();
        samples += report.samples;
        rays += report.rays;
        window.1 += report.samples;
        if report.step % PROGRESS_EVERY == 0 {
            let rate = window.1 as f64 / window.0.elapsed().as_secs_f64().max(1e-9);
            let per_ray = report.samples as f64 / report.rays.max(1) as f64;
            eprintln!(
                "step {:5}  loss {:.5}  {:8.0} samples/s  {:5} rays x {:6.1} samples  lr {:.2e}  occupied {:.3}  {:.0} s",
                report.step,
                report.loss,
                rate,
                report.rays,
                per_ray,
                report.learning_rate,
                trainer.occupancy.occupied_fraction(),
                trained_seconds
            );
            window = (Instant::now(), 0);
        }
        while eval_at.first().is_some_and(|t| trained_seconds >= *t && *t < seconds_limit) {
            let at = eval_at.remove(0);
            let (psnr, ssim) = evaluate(&trainer, &test_views, &test_names, None)?;
            let point = checkpoint(&trainer, trained_seconds, rays, samples, (psnr, ssim, page_score(&trainer)?));
            eprintln!(
                "after {at:.0} s ({} steps): test PSNR {:.2} dB, SSIM {:.3}, page score {:.2} dB",
                point.steps, point.psnr, point.ssim, point.page_psnr
            );
            checkpoints.push(point);
            window = (Instant::now(), 0);
        }
    }
    if let Some(corrections) = trainer.corrections() {
        eprintln!("{}", corrections.summary());
    }
    let test_dir = args.out.join("test");
    std::fs::create_dir_all(&test_dir).map_err(|e| Error::io(&test_dir, e))?;
    let scores = if test_views.is_empty() {
        // No test views: render the first training view so there is something to look at.
        let first = [trainer.views()[0].clone()];
        evaluate(&trainer, &first, &["train_0".to_string()], Some(&test_dir))?;
        (f64::NAN, f64::NAN)
    } else {
        evaluate(&trainer, &test_views, &test_names, Some(&test_dir))?
    };
    if args.novel_views > 0 {
        let novel_dir = args.out.join("novel");
        std::fs::create_dir_all(&novel_dir).map_err(|e| Error::io(&novel_dir, e))?;
        for (name, view) in novel_views(trainer.views(), args.novel_views) {
            let (w, h) = (view.image.width, view.image.height);
            let image = trainer.render_over(&view.camera, &view.cam_from_world, w, h, WHITE)?;
            let path = novel_dir.join(format!("{name}.png"));
            std::fs::write(&path, crate::synthetic::render::encode_png(&image.to_rgba8())?)
                .map_err(|e| Error::io(&path, e))?;
            eprintln!("novel view {name} (no photo to score it against) in {}", path.display());
        }
    }
    let last = checkpoint(&trainer, trained_seconds, rays, samples, (scores.0, scores.1, page_score(&trainer)?));
    checkpoints.push(last);
    let mut metrics = match last.json() {
        Json::Object(entries) => entries,
        _ => unreachable!("Checkpoint::json builds an object"),
    };
    metrics.push(("test_views".into(), Json::from(test_views.len() as f64)));
    metrics.push(("test_names".into(), Json::Array(test_names.iter().map(|n| Json::from(n.as_str())).collect())));
    metrics.push(("checkpoints".into(), Json::Array(checkpoints.iter().map(Checkpoint::json).collect())));
    let metrics_path = args.out.join("metrics.json");
    std::fs::write(&metrics_path, Json::Object(metrics).to_pretty_string()).map_err(|e| Error::io(&metrics_path, e))?;
    let mut summary = format!("{TABLE_HEADER}\n");
    for point in &checkpoints {
        summary.push_str(&point.row());
        summary.push('\n');
    }
    summary.push_str(&format!(
        "{} steps in {trained_seconds:.1} s of training, {:.0} rays/s, {:.0} samples/s; test PSNR {:.2} dB, SSIM {:.3} over {} views; renders in {}",
        last.steps,
        last.rays_per_second,
        last.samples_per_second,
        last.psnr,
        last.ssim,
        test_views.len(),
        test_dir.display()
    ));
    Ok(summary)
}

/// `count` cameras no photo was taken from: each halfway (centre and
/// rotation) between training views `i` and `i + 2`, for `i` spread over the
/// training sequence; named `between_A_B` by the views' indices.
fn novel_views(views: &[TrainView], count: usize) -> Vec<(String, TrainView)> {
    if views.len() < 3 {
        return Vec::new();
    }
    let spacing = (views.len() - 2) as f64 / count as f64;
    (0..count)
        .map(|k| ((k as f64 + 0.5) * spacing) as usize)
        .map(|i| {
            let (a, b) = (&views[i], &views[i + 2]);
            let rotation = a.cam_from_world.rotation.slerp(&b.cam_from_world.rotation, 0.5);
            let centre =
                (a.cam_from_world.origin_of_target_in_source() + b.cam_from_world.origin_of_target_in_source()) / 2.0;
            let cam_from_world = crate::geometry::Rigid3::new(rotation, -(rotation * centre));
            (
                format!("between_{i}_{}", i + 2),
                TrainView { camera: a.camera.clone(), cam_from_world, image: a.image.clone() },
            )
        })
        .collect()
}

/// The SfM points of the model beside a reconstruct folder's transforms.json:
/// `sparse/` (what `instant3d reconstruct` writes) or `sparse/0` (COLMAP's
/// layout); none when neither reads.
pub(crate) fn sfm_points_beside(json_path: &Path) -> Vec<nalgebra::Vector3<f64>> {
    let dir = json_path.parent().unwrap_or(Path::new("."));
    ["sparse", "sparse/0"]
        .iter()
        .find_map(|sub| crate::io::colmap::read_model_dir(&dir.join(sub)).ok().filter(|r| !r.points3d.is_empty()))
        .map(|r| r.points3d.values().map(|p| p.xyz).collect())
        .unwrap_or_default()
}

/// A transforms.json's `aabb_scale` (1 when absent or unreadable).
fn scene_aabb_scale(text: &str) -> f64 {
    Json::parse(text).ok().and_then(|r| r.get("aabb_scale").and_then(Json::as_f64)).filter(|v| *v >= 1.0).unwrap_or(1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::{parse, Command};

    fn args(list: &[&str]) -> std::result::Result<NerfArgs, clap::Error> {
        match parse(["instant3d", "nerf"].iter().chain(list))?.command {
            Command::Nerf(args) => Ok(args),
            other => panic!("parsed as {other:?}"),
        }
    }

    #[test]
    fn arguments_parse_and_mistakes_say_what_is_wrong() {
        let parsed = args(&["scene.json", "--out", "o", "--steps", "10", "--eval-at", "5,10.5"]).unwrap();
        assert_eq!(
            (parsed.steps, parsed.seconds, parsed.out.as_path(), parsed.batch_samples),
            (Some(10), None, Path::new("o"), None)
        );
        assert_eq!(parsed.eval_at, vec![5.0, 10.5]);
        assert_eq!(args(&["s", "--out", "o", "--batch-samples", "65536"]).unwrap().batch_samples, Some(65536));
        assert!(args(&["s", "--out", "o", "--page"]).unwrap().page && !parsed.page);
        assert_eq!(
            (args(&["s", "--out", "o", "--table-log2", "19"]).unwrap().table_log2, parsed.table_log2),
            (Some(19), None)
        );
        let err = args(&["scene.json", "--steps", "10"]).unwrap_err();
        assert!(err.to_string().contains("--out"), "{err}");
        let err = args(&["s", "--out", "o", "--steps", "1", "--seconds", "2"]).unwrap_err();
        assert!(err.to_string().contains("cannot be used with"), "{err}");
        for bad in [
            &["--seconds", "abc"][..],
            &["--seconds", "-1"],
            &["--steps", "1.5"],
            &["--eval-at", "5,x"],
            &["--max-side", "4"],
            &["--table-log2", "11"],
            &["--table-log2", "23"],
        ] {
            let mut list = vec!["s", "--out", "o"];
            list.extend_from_slice(bad);
            assert_eq!(args(&list).unwrap_err().exit_code(), 2, "{bad:?}");
        }
        assert!(run(&args(&["/nonexistent/transforms.json", "--out", "/tmp/x"]).unwrap()).is_err());
    }

    /// Six 24 x 16 photos of a coloured square on black from a ring of
    /// cameras, as a reconstruct folder's transforms.json lists them.
    fn ring_on_black(dir: &Path) {
        std::fs::create_dir_all(dir.join("images")).unwrap();
        let mut frames = Vec::new();
        for i in 0..6 {
            let mut rgba = vec![0u8; 24 * 16 * 4];
            for (k, px) in rgba.chunks_mut(4).enumerate() {
                let (x, y) = (k % 24, k / 24);
                let inside = (8..16).contains(&x) && (4..12).contains(&y);
                px.copy_from_slice(&if inside { [200, 40 * i as u8, 90, 255] } else { [0, 0, 0, 255] });
            }
            let photo = DecodedImage { width: 24, height: 16, rgba };
            let name = format!("view_{i}.png");
            std::fs::write(dir.join("images").join(&name), crate::synthetic::render::encode_png(&photo).unwrap())
                .unwrap();
            // Camera to world (OpenGL axes): on a ring of radius 3, looking at the origin.
            let t = i as f64 * 0.3;
            let (s, c) = t.sin_cos();
            frames.push(format!(
                r#"{{"file_path": "images/{name}", "transform_matrix": [[{c}, 0, {s}, {}], [0, 1, 0, 0], [{}, 0, {c}, {}], [0, 0, 0, 1]]}}"#,
                3.0 * s,
                -s,
                3.0 * c
            ));
        }
        let json = format!(
            r#"{{"fl_x": 20, "fl_y": 20, "cx": 12, "cy": 8, "w": 24, "h": 16, "frames": [{}]}}"#,
            frames.join(", ")
        );
        std::fs::write(dir.join("transforms.json"), json).unwrap();
    }

    #[test]
    fn page_mode_holds_out_the_middle_photo_over_the_backdrop_and_scores_it_as_the_page_does() {
        let dir = std::env::temp_dir().join(format!("instant3d-nerf-page-{}", std::process::id()));
        ring_on_black(&dir);
        let (dir_arg, out_arg) = (dir.display().to_string(), dir.join("nerf").display().to_string());
        let metrics = |list: &[&str]| {
            let mut all = vec![dir_arg.as_str(), "--out", out_arg.as_str(), "--steps", "2", "--batch-samples", "4096"];
            all.extend_from_slice(list);
            let summary = run(&args(&all).unwrap()).unwrap();
            (summary, Json::parse(&std::fs::read_to_string(dir.join("nerf/metrics.json")).unwrap()).unwrap())
        };
        let (summary, page) = metrics(&["--page"]);
        assert!(summary.contains("page dB"), "{summary}");
        // The page's photo: views.remove(6 / 2), scored at the page's size over black (the border backdrop).
        let names = page.get("test_names").and_then(Json::as_array).unwrap();
        assert_eq!(names.iter().map(|n| n.as_str().unwrap()).collect::<Vec<_>>(), ["view_3"]);
        let (page_db, full_db) =
            (page.get("page_psnr").and_then(Json::as_f64).unwrap(), page.get("psnr").and_then(Json::as_f64).unwrap());
        assert!(
            (3.0..60.0).contains(&page_db) && (3.0..60.0).contains(&full_db),
            "page {page_db} dB, full {full_db} dB"
        );
        // Full size is scored on white (the NeRF-synthetic rule), the page's over the
        // black it trained with: on these mostly black photos the two differ.
        assert!((page_db - full_db).abs() > 1.0, "page {page_db} dB, full {full_db} dB");
        // Without --page: every 2nd photo held out, no page score.
        let (_, plain) = metrics(&["--hold-out", "2"]);
        assert_eq!(plain.get("test_views").and_then(Json::as_f64), Some(3.0));
        assert!(plain.get("page_psnr").is_some_and(|v| v.as_f64().is_none()));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn box_downscale_averages_blocks() {
        let image = DecodedImage {
            width: 2,
            height: 2,
            rgba: vec![0, 0, 0, 255, 255, 255, 255, 255, 0, 0, 0, 255, 255, 255, 255, 255],
        };
        let small = downscale(image, 2);
        assert_eq!((small.width, small.height), (1, 1));
        assert_eq!(small.rgba, vec![128, 128, 128, 255]);
    }
}
