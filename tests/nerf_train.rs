//! The CPU NeRF learns a tiny scene: a sphere whose colour varies with the
//! surface normal, rendered with exact cameras over a transparent
//! background (as NeRF-synthetic), 12 views of 40x40 on a ring. After a
//! fixed number of steps the field must render a held-out view, composited
//! on white as the standard protocol does, past a PSNR threshold, far above
//! what the untrained field scores. Also: a run is deterministic for a seed.

mod common;

use std::time::Instant;

use instant3d::geometry::Rigid3;
use instant3d::nerf::eval::{psnr, render_view, ssim, RgbImage};
use instant3d::nerf::field::FieldOptions;
use instant3d::nerf::hash_grid::HashGridOptions;
use instant3d::nerf::occupancy::OccupancyOptions;
use instant3d::nerf::render::MarchOptions;
use instant3d::nerf::{SceneBox, TrainOptions, TrainView, Trainer};
use instant3d::synthetic::scene::camera_ring;
use nalgebra::Vector3;

const TRAIN_STEPS: usize = 60;
/// Held-out PSNR the trained field must beat on white: observed 27.8 dB
/// after 60 steps (30.9 after 100), the untrained field 13.2 dB; the margin
/// is for other platforms' float rounding, not for a weaker trainer.
const MIN_HELD_OUT_PSNR_DB: f64 = 24.0;
/// Observed 0.94 after 60 steps.
const MIN_HELD_OUT_SSIM: f64 = 0.85;

/// The scene (a sphere coloured by its normal, 40x40 views) is the one the
/// GPU parity tests train on.
use common::nerf_parity::sphere::{camera, render as render_sphere, SIDE_PX};

fn train_views() -> Vec<TrainView> {
    camera_ring(12, 2.6, 1.2, &Vector3::zeros())
        .into_iter()
        .map(|cam_from_world| TrainView {
            camera: camera(),
            cam_from_world,
            image: render_sphere(&camera(), &cam_from_world),
        })
        .collect()
}

/// Small enough to train in seconds at opt-level 1: 8 levels of 2^14, a
/// 32^3 occupancy grid, 96 steps across the cube, 384 rays a step.
fn options() -> TrainOptions {
    TrainOptions {
        field: FieldOptions {
            grid: HashGridOptions { levels: 8, log2_table_size: 14, base_resolution: 4, finest_resolution: 96 },
            seed: 5,
        },
        march: MarchOptions { step: 3f32.sqrt() / 96.0, ..Default::default() },
        occupancy: OccupancyOptions {
            resolution: 32,
            warmup_steps: 32,
            update_interval: 8,
            cells_per_update: 2048,
            ..Default::default()
        },
        rays_per_batch: 384,
        threads: 2,
        seed: 11,
        ..Default::default()
    }
}

fn scene_box() -> SceneBox {
    SceneBox::new(Vector3::zeros(), 2.0).unwrap()
}

#[test]
fn a_tiny_sphere_scene_trains_past_the_psnr_threshold() {
    let mut trainer = Trainer::new(&options(), scene_box(), train_views()).unwrap();
    // Held out: between two ring views, a little higher.
    let held_out = camera_ring(12, 2.6, 1.5, &Vector3::zeros())[0];
    let held_out = {
        let turn = Rigid3::new(
            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI / 12.0),
            Vector3::zeros(),
        );
        held_out * turn
    };
    let truth = RgbImage::from_rgba_over(&render_sphere(&camera(), &held_out), [1.0; 3]);
    let white = [1.0f32; 3];
    let render = |trainer: &Trainer| {
        render_view(
            &trainer.field,
            &trainer.occupancy,
            &trainer.scene,
            &camera(),
            &held_out,
            SIDE_PX,
            SIDE_PX,
            white,
            &trainer.options.march,
            2,
        )
        .unwrap()
    };
    let untrained = psnr(&render(&trainer), &truth).unwrap();
    let start = Instant::now();
    let mut samples = 0;
    let mut last_loss = f64::NAN;
    for _ in 0..TRAIN_STEPS {
        let report = trainer.step();
        samples += report.samples;
        last_loss = report.loss;
    }
    let seconds = start.elapsed().as_secs_f64();
    let image = render(&trainer);
    let (score, structure) = (psnr(&image, &truth).unwrap(), ssim(&image, &truth).unwrap());
    eprintln!(
        "sphere: {TRAIN_STEPS} steps in {seconds:.1} s ({:.0} samples/s), last loss {last_loss:.5}, occupied {:.3}; held-out PSNR {score:.2} dB (untrained {untrained:.2}), SSIM {structure:.3}",
        samples as f64 / seconds,
        trainer.occupancy.occupied_fraction()
    );
    assert!(
        score > MIN_HELD_OUT_PSNR_DB,
        "held-out PSNR {score:.2} dB <= {MIN_HELD_OUT_PSNR_DB} (untrained {untrained:.2})"
    );
    assert!(structure > MIN_HELD_OUT_SSIM, "held-out SSIM {structure:.3}");
    assert!(score > untrained + 8.0);
    // Empty space was found: the sphere fills 4/3 pi 0.4^3 = 27% of the unit cube.
    assert!(trainer.occupancy.occupied_fraction() < 0.6, "occupied {}", trainer.occupancy.occupied_fraction());
}

