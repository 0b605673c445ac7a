//! The whole sparse pipeline: SIFT per image, pair selection, matching and
//! verification of the selected pairs, then the incremental mapper, run
//! again on the images left over while they still form a model (photos of
//! two separate objects give two models). [`reconstruct_from_features`] is
//! the entry point a front end drives: the page extracts features per image
//! as files arrive and hands them in; progress and the growing model come
//! back through an [`Observer`]. Nothing here touches files or clocks, so it
//! runs in the page as it does natively; natively the per-image and per-pair
//! stages spread over the thread pool ([`crate::parallel`]; `num_threads`
//! picks its size), with SIFT's own rows sharing it (on wasm32 they run on
//! the calling thread; the page spreads them over workers itself).

use std::collections::{BTreeMap, BTreeSet};

use nalgebra::Vector2;

use super::mapper::{reconstruct_observed, MapperImage, MapperOptions, MapperReport};
use super::matching::{verify_matches, ImageFeatures, PairMatchingOptions, VerifiedPair};
use super::self_calibration::{self_calibrate, FocalEstimate, SelfCalibrationOptions};
use crate::error::{Error, Result};
use crate::features::matching::match_descriptors;
use crate::features::pairs::{select_pairs, PairStrategy, RetrievalOptions};
use crate::features::sift::{detect_and_describe, SiftOptions};
use crate::geometry::reconstruction::{CameraId, ImageId};
use crate::geometry::{Camera, Reconstruction};
use crate::io::image::{DecodedImage, GreyImage};

pub use super::observer::{Observer, Stage};

/// One input photo at working size.
#[derive(Debug, Clone, PartialEq)]
pub struct PipelineImage {
    pub name: String,
    pub camera_id: CameraId,
    pub grey: GreyImage,
    pub rgba: DecodedImage,
}

#[derive(Debug, Clone, PartialEq)]
pub struct PipelineOptions {
    pub sift: SiftOptions,
    /// Which image pairs to match (exhaustive up to 150 images, VLAD retrieval above).
    pub pairs: PairStrategy,
    pub retrieval: RetrievalOptions,
    pub matching: PairMatchingOptions,
    pub mapper: MapperOptions,
    /// Focal lengths from the verified pairs for cameras whose focal is a guess.
    pub self_calibration: SelfCalibrationOptions,
    /// Threads for the per-image and per-pair stages natively (a pool of
    /// this size; 0 = the pool the caller runs in, all cores unless it chose
    /// fewer). The model does not depend on it. Ignored on wasm32 (one thread).
    pub num_threads: usize,
    /// A model needs this many registered images to be kept (COLMAP `min_model_size` = 10;
    /// smaller here, as a phone capture of a small object may have a dozen photos).
    pub min_model_images: usize,
    /// At most this many models are built.
    pub max_models: usize,
}

impl Default for PipelineOptions {
    fn default() -> Self {
        Self {
            sift: SiftOptions::default(),
            pairs: PairStrategy::Auto,
            retrieval: RetrievalOptions::default(),
            matching: PairMatchingOptions::default(),
            mapper: MapperOptions::default(),
            self_calibration: SelfCalibrationOptions::default(),
            num_threads: 0,
            min_model_images: 3,
            max_models: 8,
        }
    }
}

impl PipelineOptions {
    pub fn check(&self) -> Result<()> {
        if self.min_model_images < 2 || self.max_models == 0 {
            return Err(Error::InvalidInput {
                detail: "pipeline options: min_model_images must be at least 2 and max_models at least 1".into(),
            });
        }
        if let PairStrategy::Sequential { window: 0 } | PairStrategy::Retrieval { neighbours: 0 } = self.pairs {
            return Err(Error::InvalidInput {
                detail: "pipeline options: a sequential window or a retrieval shortlist needs at least 1 image".into(),
            });
        }
        self.mapper.check()
    }
}

#[derive(Debug, Clone, PartialEq, Default)]
pub struct PipelineReport {
    pub num_features: BTreeMap<ImageId, usize>,
    pub num_pairs: usize,
    /// Pairs with at least the two-view minimum of inliers.
    pub num_verified_pairs: usize,
    /// The mapper's report of the largest model (what `models[0]` came from).
    pub mapper: MapperReport,
    /// One report per kept model, largest first (as [`PipelineResult::models`]).
    pub models: Vec<MapperReport>,
    /// Every image in no kept model, with why (the last reason it was given).
    pub unregistered: BTreeMap<ImageId, String>,
    /// Per camera whose focal was a guess: what self-calibration made of it.
    pub focal_estimates: BTreeMap<CameraId, FocalEstimate>,
}

