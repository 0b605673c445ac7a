//! The incremental mapper, in COLMAP's order of calls:
//!
//! 1. build tracks over the verified matches;
//! 2. pick an initial pair (many verified inliers, an essential-matrix
//!    model, a good median triangulation angle, not planar), set its
//!    relative pose, triangulate, global BA; when it yields too few points
//!    try the next pair (and, when every pair fails, relax the angle and
//!    inlier thresholds once, as COLMAP does);
//! 3. register the next best view (the unregistered image that sees most
//!    triangulated tracks) by robust PnP and pose refinement;
//! 4. triangulate the tracks it opens, local BA over it and its strongest
//!    neighbours, filter by reprojection error and triangulation angle;
//! 5. global BA (with shared intrinsics refined) whenever the model has
//!    grown by `global_ba_images_ratio`, then filter and retriangulate;
//! 6. repeat 3-5 until no image registers; then global BA, filter and
//!    retriangulation, and (where that pass registered anything) try the
//!    images left over once more, as COLMAP does;
//! 7. where none registers, the images left over may still join as a whole:
//!    map them on their own and move that model onto this one by the
//!    similarity their shared points agree on (a wide gap between photos
//!    leaves each photo beyond it too few points for PnP, but all of them
//!    together enough), then go on with 3.
//!
//! One 3D point per track. Everything iterates over ordered maps and the
//! RANSACs are seeded, so a seed gives the same model every run.

use std::collections::{BTreeMap, BTreeSet};

use nalgebra::{Isometry3, Matrix3x4, Vector2, Vector3};

use super::alignment::{umeyama, Sim3};
use super::bundle_adjustment::{bundle_adjust, BundleAdjustmentConfig, BundleAdjustmentOptions};
use super::matching::VerifiedPair;
use super::observer::{Observer, Stage};
use super::sanity::{check_model, Reliability, SanityOptions};
use super::tracks::{build_tracks, TrackReport, Tracks};
use crate::error::{Error, Result};
use crate::estimators::pnp::{
    estimate_absolute_pose, refine_pnp, reprojection_residual, AbsolutePoseOptions, PointObservation,
};
use crate::estimators::two_view::TwoViewConfiguration;
use crate::estimators::{RansacOptions, SplitMix64};
use crate::geometry::reconstruction::{CameraId, ImageId, Point3DId};
use crate::geometry::triangulation::{triangulate_checked, triangulation_angle, TriangulationOptions};
use crate::geometry::{Camera, Image, Keypoint, Point3D, Reconstruction, Rigid3, TrackElement};

/// Options; defaults follow COLMAP's IncrementalMapper / IncrementalTriangulator where they exist.
#[derive(Debug, Clone, PartialEq)]
pub struct MapperOptions {
    /// Verified inliers an initial pair needs (COLMAP `init_min_num_inliers` = 100).
    pub init_min_num_inliers: usize,
    /// Median triangulation angle an initial pair needs, degrees (COLMAP 16).
    pub init_min_tri_angle_deg: f64,
    /// Points the initial pair must triangulate to be kept.
    pub init_min_num_points: usize,
    /// Initial pairs tried before relaxing the thresholds.
    pub init_max_tries: usize,
    /// PnP inlier threshold, pixels (COLMAP `abs_pose_max_error` = 12).
    pub abs_pose_max_error_px: f64,
    /// PnP inliers needed to register (COLMAP `abs_pose_min_num_inliers` = 30).
    pub abs_pose_min_num_inliers: usize,
    /// Inliers over 2D-3D correspondences needed (COLMAP 0.25).
    pub abs_pose_min_inlier_ratio: f64,
    /// Angle and reprojection checks for new points; the error is in pixels here.
    pub triangulation: TriangulationOptions,
    /// Observations above this reprojection error are dropped after BA (COLMAP `filter_max_reproj_error` = 4 px).
    pub filter_max_reproj_error_px: f64,
    /// Points whose largest triangulation angle is below this are dropped (COLMAP `filter_min_tri_angle` = 1.5).
    pub filter_min_tri_angle_deg: f64,
    /// Images in a local BA besides the new one (COLMAP `local_ba_num_images` = 6).
    pub local_ba_num_images: usize,
    /// Global BA when the registered count grows by this factor (COLMAP 1.1).
    pub global_ba_images_ratio: f64,
    /// Refine focal length (where it is a guess) and k1 in global BA once this many images are registered.
    pub refine_intrinsics_min_images: usize,
    /// Whether global BA refines each camera's principal point.
    pub principal_point: PrincipalPointMode,
    /// [`PrincipalPointMode::Auto`] refines a camera's principal point once
    /// this many registered images use it (COLMAP leaves it to the user;
    /// with fewer, it trades off against the poses' rotations).
    pub principal_point_min_images: usize,
    /// ... and once their observations span at least this fraction of the
    /// image's width and of its height (5th to 95th percentile), ...
    pub principal_point_min_image_span: f64,
    /// ... and the images' optical axes span at least this angle (degrees):
    /// from one viewing direction a shift of the principal point is a rotation.
    pub principal_point_min_view_spread_deg: f64,
    pub local_ba: BundleAdjustmentOptions,
    pub global_ba: BundleAdjustmentOptions,
    pub random_seed: u64,
    /// Checks the finished model must pass to be called reliable.
    pub sanity: SanityOptions,
}

impl Default for MapperOptions {
    fn default() -> Self {
        Self {
            init_min_num_inliers: 100,
            init_min_tri_angle_deg: 16.0,
            init_min_num_points: 50,
            init_max_tries: 20,
            abs_pose_max_error_px: 12.0,
            abs_pose_min_num_inliers: 30,
            abs_pose_min_inlier_ratio: 0.25,
            triangulation: TriangulationOptions::default(),
            filter_max_reproj_error_px: 4.0,
            filter_min_tri_angle_deg: 1.5,
            local_ba_num_images: 6,
            global_ba_images_ratio: 1.1,
            refine_intrinsics_min_images: 6,
            principal_point: PrincipalPointMode::Auto,
            principal_point_min_images: 10,
            principal_point_min_image_span: 0.3,
            principal_point_min_view_spread_deg: 30.0,
            // A local BA stops once a step lowers the cost by under 1e-5 of
            // it, a global one under 1e-6 (Ceres' default): the global BAs
            // that follow settle what a local one leaves, and on temple-ring,
            // fox and a 24-view ring the tighter 1e-7 only ran 15-26 % more
            // iterations to the same rotation errors and AUC.
            local_ba: BundleAdjustmentOptions { max_iterations: 25, function_tolerance: 1e-5, ..Default::default() },
            global_ba: BundleAdjustmentOptions {
                function_tolerance: 1e-6,
                max_iterations: 50,
                refine_focal_length: true,
                refine_extra_params: true,
                ..Default::default()
            },
            random_seed: 0x5EED,
            sanity: SanityOptions::default(),
        }
    }
}

impl MapperOptions {
    pub fn check(&self) -> Result<()> {
        let ok = self.init_min_tri_angle_deg >= 0.0
            && self.abs_pose_max_error_px > 0.0
            && (0.0..=1.0).contains(&self.abs_pose_min_inlier_ratio)
            && self.filter_max_reproj_error_px > 0.0
            && self.filter_min_tri_angle_deg >= 0.0
            && self.global_ba_images_ratio >= 1.0
            && self.init_max_tries > 0;
        if !ok {
            return Err(Error::InvalidInput {
                detail: "mapper options: thresholds must be positive, ratios in [0, 1], global_ba_images_ratio >= 1"
                    .into(),
            });
        }
        self.triangulation.check()?;
        self.local_ba.check()?;
        self.global_ba.check()
    }
}

/// Whether bundle adjustment refines the principal point.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PrincipalPointMode {
    /// Refine it where the data constrain it (see the `principal_point_*` options), keep it fixed elsewhere.
    Auto,
    /// Keep it where the camera says (the image centre for a guessed camera).
    Fixed,
    /// Refine it in every global BA once intrinsics are refined.
    Refined,
}

/// A refined principal point further than this fraction of the image's
/// width (height) from the centre is not believed: lenses put it within a
/// few percent, so the data did not constrain it after all and it goes back.
const MAX_PRINCIPAL_POINT_OFFSET: f64 = 0.15;
/// A principal point put back is refined again once the model has grown by
/// this factor: on temple-ring it strays (past 15 %) at 10-13 photos, where
/// it trades against a common tilt, and settles 18 px from the centre by 15.
const PRINCIPAL_POINT_RETRY_GROWTH: f64 = 2.0;