#[test]
fn training_is_deterministic_for_a_seed() {
    let run = || {
        let mut trainer =
            Trainer::new(&TrainOptions { rays_per_batch: 128, ..options() }, scene_box(), train_views()).unwrap();
        let losses: Vec<f64> = (0..3).map(|_| trainer.step().loss).collect();
        (losses, trainer.field.grid.table.clone(), trainer.field.colour.weights.clone())
    };
    let (a, b) = (run(), run());
    assert_eq!(a, b);
    let other = {
        let mut trainer =
            Trainer::new(&TrainOptions { rays_per_batch: 128, seed: 12, ..options() }, scene_box(), train_views())
                .unwrap();
        (0..3).map(|_| trainer.step().loss).collect::<Vec<f64>>()
    };
    assert_ne!(a.0, other, "another seed draws other rays");
}

/// Steps of the background-box run below.
const BOX_STEPS: usize = 80;
/// Samples a step of that run aims at.
const BOX_SAMPLES_PER_STEP: usize = 6000;
/// Held-out PSNR on white after those steps: observed 25.0 dB (the
/// untrained field scores ~13 dB on this view, see above); margin for other
/// platforms' rounding.
const MIN_BOX_PSNR_DB: f64 = 22.0;

/// The same sphere in a box four times as wide (as fox's aabb_scale 4),
/// with the background-scene options: three occupancy cascades, cone
/// marching with coarser steps outside the innermost cascade, and a
/// sample budget per step instead of a ray count. Before the grid prunes,
/// a ray crosses the whole box (hundreds of samples); the budget must hold
/// each step near its sample count all the same (so the early steps take
/// few rays, the later ones many), and the field must still learn the
/// sphere in a few seconds.
#[test]
fn a_sample_budget_keeps_steps_even_and_a_large_box_still_trains() {
    let mut options = TrainOptions { samples_per_batch: BOX_SAMPLES_PER_STEP, rays_per_batch: 2048, ..options() }
        .with_aabb_scale(4.0);
    // The test's grid is small: 3 cascades of 16^3 cells, updated every 8 steps.
    options.occupancy = OccupancyOptions {
        resolution: 16,
        warmup_steps: 8,
        update_interval: 8,
        cells_per_update: 1024,
        full_updates: 3,
        ..options.occupancy
    };
    options.samples_per_batch = BOX_SAMPLES_PER_STEP;
    options.rays_per_batch = 2048;
    assert_eq!(options.occupancy.cascades, 3);
    let scene = SceneBox::new(Vector3::zeros(), 8.0).unwrap();
    let mut trainer = Trainer::new(&options, scene, train_views()).unwrap();
    let held_out = camera_ring(12, 2.6, 1.5, &Vector3::zeros())[0]
        * Rigid3::new(
            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI / 12.0),
            Vector3::zeros(),
        );
    let truth = RgbImage::from_rgba_over(&render_sphere(&camera(), &held_out), [1.0; 3]);
    let start = Instant::now();
    let reports: Vec<_> = (0..BOX_STEPS).map(|_| trainer.step()).collect();
    let seconds = start.elapsed().as_secs_f64();
    let image = render_view(
        &trainer.field,
        &trainer.occupancy,
        &trainer.scene,
        &camera(),
        &held_out,
        SIDE_PX,
        SIDE_PX,
        [1.0; 3],
        &trainer.options.march,
        2,
    )
    .unwrap();
    let score = psnr(&image, &truth).unwrap();
    let per_ray = |r: &instant3d::nerf::trainer::StepReport| r.samples as f64 / r.rays as f64;
    let (first, last) = (&reports[1], &reports[BOX_STEPS - 1]);
    eprintln!(
        "box x4: {BOX_STEPS} steps in {seconds:.1} s; step 1 {} rays x {:.1} samples, last {} rays x {:.1}; occupied {:.3}; held-out PSNR {score:.2} dB",
        first.rays,
        per_ray(first),
        last.rays,
        per_ray(last),
        trainer.occupancy.occupied_fraction()
    );
    // The first step assumes the most samples a ray may take, so it stays under the budget.
    assert!(reports[0].samples <= BOX_SAMPLES_PER_STEP, "step 0 took {} samples", reports[0].samples);
    // Every later step sizes its batch from the last one's samples per ray,
    // which change a little from step to step, except right after an
    // occupancy update (the grid that sized the batch was another). Seen:
    // 0.78..1.24 of the budget, mean 1.005, over 70 such steps.
    let ratios: Vec<f64> = reports
        .windows(2)
        .filter(|w| !w[0].occupancy_updated)
        .map(|w| w[1].samples as f64 / BOX_SAMPLES_PER_STEP as f64)
        .collect();
    let (low, high) = ratios.iter().fold((f64::INFINITY, 0f64), |(l, h), r| (l.min(*r), h.max(*r)));
    let mean = ratios.iter().sum::<f64>() / ratios.len() as f64;
    eprintln!(
        "samples over budget, {} steps not right after an update: {low:.2}..{high:.2}, mean {mean:.3}",
        ratios.len()
    );
    assert!(ratios.len() >= BOX_STEPS - 12);
    assert!(low > 0.5 && high < 1.5, "a step's samples strayed from the budget: {low:.2}..{high:.2} of it");
    assert!((mean - 1.0).abs() < 0.1, "mean {mean:.3} of the budget a step");
    // Once the grid skips the empty box, a ray costs far fewer samples and a step takes more rays.
    assert!(per_ray(last) * 3.0 < per_ray(first) && last.rays > 3 * first.rays, "first {first:?}, last {last:?}");
    assert!(score > MIN_BOX_PSNR_DB, "held-out PSNR {score:.2} dB <= {MIN_BOX_PSNR_DB}");
    // A fixed 2048 rays a step would have cost the first step alone ~2048 x
    // its samples per ray; the budget keeps it at a few thousand samples.
    assert!(reports[0].rays < 64, "step 0 took {} rays", reports[0].rays);
}