/// What [`reconstruct_from_features`] returns.
#[derive(Debug, Clone, PartialEq)]
pub struct PipelineResult {
    /// The models, largest first; empty when nothing could start a model.
    pub models: Vec<Reconstruction>,
    pub report: PipelineReport,
}

fn color_at(rgba: &DecodedImage, xy: &Vector2<f64>) -> [u8; 3] {
    // Keypoints use the pixel-centre convention: pixel (i, j) covers [i, i+1).
    let x = (xy.x.floor().max(0.0) as u32).min(rgba.width.saturating_sub(1));
    let y = (xy.y.floor().max(0.0) as u32).min(rgba.height.saturating_sub(1));
    let i = ((y * rgba.width + x) * 4) as usize;
    match rgba.rgba.get(i..i + 3) {
        Some(c) => [c[0], c[1], c[2]],
        None => [128, 128, 128],
    }
}

/// SIFT on one image, as the pipeline takes it: features for matching and
/// the mapper's view (keypoints with colours).
pub fn image_features(image: &PipelineImage, options: &SiftOptions) -> Result<(ImageFeatures, MapperImage)> {
    let sift = detect_and_describe(image.grey.width as usize, image.grey.height as usize, &image.grey.pixels, options)?;
    let keypoints: Vec<Vector2<f64>> = sift.keypoints.iter().map(|k| Vector2::new(k.x as f64, k.y as f64)).collect();
    let colors = keypoints.iter().map(|xy| color_at(&image.rgba, xy)).collect();
    let mapper_image =
        MapperImage { name: image.name.clone(), camera_id: image.camera_id, keypoints: keypoints.clone(), colors };
    Ok((ImageFeatures { camera_id: image.camera_id, keypoints, descriptors: sift.descriptors }, mapper_image))
}

/// SIFT on every image; image ids are the input order plus one.
pub fn extract_features(
    images: &[PipelineImage],
    options: &SiftOptions,
) -> Result<(BTreeMap<ImageId, ImageFeatures>, BTreeMap<ImageId, MapperImage>)> {
    extract_features_observed(images, options, 1, &mut ())
}

/// [`extract_features`] on `threads` threads, reporting stage `Features`.
pub fn extract_features_observed(
    images: &[PipelineImage],
    options: &SiftOptions,
    threads: usize,
    observer: &mut dyn Observer,
) -> Result<(BTreeMap<ImageId, ImageFeatures>, BTreeMap<ImageId, MapperImage>)> {
    observer.stage(Stage::Features, 0, images.len());
    let results = crate::parallel::map_index_observed(
        threads,
        images.len(),
        |i| image_features(&images[i], options),
        &mut |done| observer.stage(Stage::Features, done, images.len()),
    );
    let mut features = BTreeMap::new();
    let mut mapper_images = BTreeMap::new();
    for (i, result) in results.into_iter().enumerate() {
        let (f, m) =
            result.map_err(|e| Error::InvalidInput { detail: format!("features of {}: {e}", images[i].name) })?;
        features.insert(i as ImageId + 1, f);
        mapper_images.insert(i as ImageId + 1, m);
    }
    Ok((features, mapper_images))
}

/// The image pairs to match under `strategy` (ids in ascending order, each pair (lower, higher)).
pub fn select_image_pairs(
    features: &BTreeMap<ImageId, ImageFeatures>,
    strategy: &PairStrategy,
    retrieval: &RetrievalOptions,
) -> Vec<(ImageId, ImageId)> {
    let ids: Vec<ImageId> = features.keys().copied().collect();
    let descriptors: Vec<&[u8]> = features.values().map(|f| f.descriptors.as_slice()).collect();
    select_pairs(strategy, &descriptors, retrieval)
        .into_iter()
        .map(|(a, b)| (ids[a as usize], ids[b as usize]))
        .collect()
}

