//! The per-pair stage (matching and two-view verification) cut into
//! batches that a pool of workers can share. The session that reconstructs
//! plans the pairs ([`Session::plan_pairs`]); a [`PairWork`] (the pair list,
//! the cameras and each image's keypoints and descriptors) goes to every
//! worker once as bytes; each batch of pairs comes back as checked bytes
//! ([`PairWork::run`]), is stored by its place in the pair list, and the
//! mapper then takes all of them in that order
//! ([`Session::reconstruct_planned`]), so the model is the one
//! [`Session::reconstruct`] makes from the same photos, whichever worker
//! did which batch.

use std::collections::BTreeMap;

use nalgebra::{Isometry3, Matrix3, Quaternion, Translation3, UnitQuaternion, Vector2};

use super::entry_codec::{Reader, Writer};
use super::reconstruction::Progress;
use super::{Session, SessionModel};
use crate::error::{Error, Result};
use crate::estimators::two_view::{TwoViewConfiguration, TwoViewGeometry};
use crate::geometry::camera::CameraModel;
use crate::geometry::reconstruction::{CameraId, ImageId};
use crate::geometry::Camera;
use crate::sfm::matching::{ImageFeatures, PairMatchingOptions, VerifiedPair};
use crate::sfm::pipeline::{match_and_verify_observed, select_image_pairs, Observer, PipelineOptions};

const WORK_MAGIC: &[u8; 8] = b"I3DPWRK1";
const RESULT_MAGIC: &[u8; 8] = b"I3DPRES1";

fn damaged(what: &str) -> Error {
    Error::InvalidInput { detail: format!("pair work message: {what}") }
}

/// What a worker needs to match and verify any of the planned pairs.
#[derive(Debug, Clone)]
pub struct PairWork {
    cameras: BTreeMap<CameraId, Camera>,
    features: BTreeMap<ImageId, ImageFeatures>,
    pairs: Vec<(ImageId, ImageId)>,
    matching: PairMatchingOptions,
}

/// The planned pairs and the results that have come back so far.
#[derive(Debug)]
pub(super) struct PairPlan {
    work: PairWork,
    options: PipelineOptions,
    results: Vec<Option<VerifiedPair>>,
}

/// Hears the matching and verification steps of one batch as counts of
/// newly finished pairs.
struct Steps<'a> {
    on_step: &'a mut dyn FnMut(&str, usize),
    last: BTreeMap<&'static str, usize>,
}

impl Observer for Steps<'_> {
    fn stage(&mut self, stage: crate::sfm::pipeline::Stage, done: usize, _total: usize) {
        let last = self.last.entry(stage.name()).or_insert(0);
        if done > *last {
            let delta = done - *last;
            *last = done;
            (self.on_step)(stage.name(), delta);
        }
    }
}

impl PairWork {
    pub fn pair_count(&self) -> usize {
        self.pairs.len()
    }

    /// The pair list and every image it names, as one message.
    pub fn to_bytes(&self) -> Vec<u8> {
        let size: usize = self.features.values().map(|f| f.descriptors.len() + f.keypoints.len() * 16 + 16).sum();
        let mut w = Writer(Vec::with_capacity(size + 64 + self.pairs.len() * 8));
        w.0.extend_from_slice(WORK_MAGIC);
        w.bytes(format!("{:?}", self.matching).as_bytes());
        w.u32(self.cameras.len() as u32);
        for (id, camera) in &self.cameras {
            w.u32(*id);
            w.u32(camera.model.id() as u32);
            w.u32(camera.width);
            w.u32(camera.height);
            w.u32(camera.params.len() as u32);
            camera.params.iter().for_each(|&p| w.f64(p));
            w.u32(camera.focal_is_prior as u32);
        }
        w.u32(self.features.len() as u32);
        for (id, f) in &self.features {
            w.u32(*id);
            w.u32(f.camera_id);
            w.u32(f.keypoints.len() as u32);
            for k in &f.keypoints {
                w.f64(k.x);
                w.f64(k.y);
            }
            w.bytes(&f.descriptors);
        }
        w.u32(self.pairs.len() as u32);
        for &(a, b) in &self.pairs {
            w.u32(a);
            w.u32(b);
        }
        w.0
    }

