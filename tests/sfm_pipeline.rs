//! The page-facing entry point, `reconstruct_from_features`, on synthetic
//! features with known truth: two separate objects photographed on two
//! rings must come back as two models, each close to its true cameras, with
//! the observer hearing every stage and the model growing.

use std::collections::BTreeMap;

use instant3d::features::sift::DESCRIPTOR_LEN;
use instant3d::geometry::reconstruction::ImageId;
use instant3d::geometry::{Camera, Reconstruction};
use instant3d::sfm::alignment::pose_errors;
use instant3d::sfm::mapper::MapperImage;
use instant3d::sfm::matching::ImageFeatures;
use instant3d::sfm::pipeline::{reconstruct_from_features, Observer, PipelineOptions, Stage};
use instant3d::synthetic::rng::Rng;
use instant3d::synthetic::scene::{synthetic_scene, CameraLayout, SyntheticScene, SyntheticSceneOptions};

/// 0.5 px noise on a 2 m object seen from 6 m at f = 500: the mapper's own
/// synthetic test lands within ~0.05 degrees; 0.3 leaves room for the
/// incremental build-up without letting a wrong pose (degrees off) through.
const MAX_ROTATION_ERROR_DEG: f64 = 0.3;
const IMAGES_PER_OBJECT: usize = 8;
/// Per-byte descriptor noise between two views of one point: far below the
/// distance between two random descriptors, so the ratio test keeps true matches.
const DESCRIPTOR_NOISE: u32 = 6;

fn object(seed: u64) -> SyntheticScene {
    synthetic_scene(&SyntheticSceneOptions {
        seed,
        num_points: 400,
        num_images: IMAGES_PER_OBJECT,
        layout: CameraLayout::Ring { radius: 6.0, height: 2.0 },
        point_half_extent: 2.0,
        pixel_noise_sigma: 0.5,
        outlier_fraction: 0.1,
        ..Default::default()
    })
    .unwrap()
}

/// Each 3D point gets a random descriptor; each view of it a noisy copy.
/// Outlier observations keep their descriptor (a wrong position, as a
/// repeated texture would give), so verification must reject them.
fn features_of(
    scene: &SyntheticScene,
    id_offset: ImageId,
    seed: u64,
    features: &mut BTreeMap<ImageId, ImageFeatures>,
    images: &mut BTreeMap<ImageId, MapperImage>,
) {
    let mut rng = Rng::new(seed);
    let base: BTreeMap<u64, Vec<u8>> = scene
        .observed
        .points3d
        .keys()
        .map(|id| (*id, (0..DESCRIPTOR_LEN).map(|_| rng.below(120) as u8).collect()))
        .collect();
    for (id, image) in &scene.observed.images {
        let mut descriptors = Vec::with_capacity(image.keypoints.len() * DESCRIPTOR_LEN);
        for kp in &image.keypoints {
            let d = &base[&kp.point3d_id.expect("synthetic keypoints have points")];
            descriptors.extend(d.iter().map(|&v| (v as u32 + rng.below(DESCRIPTOR_NOISE as u64) as u32) as u8));
        }
        let keypoints: Vec<_> = image.keypoints.iter().map(|k| k.xy).collect();
        features.insert(id + id_offset, ImageFeatures { camera_id: 1, keypoints: keypoints.clone(), descriptors });
        images.insert(
            id + id_offset,
            MapperImage { name: format!("{}-{}", id_offset, image.name), camera_id: 1, keypoints, colors: Vec::new() },
        );
    }
}

#[derive(Default)]
struct Recorder {
    stages: Vec<Stage>,
    registered_counts: Vec<usize>,
    new_models: Vec<usize>,
    last_done: BTreeMap<Stage, (usize, usize)>,
}

impl Observer for Recorder {
    fn stage(&mut self, stage: Stage, done: usize, total: usize) {
        if self.stages.last() != Some(&stage) {
            self.stages.push(stage);
        }
        self.last_done.insert(stage, (done, total));
    }
    fn model(&mut self, model: &Reconstruction) {
        self.registered_counts.push(model.images.len());
    }
    fn new_model(&mut self, index: usize) {
        self.new_models.push(index);
    }
}