/// A refined principal point is kept only where it lowers the finished
/// model's bundle-adjustment cost by this fraction ...
const PRINCIPAL_POINT_MIN_GAIN: f64 = 0.0025;
/// ... and by this many times the noise's variance: twice the cost drop
/// over sigma^2 is chi-square with 2 degrees of freedom when the point was
/// right where it was held (25: p < 4e-6).
const PRINCIPAL_POINT_MIN_CHI2: f64 = 25.0;

/// What the mapper chose for one camera's principal point, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct PrincipalPointChoice {
    pub refined: bool,
    pub reason: String,
}

/// Samples drawn when fitting a leftover model to this one: with a third of
/// the shared points right, 1,000 three-point samples miss an all-inlier
/// one with probability (1 - 1/27)^1000 < 1e-16.
const MERGE_RANSAC_ITERATIONS: usize = 1000;

/// One image as the mapper takes it.
#[derive(Debug, Clone, PartialEq)]
pub struct MapperImage {
    pub name: String,
    pub camera_id: CameraId,
    pub keypoints: Vec<Vector2<f64>>,
    /// Colour at each keypoint; empty for grey points.
    pub colors: Vec<[u8; 3]>,
}

#[derive(Debug, Clone, PartialEq, Default)]
pub struct MapperReport {
    pub initial_pair: Option<(ImageId, ImageId)>,
    pub init_pairs_tried: usize,
    pub tracks: TrackReport,
    pub num_registered: usize,
    /// Every image that did not register, with why.
    pub unregistered: BTreeMap<ImageId, String>,
    pub num_points: usize,
    pub mean_reprojection_error_px: f64,
    pub num_local_ba: usize,
    pub num_global_ba: usize,
    /// Models of leftover images joined to this one (`Mapper::merge_leftovers`).
    pub num_merged_models: usize,
    /// Per camera of the model: whether its principal point was refined, and why.
    pub principal_points: BTreeMap<CameraId, PrincipalPointChoice>,
    /// The sanity checks on the finished model ([`super::sanity::check_model`]).
    pub reliability: Reliability,
}

struct Mapper<'a> {
    options: &'a MapperOptions,
    images: &'a BTreeMap<ImageId, MapperImage>,
    tracks: Tracks,
    /// Only registered images live in `recon.images` (so an observer can
    /// borrow it as the current model); the others wait here.
    recon: Reconstruction,
    pending: BTreeMap<ImageId, Image>,
    registered: BTreeSet<ImageId>,
    point_of_track: Vec<Option<Point3DId>>,
    track_of_point: BTreeMap<Point3DId, usize>,
    next_point_id: Point3DId,
    gauge: (ImageId, ImageId),
    /// `cam_b_from_cam_a` (unit translation) of each calibrated verified pair, keyed (a, b), both orders.
    relative_poses: BTreeMap<(ImageId, ImageId), Isometry3<f64>>,
    /// Cameras whose refined principal point strayed and was put back, with
    /// the registered count then: held at the centre until the model has
    /// grown [`PRINCIPAL_POINT_RETRY_GROWTH`] times, when more photos may
    /// pin it down.
    pinned_principal_points: BTreeMap<CameraId, usize>,
    report: MapperReport,
}

fn to_rigid(iso: &Isometry3<f64>) -> Rigid3 {
    Rigid3::new(iso.rotation, iso.translation.vector)
}

impl<'a> Mapper<'a> {
    fn camera_of(&self, image_id: ImageId) -> Option<&Camera> {
        self.recon
            .images
            .get(&image_id)
            .or_else(|| self.pending.get(&image_id))
            .and_then(|image| self.recon.cameras.get(&image.camera_id))
    }

    /// Moves an image into the model with its pose.
    fn add_registered(&mut self, image_id: ImageId, cam_from_world: Rigid3) {
        if let Some(mut image) = self.pending.remove(&image_id) {
            image.cam_from_world = cam_from_world;
            self.recon.images.insert(image_id, image);
        } else if let Some(image) = self.recon.images.get_mut(&image_id) {
            image.cam_from_world = cam_from_world;
        }
        self.registered.insert(image_id);
    }

    fn pose(&self, image_id: ImageId) -> Option<Rigid3> {
        self.recon.images.get(&image_id).map(|image| image.cam_from_world)
    }

    fn keypoint(&self, el: &TrackElement) -> Option<Vector2<f64>> {
        self.images.get(&el.image_id)?.keypoints.get(el.point2d_idx as usize).copied()
    }

    fn reprojection_error_px(&self, el: &TrackElement, point_world: &Vector3<f64>) -> Option<f64> {
        let camera = self.camera_of(el.image_id)?;
        let pose = self.pose(el.image_id)?;
        let projected = camera.img_from_cam(&pose.transform_point(point_world))?;
        Some((projected - self.keypoint(el)?).norm())
    }

    fn set_link(&mut self, el: &TrackElement, point_id: Option<Point3DId>) {
        if let Some(kp) =
            self.recon.images.get_mut(&el.image_id).and_then(|image| image.keypoints.get_mut(el.point2d_idx as usize))
        {
            kp.point3d_id = point_id;
        }
    }

    fn delete_point(&mut self, point_id: Point3DId) {
        if let Some(point) = self.recon.points3d.remove(&point_id) {
            for el in &point.track {
                self.set_link(el, None);
            }
        }
        if let Some(track) = self.track_of_point.remove(&point_id) {
            self.point_of_track[track] = None;
        }
    }

    /// Triangulates a track from its registered observations (all of them,
    /// or else the best-supported pair and its inliers), or, when it already
    /// has a point, adds the registered observations that agree with it.
    fn triangulate_track(&mut self, track_idx: usize) -> bool {
        let observations: Vec<TrackElement> =
            self.tracks.tracks[track_idx].iter().filter(|el| self.registered.contains(&el.image_id)).copied().collect();
        if let Some(point_id) = self.point_of_track[track_idx] {
            let Some(xyz) = self.recon.points3d.get(&point_id).map(|p| p.xyz) else { return false };
            let mut added = false;
            for el in observations {
                let linked = self
                    .recon
                    .images
                    .get(&el.image_id)
                    .and_then(|im| im.keypoints.get(el.point2d_idx as usize))
                    .and_then(|k| k.point3d_id)
                    .is_some();
                if linked {
                    continue;
                }
                if self
                    .reprojection_error_px(&el, &xyz)
                    .is_some_and(|e| e < self.options.triangulation.max_reprojection_error)
                {
                    self.set_link(&el, Some(point_id));
                    if let Some(point) = self.recon.points3d.get_mut(&point_id) {
                        point.track.push(el);
                    }
                    added = true;
                }
            }
            return added;
        }
        if observations.len() < 2 {
            return false;
        }
        let mut projections = Vec::with_capacity(observations.len());
        let mut normalised = Vec::with_capacity(observations.len());
        let mut max_focal: f64 = 1.0;
        for el in &observations {
            let (Some(camera), Some(pose), Some(pixel)) =
                (self.camera_of(el.image_id), self.pose(el.image_id), self.keypoint(el))
            else {
                return false;
            };
            max_focal = max_focal.max(camera.focal_px());
            projections.push(pose.matrix3x4());
            normalised.push(camera.cam_from_img(&pixel));
        }
        let options = TriangulationOptions {
            max_reprojection_error: self.options.triangulation.max_reprojection_error / max_focal,
            ..self.options.triangulation.clone()
        };
        let mut chosen: Option<(Vector3<f64>, Vec<usize>)> = triangulate_checked(&projections, &normalised, &options)
            .ok()
            .map(|p| (p.point_world, (0..observations.len()).collect()));
        if chosen.is_none() && observations.len() > 2 {
            // A wrong observation spoils the joint solution: try pairs, keep the best supported.
            let n = observations.len().min(8);
            let mut best: Option<(Vector3<f64>, Vec<usize>)> = None;
            for i in 0..n {
                for j in i + 1..n {
                    let pair_proj: [Matrix3x4<f64>; 2] = [projections[i], projections[j]];
                    let Ok(point) = triangulate_checked(&pair_proj, &[normalised[i], normalised[j]], &options) else {
                        continue;
                    };
                    let inliers: Vec<usize> = (0..observations.len())
                        .filter(|&k| {
                            self.reprojection_error_px(&observations[k], &point.point_world)
                                .is_some_and(|e| e < self.options.triangulation.max_reprojection_error)
                        })
                        .collect();
                    if inliers.len() >= 2 && best.as_ref().is_none_or(|b| inliers.len() > b.1.len()) {
                        best = Some((point.point_world, inliers));
                    }
                }
            }
            if let Some((_, inliers)) = best {
                let proj: Vec<Matrix3x4<f64>> = inliers.iter().map(|&k| projections[k]).collect();
                let pts: Vec<Vector2<f64>> = inliers.iter().map(|&k| normalised[k]).collect();
                chosen = triangulate_checked(&proj, &pts, &options).ok().map(|p| (p.point_world, inliers));
            }
        }
        let Some((xyz, inliers)) = chosen else { return false };
        let track: Vec<TrackElement> = inliers.iter().map(|&k| observations[k]).collect();
        let first = track[0];
        let rgb = self
            .images
            .get(&first.image_id)
            .and_then(|im| im.colors.get(first.point2d_idx as usize))
            .copied()
            .unwrap_or([128, 128, 128]);
        let point_id = self.next_point_id;
        self.next_point_id += 1;
        for el in &track {
            self.set_link(el, Some(point_id));
        }
        self.recon.points3d.insert(point_id, Point3D { xyz, rgb, error: -1.0, track });
        self.point_of_track[track_idx] = Some(point_id);
        self.track_of_point.insert(point_id, track_idx);
        true
    }