    /// Reads [`PairWork::to_bytes`]; `matching` must be the options the
    /// planning session used (they are compared, not sent).
    pub fn from_bytes(bytes: &[u8], matching: &PairMatchingOptions) -> Result<Self> {
        let mut r = Reader { bytes, at: 0 };
        if r.take(WORK_MAGIC.len())? != WORK_MAGIC {
            return Err(damaged("wrong magic or version"));
        }
        if r.bytes()? != format!("{matching:?}").as_bytes() {
            return Err(damaged("it was planned with other matching options than this worker's; reload the page so every worker runs the same version"));
        }
        let mut cameras = BTreeMap::new();
        for _ in 0..r.u32()? {
            let id = r.u32()?;
            let model = CameraModel::from_id(r.u32()? as i32).ok_or_else(|| damaged("unknown camera model"))?;
            let (width, height) = (r.u32()?, r.u32()?);
            let n = r.u32()? as usize;
            if n > 16 {
                return Err(damaged("a camera with too many parameters"));
            }
            let params = (0..n).map(|_| r.f64()).collect::<Result<Vec<f64>>>()?;
            let focal_is_prior = r.u32()? != 0;
            cameras.insert(id, Camera { model, width, height, params, focal_is_prior });
        }
        let mut features = BTreeMap::new();
        for _ in 0..r.u32()? {
            let id = r.u32()?;
            let camera_id = r.u32()?;
            let n = r.u32()? as usize;
            if n > bytes.len() / 16 {
                return Err(damaged("more keypoints than the message holds"));
            }
            let keypoints = (0..n).map(|_| Ok(Vector2::new(r.f64()?, r.f64()?))).collect::<Result<Vec<_>>>()?;
            let descriptors = r.bytes()?.to_vec();
            if descriptors.len() != n * crate::features::sift::DESCRIPTOR_LEN {
                return Err(damaged("descriptors and keypoints do not agree in number"));
            }
            if !cameras.contains_key(&camera_id) {
                return Err(damaged("an image names a camera the message does not hold"));
            }
            features.insert(id, ImageFeatures { camera_id, keypoints, descriptors });
        }
        let n = r.u32()? as usize;
        if n > bytes.len() / 8 {
            return Err(damaged("more pairs than the message holds"));
        }
        let pairs = (0..n).map(|_| Ok((r.u32()?, r.u32()?))).collect::<Result<Vec<_>>>()?;
        if r.at != bytes.len() {
            return Err(damaged("bytes left over at the end"));
        }
        if pairs.iter().any(|(a, b)| !features.contains_key(a) || !features.contains_key(b)) {
            return Err(damaged("a pair names an image the message does not hold"));
        }
        Ok(Self { cameras, features, pairs, matching: matching.clone() })
    }

    /// Matches and verifies pairs `start..end` of the list; `on_step` hears
    /// ("matching" | "verification", pairs just finished). Returns the
    /// results as a message for [`Session::add_pair_results`].
    pub fn run(&self, start: usize, end: usize, on_step: &mut dyn FnMut(&str, usize)) -> Result<Vec<u8>> {
        if start > end || end > self.pairs.len() {
            return Err(Error::InvalidInput {
                detail: format!("pairs {start}..{end} asked for, but {} are planned", self.pairs.len()),
            });
        }
        let mut steps = Steps { on_step, last: BTreeMap::new() };
        let verified = match_and_verify_observed(
            &self.cameras,
            &self.features,
            &self.pairs[start..end],
            &self.matching,
            // The caller's pool (one thread in the page's worker); a fixed 1 would build a pool per batch natively.
            0,
            &mut steps,
        )?;
        Ok(encode_results(start, &verified))
    }
}

fn write_matrix(w: &mut Writer, m: &Option<Matrix3<f64>>) {
    w.u32(m.is_some() as u32);
    if let Some(m) = m {
        m.iter().for_each(|&v| w.f64(v));
    }
}

fn read_flag(r: &mut Reader) -> Result<bool> {
    match r.u32()? {
        0 => Ok(false),
        1 => Ok(true),
        _ => Err(damaged("a flag that is neither 0 nor 1")),
    }
}

