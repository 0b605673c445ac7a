//! The page-facing NeRF API end to end on the synthetic textured scene
//! (ground, boxes, panels, sky; exact cameras): the SfM result's cameras
//! and downscaled pictures become training views, `step_for` trains, a
//! held-out view between two training views renders past a PSNR
//! threshold, and the weight file round-trips bit for bit, with damage
//! and truncation refused.

use std::collections::BTreeMap;

use instant3d::geometry::reconstruction::ImageId;
use instant3d::io::image::DecodedImage;
use instant3d::nerf::eval::{psnr, RgbImage};
use instant3d::nerf::field::FieldOptions;
use instant3d::nerf::hash_grid::HashGridOptions;
use instant3d::nerf::occupancy::OccupancyOptions;
use instant3d::nerf::render::MarchOptions;
use instant3d::nerf::scene::views_from_reconstruction;
use instant3d::nerf::{weights, TrainOptions, Trainer};
use instant3d::synthetic::render::{render_textured_scene, RenderOptions, RenderedScene};

/// Rendered at this size, handed to the trainer at half of it.
const RENDER_W: u32 = 96;
const RENDER_H: u32 = 72;
/// 32 views on the ring: the 16 even ones train, odd ones are held out.
const RING_VIEWS: usize = 32;
const TRAIN_STEPS: usize = 150;
/// Held-out PSNR after 150 steps (2 threads, deterministic): observed
/// 17.93 dB (17.92 with march steps half as long, which took 61 s instead
/// of 34), the untrained field 14.46 dB, the view's own mean colour as a
/// flat image 15.99 dB. The fine texture at 48x36 px and 16 views is hard
/// to interpolate for a small field in 150 steps (training loss 0.0068,
/// 21.7 dB); the test asks for clearly more than any flat image.
const MIN_HELD_OUT_PSNR_DB: f64 = 17.0;

fn box_half(image: &DecodedImage) -> DecodedImage {
    let (w, h) = (image.width / 2, image.height / 2);
    let mut rgba = Vec::with_capacity((w * h * 4) as usize);
    for y in 0..h {
        for x in 0..w {
            for c in 0..4 {
                let at =
                    |dx: u32, dy: u32| image.rgba[(((2 * y + dy) * image.width + 2 * x + dx) * 4 + c) as usize] as u32;
                rgba.push(((at(0, 0) + at(1, 0) + at(0, 1) + at(1, 1) + 2) / 4) as u8);
            }
        }
    }
    DecodedImage { width: w, height: h, rgba }
}

/// Small enough to train in seconds at opt-level 1. The scene fills the
/// cube (the occupancy grid stays full), so every ray takes its whole march:
/// a step of a 64th of the diagonal, about 35 samples a ray.
fn options() -> TrainOptions {
    TrainOptions {
        field: FieldOptions {
            grid: HashGridOptions { levels: 8, log2_table_size: 14, base_resolution: 4, finest_resolution: 128 },
            seed: 3,
        },
        march: MarchOptions { step: 3f32.sqrt() / 64.0, ..Default::default() },
        occupancy: OccupancyOptions {
            resolution: 32,
            warmup_steps: 32,
            update_interval: 8,
            cells_per_update: 2048,
            ..Default::default()
        },
        rays_per_batch: 512,
        threads: 2,
        seed: 5,
        ..Default::default()
    }
}

/// The ring of rendered views, and every other one at half size keyed by image id.
fn ring_scene() -> (RenderedScene, Vec<ImageId>, BTreeMap<ImageId, DecodedImage>) {
    let scene = render_textured_scene(&RenderOptions {
        width: RENDER_W,
        height: RENDER_H,
        num_views: RING_VIEWS,
        focal_px: 84.0,
        supersampling: 1,
        ..Default::default()
    })
    .unwrap();
    let ids: Vec<ImageId> = scene.truth.images.keys().copied().collect();
    let images: BTreeMap<ImageId, DecodedImage> =
        ids.iter().zip(&scene.views).step_by(2).map(|(id, view)| (*id, box_half(&view.image))).collect();
    (scene, ids, images)
}

