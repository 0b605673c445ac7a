//! `instant3d nerf-compare SCENE [--seconds S] [--max-side PX] [--test-views K] [--rays N]`:
//! the CPU and the GPU trainer on the same transforms.json scene with the
//! same options and seed, one after the other for the same training time,
//! scored at a third, two thirds and all of it on the same test views by
//! the same CPU renderer (on white), so the table compares the two paths
//! and nothing else. What `cargo xtask bench nerf --gpu` prints. Native only.

use std::path::PathBuf;
use std::time::Instant;

use super::trainer::GpuTrainer;
use crate::error::{Error, Result};
use crate::gpu::GpuContext;
use crate::nerf::eval::{psnr, render_view, RgbImage};
use crate::nerf::field::Field;
use crate::nerf::occupancy::OccupancyGrid;
use crate::nerf::scene::SceneBox;
use crate::nerf::trainer::{TrainOptions, TrainView, Trainer};

pub const USAGE: &str = "nerf-compare SCENE [--seconds S] [--max-side PX] [--test-views K] [--rays N] [--threads T]";

const WHITE: [f32; 3] = [1.0; 3];

struct Args {
    scene: PathBuf,
    seconds: f64,
    max_side: u32,
    test_views: usize,
    rays: usize,
    threads: usize,
}

fn parse(args: &[String]) -> Result<Args> {
    let usage = |detail: &str| Error::InvalidInput { detail: format!("{detail}\nusage: instant3d {USAGE}") };
    let mut parsed = Args { scene: PathBuf::new(), seconds: 60.0, max_side: 100, test_views: 4, rays: 256, threads: 2 };
    let mut it = args.iter();
    while let Some(arg) = it.next() {
        let mut value = |name: &str| {
            it.next()
                .and_then(|v| v.parse::<f64>().ok())
                .filter(|v| *v > 0.0)
                .ok_or_else(|| usage(&format!("{name} takes a positive number")))
        };
        match arg.as_str() {
            "--seconds" => parsed.seconds = value("--seconds")?,
            "--max-side" => parsed.max_side = value("--max-side")? as u32,
            "--test-views" => parsed.test_views = value("--test-views")? as usize,
            "--rays" => parsed.rays = value("--rays")? as usize,
            "--threads" => parsed.threads = value("--threads")? as usize,
            other if other.starts_with("--") => return Err(usage(&format!("unknown option {other}"))),
            other if parsed.scene.as_os_str().is_empty() => parsed.scene = PathBuf::from(other),
            other => return Err(usage(&format!("unexpected argument {other}"))),
        }
    }
    if parsed.scene.as_os_str().is_empty() {
        return Err(usage("name a transforms.json"));
    }
    Ok(parsed)
}

/// Mean PSNR over the test views of `field` seen through `occupancy`.
fn score(
    field: &Field,
    occupancy: &OccupancyGrid,
    scene: &SceneBox,
    views: &[TrainView],
    options: &TrainOptions,
) -> Result<f64> {
    let mut total = 0.0;
    for view in views {
        let (w, h) = (view.image.width, view.image.height);
        let image = render_view(
            field,
            occupancy,
            scene,
            &view.camera,
            &view.cam_from_world,
            w,
            h,
            WHITE,
            &options.march,
            options.threads,
        )?;
        total += psnr(&image, &RgbImage::from_rgba_over(&view.image, WHITE))?;
    }
    Ok(total / views.len().max(1) as f64)
}

struct Row {
    path: &'static str,
    seconds: f64,
    steps: usize,
    samples_per_second: f64,
    psnr: f64,
}

pub fn run(args: &[String]) -> Result<String> {
    let args = parse(args)?;
    let mut log = Vec::new();
    let (train, _, text) = crate::nerf::cli::load_views(&args.scene, args.max_side, &mut log)?;
    let test_path = args.scene.with_file_name("transforms_test.json");
    let (mut test, _, _) = if test_path.is_file() {
        crate::nerf::cli::load_views(&test_path, args.max_side, &mut log)?
    } else {
        (train.clone(), Vec::new(), String::new())
    };
    test.truncate(args.test_views);
    for line in &log {
        eprintln!("{line}");
    }
    let scene = SceneBox::from_transforms_json(&args.scene.display().to_string(), &text)?;
    let options = TrainOptions { rays_per_batch: args.rays, threads: args.threads, ..TrainOptions::default() };
    let marks = [args.seconds / 3.0, args.seconds * 2.0 / 3.0, args.seconds];
    let mut rows = Vec::new();

    let mut cpu = Trainer::new(&options, scene, train.clone())?;
    let (mut trained, mut samples, mut next) = (0.0, 0usize, 0);
    rows.push(Row {
        path: "CPU",
        seconds: 0.0,
        steps: 0,
        samples_per_second: 0.0,
        psnr: score(&cpu.field, &cpu.occupancy, &scene, &test, &options)?,
    });
    while next < marks.len() {
        let clock = Instant::now();
        samples += cpu.step().samples;
        trained += clock.elapsed().as_secs_f64();
        if trained >= marks[next] {
            rows.push(Row {
                path: "CPU",
                seconds: trained,
                steps: cpu.steps_done(),
                samples_per_second: samples as f64 / trained,
                psnr: score(&cpu.field, &cpu.occupancy, &scene, &test, &options)?,
            });
            next += 1;
        }
    }

    let gpu = pollster::block_on(GpuContext::request())?;
    let adapter = gpu.report.to_string();
    let mut trainer = pollster::block_on(GpuTrainer::new(&gpu, &options, scene, train))?;
    let (mut trained, mut samples, mut next) = (0.0, 0usize, 0);
    while next < marks.len() {
        let clock = Instant::now();
        samples += pollster::block_on(trainer.step())?.samples;
        trained += clock.elapsed().as_secs_f64();
        if trained >= marks[next] {
            let model = pollster::block_on(trainer.snapshot())?;
            rows.push(Row {
                path: "GPU",
                seconds: trained,
                steps: trainer.steps_done(),
                samples_per_second: samples as f64 / trained,
                psnr: score(&model.field, &model.occupancy, &scene, &test, &options)?,
            });
            next += 1;
        }
    }

    let mut out = format!(
        "{} train views, {} test views at {} px, {} rays a step, {} CPU threads; GPU: {adapter}\npath  train s   steps   samples/s   PSNR dB\n",
        cpu.views().len(),
        test.len(),
        args.max_side,
        args.rays,
        args.threads
    );
    for row in &rows {
        out.push_str(&format!(
            "{:<4} {:>8.1} {:>7} {:>11.0} {:>9.2}\n",
            row.path, row.seconds, row.steps, row.samples_per_second, row.psnr
        ));
    }
    Ok(out)
}