fn read_matrix(r: &mut Reader) -> Result<Option<Matrix3<f64>>> {
    if !read_flag(r)? {
        return Ok(None);
    }
    let mut values = [0.0; 9];
    for v in &mut values {
        *v = r.f64()?;
    }
    Ok(Some(Matrix3::from_column_slice(&values)))
}

const CONFIGURATIONS: [TwoViewConfiguration; 6] = [
    TwoViewConfiguration::Degenerate,
    TwoViewConfiguration::Calibrated,
    TwoViewConfiguration::Uncalibrated,
    TwoViewConfiguration::Planar,
    TwoViewConfiguration::PureRotation,
    TwoViewConfiguration::PlanarOrPureRotation,
];

/// Every field of each pair, bit for bit, so the mapper sees what it would
/// have computed itself.
fn encode_results(start: usize, verified: &[VerifiedPair]) -> Vec<u8> {
    let mut w = Writer(Vec::new());
    w.0.extend_from_slice(RESULT_MAGIC);
    w.u32(start as u32);
    w.u32(verified.len() as u32);
    for p in verified {
        let g = &p.geometry;
        w.u32(p.image_id1);
        w.u32(p.image_id2);
        w.u32(p.num_raw_matches as u32);
        w.u32(p.inlier_matches.len() as u32);
        for &(a, b) in &p.inlier_matches {
            w.u32(a);
            w.u32(b);
        }
        let configuration =
            CONFIGURATIONS.iter().position(|c| *c == g.configuration).expect("every configuration is listed");
        w.u32(configuration as u32);
        write_matrix(&mut w, &g.essential);
        write_matrix(&mut w, &g.fundamental);
        write_matrix(&mut w, &g.homography);
        for n in [g.num_inliers_e, g.num_inliers_f, g.num_inliers_h] {
            w.u32(n as u32);
        }
        w.bytes(&g.inlier_mask.iter().map(|&b| b as u8).collect::<Vec<u8>>());
        w.u32(g.cam2_from_cam1.is_some() as u32);
        if let Some(pose) = &g.cam2_from_cam1 {
            let q = pose.rotation.quaternion();
            [q.w, q.i, q.j, q.k].into_iter().for_each(|v| w.f64(v));
            pose.translation.vector.iter().for_each(|&v| w.f64(v));
        }
        w.u32(g.median_triangulation_angle_deg.is_some() as u32);
        if let Some(angle) = g.median_triangulation_angle_deg {
            w.f64(angle);
        }
    }
    w.0
}

fn decode_results(bytes: &[u8]) -> Result<(usize, Vec<VerifiedPair>)> {
    let mut r = Reader { bytes, at: 0 };
    if r.take(RESULT_MAGIC.len())? != RESULT_MAGIC {
        return Err(damaged("not a pair result (wrong magic or version)"));
    }
    let start = r.u32()? as usize;
    let count = r.u32()? as usize;
    let mut out = Vec::with_capacity(count.min(bytes.len() / 64));
    for _ in 0..count {
        let (image_id1, image_id2, num_raw_matches) = (r.u32()?, r.u32()?, r.u32()? as usize);
        let n = r.u32()? as usize;
        if n > bytes.len() / 8 {
            return Err(damaged("more inliers than the message holds"));
        }
        let inlier_matches = (0..n).map(|_| Ok((r.u32()?, r.u32()?))).collect::<Result<Vec<_>>>()?;
        let configuration =
            *CONFIGURATIONS.get(r.u32()? as usize).ok_or_else(|| damaged("unknown two-view configuration"))?;
        let (essential, fundamental, homography) = (read_matrix(&mut r)?, read_matrix(&mut r)?, read_matrix(&mut r)?);
        let (num_inliers_e, num_inliers_f, num_inliers_h) = (r.u32()? as usize, r.u32()? as usize, r.u32()? as usize);
        let mask = r.bytes()?;
        if mask.iter().any(|&b| b > 1) {
            return Err(damaged("an inlier mask that is not 0s and 1s"));
        }
        let inlier_mask = mask.iter().map(|&b| b == 1).collect();
        let cam2_from_cam1 = if read_flag(&mut r)? {
            let q = Quaternion::new(r.f64()?, r.f64()?, r.f64()?, r.f64()?);
            let t = Translation3::new(r.f64()?, r.f64()?, r.f64()?);
            Some(Isometry3::from_parts(t, UnitQuaternion::new_unchecked(q)))
        } else {
            None
        };
        let median_triangulation_angle_deg = if read_flag(&mut r)? { Some(r.f64()?) } else { None };
        let geometry = TwoViewGeometry {
            configuration,
            essential,
            fundamental,
            homography,
            num_inliers_e,
            num_inliers_f,
            num_inliers_h,
            inlier_mask,
            cam2_from_cam1,
            median_triangulation_angle_deg,
        };
        out.push(VerifiedPair { image_id1, image_id2, num_raw_matches, inlier_matches, geometry });
    }
    if r.at != bytes.len() {
        return Err(damaged("bytes left over at the end of a pair result"));
    }
    Ok((start, out))
}

