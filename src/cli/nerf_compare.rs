//! `instant3d nerf-compare SCENE [--seconds S] [--max-side PX] [--test-views K] [--rays N]`:
//! the CPU and the GPU trainer on the same transforms.json scene with the
//! same options and seed, one after the other for the same training time,
//! scored at a third, two thirds and all of it on the same test views by
//! the same CPU renderer (on white), so the table compares the two paths
//! and nothing else. What `cargo xtask bench nerf --gpu` prints.

use std::path::PathBuf;
use std::time::Instant;

use clap::Args;

use crate::error::Result;
use crate::gpu::GpuContext;
use crate::nerf::eval::{psnr, render_view, RgbImage};
use crate::nerf::field::Field;
use crate::nerf::gpu::trainer::GpuTrainer;
use crate::nerf::occupancy::OccupancyGrid;
use crate::nerf::scene::SceneBox;
use crate::nerf::trainer::{TrainOptions, TrainView, Trainer};

const WHITE: [f32; 3] = [1.0; 3];

/// The CPU and the GPU NeRF trainer on one scene.
#[derive(Args, Debug, Clone, PartialEq)]
pub struct CompareArgs {
    /// A transforms.json (with transforms_test.json beside it for the test views).
    pub scene: PathBuf,
    /// Training time of each trainer.
    #[arg(long, value_name = "S", default_value_t = 60.0, value_parser = super::positive)]
    pub seconds: f64,
    /// Images are downscaled to at most this side.
    #[arg(long, value_name = "PX", default_value_t = 100, value_parser = clap::value_parser!(u32).range(1..))]
    pub max_side: u32,
    /// Test views scored.
    #[arg(long, value_name = "K", default_value_t = 4, value_parser = super::at_least_one())]
    pub test_views: usize,
    /// Rays a step.
    #[arg(long, value_name = "N", default_value_t = 256, value_parser = super::at_least_one())]
    pub rays: usize,
    /// CPU threads.
    #[arg(long, value_name = "T", default_value_t = 2, value_parser = super::at_least_one())]
    pub threads: usize,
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

pub fn run(args: &CompareArgs) -> Result<String> {
    let mut log = Vec::new();
    let (train, _, text) = super::nerf::load_views(&args.scene, args.max_side, &mut log)?;
    let test_path = args.scene.with_file_name("transforms_test.json");
    let (mut test, _, _) = if test_path.is_file() {
        super::nerf::load_views(&test_path, args.max_side, &mut log)?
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
        // Four steps a read-back, as the page runs them.
        samples += pollster::block_on(trainer.steps(4))?.samples;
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

    // One more step, profiled kernel by kernel: the next lever to pull.
    trainer.set_profiling(true);
    let profiled = pollster::block_on(trainer.steps(1))?;
    let how = if trainer.profiles_by_timestamps() { "timestamp queries" } else { "the wall clock, stage by stage" };
    let stages = trainer.last_profile().unwrap_or(&[]).to_vec();
    let total: f64 = stages.iter().map(|(_, s)| s).sum();
    let mut profile = format!(
        "GPU step profile ({how}): {:.1} ms for {} rays, {} samples (capacity {})\n",
        total * 1e3,
        profiled.rays,
        profiled.samples,
        trainer.sample_capacity()
    );
    for (name, seconds) in &stages {
        profile.push_str(&format!(
            "  {name:<32} {:>8.2} ms {:>5.1} %\n",
            seconds * 1e3,
            100.0 * seconds / total.max(1e-12)
        ));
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
    out.push_str(&profile);
    Ok(out)
}