#[test]
fn an_sfm_result_trains_through_the_page_api_and_its_weights_round_trip() {
    let (scene, ids, images) = ring_scene();
    let (scene_box, views) = views_from_reconstruction(&scene.truth, &images).unwrap();
    assert_eq!(views.len(), RING_VIEWS / 2);
    assert!(views.iter().all(|v| (v.camera.width, v.camera.height) == (RENDER_W / 2, RENDER_H / 2)));
    // Pictures whose aspect does not match the camera's are refused with a reason.
    let squashed: BTreeMap<ImageId, DecodedImage> =
        [(ids[0], DecodedImage { width: 48, height: 20, rgba: vec![0; 48 * 20 * 4] })].into();
    assert!(views_from_reconstruction(&scene.truth, &squashed).unwrap_err().to_string().contains("downscale"));
    assert!(views_from_reconstruction(&scene.truth, &BTreeMap::new()).is_err());

    let held_out_id = ids[5];
    let held_out = &scene.truth.images[&held_out_id];
    let camera = &scene.truth.cameras[&held_out.camera_id];
    let truth = RgbImage::from_rgba_over(&box_half(&scene.views[5].image), [1.0; 3]);
    let (w, h) = (RENDER_W / 2, RENDER_H / 2);
    let mut trainer = Trainer::new(&options(), scene_box, views).unwrap();
    let untrained = psnr(&trainer.render(camera, &held_out.cam_from_world, w, h).unwrap(), &truth).unwrap();
    let mut last = None;
    while trainer.steps_done() < TRAIN_STEPS {
        let report = trainer.step_for(25);
        assert_eq!(report.rays, 25 * 512);
        assert!(report.samples_per_second > 0.0 && report.loss.is_finite());
        last = Some(report);
    }
    let image = trainer.render(camera, &held_out.cam_from_world, w, h).unwrap();
    let score = psnr(&image, &truth).unwrap();
    let mean = {
        let n = truth.rgb.len() / 3;
        let m: [f32; 3] = [0, 1, 2].map(|c| truth.rgb.iter().skip(c).step_by(3).sum::<f32>() / n as f32);
        RgbImage { width: w, height: h, rgb: (0..n).flat_map(|_| m).collect() }
    };
    let constant = psnr(&mean, &truth).unwrap();
    eprintln!("textured scene: {TRAIN_STEPS} steps, last report {last:?}; held-out PSNR {score:.2} dB (untrained {untrained:.2}, mean colour {constant:.2})");
    assert!(
        score > MIN_HELD_OUT_PSNR_DB,
        "held-out PSNR {score:.2} dB (untrained {untrained:.2}, mean colour {constant:.2})"
    );
    assert!(score > constant + 1.0);
    round_trip(&trainer, camera, &held_out.cam_from_world, &image, &scene.truth, &images);
}

/// The weight file on a briefly trained field, quickly.
#[test]
fn weights_round_trip_bit_for_bit_and_damage_is_refused() {
    let (scene, ids, images) = ring_scene();
    let (scene_box, views) = views_from_reconstruction(&scene.truth, &images).unwrap();
    let options = TrainOptions {
        rays_per_batch: 64,
        occupancy: OccupancyOptions {
            resolution: 16,
            warmup_steps: 2,
            update_interval: 2,
            cells_per_update: 256,
            ..Default::default()
        },
        ..options()
    };
    let mut trainer = Trainer::new(&options, scene_box, views).unwrap();
    trainer.step_for(TRAIN_STEPS_QUICK);
    let held_out = &scene.truth.images[&ids[5]];
    let camera = &scene.truth.cameras[&held_out.camera_id];
    let image = trainer.render(camera, &held_out.cam_from_world, 24, 18).unwrap();
    round_trip(&trainer, camera, &held_out.cam_from_world, &image, &scene.truth, &images);
}

