//! The session's sparse reconstruction: the accepted photos' features and
//! shared cameras as the SfM pipeline takes them, the run itself with
//! progress per stage and the model after each registration, and the
//! exports a front end offers for download (COLMAP model as a ZIP, PLY,
//! transforms.json, report.json). No clocks or files here: the front end
//! times and saves.

use std::collections::BTreeMap;

use nalgebra::Vector2;

use super::protocol::Summary;
use super::{CameraSharing, Session};
use crate::error::{Error, Result};
use crate::geometry::camera::CameraModel;
use crate::geometry::reconstruction::{CameraId, ImageId};
use crate::geometry::{Camera, Reconstruction};
use crate::io::colmap::{write_binary, write_text};
use crate::io::gltf::{write_glb_points, GltfCamera};
use crate::io::json::Json;
use crate::io::ply::{points_of, write_ply, OrientedPoint};
use crate::io::transforms_json::write_transforms_json;
use crate::io::zip::write_zip;
use crate::sfm::mapper::MapperImage;
use crate::sfm::mapper::MapperReport;
use crate::sfm::matching::{ImageFeatures, VerifiedPair};
use crate::sfm::pipeline::{
    map_models, reconstruct_from_features, Observer, PipelineOptions, PipelineReport, PipelineResult, Stage,
};

/// What a front end hears while a reconstruction runs.
pub trait Progress {
    /// `done` of `total` units of `stage` ("features", "matching",
    /// "verification", "registration", "bundle-adjustment").
    fn stage(&mut self, stage: &str, done: usize, total: usize);
    /// The model so far, after an image registered (`newest`) or a global
    /// bundle adjustment (`None`).
    fn model(&mut self, model: &Reconstruction, newest: Option<ImageId>);
    /// Model `index` (from 0) starts on the photos the earlier ones left over.
    fn new_model(&mut self, _index: usize) {}
}

/// A finished reconstruction.
#[derive(Debug, Clone)]
pub struct SessionModel {
    /// The largest model; image ids are session indices plus one.
    pub recon: Reconstruction,
    /// Further models when the photos fell into groups that do not overlap.
    pub other_models: Vec<Reconstruction>,
    /// Every accepted photo that is in no model, with the reason.
    pub unregistered: Vec<(String, String)>,
    pub report: PipelineReport,
}

const NO_MODEL: &str = "there is no reconstruction yet: add photos and press Reconstruct first";

struct Bridge<'a> {
    progress: &'a mut dyn Progress,
    registered: std::collections::BTreeSet<ImageId>,
}

impl Observer for Bridge<'_> {
    fn stage(&mut self, stage: Stage, done: usize, total: usize) {
        self.progress.stage(stage.name(), done, total);
    }

    fn model(&mut self, model: &Reconstruction) {
        let newest = model.images.keys().copied().find(|id| !self.registered.contains(id));
        self.registered = model.images.keys().copied().collect();
        self.progress.model(model, newest);
    }

    fn new_model(&mut self, index: usize) {
        self.registered.clear();
        self.progress.new_model(index);
    }
}

impl Session {
    /// The SfM inputs for the accepted photos: one SIMPLE_RADIAL camera (or
    /// [`super::SessionOptions::camera_model`]) per distinct
    /// [`super::ImageEntry::camera_key`] (focal from EXIF, or a prior the
    /// bundle adjustment refines), or as [`super::SessionOptions::cameras`]
    /// says otherwise; features and keypoint colours.
    pub fn sfm_inputs(
        &self,
    ) -> (BTreeMap<CameraId, Camera>, BTreeMap<ImageId, ImageFeatures>, BTreeMap<ImageId, MapperImage>) {
        self.inputs(true)
    }

    /// [`Session::sfm_inputs`] without the descriptors: what the mapper needs.
    fn mapper_inputs(&self) -> (BTreeMap<CameraId, Camera>, BTreeMap<ImageId, MapperImage>) {
        let (cameras, _, images) = self.inputs(false);
        (cameras, images)
    }