    /// Triangulates (or completes) every track that one of `image_ids` observes.
    fn triangulate_images(&mut self, image_ids: &[ImageId]) -> usize {
        let mut track_ids = BTreeSet::new();
        for id in image_ids {
            if let Some(image) = self.images.get(id) {
                for idx in 0..image.keypoints.len() as u32 {
                    if let Some(t) = self.tracks.track_of(*id, idx) {
                        track_ids.insert(t);
                    }
                }
            }
        }
        track_ids.into_iter().filter(|t| self.triangulate_track(*t)).count()
    }

    /// Drops observations above the reprojection limit and points left with
    /// fewer than two views or too small a triangulation angle.
    fn filter_points(&mut self, point_ids: Option<&BTreeSet<Point3DId>>) -> usize {
        let ids: Vec<Point3DId> = match point_ids {
            Some(ids) => ids.iter().copied().collect(),
            None => self.recon.points3d.keys().copied().collect(),
        };
        let mut removed = 0;
        for point_id in ids {
            let Some(point) = self.recon.points3d.get(&point_id).cloned() else { continue };
            let keep: Vec<TrackElement> = point
                .track
                .iter()
                .filter(|el| {
                    self.reprojection_error_px(el, &point.xyz)
                        .is_some_and(|e| e <= self.options.filter_max_reproj_error_px)
                })
                .copied()
                .collect();
            for el in point.track.iter().filter(|el| !keep.contains(el)) {
                self.set_link(el, None);
                removed += 1;
            }
            let centres: Vec<Vector3<f64>> = keep
                .iter()
                .filter_map(|el| self.recon.images.get(&el.image_id))
                .map(|im| im.centre_in_world())
                .collect();
            let mut max_angle: f64 = 0.0;
            for i in 0..centres.len() {
                for j in i + 1..centres.len() {
                    max_angle = max_angle.max(triangulation_angle(&centres[i], &centres[j], &point.xyz).to_degrees());
                }
            }
            if keep.len() < 2 || max_angle < self.options.filter_min_tri_angle_deg {
                if let Some(p) = self.recon.points3d.get_mut(&point_id) {
                    p.track = keep;
                }
                self.delete_point(point_id);
                removed += 1;
            } else if let Some(p) = self.recon.points3d.get_mut(&point_id) {
                p.track = keep;
            }
        }
        removed
    }

    fn register_initial_pair(&mut self, pair: &VerifiedPair) -> bool {
        let Some(cam2_from_cam1) = pair.geometry.cam2_from_cam1 else { return false };
        self.clear_model();
        let (id1, id2) = (pair.image_id1, pair.image_id2);
        if !(self.pending.contains_key(&id1) && self.pending.contains_key(&id2)) {
            return false;
        }
        self.add_registered(id1, Rigid3::identity());
        self.add_registered(id2, to_rigid(&cam2_from_cam1));
        self.gauge = (id1, id2);
        self.triangulate_images(&[id1]);
        if self.recon.points3d.len() < self.options.init_min_num_points {
            return false;
        }
        if self.global_ba().is_err() {
            return false;
        }
        self.filter_points(None);
        self.recon.points3d.len() >= self.options.init_min_num_points
    }

    fn clear_model(&mut self) {
        let ids: Vec<Point3DId> = self.recon.points3d.keys().copied().collect();
        for id in ids {
            self.delete_point(id);
        }
        let images = std::mem::take(&mut self.recon.images);
        self.pending.extend(images);
        self.registered.clear();
    }

    fn visible_points(&self, image_id: ImageId) -> Vec<(u32, Point3DId)> {
        let Some(image) = self.images.get(&image_id) else { return Vec::new() };
        (0..image.keypoints.len() as u32)
            .filter_map(|idx| {
                self.tracks.track_of(image_id, idx).and_then(|t| self.point_of_track[t]).map(|p| (idx, p))
            })
            .collect()
    }

    fn register_next(&mut self, image_id: ImageId) -> std::result::Result<(), String> {
        let visible = self.visible_points(image_id);
        if visible.len() < self.options.abs_pose_min_num_inliers {
            return Err(format!(
                "sees only {} points of the model (needs {})",
                visible.len(),
                self.options.abs_pose_min_num_inliers
            ));
        }
        let camera = self.camera_of(image_id).ok_or("its camera is missing")?.clone();
        let image = self.images.get(&image_id).ok_or("no features")?;
        let samples: Vec<PointObservation> = visible
            .iter()
            .filter_map(|(idx, pid)| {
                let xyz = self.recon.points3d.get(pid)?.xyz;
                Some(PointObservation {
                    point_world: xyz,
                    point_image: camera.cam_from_img(image.keypoints.get(*idx as usize)?),
                })
            })
            .collect();
        let options = AbsolutePoseOptions {
            ransac: RansacOptions {
                max_error: self.options.abs_pose_max_error_px / camera.focal_px(),
                random_seed: self.options.random_seed ^ u64::from(image_id),
                ..Default::default()
            },
            ..Default::default()
        };
        let max_error = options.ransac.max_error;
        let mut best: Option<(Isometry3<f64>, Vec<bool>, usize)> =
            estimate_absolute_pose(&samples, &options).ok().map(|r| (r.cam_from_world, r.inlier_mask, r.num_inliers));
        // The DLT degenerates when the points seen are (nearly) coplanar, as
        // on a ground plane; the verified relative pose to a registered
        // neighbour gives the rotation and the translation's direction, so
        // only its scale is left, found from each 2D-3D match in turn.
        if best.as_ref().is_none_or(|b| b.2 < self.options.abs_pose_min_num_inliers) {
            if let Some(candidate) = self.pose_from_neighbours(image_id, &samples, max_error) {
                if best.as_ref().is_none_or(|b| candidate.2 > b.2) {
                    best = Some(candidate);
                }
            }
        }
        let Some((cam_from_world, inlier_mask, num_inliers)) = best else {
            return Err("absolute pose failed: no pose from PnP or from a verified neighbour".into());
        };
        let ratio = num_inliers as f64 / samples.len().max(1) as f64;
        if num_inliers < self.options.abs_pose_min_num_inliers || ratio < self.options.abs_pose_min_inlier_ratio {
            return Err(format!(
                "absolute pose has {} inliers of {} (needs {} and ratio {})",
                num_inliers,
                samples.len(),
                self.options.abs_pose_min_num_inliers,
                self.options.abs_pose_min_inlier_ratio
            ));
        }
        self.add_registered(image_id, to_rigid(&cam_from_world));
        for ((idx, pid), inlier) in visible.iter().zip(&inlier_mask) {
            if *inlier {
                let el = TrackElement { image_id, point2d_idx: *idx };
                self.set_link(&el, Some(*pid));
                if let Some(point) = self.recon.points3d.get_mut(pid) {
                    point.track.push(el);
                }
            }
        }
        Ok(())
    }