impl Session {
    /// Chooses the pairs to match for the photos taken in so far, for a
    /// reconstruction with `options`, and keeps the plan; returns the work
    /// to hand to each worker (or to run here).
    pub fn plan_pairs(&mut self, options: &PipelineOptions) -> Result<&PairWork> {
        self.check_enough_photos()?;
        options.check()?;
        let (cameras, features, _) = self.sfm_inputs();
        let pairs = select_image_pairs(&features, &options.pairs, &options.retrieval);
        let results = (0..pairs.len()).map(|_| None).collect();
        let work = PairWork { cameras, features, pairs, matching: options.matching.clone() };
        self.plan = Some(PairPlan { work, options: options.clone(), results });
        Ok(&self.plan.as_ref().expect("just set").work)
    }

    /// The planned work, if pairs were planned and not yet mapped.
    pub fn pair_work(&self) -> Option<&PairWork> {
        self.plan.as_ref().map(|p| &p.work)
    }

    /// Takes in one batch of results ([`PairWork::run`]); returns how many
    /// of the planned pairs have results now. A batch that does not fit the
    /// plan is an error and changes nothing.
    pub fn add_pair_results(&mut self, bytes: &[u8]) -> Result<usize> {
        let plan = self
            .plan
            .as_mut()
            .ok_or_else(|| Error::InvalidInput { detail: "pair results arrived, but no pairs are planned".into() })?;
        let (start, verified) = decode_results(bytes)?;
        let fits = start + verified.len() <= plan.work.pairs.len()
            && verified.iter().enumerate().all(|(k, p)| plan.work.pairs[start + k] == (p.image_id1, p.image_id2));
        if !fits {
            return Err(damaged("a batch of results does not fit the planned pairs"));
        }
        for (k, pair) in verified.into_iter().enumerate() {
            plan.results[start + k] = Some(pair);
        }
        Ok(plan.results.iter().filter(|r| r.is_some()).count())
    }