const TRAIN_STEPS_QUICK: usize = 6;

/// A field trained with scene contraction keeps it through the weight
/// file (version 2), and renders the same from the file.
#[test]
fn contracted_weights_round_trip_bit_for_bit() {
    let (scene, ids, images) = ring_scene();
    let (scene_box, views) = views_from_reconstruction(&scene.truth, &images).unwrap();
    let contracted = TrainOptions::contracted(4.0);
    let options = TrainOptions {
        rays_per_batch: 64,
        samples_per_batch: 0,
        march: contracted.march.clone(),
        occupancy: OccupancyOptions {
            resolution: 16,
            warmup_steps: 2,
            update_interval: 2,
            cells_per_update: 256,
            ..Default::default()
        },
        ..options()
    };
    assert_eq!(options.march.contraction, Some(instant3d::nerf::render::Contraction { inner_half: 0.125 }));
    let mut trainer = Trainer::new(&options, scene_box, views).unwrap();
    trainer.step_for(TRAIN_STEPS_QUICK);
    let bytes = trainer.save_weights();
    assert_eq!(bytes[8..12], weights::VERSION_CONTRACTED.to_le_bytes());
    assert_eq!(weights::decode(&bytes).unwrap().march, options.march);
    let held_out = &scene.truth.images[&ids[5]];
    let camera = &scene.truth.cameras[&held_out.camera_id];
    let image = trainer.render(camera, &held_out.cam_from_world, 24, 18).unwrap();
    round_trip(&trainer, camera, &held_out.cam_from_world, &image, &scene.truth, &images);
}

fn round_trip(
    trainer: &Trainer,
    camera: &instant3d::geometry::Camera,
    pose: &instant3d::geometry::Rigid3,
    image: &RgbImage,
    recon: &instant3d::geometry::Reconstruction,
    images: &BTreeMap<ImageId, DecodedImage>,
) {
    let (w, h) = (image.width, image.height);
    let steps = trainer.steps_done();

    // Weights: bit-exact round trip, into a model and into another trainer.
    let bytes = trainer.save_weights();
    let model = weights::decode(&bytes).unwrap();
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>();
    assert_eq!(bits(&model.field.grid.table), bits(&trainer.field.grid.table));
    assert_eq!(bits(&model.field.density.weights), bits(&trainer.field.density.weights));
    assert_eq!(bits(&model.field.colour.weights), bits(&trainer.field.colour.weights));
    assert_eq!(model.occupancy.bits(), trainer.occupancy.bits());
    assert_eq!((model.scene, model.steps), (trainer.scene, steps as u64));
    let from_model = model.render(camera, pose, w, h, [1.0; 3], 2).unwrap();
    assert_eq!(bits(&from_model.rgb), bits(&image.rgb), "the loaded model renders what the trainer rendered");
    // A fresh trainer with other (default-sized) options takes the file's.
    let (scene_box2, views2) = views_from_reconstruction(recon, images).unwrap();
    let mut other = Trainer::new(&TrainOptions { threads: 2, ..TrainOptions::browser() }, scene_box2, views2).unwrap();
    other.load_weights(&bytes).unwrap();
    assert_eq!(other.save_weights(), bytes);
    assert_eq!(other.steps_done(), steps);
    let again = other.step_for(1);
    assert!(again.loss.is_finite());
    // Damage anywhere and truncation are refused with a reason.
    let mut damaged = bytes.clone();
    damaged[bytes.len() / 2] ^= 0x10;
    assert!(weights::decode(&damaged).unwrap_err().to_string().contains("checksum"));
    assert!(weights::decode(&bytes[..bytes.len() - 9]).is_err());
    assert!(weights::decode(b"not a weight file").is_err());
}