    /// Pose of `image_id` from each registered neighbour's relative pose, the
    /// scale by exhaustive one-point consensus, then refined on the inliers.
    fn pose_from_neighbours(
        &self,
        image_id: ImageId,
        samples: &[PointObservation],
        max_error: f64,
    ) -> Option<(Isometry3<f64>, Vec<bool>, usize)> {
        let inliers_of = |pose: &Isometry3<f64>| -> Vec<bool> {
            samples.iter().map(|s| reprojection_residual(pose, s).is_some_and(|r| r.norm() < max_error)).collect()
        };
        let mut best: Option<(Isometry3<f64>, Vec<bool>, usize)> = None;
        for neighbour in &self.registered {
            let Some(new_from_neighbour) = self.relative_poses.get(&(*neighbour, image_id)) else { continue };
            let Some(neighbour_pose) = self.pose(*neighbour) else { continue };
            let neighbour_from_world = Isometry3::from_parts(
                nalgebra::Translation3::from(neighbour_pose.translation),
                neighbour_pose.rotation,
            );
            let rotated = new_from_neighbour.rotation * neighbour_from_world; // translation still unscaled
            let direction = new_from_neighbour.translation.vector;
            for sample in samples {
                // x_cam = base + s * direction; u = x/z gives s = (u base.z - base.x) / (direction.x - u direction.z).
                let base = rotated.transform_point(&nalgebra::Point3::from(sample.point_world)).coords;
                let (u, v) = (sample.point_image.x, sample.point_image.y);
                let (den_u, den_v) = (direction.x - u * direction.z, direction.y - v * direction.z);
                let scale = if den_u.abs() >= den_v.abs() {
                    (u * base.z - base.x) / den_u
                } else {
                    (v * base.z - base.y) / den_v
                };
                if !(scale.is_finite() && scale > 0.0) {
                    continue;
                }
                let pose = Isometry3::from_parts(
                    nalgebra::Translation3::from(rotated.translation.vector + scale * direction),
                    rotated.rotation,
                );
                let mask = inliers_of(&pose);
                let count = mask.iter().filter(|m| **m).count();
                if best.as_ref().is_none_or(|b| count > b.2) {
                    best = Some((pose, mask, count));
                }
            }
        }
        let (pose, mask, _) = best?;
        let refined = refine_pnp(&pose, samples, Some(&mask)).cam_from_world;
        let mask = inliers_of(&refined);
        let count = mask.iter().filter(|m| **m).count();
        Some((refined, mask, count))
    }

    fn gauge_config(&self, variable: BTreeSet<ImageId>) -> BundleAdjustmentConfig {
        let mut config = BundleAdjustmentConfig { variable_images: variable, ..Default::default() };
        let (first, second) = self.gauge;
        config.constant_poses.insert(first);
        let global = BundleAdjustmentConfig::global(&self.recon, first, second);
        config.constant_translation_coordinate = global.constant_translation_coordinate;
        config
    }

    fn global_ba(&mut self) -> Result<()> {
        let (mut config, options) = self.global_ba_setup();
        bundle_adjust(&mut self.recon, &config, &options)?;
        self.report.num_global_ba += 1;
        if options.refine_principal_point && self.pin_stray_principal_points(&config) {
            let now = self.registered.len();
            config
                .constant_principal_points
                .extend(self.pinned_principal_points.iter().filter(|(_, &at)| at == now).map(|(id, _)| *id));
            bundle_adjust(&mut self.recon, &config, &options)?;
            self.report.num_global_ba += 1;
        }
        Ok(())
    }

    /// What a global BA holds and refines now: every registered image, the
    /// intrinsics once there are enough images, each principal point as
    /// [`Mapper::principal_point_choice`] says (recorded in the report).
    fn global_ba_setup(&mut self) -> (BundleAdjustmentConfig, BundleAdjustmentOptions) {
        let config = self.gauge_config(self.registered.clone());
        let mut options = self.options.global_ba.clone();
        if self.registered.len() < self.options.refine_intrinsics_min_images {
            options.refine_focal_length = false;
            options.refine_extra_params = false;
        }
        // A focal length from calibration or EXIF is kept; only a guessed one
        // (`focal_is_prior`) is refined, since on a ring of cameras focal
        // length and camera tilt trade off and a good value would drift.
        if !self.recon.cameras.values().any(|c| c.focal_is_prior) {
            options.refine_focal_length = false;
        }
        let mut config = config;
        if self.registered.len() >= self.options.refine_intrinsics_min_images {
            let camera_ids: BTreeSet<CameraId> = self.recon.images.values().map(|im| im.camera_id).collect();
            for camera_id in camera_ids {
                let choice = self.principal_point_choice(camera_id);
                if !choice.refined {
                    config.constant_principal_points.insert(camera_id);
                }
                options.refine_principal_point |= choice.refined;
                self.report.principal_points.insert(camera_id, choice);
            }
        }
        (config, options)
    }

    /// [`PrincipalPointMode::Auto`]'s last word, on the finished model: where
    /// principal points were refined, bundle adjustment again with them held
    /// at the cameras' own (`prior`, the image centre for a guessed camera).
    /// The refined ones stay only where they explain the observations
    /// clearly better: a cost lower by [`PRINCIPAL_POINT_MIN_GAIN`] and by
    /// far more than two free parameters fit to noise
    /// ([`PRINCIPAL_POINT_MIN_CHI2`]). Where the photos barely pin it (a
    /// ring at one height, the points on a ground plane: the point trades
    /// against a common tilt of every camera), it is put back, and the
    /// cameras with it. A 24-view rendered ring (true point at the centre)
    /// moved cy 22 px and tilted every camera 0.88 degrees for a cost lower
    /// by under 0.005 %; on temple-ring (true point 18 px off) refining
    /// lowered the cost by 0.78 % and the rotation error from 0.80 to 0.14
    /// degrees.
    fn settle_principal_points(&mut self, prior: &BTreeMap<CameraId, Camera>) -> Result<()> {
        if self.options.principal_point != PrincipalPointMode::Auto
            || self.registered.len() < self.options.refine_intrinsics_min_images
        {
            return Ok(());
        }
        let (config, options) = self.global_ba_setup();
        let refined: Vec<CameraId> = self
            .report
            .principal_points
            .iter()
            .filter(|(id, choice)| choice.refined && !config.constant_principal_points.contains(id))
            .map(|(id, _)| *id)
            .filter(|id| prior.contains_key(id) && self.recon.cameras.contains_key(id))
            .collect();
        if refined.is_empty() || !options.refine_principal_point {
            return Ok(());
        }
        let free = bundle_adjust(&mut self.recon, &config, &options)?;
        let mut held = self.recon.clone();
        let mut held_config = config.clone();
        for id in &refined {
            let (Some(camera), Some(start)) = (held.cameras.get_mut(id), prior.get(id)) else { continue };
            camera.set_principal_point(start.principal_point());
            held_config.constant_principal_points.insert(*id);
        }
        let fixed = bundle_adjust(&mut held, &held_config, &options)?;
        self.report.num_global_ba += 2;
        let gain = (fixed.final_cost - free.final_cost) / free.final_cost.max(f64::MIN_POSITIVE);
        // cost = sum of rho(s) / 2 over observations: sigma^2 ~ 2 cost / residuals.
        let sigma2 = 2.0 * free.final_cost / (free.num_residuals.max(1) as f64);
        let chi2 = 2.0 * (fixed.final_cost - free.final_cost) / sigma2.max(f64::MIN_POSITIVE);
        let keep = gain.is_finite() && gain >= PRINCIPAL_POINT_MIN_GAIN && chi2 >= PRINCIPAL_POINT_MIN_CHI2;
        for id in &refined {
            let Some(choice) = self.report.principal_points.get_mut(id) else { continue };
            if keep {
                choice.reason =
                    format!("{}; refining it lowered the reprojection cost by {:.3} %", choice.reason, 100.0 * gain);
            } else {
                *choice = PrincipalPointChoice {
                    refined: false,
                    reason: format!(
                        "kept fixed: refined, it lowered the reprojection cost by only {:.3} % ({:.2} % needed), so the photos do not pin it down",
                        100.0 * gain.max(0.0),
                        100.0 * PRINCIPAL_POINT_MIN_GAIN
                    ),
                };
            }
        }
        if !keep {
            self.recon = held;
            self.filter_points(None);
        }
        Ok(())
    }