fn truth_with_offset(scene: &SyntheticScene, offset: ImageId) -> Reconstruction {
    let mut truth = scene.truth.clone();
    truth.images = scene.truth.images.iter().map(|(id, image)| (id + offset, image.clone())).collect();
    truth
}

#[test]
fn two_separate_objects_give_two_models_close_to_the_truth() {
    let (a, b) = (object(11), object(12));
    let offset = IMAGES_PER_OBJECT as ImageId;
    let mut features = BTreeMap::new();
    let mut images = BTreeMap::new();
    features_of(&a, 0, 101, &mut features, &mut images);
    features_of(&b, offset, 102, &mut features, &mut images);
    let cameras: BTreeMap<u32, Camera> = a.observed.cameras.clone();
    let options = PipelineOptions { num_threads: 2, ..Default::default() };
    let mut recorder = Recorder::default();
    let result =
        reconstruct_from_features(&cameras, &features, &images, &options, &mut recorder).expect("pipeline runs");

    assert_eq!(result.models.len(), 2, "report: {:?}", result.report.unregistered);
    assert!(result.report.unregistered.is_empty(), "{:?}", result.report.unregistered);
    assert_eq!(result.report.models.len(), 2);
    let n_pairs = 2 * IMAGES_PER_OBJECT * (2 * IMAGES_PER_OBJECT - 1) / 2;
    assert_eq!(result.report.num_pairs, n_pairs, "16 images: exhaustive pairs");
    for model in &result.models {
        assert_eq!(model.images.len(), IMAGES_PER_OBJECT);
        // One model per object: all its image ids on one side of the offset.
        let from_a = model.images.keys().filter(|id| **id <= offset).count();
        assert!(from_a == 0 || from_a == IMAGES_PER_OBJECT, "a model mixes the objects: {:?}", model.images.keys());
        let truth = if from_a > 0 { truth_with_offset(&a, 0) } else { truth_with_offset(&b, offset) };
        let errors = pose_errors(model, &truth).expect("aligned");
        let rot = errors.max_rotation_error_deg();
        eprintln!(
            "model of {} images: max rotation error {rot:.4} deg, {} points",
            model.images.len(),
            model.points3d.len()
        );
        assert!(rot < MAX_ROTATION_ERROR_DEG, "max rotation error {rot} deg");
    }
    // The observer heard the stages in order, with full counts, and the model growing.
    assert_eq!(&recorder.stages[..3], &[Stage::Matching, Stage::Verification, Stage::Registration]);
    assert!(recorder.stages.contains(&Stage::BundleAdjustment));
    assert_eq!(recorder.last_done[&Stage::Matching], (n_pairs, n_pairs));
    assert_eq!(recorder.last_done[&Stage::Verification], (n_pairs, n_pairs));
    assert_eq!(recorder.new_models, vec![0, 1]);
    assert_eq!(recorder.registered_counts.first(), Some(&2), "the first model seen is the initial pair");
    assert!(recorder.registered_counts.contains(&IMAGES_PER_OBJECT));

    // Same seed, same models, whatever the thread count.
    let single = PipelineOptions { num_threads: 1, ..Default::default() };
    let again = reconstruct_from_features(&cameras, &features, &images, &single, &mut ()).unwrap();
    assert_eq!(again.models, result.models);
}

#[test]
fn inconsistent_inputs_are_errors_that_say_what_to_give() {
    let a = object(13);
    let mut features = BTreeMap::new();
    let mut images = BTreeMap::new();
    features_of(&a, 0, 103, &mut features, &mut images);
    let cameras = a.observed.cameras.clone();
    images.remove(&3);
    let err =
        reconstruct_from_features(&cameras, &features, &images, &PipelineOptions::default(), &mut ()).unwrap_err();
    assert!(err.to_string().contains("mapper image"), "{err}");
    let one: BTreeMap<_, _> = features.iter().take(1).map(|(k, v)| (*k, v.clone())).collect();
    let err = reconstruct_from_features(&cameras, &one, &images, &PipelineOptions::default(), &mut ()).unwrap_err();
    assert!(err.to_string().contains("at least two"), "{err}");
}