fn camera_for<'a>(
    cameras: &'a BTreeMap<CameraId, Camera>,
    image_id: ImageId,
    features: &ImageFeatures,
) -> Result<&'a Camera> {
    cameras.get(&features.camera_id).ok_or_else(|| Error::InvalidInput {
        detail: format!("image {image_id} names camera {}, which is not given", features.camera_id),
    })
}

/// Matches the descriptors of every listed pair (stage `Matching`), then
/// verifies each pair's matches with two-view geometry (stage `Verification`).
pub fn match_and_verify_observed(
    cameras: &BTreeMap<CameraId, Camera>,
    features: &BTreeMap<ImageId, ImageFeatures>,
    pairs: &[(ImageId, ImageId)],
    options: &PairMatchingOptions,
    threads: usize,
    observer: &mut dyn Observer,
) -> Result<Vec<VerifiedPair>> {
    let mut inputs = Vec::with_capacity(pairs.len());
    for &(id1, id2) in pairs {
        let missing = |id: ImageId| Error::InvalidInput {
            detail: format!("pair ({id1}, {id2}) names image {id}, which has no features"),
        };
        let f1 = features.get(&id1).ok_or_else(|| missing(id1))?;
        let f2 = features.get(&id2).ok_or_else(|| missing(id2))?;
        inputs.push((id1, f1, camera_for(cameras, id1, f1)?, id2, f2, camera_for(cameras, id2, f2)?));
    }
    let total = inputs.len();
    observer.stage(Stage::Matching, 0, total);
    let raw: Vec<Vec<(u32, u32)>> = crate::parallel::map_index_observed(
        threads,
        total,
        |i| match_descriptors(&inputs[i].1.descriptors, &inputs[i].4.descriptors, &options.matching),
        &mut |done| observer.stage(Stage::Matching, done, total),
    );
    observer.stage(Stage::Verification, 0, total);
    let verified = crate::parallel::map_index_observed(
        threads,
        total,
        |i| {
            let (id1, f1, c1, id2, f2, c2) = inputs[i];
            let (inlier_matches, geometry) =
                verify_matches(c1, &f1.keypoints, c2, &f2.keypoints, &raw[i], &options.two_view)?;
            Ok(VerifiedPair { image_id1: id1, image_id2: id2, num_raw_matches: raw[i].len(), inlier_matches, geometry })
        },
        &mut |done| observer.stage(Stage::Verification, done, total),
    );
    verified.into_iter().collect()
}

/// Pair selection, matching, verification and mapping from features already
/// extracted. `images` are the mapper's view of the same images (same ids).
pub fn reconstruct_from_features(
    cameras: &BTreeMap<CameraId, Camera>,
    features: &BTreeMap<ImageId, ImageFeatures>,
    images: &BTreeMap<ImageId, MapperImage>,
    options: &PipelineOptions,
    observer: &mut dyn Observer,
) -> Result<PipelineResult> {
    Ok(run_from_features(cameras, features, images, options, observer)?.0)
}

fn run_from_features(
    cameras: &BTreeMap<CameraId, Camera>,
    features: &BTreeMap<ImageId, ImageFeatures>,
    images: &BTreeMap<ImageId, MapperImage>,
    options: &PipelineOptions,
    observer: &mut dyn Observer,
) -> Result<(PipelineResult, Vec<VerifiedPair>)> {
    options.check()?;
    if features.len() < 2 {
        return Err(Error::InvalidInput {
            detail: format!(
                "{} image(s) given; a reconstruction needs at least two overlapping photos",
                features.len()
            ),
        });
    }
    if let Some(id) = features.keys().find(|id| !images.contains_key(id)) {
        return Err(Error::InvalidInput {
            detail: format!(
                "image {id} has features but no mapper image (keypoints and colours); give both for every image"
            ),
        });
    }
    let threads = options.num_threads;
    let pairs = select_image_pairs(features, &options.pairs, &options.retrieval);
    let verified = match_and_verify_observed(cameras, features, &pairs, &options.matching, threads, observer)?;
    let (models, reports, unregistered, focal_estimates) = map_models(cameras, images, &verified, options, observer)?;
    let report = PipelineReport {
        num_features: features.iter().map(|(id, f)| (*id, f.keypoints.len())).collect(),
        num_pairs: pairs.len(),
        num_verified_pairs: verified
            .iter()
            .filter(|p| p.inlier_matches.len() >= options.matching.two_view.min_num_inliers)
            .count(),
        mapper: reports
            .first()
            .cloned()
            .unwrap_or_else(|| MapperReport { unregistered: unregistered.clone(), ..Default::default() }),
        models: reports,
        unregistered,
        focal_estimates,
    };
    Ok((PipelineResult { models, report }, verified))
}