    fn inputs(
        &self,
        with_features: bool,
    ) -> (BTreeMap<CameraId, Camera>, BTreeMap<ImageId, ImageFeatures>, BTreeMap<ImageId, MapperImage>) {
        let mut camera_of_key: BTreeMap<&str, CameraId> = BTreeMap::new();
        let mut cameras = BTreeMap::new();
        let mut features = BTreeMap::new();
        let mut images = BTreeMap::new();
        for (i, entry) in self.images.iter().enumerate() {
            let image_id = i as ImageId + 1;
            let next = cameras.len() as CameraId + 1;
            let camera_id = match self.options.cameras {
                CameraSharing::ByKey => *camera_of_key.entry(entry.camera_key.as_str()).or_insert(next),
                CameraSharing::Single => 1,
                CameraSharing::PerPhoto => next,
            };
            let (w, h) = entry.working_size;
            cameras.entry(camera_id).or_insert_with(|| {
                let camera = Camera {
                    model: CameraModel::SimpleRadial,
                    width: w,
                    height: h,
                    params: vec![entry.focal.focal_px, w as f64 / 2.0, h as f64 / 2.0, 0.0],
                    focal_is_prior: entry.focal.is_guess(),
                };
                match self.options.camera_model {
                    Some(model) => with_model(&camera, model),
                    None => camera,
                }
            });
            let keypoints: Vec<Vector2<f64>> =
                entry.features.keypoints.iter().map(|k| Vector2::new(k.x as f64, k.y as f64)).collect();
            images.insert(
                image_id,
                MapperImage {
                    name: entry.name.clone(),
                    camera_id,
                    keypoints: keypoints.clone(),
                    colors: entry.keypoint_colors.clone(),
                },
            );
            if with_features {
                features.insert(
                    image_id,
                    ImageFeatures { camera_id, keypoints, descriptors: entry.features.descriptors.clone() },
                );
            }
        }
        (cameras, features, images)
    }

    pub(super) fn check_enough_photos(&self) -> Result<()> {
        if self.images.len() < 2 {
            return Err(Error::InvalidInput {
                detail: format!(
                    "{} photo{} loaded; a reconstruction needs at least two overlapping photos of the same thing (20 or more, walking around it, works best)",
                    self.images.len(),
                    if self.images.len() == 1 { " is" } else { "s are" }
                ),
            });
        }
        Ok(())
    }

    /// Runs the sparse pipeline on every accepted photo. Needs two; photos
    /// that do not register are listed with the reason, not an error.
    pub fn reconstruct(&mut self, options: &PipelineOptions, progress: &mut dyn Progress) -> Result<&SessionModel> {
        self.check_enough_photos()?;
        let (cameras, features, images) = self.sfm_inputs();
        let mut bridge = Bridge { progress, registered: Default::default() };
        let result = reconstruct_from_features(&cameras, &features, &images, options, &mut bridge)?;
        drop(features);
        Ok(self.keep_result(&cameras, &images, result))
    }