    /// The mapper on the planned pairs once every one has its result;
    /// the plan is used up.
    pub fn reconstruct_planned(&mut self, progress: &mut dyn Progress) -> Result<&SessionModel> {
        let plan = self.plan.as_ref().ok_or_else(|| Error::InvalidInput {
            detail: "no pairs are planned: plan the pairs before reconstructing from them".into(),
        })?;
        let missing = plan.results.iter().filter(|r| r.is_none()).count();
        if missing > 0 {
            return Err(Error::InvalidInput {
                detail: format!("{missing} of {} planned pairs have no result yet", plan.results.len()),
            });
        }
        let plan = self.plan.take().expect("checked above");
        let verified: Vec<VerifiedPair> = plan.results.into_iter().flatten().collect();
        let num_features = plan.work.features.iter().map(|(id, f)| (*id, f.keypoints.len())).collect();
        let num_pairs = plan.work.pairs.len();
        drop(plan.work);
        self.reconstruct_from_verified(&plan.options, verified, num_features, num_pairs, progress)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Reconstruction;

    struct Quiet;
    impl Progress for Quiet {
        fn stage(&mut self, _stage: &str, _done: usize, _total: usize) {}
        fn model(&mut self, _model: &Reconstruction, _newest: Option<ImageId>) {}
    }

    /// Small renders of the textured scene: quick to match; too few
    /// features for the mapper to keep a model, which is fine here, since
    /// what is compared is everything the mapper is given and gives back.
    fn session(views: usize) -> Session {
        let scene = crate::synthetic::render::render_textured_scene(&crate::synthetic::render::RenderOptions {
            num_views: views,
            ..Default::default()
        })
        .unwrap();
        let mut session = Session::new();
        for view in scene.views {
            session.add_decoded(&view.name, view.image);
        }
        session
    }

    /// A second session with the same photos, without finding their features again.
    fn same_photos(session: &Session) -> Session {
        let mut other = Session::new();
        for entry in session.images() {
            other.add_entry(entry.clone());
        }
        other
    }

    #[test]
    fn batches_on_other_workers_in_any_order_give_the_single_worker_model() {
        let options = PipelineOptions::default();
        let mut single = session(10);
        let mut primary = same_photos(&single);
        let expected = single.reconstruct(&options, &mut Quiet).unwrap().clone();
        assert!(expected.report.num_verified_pairs >= 5, "{} verified pairs", expected.report.num_verified_pairs);
        assert!(!expected.unregistered.is_empty() || expected.recon.images.len() >= 3);
        // Every pair matched and verified in one call, for comparison bit for bit.
        let (cameras, features, _) = single.sfm_inputs();
        let pairs = select_image_pairs(&features, &options.pairs, &options.retrieval);
        let direct = encode_results(
            0,
            &match_and_verify_observed(&cameras, &features, &pairs, &options.matching, 1, &mut ()).unwrap(),
        );
        let bytes = primary.plan_pairs(&options).unwrap().to_bytes();
        let total = primary.pair_work().unwrap().pair_count();
        assert_eq!(total, 45, "all pairs of 10 photos");
        // Two "workers", each with its own copy of the work; batches of 10
        // come back in reverse order.
        let workers = [
            PairWork::from_bytes(&bytes, &options.matching).unwrap(),
            PairWork::from_bytes(&bytes, &options.matching).unwrap(),
        ];
        let mut steps = BTreeMap::<String, usize>::new();
        let starts: Vec<usize> = (0..total).step_by(10).collect();
        let mut batches = Vec::new();
        for (k, &start) in starts.iter().enumerate() {
            let end = (start + 10).min(total);
            batches.push(
                workers[k % 2]
                    .run(start, end, &mut |stage, n| *steps.entry(stage.to_string()).or_default() += n)
                    .unwrap(),
            );
        }
        assert_eq!(steps.get("matching"), Some(&total));
        assert_eq!(steps.get("verification"), Some(&total));
        assert!(primary.reconstruct_planned(&mut Quiet).is_err(), "nothing has come back yet");
        for (k, batch) in batches.iter().enumerate().rev() {
            assert!(primary.add_pair_results(&batch[..batch.len() - 1]).is_err(), "a cut batch is refused");
            let have = primary.add_pair_results(batch).unwrap();
            assert_eq!(have, total - starts[k]);
        }
        // A batch put at another place in the list is refused.
        let mut moved = batches[0].clone();
        moved[8..12].copy_from_slice(&5u32.to_le_bytes());
        assert!(primary.add_pair_results(&moved).is_err());
        let stored: Vec<VerifiedPair> = primary.plan.as_ref().unwrap().results.iter().flatten().cloned().collect();
        assert_eq!(encode_results(0, &stored), direct, "the mapper is given what one call would have given it");
        let got = primary.reconstruct_planned(&mut Quiet).unwrap();
        assert_eq!(got.recon, expected.recon, "the same photos give the same model");
        assert_eq!(got.report, expected.report);
        assert_eq!(got.unregistered, expected.unregistered);
        assert!(primary.pair_work().is_none(), "the plan is used up");
    }

    #[test]
    fn work_planned_with_other_options_or_damaged_is_refused() {
        let mut primary = session(3);
        let options = PipelineOptions::default();
        let bytes = primary.plan_pairs(&options).unwrap().to_bytes();
        let mut other = options.matching.clone();
        other.two_view.max_error_px += 1.0;
        assert!(PairWork::from_bytes(&bytes, &other).is_err());
        for cut in [0, 9, bytes.len() / 2, bytes.len() - 1] {
            assert!(PairWork::from_bytes(&bytes[..cut], &options.matching).is_err(), "cut at {cut}");
        }
        let work = PairWork::from_bytes(&bytes, &options.matching).unwrap();
        assert!(work.run(2, 4, &mut |_, _| {}).is_err(), "3 photos have 3 pairs");
    }
}