type Models = (Vec<Reconstruction>, Vec<MapperReport>, BTreeMap<ImageId, String>, BTreeMap<CameraId, FocalEstimate>);

/// Self-calibration of guessed focal lengths ([`self_calibrate`]), then the
/// mapper over all images, then again over those left out while a new model
/// of at least `min_model_images` forms; largest model first.
pub fn map_models(
    cameras: &BTreeMap<CameraId, Camera>,
    images: &BTreeMap<ImageId, MapperImage>,
    verified: &[VerifiedPair],
    options: &PipelineOptions,
    observer: &mut dyn Observer,
) -> Result<Models> {
    let (cameras, verified, focal_estimates) =
        self_calibrate(cameras, images, verified, &options.self_calibration, &options.matching.two_view)?;
    let (cameras, verified) = (&cameras, verified.as_slice());
    let mut remaining: BTreeMap<ImageId, MapperImage> = images.clone();
    let mut models: Vec<(Reconstruction, MapperReport)> = Vec::new();
    let mut unregistered: BTreeMap<ImageId, String> = BTreeMap::new();
    while models.len() < options.max_models && remaining.len() >= options.min_model_images {
        let pairs: Vec<VerifiedPair> = verified
            .iter()
            .filter(|p| remaining.contains_key(&p.image_id1) && remaining.contains_key(&p.image_id2))
            .cloned()
            .collect();
        observer.new_model(models.len());
        let (recon, report) = reconstruct_observed(cameras, &remaining, &pairs, &options.mapper, observer)?;
        unregistered.extend(report.unregistered.iter().map(|(id, why)| (*id, why.clone())));
        if recon.images.len() < options.min_model_images {
            for id in recon.images.keys() {
                unregistered.insert(
                    *id,
                    format!(
                        "in a model of only {} images (a model needs {})",
                        recon.images.len(),
                        options.min_model_images
                    ),
                );
            }
            break;
        }
        let registered: BTreeSet<ImageId> = recon.images.keys().copied().collect();
        for id in &registered {
            remaining.remove(id);
            unregistered.remove(id);
        }
        models.push((recon, report));
    }
    models.sort_by_key(|(recon, _)| std::cmp::Reverse(recon.images.len()));
    let (recons, reports) = models.into_iter().unzip();
    Ok((recons, reports, unregistered, focal_estimates))
}

/// Features, pair selection, matching and verification, mapping; the
/// largest model. `progress` hears one line per stage.
pub fn reconstruct_images(
    cameras: &BTreeMap<CameraId, Camera>,
    images: &[PipelineImage],
    options: &PipelineOptions,
    progress: &mut dyn FnMut(&str),
) -> Result<(Reconstruction, PipelineReport, Vec<VerifiedPair>)> {
    if images.len() < 2 {
        return Err(Error::InvalidInput {
            detail: format!("{} image(s) given; a reconstruction needs at least two overlapping photos", images.len()),
        });
    }
    /// Forwards the first report of each stage as one line.
    struct Lines<'a> {
        progress: &'a mut dyn FnMut(&str),
        seen: BTreeSet<Stage>,
    }
    impl Observer for Lines<'_> {
        fn stage(&mut self, stage: Stage, _done: usize, _total: usize) {
            if self.seen.insert(stage) {
                (self.progress)(stage.name());
            }
        }
    }
    let mut lines = Lines { progress, seen: BTreeSet::new() };
    let threads = options.num_threads;
    let (features, mapper_images) = extract_features_observed(images, &options.sift, threads, &mut lines)?;
    let (result, verified) = run_from_features(cameras, &features, &mapper_images, options, &mut lines)?;
    let recon = result.models.into_iter().next().unwrap_or_else(|| {
        let mut empty = Reconstruction::new();
        empty.cameras = cameras.clone();
        empty
    });
    Ok((recon, result.report, verified))
}