    /// The mapper (every model) on pairs matched and verified elsewhere, in
    /// the planned order; the report as [`reconstruct_from_features`] makes it.
    pub(super) fn reconstruct_from_verified(
        &mut self,
        options: &PipelineOptions,
        verified: Vec<VerifiedPair>,
        num_features: BTreeMap<ImageId, usize>,
        num_pairs: usize,
        progress: &mut dyn Progress,
    ) -> Result<&SessionModel> {
        self.check_enough_photos()?;
        let (cameras, images) = self.mapper_inputs();
        let mut bridge = Bridge { progress, registered: Default::default() };
        let (models, reports, unregistered, focal_estimates) =
            map_models(&cameras, &images, &verified, options, &mut bridge)?;
        let report = PipelineReport {
            num_features,
            num_pairs,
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
        Ok(self.keep_result(&cameras, &images, PipelineResult { models, report }))
    }

    fn keep_result(
        &mut self,
        cameras: &BTreeMap<CameraId, Camera>,
        images: &BTreeMap<ImageId, MapperImage>,
        result: PipelineResult,
    ) -> &SessionModel {
        let mut models = result.models.into_iter();
        let recon = models.next().unwrap_or_else(|| Reconstruction { cameras: cameras.clone(), ..Default::default() });
        let other_models: Vec<Reconstruction> = models.collect();
        let in_a_model =
            |id: &ImageId| recon.images.contains_key(id) || other_models.iter().any(|m| m.images.contains_key(id));
        let report = &result.report;
        let fallback = if recon.images.is_empty() {
            format!("no model could start: {} of {} photo pairs passed the two-view check; take photos that overlap more, with texture", report.num_verified_pairs, report.num_pairs)
        } else {
            "it shares too few features with the other photos".to_string()
        };
        let unregistered = images
            .iter()
            .filter(|(id, _)| !in_a_model(id))
            .map(|(id, image)| {
                let reason = report.unregistered.get(id).cloned().unwrap_or_else(|| fallback.clone());
                (image.name.clone(), reason)
            })
            .collect();
        self.model = Some(SessionModel { recon, other_models, unregistered, report: result.report });
        self.model.as_ref().expect("just set")
    }

    pub fn model(&self) -> Option<&SessionModel> {
        self.model.as_ref()
    }

    /// The last reconstruction in a few figures, with whether it is to be
    /// trusted: what the page says when it is done.
    pub fn summary(&self) -> Result<Summary> {
        let model = self.require_model()?;
        let reliability = &model.report.mapper.reliability;
        Ok(Summary {
            images: self.images.len(),
            registered: model.recon.images.len(),
            points: model.recon.points3d.len(),
            models: 1 + model.other_models.len(),
            unregistered: model.unregistered.clone(),
            reasons: reliability.reasons.clone(),
            reliability: reliability.message(),
        })
    }

    pub(super) fn require_model(&self) -> Result<&SessionModel> {
        self.model.as_ref().ok_or_else(|| Error::InvalidInput { detail: NO_MODEL.into() })
    }

    /// The COLMAP model (text and binary) of every model, in a ZIP:
    /// `sparse/0/cameras.txt` ... as COLMAP's mapper lays them out.
    pub fn export_colmap_zip(&self) -> Result<Vec<u8>> {
        let model = self.require_model()?;
        let mut files = Vec::new();
        for (k, recon) in std::iter::once(&model.recon).chain(&model.other_models).enumerate() {
            let text = write_text(recon)?;
            let binary = write_binary(recon)?;
            let dir = format!("sparse/{k}");
            files.push((format!("{dir}/cameras.txt"), text.cameras.into_bytes()));
            files.push((format!("{dir}/images.txt"), text.images.into_bytes()));
            files.push((format!("{dir}/points3D.txt"), text.points3d.into_bytes()));
            files.push((format!("{dir}/cameras.bin"), binary.cameras));
            files.push((format!("{dir}/images.bin"), binary.images));
            files.push((format!("{dir}/points3D.bin"), binary.points3d));
        }
        files.push(("report.json".into(), self.report_json()?.into_bytes()));
        write_zip(&files)
    }

    /// The largest model's points with colours, binary PLY.
    pub fn export_ply(&self) -> Result<Vec<u8>> {
        Ok(write_ply(&points_of(&self.require_model()?.recon)))
    }

    /// The largest model as glTF 2.0 binary: the points (normals face the
    /// cameras that saw them) and one perspective camera per photo, for
    /// Blender, three.js or any glTF viewer.
    pub fn export_glb(&self) -> Result<Vec<u8>> {
        let recon = &self.require_model()?.recon;
        let points: Vec<OrientedPoint> = recon
            .points3d
            .values()
            .map(|p| {
                let towards: nalgebra::Vector3<f64> = p
                    .track
                    .iter()
                    .filter_map(|el| recon.images.get(&el.image_id))
                    .map(|im| (im.centre_in_world() - p.xyz).normalize())
                    .sum();
                let n = towards.try_normalize(1e-12).unwrap_or_else(nalgebra::Vector3::z);
                OrientedPoint {
                    xyz: [p.xyz.x as f32, p.xyz.y as f32, p.xyz.z as f32],
                    normal: [n.x as f32, n.y as f32, n.z as f32],
                    rgb: p.rgb,
                }
            })
            .collect();
        let cameras: Vec<GltfCamera> = recon
            .images
            .values()
            .filter_map(|im| {
                Some(GltfCamera {
                    name: im.name.clone(),
                    camera: recon.cameras.get(&im.camera_id)?.clone(),
                    cam_from_world: im.cam_from_world,
                })
            })
            .collect();
        write_glb_points(&points, &cameras)
    }

    /// The largest model's cameras as an instant-ngp / nerfstudio transforms.json.
    pub fn export_transforms_json(&self) -> Result<String> {
        write_transforms_json(&self.require_model()?.recon, "images/")
    }

    /// What was registered, what was not and why, and the sizes.
    pub fn report_json(&self) -> Result<String> {
        Ok(self.report()?.to_pretty_string())
    }

    /// [`Session::report_json`] as a JSON value, for a front end to add its
    /// own entries (the CLI adds its clock).
    pub fn report(&self) -> Result<Json> {
        let model = self.require_model()?;
        let recon = &model.recon;
        let observations = recon.points3d.values().map(|p| p.track.len()).sum::<usize>().max(1);
        let mean_error =
            recon.points3d.values().map(|p| p.error * p.track.len() as f64).sum::<f64>() / observations as f64;
        let json = Json::object([
            ("images", Json::Number(self.images.len() as f64)),
            ("files_skipped", Json::Number(self.rejected.len() as f64)),
            ("registered_images", Json::Number(recon.images.len() as f64)),
            ("points", Json::Number(recon.points3d.len() as f64)),
            ("mean_reprojection_error_px", Json::Number(mean_error)),
            ("models", Json::Number(1.0 + model.other_models.len() as f64)),
            (
                "model_sizes",
                Json::Array(
                    std::iter::once(&model.recon)
                        .chain(&model.other_models)
                        .map(|m| Json::Number(m.images.len() as f64))
                        .collect(),
                ),
            ),
            ("pairs", Json::Number(model.report.num_pairs as f64)),
            ("verified_pairs", Json::Number(model.report.num_verified_pairs as f64)),
            (
                // Whether the model passed the sanity checks (`sfm::sanity`); when not, `message` is for the page.
                "reliability",
                Json::object([
                    ("reliable", Json::Bool(model.report.mapper.reliability.is_reliable())),
                    ("message", Json::String(model.report.mapper.reliability.message())),
                    (
                        "reasons",
                        Json::Array(
                            model.report.mapper.reliability.reasons.iter().map(|r| Json::String(r.clone())).collect(),
                        ),
                    ),
                ]),
            ),
            (
                "intrinsics",
                Json::Array(
                    recon
                        .cameras
                        .iter()
                        .filter(|(id, _)| recon.images.values().any(|im| im.camera_id == **id))
                        .map(|(id, camera)| {
                            let pp = model.report.mapper.principal_points.get(id);
                            let focal = model.report.focal_estimates.get(id);
                            Json::object([
                                ("camera", Json::Number(f64::from(*id))),
                                ("focal_px", Json::Number(camera.focal_px())),
                                ("focal_from_data", Json::Bool(focal.is_some_and(|f| f.adopted))),
                                ("focal_reason", Json::String(focal.map(|f| f.reason.clone()).unwrap_or_default())),
                                ("principal_point_refined", Json::Bool(pp.is_some_and(|c| c.refined))),
                                (
                                    "principal_point_reason",
                                    Json::String(pp.map(|c| c.reason.clone()).unwrap_or_default()),
                                ),
                            ])
                        })
                        .collect(),
                ),
            ),
            (
                "unregistered",
                Json::Array(
                    model
                        .unregistered
                        .iter()
                        .map(|(name, why)| {
                            Json::object([("image", Json::String(name.clone())), ("reason", Json::String(why.clone()))])
                        })
                        .collect(),
                ),
            ),
            (
                "skipped",
                Json::Array(
                    self.rejected
                        .iter()
                        .map(|(name, err)| {
                            Json::object([
                                ("image", Json::String(name.clone())),
                                ("reason", Json::String(err.to_string())),
                            ])
                        })
                        .collect(),
                ),
            ),
        ]);
        Ok(json)
    }
}

/// The same camera in another model, keeping focal length and principal
/// point; new distortion terms start at zero.
fn with_model(camera: &Camera, model: CameraModel) -> Camera {
    let f = camera.focal_px();
    let (cx, cy) = match camera.model {
        CameraModel::SimplePinhole | CameraModel::SimpleRadial | CameraModel::Radial => {
            (camera.params[1], camera.params[2])
        }
        CameraModel::Pinhole | CameraModel::Opencv => (camera.params[2], camera.params[3]),
    };
    let params = match model {
        CameraModel::SimplePinhole => vec![f, cx, cy],
        CameraModel::Pinhole => vec![f, f, cx, cy],
        CameraModel::SimpleRadial => vec![f, cx, cy, 0.0],
        CameraModel::Radial => vec![f, cx, cy, 0.0, 0.0],
        CameraModel::Opencv => vec![f, f, cx, cy, 0.0, 0.0, 0.0, 0.0],
    };
    Camera { model, params, ..camera.clone() }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::io::zip::read_stored_zip;
    use crate::session::protocol::ToJson;
    use crate::synthetic::render::demo_sample;

    #[derive(Default)]
    pub(crate) struct Recorder {
        stages: Vec<String>,
        models: Vec<(usize, Option<ImageId>)>,
    }

    /// The built-in sample through the page's session (its PNGs one by
    /// one, and a file that is not a photo), reconstructed with the default
    /// pipeline and a recorder of its progress.
    pub(crate) struct SampleRun {
        pub session: Session,
        pub recorder: Recorder,
        /// Photos the session took in.
        pub photos: usize,
    }

    /// [`SampleRun`], made once per test process: the tests that need the
    /// page's model of the sample share it (the CLI's sameness test
    /// compares against it), as a reconstruction of it costs about 25 s on
    /// 2 cores at the test profile's opt-level.
    pub(crate) fn sample_run() -> std::sync::MutexGuard<'static, SampleRun> {
        static RUN: std::sync::OnceLock<std::sync::Mutex<SampleRun>> = std::sync::OnceLock::new();
        let run = RUN.get_or_init(|| {
            let mut session = Session::new();
            for (name, png) in demo_sample().unwrap().png_files().unwrap() {
                session.add_image(&name, &png);
            }
            session.add_image("notes.txt", b"not a photo");
            let mut recorder = Recorder::default();
            let photos = session.images().len();
            // The page's defaults (640 px photos get the upsampled first octave).
            session.reconstruct(&PipelineOptions::default(), &mut recorder).unwrap();
            std::sync::Mutex::new(SampleRun { session, recorder, photos })
        });
        run.lock().unwrap_or_else(|e| e.into_inner())
    }