    /// Whether the data constrain `camera_id`'s principal point, and why:
    /// enough registered photos of it, their points spread over the image
    /// and their optical axes over directions.
    fn principal_point_choice(&self, camera_id: CameraId) -> PrincipalPointChoice {
        let choice = |refined: bool, reason: String| PrincipalPointChoice { refined, reason };
        match self.options.principal_point {
            PrincipalPointMode::Fixed => return choice(false, "kept fixed, as the options ask".into()),
            PrincipalPointMode::Refined => return choice(true, "refined, as the options ask".into()),
            PrincipalPointMode::Auto => {}
        }
        let held_until = |pinned_at: usize| pinned_at as f64 * PRINCIPAL_POINT_RETRY_GROWTH;
        if self
            .pinned_principal_points
            .get(&camera_id)
            .is_some_and(|&at| (self.registered.len() as f64) < held_until(at))
        {
            return choice(
                false,
                format!(
                    "kept at the image centre: refined, it moved more than {:.0} % of the image from it",
                    100.0 * MAX_PRINCIPAL_POINT_OFFSET
                ),
            );
        }
        let Some(camera) = self.recon.cameras.get(&camera_id) else {
            return choice(false, "kept fixed: the camera is missing".into());
        };
        let images: Vec<&Image> = self.recon.images.values().filter(|im| im.camera_id == camera_id).collect();
        if images.len() < self.options.principal_point_min_images {
            return choice(
                false,
                format!(
                    "kept fixed: {} registered photos of this camera, {} needed to constrain it",
                    images.len(),
                    self.options.principal_point_min_images
                ),
            );
        }
        let (mut xs, mut ys) = (Vec::new(), Vec::new());
        for image in &images {
            for kp in image.keypoints.iter().filter(|k| k.point3d_id.is_some()) {
                xs.push(kp.xy.x);
                ys.push(kp.xy.y);
            }
        }
        let span = |mut v: Vec<f64>, size: u32| -> f64 {
            if v.len() < 2 {
                return 0.0;
            }
            v.sort_by(f64::total_cmp);
            let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
            (at(0.95) - at(0.05)) / f64::from(size.max(1))
        };
        let (span_x, span_y) = (span(xs, camera.width), span(ys, camera.height));
        let min_span = self.options.principal_point_min_image_span;
        if span_x < min_span || span_y < min_span {
            return choice(
                false,
                format!(
                    "kept fixed: the points seen span {:.0} % x {:.0} % of the image, {:.0} % needed",
                    100.0 * span_x,
                    100.0 * span_y,
                    100.0 * min_span
                ),
            );
        }
        let axes: Vec<Vector3<f64>> =
            images.iter().map(|im| im.cam_from_world.rotation.inverse() * Vector3::z()).collect();
        let mut spread: f64 = 0.0;
        for (i, a) in axes.iter().enumerate() {
            for b in &axes[i + 1..] {
                spread = spread.max(a.angle(b).to_degrees());
            }
        }
        if spread < self.options.principal_point_min_view_spread_deg {
            return choice(
                false,
                format!(
                    "kept fixed: the photos' viewing directions span {spread:.0} degrees, {:.0} needed",
                    self.options.principal_point_min_view_spread_deg
                ),
            );
        }
        choice(
            true,
            format!(
                "refined: {} photos, points over {:.0} % x {:.0} % of the image, viewing directions {spread:.0} degrees apart",
                images.len(),
                100.0 * span_x,
                100.0 * span_y
            ),
        )
    }

    /// Puts back at the image centre every refined principal point that
    /// strayed beyond [`MAX_PRINCIPAL_POINT_OFFSET`]; whether any did.
    fn pin_stray_principal_points(&mut self, config: &BundleAdjustmentConfig) -> bool {
        let mut any = false;
        for (id, camera) in self.recon.cameras.iter_mut() {
            if config.constant_principal_points.contains(id) || camera.params.len() < 3 {
                continue;
            }
            let centre = Vector2::new(f64::from(camera.width) / 2.0, f64::from(camera.height) / 2.0);
            let offset = camera.principal_point() - centre;
            let off_x = offset.x.abs() / f64::from(camera.width.max(1));
            let off_y = offset.y.abs() / f64::from(camera.height.max(1));
            if off_x > MAX_PRINCIPAL_POINT_OFFSET || off_y > MAX_PRINCIPAL_POINT_OFFSET {
                camera.set_principal_point(centre);
                self.pinned_principal_points.insert(*id, self.registered.len());
                any = true;
            }
        }
        if any {
            for id in self.pinned_principal_points.keys() {
                if let Some(choice) = self.report.principal_points.get_mut(id) {
                    *choice = PrincipalPointChoice {
                        refined: false,
                        reason: format!(
                            "kept at the image centre: refined, it moved more than {:.0} % of the image from it",
                            100.0 * MAX_PRINCIPAL_POINT_OFFSET
                        ),
                    };
                }
            }
        }
        any
    }

    fn local_ba(&mut self, image_id: ImageId) -> Result<()> {
        // Neighbours: registered images sharing most points with the new one.
        let mut shared: BTreeMap<ImageId, usize> = BTreeMap::new();
        for (_, pid) in self.visible_points(image_id) {
            if let Some(point) = self.recon.points3d.get(&pid) {
                for el in &point.track {
                    if el.image_id != image_id {
                        *shared.entry(el.image_id).or_default() += 1;
                    }
                }
            }
        }
        let mut ranked: Vec<(ImageId, usize)> = shared.into_iter().collect();
        ranked.sort_by_key(|(id, n)| (std::cmp::Reverse(*n), *id));
        let mut variable: BTreeSet<ImageId> =
            ranked.iter().take(self.options.local_ba_num_images).map(|(id, _)| *id).collect();
        variable.insert(image_id);
        let config = self.gauge_config(variable.clone());
        bundle_adjust(&mut self.recon, &config, &self.options.local_ba)?;
        self.report.num_local_ba += 1;
        let mut touched = BTreeSet::new();
        for id in &variable {
            if let Some(image) = self.recon.images.get(id) {
                touched.extend(image.keypoints.iter().filter_map(|k| k.point3d_id));
            }
        }
        self.filter_points(Some(&touched));
        Ok(())
    }

    /// Steps 3-5: registers the next best image, triangulates, local BA and
    /// now and then global BA, until no image left registers.
    fn grow(
        &mut self,
        reasons: &mut BTreeMap<ImageId, String>,
        last_global: &mut usize,
        observer: &mut dyn Observer,
        num_images: usize,
    ) -> Result<()> {
        loop {
            let mut candidates: Vec<(ImageId, usize)> =
                self.pending.keys().map(|id| (*id, self.visible_points(*id).len())).collect();
            candidates.sort_by_key(|(id, n)| (std::cmp::Reverse(*n), *id));
            let mut next = None;
            for (id, _) in candidates {
                match self.register_next(id) {
                    Ok(()) => {
                        next = Some(id);
                        reasons.remove(&id);
                        break;
                    }
                    Err(reason) => {
                        reasons.insert(id, reason);
                    }
                }
            }
            let Some(image_id) = next else { return Ok(()) };
            self.triangulate_images(&[image_id]);
            self.local_ba(image_id)?;
            observer.stage(Stage::Registration, self.registered.len(), num_images);
            observer.model(&self.recon);
            if self.registered.len() as f64 >= *last_global as f64 * self.options.global_ba_images_ratio {
                observer.stage(Stage::BundleAdjustment, self.registered.len(), num_images);
                self.global_ba()?;
                self.filter_points(None);
                let registered: Vec<ImageId> = self.registered.iter().copied().collect();
                self.triangulate_images(&registered);
                *last_global = self.registered.len();
                observer.model(&self.recon);
            }
        }
    }

    /// Global BA, filter, retriangulate every registered image, global BA, filter.
    fn refine(&mut self) -> Result<()> {
        self.global_ba()?;
        self.filter_points(None);
        let registered: Vec<ImageId> = self.registered.iter().copied().collect();
        self.triangulate_images(&registered);
        self.global_ba()?;
        self.filter_points(None);
        Ok(())
    }

    /// Where no single image registers, the images left over may still join
    /// as a whole: across a wide gap between photos each image on the far
    /// side shares too few points with the model to pass PnP on its own
    /// (`abs_pose_min_num_inliers`), while together they share plenty. So
    /// the leftovers are mapped on their own (in this model's cameras), and
    /// that model is moved into this one by the similarity that best
    /// explains their shared points: RANSAC over three-point Umeyama fits of
    /// shared 3D points, each correspondence scored by reprojecting this
    /// model's point into the leftover image with its moved pose, the same
    /// pixel limit and inlier counts as PnP. On success the images join
    /// with their moved poses, the inliers are linked, their tracks are
    /// triangulated and a global BA settles the seam. Returns whether it merged.
    fn merge_leftovers(&mut self, pairs: &[VerifiedPair]) -> Result<bool> {
        // The leftovers may form several models (stretches on either side of
        // this one, or beyond further gaps): try each in turn.
        let mut candidates: BTreeSet<ImageId> = self.pending.keys().copied().collect();
        loop {
            let seen: usize = candidates.iter().map(|id| self.visible_points(*id).len()).sum();
            if candidates.len() < 2 || seen < self.options.abs_pose_min_num_inliers {
                return Ok(false);
            }
            let leftover: BTreeMap<ImageId, MapperImage> =
                candidates.iter().filter_map(|id| self.images.get(id).map(|im| (*id, im.clone()))).collect();
            let leftover_pairs: Vec<VerifiedPair> = pairs
                .iter()
                .filter(|p| leftover.contains_key(&p.image_id1) && leftover.contains_key(&p.image_id2))
                .cloned()
                .collect();
            let (part, _) = run_mapper(&self.recon.cameras, &leftover, &leftover_pairs, self.options, &mut (), false)?;
            if part.images.len() < 2 {
                return Ok(false);
            }
            if self.merge_model(&part)? {
                return Ok(true);
            }
            for id in part.images.keys() {
                candidates.remove(id);
            }
        }
    }

