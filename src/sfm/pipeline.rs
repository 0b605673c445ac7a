//! The whole sparse pipeline over decoded images: SIFT per image, matching
//! and verification of the listed pairs, then the incremental mapper. The
//! stages are separate functions so a front end can time them, show
//! progress, or run the per-image and per-pair stages elsewhere (workers);
//! nothing here touches files or clocks, so it runs in the page as it does natively.

use std::collections::BTreeMap;

use nalgebra::Vector2;

use super::mapper::{reconstruct, MapperImage, MapperOptions, MapperReport};
use super::matching::{exhaustive_pairs, match_and_verify, ImageFeatures, PairMatchingOptions, VerifiedPair};
use crate::error::{Error, Result};
use crate::features::sift::{detect_and_describe, SiftOptions};
use crate::geometry::reconstruction::{CameraId, ImageId};
use crate::geometry::{Camera, Reconstruction};
use crate::io::image::{DecodedImage, GreyImage};

/// One input photo at working size.
#[derive(Debug, Clone, PartialEq)]
pub struct PipelineImage {
    pub name: String,
    pub camera_id: CameraId,
    pub grey: GreyImage,
    pub rgba: DecodedImage,
}

#[derive(Debug, Clone, PartialEq, Default)]
pub struct PipelineOptions {
    pub sift: SiftOptions,
    pub matching: PairMatchingOptions,
    pub mapper: MapperOptions,
}

#[derive(Debug, Clone, PartialEq, Default)]
pub struct PipelineReport {
    pub num_features: BTreeMap<ImageId, usize>,
    pub num_pairs: usize,
    /// Pairs with at least the two-view minimum of inliers.
    pub num_verified_pairs: usize,
    pub mapper: MapperReport,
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

/// SIFT on every image; image ids are the input order plus one.
pub fn extract_features(images: &[PipelineImage], options: &SiftOptions) -> Result<(BTreeMap<ImageId, ImageFeatures>, BTreeMap<ImageId, MapperImage>)> {
    let mut features = BTreeMap::new();
    let mut mapper_images = BTreeMap::new();
    for (i, image) in images.iter().enumerate() {
        let image_id = i as ImageId + 1;
        let sift = detect_and_describe(image.grey.width as usize, image.grey.height as usize, &image.grey.pixels, options)?;
        let keypoints: Vec<Vector2<f64>> = sift.keypoints.iter().map(|k| Vector2::new(k.x as f64, k.y as f64)).collect();
        let colors = keypoints.iter().map(|xy| color_at(&image.rgba, xy)).collect();
        mapper_images.insert(image_id, MapperImage { name: image.name.clone(), camera_id: image.camera_id, keypoints: keypoints.clone(), colors });
        features.insert(image_id, ImageFeatures { camera_id: image.camera_id, keypoints, descriptors: sift.descriptors });
    }
    Ok((features, mapper_images))
}

/// Features, exhaustive matching and verification, mapping. `progress`
/// hears one line per stage.
pub fn reconstruct_images(
    cameras: &BTreeMap<CameraId, Camera>,
    images: &[PipelineImage],
    options: &PipelineOptions,
    progress: &mut dyn FnMut(&str),
) -> Result<(Reconstruction, PipelineReport, Vec<VerifiedPair>)> {
    if images.len() < 2 {
        return Err(Error::InvalidInput { detail: format!("{} image(s) given; a reconstruction needs at least two overlapping photos", images.len()) });
    }
    progress("features");
    let (features, mapper_images) = extract_features(images, &options.sift)?;
    let ids: Vec<ImageId> = features.keys().copied().collect();
    let pairs = exhaustive_pairs(&ids);
    progress("matching and verification");
    let verified = match_and_verify(cameras, &features, &pairs, &options.matching)?;
    progress("mapping");
    let (recon, mapper_report) = reconstruct(cameras, &mapper_images, &verified, &options.mapper)?;
    let report = PipelineReport {
        num_features: features.iter().map(|(id, f)| (*id, f.keypoints.len())).collect(),
        num_pairs: pairs.len(),
        num_verified_pairs: verified.iter().filter(|p| p.inlier_matches.len() >= options.matching.two_view.min_num_inliers).count(),
        mapper: mapper_report,
    };
    Ok((recon, report, verified))
}