    impl Progress for Recorder {
        fn stage(&mut self, stage: &str, _done: usize, _total: usize) {
            if self.stages.last().map(String::as_str) != Some(stage) {
                self.stages.push(stage.to_string());
            }
        }
        fn model(&mut self, model: &Reconstruction, newest: Option<ImageId>) {
            self.models.push((model.images.len(), newest));
        }
    }

    /// The one camera-sharing rule, the page's and the CLI's: one camera per
    /// EXIF make, model and focal length and size; photos without EXIF
    /// share one per size. `--single-camera` and `--camera-per-photo` override it.
    #[test]
    fn photos_share_cameras_by_exif_and_size_unless_told_otherwise() {
        use super::super::SessionOptions;
        use crate::io::exif::test_support::{jpeg_with_exif, tiff_block, Value};
        let with_model = |model: &'static str, w: u32| {
            let tiff = tiff_block(
                &[(0x010F, Value::Ascii("Canon")), (0x0110, Value::Ascii(model))],
                &[(0x920A, Value::Rational(18, 1)), (0xA405, Value::Short(29))],
                false,
            );
            jpeg_with_exif(w, 200, Some(&tiff))
        };
        let photos = [
            with_model("EOS 80D", 300),
            with_model("EOS 80D", 300),
            with_model("EOS R5", 300),
            with_model("EOS 80D", 320),
            jpeg_with_exif(300, 200, None),
            jpeg_with_exif(300, 200, None),
            jpeg_with_exif(320, 200, None),
        ];
        let camera_ids = |options: SessionOptions| {
            let mut session = Session::with_options(options);
            for (i, jpeg) in photos.iter().enumerate() {
                assert!(matches!(
                    session.add_image(&format!("{i}.jpg"), jpeg),
                    super::super::Event::ImageDecoded { .. }
                ));
            }
            let (cameras, images) = session.mapper_inputs();
            (images.values().map(|im| im.camera_id).collect::<Vec<_>>(), cameras)
        };
        let (ids, cameras) = camera_ids(SessionOptions::default());
        assert_eq!(ids, [1, 1, 2, 3, 4, 4, 5]);
        let shared = &cameras[&1];
        assert_eq!((shared.model, shared.width, shared.height), (CameraModel::SimpleRadial, 300, 200));
        assert!(!shared.focal_is_prior && cameras[&4].focal_is_prior);
        let (ids, cameras) = camera_ids(SessionOptions { cameras: CameraSharing::Single, ..Default::default() });
        assert_eq!((ids, cameras.len()), (vec![1; 7], 1));
        let (ids, _) = camera_ids(SessionOptions { cameras: CameraSharing::PerPhoto, ..Default::default() });
        assert_eq!(ids, [1, 2, 3, 4, 5, 6, 7]);
        let (_, cameras) = camera_ids(SessionOptions { camera_model: Some(CameraModel::Opencv), ..Default::default() });
        let opencv = &cameras[&1];
        assert_eq!((opencv.model, opencv.params.len()), (CameraModel::Opencv, 8));
        assert_eq!((opencv.params[0], opencv.params[2]), (shared.params[0], shared.params[1]), "focal and cx kept");
    }

    #[test]
    fn one_photo_is_told_to_add_more_and_no_model_means_no_export() {
        let mut session = Session::new();
        // One view of the sample's scene at its size; rendering all 16 took most of this test's time.
        let options = crate::synthetic::render::RenderOptions {
            width: 640,
            height: 480,
            focal_px: 560.0,
            num_views: 1,
            supersampling: 1,
            ..Default::default()
        };
        let sample = crate::synthetic::render::render_textured_scene(&options).unwrap();
        let (name, png) = &sample.png_files().unwrap()[0];
        session.add_image(name, png);
        let err = session.reconstruct(&PipelineOptions::default(), &mut Recorder::default()).unwrap_err();
        assert!(err.to_string().contains("at least two overlapping photos"), "{err}");
        assert_eq!(session.export_ply().unwrap_err().kind(), "invalid-input");
    }

    #[test]
    fn the_sample_reconstructs_with_progress_growing_models_and_exports() {
        let mut run = sample_run();
        let SampleRun { session, recorder, photos: n } = &mut *run;
        let n = *n;
        let (cameras, _, _) = session.sfm_inputs();
        assert_eq!(cameras.len(), 1, "same-size photos without EXIF share one camera");
        let model = session.model().unwrap();
        assert!(
            model.recon.images.len() >= n - 1,
            "registered {} of {n}: {:?}",
            model.recon.images.len(),
            model.unregistered
        );
        assert!(model.recon.points3d.len() > 200);
        // Features were found as the photos came in; the run starts at matching.
        for stage in ["matching", "verification", "registration", "bundle-adjustment"] {
            assert!(recorder.stages.iter().any(|s| s == stage), "no {stage} in {:?}", recorder.stages);
        }
        // The model grows one image at a time and says which is new.
        let counts: Vec<usize> = recorder.models.iter().map(|(c, _)| *c).collect();
        assert!(counts.windows(2).all(|w| w[1] + 1 >= w[0]), "{counts:?}");
        assert!(recorder.models.iter().filter(|(_, newest)| newest.is_some()).count() >= n - 3);

        let zip = read_stored_zip("model.zip", &session.export_colmap_zip().unwrap()).unwrap();
        let names: Vec<&str> = zip.iter().map(|(n, _)| n.as_str()).collect();
        for expected in ["sparse/0/cameras.txt", "sparse/0/images.bin", "sparse/0/points3D.txt", "report.json"] {
            assert!(names.contains(&expected), "{names:?}");
        }
        let find = |name: &str| &zip.iter().find(|(n, _)| n == name).unwrap().1;
        let back = crate::io::colmap::read_binary(
            find("sparse/0/cameras.bin"),
            find("sparse/0/images.bin"),
            find("sparse/0/points3D.bin"),
        )
        .unwrap();
        assert_eq!(back.images.len(), session.model().unwrap().recon.images.len());
        let ply = crate::io::ply::read_ply("points.ply", &session.export_ply().unwrap()).unwrap();
        assert_eq!(ply.len(), back.points3d.len());
        let glb = crate::io::gltf::read_glb("model.glb", &session.export_glb().unwrap()).unwrap();
        let glb_cameras = glb.0.get("cameras").and_then(|c| c.as_array()).map_or(0, |c| c.len());
        assert_eq!(glb_cameras, session.model().unwrap().recon.images.len(), "one glTF camera per registered photo");
        let transforms = session.export_transforms_json().unwrap();
        assert!(transforms.contains("transform_matrix"));
        let report = session.report_json().unwrap();
        assert!(report.contains("\"files_skipped\": 1") || report.contains("\"files_skipped\":1"), "{report}");

        // The page's summary: the same counts, and the sample passes the sanity checks.
        let summary = session.summary().unwrap();
        let recon = &session.model().unwrap().recon;
        assert_eq!((summary.images, summary.registered, summary.points), (n, recon.images.len(), recon.points3d.len()));
        assert_eq!(summary.unregistered, session.model().unwrap().unregistered);
        assert!(summary.reasons.is_empty() && summary.reliability.is_empty(), "{summary:?}");
        assert_eq!(summary.to_json().get("reliable"), Some(&Json::Bool(true)));
        // A model that failed them says so, and why, in the summary as in the report.
        let why = "the cameras do not look at a common scene".to_string();
        session.model.as_mut().unwrap().report.mapper.reliability.reasons.push(why.clone());
        let summary = session.summary().unwrap();
        assert_eq!(summary.reasons, std::slice::from_ref(&why));
        assert_eq!(summary.to_json().get("reliable"), Some(&Json::Bool(false)));
        assert!(summary.reliability.contains("unreliable") && summary.reliability.contains(&why), "{summary:?}");
        assert!(session.report_json().unwrap().contains(&why));
        // As it was, for the other tests that share the run.
        session.model.as_mut().unwrap().report.mapper.reliability.reasons.pop();
    }
}