    /// Joins `part` (a model of images not in this one) if a similarity
    /// moves it onto this model's points; see [`Self::merge_leftovers`].
    fn merge_model(&mut self, part: &Reconstruction) -> Result<bool> {
        let min_inliers = self.options.abs_pose_min_num_inliers;
        // (image, keypoint, this model's point, the leftover model's point).
        let mut shared: Vec<(TrackElement, Point3DId, Vector3<f64>, Vector3<f64>)> = Vec::new();
        for (image_id, image) in &part.images {
            for (idx, kp) in image.keypoints.iter().enumerate() {
                let Some(part_point) = kp.point3d_id.and_then(|q| part.points3d.get(&q)) else { continue };
                let Some(point_id) = self.tracks.track_of(*image_id, idx as u32).and_then(|t| self.point_of_track[t])
                else {
                    continue;
                };
                let Some(point) = self.recon.points3d.get(&point_id) else { continue };
                shared.push((
                    TrackElement { image_id: *image_id, point2d_idx: idx as u32 },
                    point_id,
                    point.xyz,
                    part_point.xyz,
                ));
            }
        }
        if shared.len() < min_inliers {
            return Ok(false);
        }
        let inliers_of = |model_from_part: &Sim3| -> Vec<bool> {
            shared
                .iter()
                .map(|(el, _, xyz, _)| {
                    let (Some(image), Some(pixel)) = (part.images.get(&el.image_id), self.keypoint(el)) else {
                        return false;
                    };
                    let Some(camera) = part.cameras.get(&image.camera_id) else { return false };
                    let pose = model_from_part.transform_pose(&image.cam_from_world);
                    camera
                        .img_from_cam(&pose.transform_point(xyz))
                        .is_some_and(|p| (p - pixel).norm() < self.options.abs_pose_max_error_px)
                })
                .collect()
        };
        let fit = |mask: &[bool]| -> Option<Sim3> {
            let (src, tgt): (Vec<Vector3<f64>>, Vec<Vector3<f64>>) =
                shared.iter().zip(mask).filter(|(_, m)| **m).map(|(c, _)| (c.3, c.2)).unzip();
            umeyama(&src, &tgt).filter(|sim| sim.scale.is_finite() && sim.scale > 0.0)
        };
        let mut rng = SplitMix64::new(self.options.random_seed ^ 0x004D_4552_4745);
        let mut best: Option<(Sim3, Vec<bool>, usize)> = None;
        for _ in 0..MERGE_RANSAC_ITERATIONS {
            let sample = [rng.below(shared.len()), rng.below(shared.len()), rng.below(shared.len())];
            if sample[0] == sample[1] || sample[0] == sample[2] || sample[1] == sample[2] {
                continue;
            }
            let mut mask = vec![false; shared.len()];
            sample.iter().for_each(|&k| mask[k] = true);
            let Some(sim) = fit(&mask) else { continue };
            let mask = inliers_of(&sim);
            let count = mask.iter().filter(|m| **m).count();
            if best.as_ref().is_none_or(|b| count > b.2) {
                best = Some((sim, mask, count));
            }
        }
        let Some((mut sim, mut mask, mut count)) = best else { return Ok(false) };
        // Refit on the inliers while that gains inliers.
        for _ in 0..3 {
            let Some(refit) = fit(&mask) else { break };
            let refit_mask = inliers_of(&refit);
            let refit_count = refit_mask.iter().filter(|m| **m).count();
            if refit_count < count {
                break;
            }
            (sim, mask, count) = (refit, refit_mask, refit_count);
        }
        if count < min_inliers || (count as f64) < self.options.abs_pose_min_inlier_ratio * shared.len() as f64 {
            return Ok(false);
        }
        let joined: Vec<ImageId> = part.images.keys().copied().collect();
        // The shared cameras' intrinsics from the larger of the two models
        // (a small model may not have refined a guessed focal length yet).
        if part.images.len() > self.registered.len() {
            for (id, camera) in &part.cameras {
                if let Some(mine) = self.recon.cameras.get_mut(id) {
                    mine.params = camera.params.clone();
                }
            }
        }
        for (image_id, image) in &part.images {
            self.add_registered(*image_id, sim.transform_pose(&image.cam_from_world));
        }
        for ((el, point_id, _, _), inlier) in shared.iter().zip(&mask) {
            if *inlier {
                self.set_link(el, Some(*point_id));
                if let Some(point) = self.recon.points3d.get_mut(point_id) {
                    point.track.push(*el);
                }
            }
        }
        self.triangulate_images(&joined);
        self.global_ba()?;
        self.filter_points(None);
        let registered: Vec<ImageId> = self.registered.iter().copied().collect();
        self.triangulate_images(&registered);
        self.report.num_merged_models += 1;
        Ok(true)
    }
}

/// Runs the mapper. `cameras` and `images` describe the inputs; `pairs` are
/// the verified pairs (inlier matches and geometry). The result holds only
/// registered images; the report lists the rest with reasons.
pub fn reconstruct(
    cameras: &BTreeMap<CameraId, Camera>,
    images: &BTreeMap<ImageId, MapperImage>,
    pairs: &[VerifiedPair],
    options: &MapperOptions,
) -> Result<(Reconstruction, MapperReport)> {
    reconstruct_observed(cameras, images, pairs, options, &mut ())
}

/// [`reconstruct`] telling `observer` of each registration (stage
/// `Registration`, registered of all images, then the model) and each global
/// bundle adjustment (stage `BundleAdjustment`, then the model).
pub fn reconstruct_observed(
    cameras: &BTreeMap<CameraId, Camera>,
    images: &BTreeMap<ImageId, MapperImage>,
    pairs: &[VerifiedPair],
    options: &MapperOptions,
    observer: &mut dyn Observer,
) -> Result<(Reconstruction, MapperReport)> {
    options.check()?;
    run_mapper(cameras, images, pairs, options, observer, true)
}

/// The mapper proper; `allow_merge` lets it build a model of the images left
/// over and join it to this one ([`Mapper::merge_leftovers`]); the leftover
/// model is built without (one level deep).
fn run_mapper(
    cameras: &BTreeMap<CameraId, Camera>,
    images: &BTreeMap<ImageId, MapperImage>,
    pairs: &[VerifiedPair],
    options: &MapperOptions,
    observer: &mut dyn Observer,
    allow_merge: bool,
) -> Result<(Reconstruction, MapperReport)> {
    let mut recon = Reconstruction::new();
    recon.cameras = cameras.clone();
    let mut pending = BTreeMap::new();
    for (id, image) in images {
        if !cameras.contains_key(&image.camera_id) {
            return Err(Error::InvalidInput {
                detail: format!("image {} ({}) names camera {}, which is not given", id, image.name, image.camera_id),
            });
        }
        let keypoints = image.keypoints.iter().map(|xy| Keypoint { xy: *xy, point3d_id: None }).collect();
        pending.insert(
            *id,
            Image {
                name: image.name.clone(),
                camera_id: image.camera_id,
                cam_from_world: Rigid3::identity(),
                keypoints,
            },
        );
    }
    let num_images = images.len();
    let pair_matches: Vec<_> = pairs
        .iter()
        .filter(|p| images.contains_key(&p.image_id1) && images.contains_key(&p.image_id2))
        .map(|p| p.as_pair_matches())
        .collect();
    let (tracks, track_report) = build_tracks(&pair_matches, 2);
    let num_tracks = tracks.tracks.len();
    let mut mapper = Mapper {
        options,
        images,
        tracks,
        recon,
        pending,
        registered: BTreeSet::new(),
        point_of_track: vec![None; num_tracks],
        track_of_point: BTreeMap::new(),
        next_point_id: 1,
        gauge: (0, 0),
        relative_poses: pairs
            .iter()
            .filter(|p| p.geometry.configuration == TwoViewConfiguration::Calibrated)
            .filter_map(|p| p.geometry.cam2_from_cam1.map(|pose| (p, pose)))
            .flat_map(|(p, pose)| [((p.image_id1, p.image_id2), pose), ((p.image_id2, p.image_id1), pose.inverse())])
            .collect(),
        pinned_principal_points: BTreeMap::new(),
        report: MapperReport { tracks: track_report, ..Default::default() },
    };

    // Initial pair: strongest calibrated, non-planar pairs first; relax once if none works.
    let mut initialised = false;
    for relax in [1.0, 0.5] {
        let mut candidates: Vec<&VerifiedPair> = pairs
            .iter()
            .filter(|p| {
                p.geometry.configuration == TwoViewConfiguration::Calibrated
                    && p.geometry.cam2_from_cam1.is_some()
                    && p.inlier_matches.len() as f64 >= options.init_min_num_inliers as f64 * relax
                    && p.geometry
                        .median_triangulation_angle_deg
                        .is_some_and(|a| a >= options.init_min_tri_angle_deg * relax)
            })
            .collect();
        candidates.sort_by_key(|p| (std::cmp::Reverse(p.inlier_matches.len()), p.image_id1, p.image_id2));
        for pair in candidates.into_iter().take(options.init_max_tries) {
            mapper.report.init_pairs_tried += 1;
            if mapper.register_initial_pair(pair) {
                mapper.report.initial_pair = Some((pair.image_id1, pair.image_id2));
                initialised = true;
                observer.stage(Stage::Registration, mapper.registered.len(), num_images);
                observer.model(&mapper.recon);
                break;
            }
        }
        if initialised {
            break;
        }
    }
    if !initialised {
        mapper.clear_model();
        let mut report = mapper.report;
        for id in images.keys() {
            report.unregistered.insert(*id, "no image pair could start a reconstruction (too few verified inliers, too little parallax, or a planar scene)".into());
        }
        let mut empty = Reconstruction::new();
        empty.cameras = cameras.clone();
        report.reliability = check_model(&empty, &options.sanity);
        return Ok((empty, report));
    }

    let mut reasons: BTreeMap<ImageId, String> = BTreeMap::new();
    let mut last_global = mapper.registered.len();
    let mut first_pass = true;
    loop {
        let before = mapper.registered.len();
        mapper.grow(&mut reasons, &mut last_global, observer, num_images)?;
        let grew = mapper.registered.len() > before;
        if grew || first_pass {
            observer.stage(Stage::BundleAdjustment, mapper.registered.len(), num_images);
            mapper.refine()?;
            observer.model(&mapper.recon);
        }
        first_pass = false;
        if mapper.pending.is_empty() {
            break;
        }
        // As COLMAP: after the refinement (retriangulation included) try the
        // images left over once more before giving up on them.
        if grew {
            continue;
        }
        if allow_merge && mapper.merge_leftovers(pairs)? {
            observer.stage(Stage::Registration, mapper.registered.len(), num_images);
            observer.model(&mapper.recon);
            last_global = mapper.registered.len();
            continue;
        }
        break;
    }

    if allow_merge {
        mapper.settle_principal_points(cameras)?;
    }
    let mut recon = mapper.recon;
    let unregistered_ids: Vec<ImageId> = mapper.pending.keys().copied().collect();
    let mut report = mapper.report;
    for id in unregistered_ids {
        let reason = reasons.get(&id).cloned().unwrap_or_else(|| "no verified matches to any registered image".into());
        report.unregistered.insert(id, reason);
    }
    let mut error_sum = 0.0;
    let mut error_count = 0usize;
    let errors: Vec<(Point3DId, f64)> = recon
        .points3d
        .iter()
        .map(|(pid, point)| {
            let errs: Vec<f64> = point
                .track
                .iter()
                .filter_map(|el| recon.reprojection_error(el.image_id, el.point2d_idx as usize, *pid))
                .collect();
            (*pid, errs.iter().sum::<f64>() / errs.len().max(1) as f64)
        })
        .collect();
    for (pid, e) in errors {
        if let Some(point) = recon.points3d.get_mut(&pid) {
            point.error = e;
            error_sum += e * point.track.len() as f64;
            error_count += point.track.len();
        }
    }
    report.num_registered = recon.images.len();
    report.num_points = recon.points3d.len();
    report.mean_reprojection_error_px = error_sum / error_count.max(1) as f64;
    report.reliability = check_model(&recon, &options.sanity);
    recon.check()?;
    Ok((recon, report))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimators::two_view::TwoViewOptions;
    use crate::geometry::CameraModel;
    use crate::sfm::alignment::pose_errors;
    use crate::sfm::matching::verify_matches;
    use crate::synthetic::scene::{synthetic_scene, CameraLayout, SyntheticScene, SyntheticSceneOptions};

    /// 0.5 px noise on a 2 m scene seen from 6 m at f = 500 gives BA-limited
    /// rotations within ~0.05 degrees (see the BA tests); 0.3 degrees leaves
    /// margin for the incremental build-up.
    const MAX_ROTATION_ERROR_DEG: f64 = 0.3;
    /// Camera centres within 1 % of the ring's extent after alignment.
    const MAX_RELATIVE_CENTRE_ERROR: f64 = 0.01;

    fn scene_options() -> SyntheticSceneOptions {
        SyntheticSceneOptions {
            seed: 3,
            num_points: 500,
            num_images: 16,
            layout: CameraLayout::Ring { radius: 6.0, height: 2.0 },
            point_half_extent: 2.0,
            pixel_noise_sigma: 0.5,
            outlier_fraction: 0.1,
            ..Default::default()
        }
    }

    fn scene() -> SyntheticScene {
        synthetic_scene(&scene_options()).unwrap()
    }

    /// Mapper inputs from a synthetic scene: the observed keypoints (noise and
    /// outliers on) and, per pair, every shared track as a candidate match,
    /// verified like real matches.
    /// Pairs up to this many steps apart on the ring (a sequential pair list,
    /// as a video would give); verification dominates the test time.
    const RING_NEIGHBOURS: usize = 3;

    type Inputs = (BTreeMap<CameraId, Camera>, BTreeMap<ImageId, MapperImage>, Vec<VerifiedPair>);

    /// Built once for all tests of this module.
    fn inputs(scene: &SyntheticScene) -> Inputs {
        static INPUTS: std::sync::OnceLock<Inputs> = std::sync::OnceLock::new();
        INPUTS.get_or_init(|| build_inputs(scene)).clone()
    }

    fn build_inputs(scene: &SyntheticScene) -> Inputs {
        let observed = &scene.observed;
        let images: BTreeMap<ImageId, MapperImage> = observed
            .images
            .iter()
            .map(|(id, image)| {
                (
                    *id,
                    MapperImage {
                        name: image.name.clone(),
                        camera_id: image.camera_id,
                        keypoints: image.keypoints.iter().map(|k| k.xy).collect(),
                        colors: Vec::new(),
                    },
                )
            })
            .collect();
        let ids: Vec<ImageId> = images.keys().copied().collect();
        let camera = &observed.cameras[&1];
        let mut pairs = Vec::new();
        for (i, &a) in ids.iter().enumerate() {
            for (j, &b) in ids.iter().enumerate().skip(i + 1) {
                let steps = (j - i).min(ids.len() - (j - i));
                if steps > RING_NEIGHBOURS {
                    continue;
                }
                let matches: Vec<(u32, u32)> = observed
                    .points3d
                    .values()
                    .filter_map(|p| {
                        let ea = p.track.iter().find(|el| el.image_id == a)?;
                        let eb = p.track.iter().find(|el| el.image_id == b)?;
                        Some((ea.point2d_idx, eb.point2d_idx))
                    })
                    .collect();
                if matches.len() < 15 {
                    continue;
                }
                let (inlier_matches, geometry) = verify_matches(
                    camera,
                    &images[&a].keypoints,
                    camera,
                    &images[&b].keypoints,
                    &matches,
                    &TwoViewOptions::default(),
                )
                .unwrap();
                pairs.push(VerifiedPair {
                    image_id1: a,
                    image_id2: b,
                    num_raw_matches: matches.len(),
                    inlier_matches,
                    geometry,
                });
            }
        }
        (observed.cameras.clone(), images, pairs)
    }

    #[test]
    fn registers_every_synthetic_image_accurately() {
        let scene = scene();
        let (cameras, images, pairs) = inputs(&scene);
        let options = MapperOptions::default();
        let (recon, report) = reconstruct(&cameras, &images, &pairs, &options).unwrap();
        assert_eq!(report.num_registered, 16, "{:?}", report.unregistered);
        assert!(report.unregistered.is_empty());
        let errors = pose_errors(&recon, &scene.truth).unwrap();
        let (rot, centre) = (errors.max_rotation_error_deg(), errors.max_relative_centre_error());
        assert!(rot < MAX_ROTATION_ERROR_DEG, "max rotation error {rot} deg");
        assert!(centre < MAX_RELATIVE_CENTRE_ERROR, "max centre error {centre}");
        assert!(report.mean_reprojection_error_px < 1.0, "{report:?}");
        // Most true points are reconstructed; outlier observations are filtered.
        assert!(report.num_points > scene.truth.points3d.len() * 8 / 10, "{} points", report.num_points);
        eprintln!("mapper synthetic: {report:?}; median rotation error {:.4} deg, max {rot:.4} deg, max centre error {centre:.5}", errors.median_rotation_error_deg());
        // The same seed gives the same model.
        let (again, _) = reconstruct(&cameras, &images, &pairs, &options).unwrap();
        assert_eq!(again, recon);
    }

    /// Images 1..16 of the ring as an open chain (the pairs that close the
    /// ring dropped) with one weak link: across 8 | 9 only the pairs 8-9 and
    /// 8-10 remain, `link` giving each pair's matches (20 of them), as a wide
    /// gap between photos leaves few. Every point is seen from every image
    /// here, so each image past the link sees the same ~40 linked points;
    /// the tests ask PnP for [`WEAK_LINK_MIN_INLIERS`] so that no single
    /// image can register across it, while the 8 images past it together
    /// share ~320 observations of those points with the model.
    fn weakly_linked_chain(
        pairs: Vec<VerifiedPair>,
        link: &dyn Fn(&VerifiedPair) -> Vec<(u32, u32)>,
    ) -> Vec<VerifiedPair> {
        pairs
            .into_iter()
            .filter(|p| p.image_id2 - p.image_id1 <= RING_NEIGHBOURS as u32)
            .filter_map(|mut p| match (p.image_id1, p.image_id2) {
                (a, b) if a > LINK || b <= LINK => Some(p),
                (LINK, b) if b <= LINK + 2 => {
                    p.inlier_matches = link(&p);
                    Some(p)
                }
                _ => None,
            })
            .collect()
    }

    const LINK: ImageId = 8;
    const LINK_MATCHES: usize = 20;
    /// Above the ~40 points a far image sees through the link, far below the
    /// ~450 an image sees of a model that has its neighbours.
    const WEAK_LINK_MIN_INLIERS: usize = 60;

    fn weak_link_options() -> MapperOptions {
        MapperOptions { abs_pose_min_num_inliers: WEAK_LINK_MIN_INLIERS, ..Default::default() }
    }

    /// The first 20 verified matches of 8-9, the next 20 of 8-10 (other points).
    fn true_link(p: &VerifiedPair) -> Vec<(u32, u32)> {
        let skip = if p.image_id2 == LINK + 1 { 0 } else { LINK_MATCHES };
        p.inlier_matches.iter().skip(skip).take(LINK_MATCHES).copied().collect()
    }

    #[test]
    fn a_weakly_linked_stretch_joins_the_model_as_a_whole() {
        let scene = scene();
        let (cameras, images, pairs) = inputs(&scene);
        let chain = weakly_linked_chain(pairs, &true_link);
        let options = weak_link_options();
        let (recon, report) = reconstruct(&cameras, &images, &chain, &options).unwrap();
        // Image by image the mapper stops at the link with half the chain.
        assert_eq!(report.num_registered, 16, "{:?}", report.unregistered);
        assert_eq!(report.num_merged_models, 1);
        let errors = pose_errors(&recon, &scene.truth).unwrap();
        let (rot, centre) = (errors.max_rotation_error_deg(), errors.max_relative_centre_error());
        eprintln!("weakly linked chain: {report:?}; max rotation error {rot:.4} deg, max centre error {centre:.5}");
        assert!(rot < MAX_ROTATION_ERROR_DEG, "max rotation error {rot} deg");
        assert!(centre < MAX_RELATIVE_CENTRE_ERROR, "max centre error {centre}");
        assert!(report.mean_reprojection_error_px < 1.0, "{report:?}");
        let (again, _) = reconstruct(&cameras, &images, &chain, &options).unwrap();
        assert_eq!(again, recon);
    }

    #[test]
    fn a_stretch_linked_only_by_wrong_matches_stays_apart() {
        let scene = scene();
        let (cameras, images, pairs) = inputs(&scene);
        // As many links, but each 8-side keypoint matched to the wrong keypoint of the far image.
        let wrong = |p: &VerifiedPair| -> Vec<(u32, u32)> {
            let right = true_link(p);
            (0..right.len()).map(|k| (right[k].0, right[(k + 7) % right.len()].1)).collect()
        };
        let chain = weakly_linked_chain(pairs, &wrong);
        let (recon, report) = reconstruct(&cameras, &images, &chain, &weak_link_options()).unwrap();
        assert_eq!(report.num_merged_models, 0, "{report:?}");
        assert_eq!(report.num_registered, 8, "{:?}", report.unregistered);
        let errors = pose_errors(&recon, &scene.truth).unwrap();
        assert!(errors.max_rotation_error_deg() < MAX_ROTATION_ERROR_DEG, "{}", errors.max_rotation_error_deg());
    }

    #[test]
    fn an_image_without_matches_is_listed_with_a_reason() {
        let scene = scene();
        let (cameras, mut images, pairs) = inputs(&scene);
        images.insert(
            99,
            MapperImage {
                name: "stray.png".into(),
                camera_id: 1,
                keypoints: vec![Vector2::new(10.0, 10.0)],
                colors: Vec::new(),
            },
        );
        let (recon, report) = reconstruct(&cameras, &images, &pairs, &MapperOptions::default()).unwrap();
        assert!(!recon.images.contains_key(&99));
        assert!(
            report.unregistered.get(&99).is_some_and(|reason| reason.contains("points of the model")),
            "{:?}",
            report.unregistered
        );
        assert_eq!(report.num_registered, 16);
    }

    #[test]
    fn the_principal_point_is_refined_only_where_the_data_constrain_it() {
        let scene = scene();
        let (cameras, images, pairs) = inputs(&scene);
        // 16 photos all round, points over most of the image, the true point
        // at the centre where the camera holds it: refining it buys nothing,
        // so the finished model keeps it there.
        let (recon, report) = reconstruct(&cameras, &images, &pairs, &MapperOptions::default()).unwrap();
        let choice = &report.principal_points[&1];
        eprintln!("true point at the centre: {}", choice.reason);
        assert!(!choice.refined && choice.reason.contains("lowered the reprojection cost by only"), "{choice:?}");
        assert_eq!(recon.cameras[&1].principal_point(), cameras[&1].principal_point());
        assert!(report.reliability.is_reliable(), "{:?}", report.reliability);
        let rot = pose_errors(&recon, &scene.truth).unwrap().max_rotation_error_deg();
        assert!(rot < MAX_ROTATION_ERROR_DEG, "max rotation error {rot} deg");
        // The same photos from a camera whose true point is 20 px right of and
        // 14 px above the centre the mapper is given: refined, and found.
        let truth_camera = Camera::new(CameraModel::SimplePinhole, 640, 480, vec![500.0, 340.0, 226.0]).unwrap();
        let off = synthetic_scene(&SyntheticSceneOptions { camera: truth_camera.clone(), ..scene_options() }).unwrap();
        let (_, off_images, off_pairs) = build_inputs(&off);
        let (recon, report) = reconstruct(&cameras, &off_images, &off_pairs, &MapperOptions::default()).unwrap();
        let choice = &report.principal_points[&1];
        eprintln!("true point off the centre: {}", choice.reason);
        assert!(choice.refined && choice.reason.contains("lowered the reprojection cost by"), "{choice:?}");
        let pp = recon.cameras[&1].principal_point();
        assert!((pp - truth_camera.principal_point()).norm() < 2.0, "{pp} against (340, 226)");
        let rot = pose_errors(&recon, &off.truth).unwrap().max_rotation_error_deg();
        assert!(rot < MAX_ROTATION_ERROR_DEG, "max rotation error {rot} deg");
        // Held fixed there, the poses pay for it.
        let fixed = MapperOptions { principal_point: PrincipalPointMode::Fixed, ..Default::default() };
        let (held, _) = reconstruct(&cameras, &off_images, &off_pairs, &fixed).unwrap();
        let held_rot = pose_errors(&held, &off.truth).unwrap().max_rotation_error_deg();
        eprintln!("max rotation error: refined {rot:.4} deg, held at the centre {held_rot:.4} deg");
        assert!(held_rot > rot, "fixed {held_rot} deg, refined {rot} deg");
        // With more photos asked for than there are, it stays where it was.
        let options = MapperOptions { principal_point_min_images: 17, ..Default::default() };
        let (recon, report) = reconstruct(&cameras, &images, &pairs, &options).unwrap();
        let choice = &report.principal_points[&1];
        assert!(!choice.refined && choice.reason.contains("16 registered photos"), "{choice:?}");
        assert_eq!(recon.cameras[&1].principal_point(), cameras[&1].principal_point());
        let options = MapperOptions { principal_point_min_view_spread_deg: 181.0, ..Default::default() };
        let (_, report) = reconstruct(&cameras, &images, &pairs, &options).unwrap();
        assert!(report.principal_points[&1].reason.contains("viewing directions"), "{:?}", report.principal_points);
    }

    #[test]
    fn no_usable_pair_means_an_empty_model_and_every_image_explained() {
        let scene = scene();
        let (cameras, images, _) = inputs(&scene);
        let (recon, report) = reconstruct(&cameras, &images, &[], &MapperOptions::default()).unwrap();
        assert!(recon.images.is_empty());
        assert_eq!(report.unregistered.len(), images.len());
        let bad = MapperOptions { abs_pose_max_error_px: 0.0, ..Default::default() };
        assert!(reconstruct(&cameras, &images, &[], &bad).is_err());
    }
}
