//! `transforms.json` in the instant-ngp / nerfstudio convention, both ways.
//! Each frame carries a camera-to-world 4x4 in OpenGL camera axes (x right,
//! y up, looking down -z), which differ from COLMAP's (x right, y down,
//! looking down +z) by a flip of y and z. Intrinsics are `fl_x, fl_y, cx,
//! cy, w, h` plus OpenCV distortion `k1, k2, p1, p2`, at the top level or per
//! frame (nerfstudio); NeRF-synthetic files give only `camera_angle_x`, with
//! the image width to be supplied. World axes are kept as they are (no
//! recentring), so poses map one to one to a COLMAP model.

use nalgebra::{Matrix4, Vector4};

use super::json::Json;
use crate::error::{Error, Result};
use crate::geometry::reconstruction::{CameraId, ImageId};
use crate::geometry::{Camera, CameraModel, Image, Reconstruction, Rigid3};

/// Pinhole intrinsics and OpenCV distortion, as transforms.json spells them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TransformsIntrinsics {
    pub fl_x: f64,
    pub fl_y: f64,
    pub cx: f64,
    pub cy: f64,
    pub w: u32,
    pub h: u32,
    pub k1: f64,
    pub k2: f64,
    pub p1: f64,
    pub p2: f64,
}

impl TransformsIntrinsics {
    /// PINHOLE when there is no distortion, else OPENCV.
    pub fn to_camera(&self) -> Camera {
        let (fx, fy, cx, cy) = (self.fl_x, self.fl_y, self.cx, self.cy);
        if [self.k1, self.k2, self.p1, self.p2].iter().all(|k| *k == 0.0) {
            Camera::pinhole(fx, fy, cx, cy, self.w, self.h)
        } else {
            Camera {
                model: CameraModel::Opencv,
                width: self.w,
                height: self.h,
                params: vec![fx, fy, cx, cy, self.k1, self.k2, self.p1, self.p2],
                focal_is_prior: false,
            }
        }
    }

    pub fn from_camera(camera: &Camera) -> Self {
        let f = camera.focal_xy();
        let c = camera.principal_point();
        let p = &camera.params;
        let (k1, k2, p1, p2) = match camera.model {
            CameraModel::SimplePinhole | CameraModel::Pinhole => (0.0, 0.0, 0.0, 0.0),
            CameraModel::SimpleRadial => (p[3], 0.0, 0.0, 0.0),
            CameraModel::Radial => (p[3], p[4], 0.0, 0.0),
            CameraModel::Opencv => (p[4], p[5], p[6], p[7]),
        };
        Self { fl_x: f.x, fl_y: f.y, cx: c.x, cy: c.y, w: camera.width, h: camera.height, k1, k2, p1, p2 }
    }

    fn entries(&self) -> Vec<(&'static str, Json)> {
        vec![
            ("fl_x", self.fl_x.into()),
            ("fl_y", self.fl_y.into()),
            ("cx", self.cx.into()),
            ("cy", self.cy.into()),
            ("w", self.w.into()),
            ("h", self.h.into()),
            ("k1", self.k1.into()),
            ("k2", self.k2.into()),
            ("p1", self.p1.into()),
            ("p2", self.p2.into()),
        ]
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct TransformsFrame {
    /// As written in the file (NeRF-synthetic omits the extension).
    pub file_path: String,
    /// Camera-to-world, OpenGL camera axes, as in the file.
    pub world_from_cam_opengl: Matrix4<f64>,
    /// The frame's own intrinsics, falling back to the file's.
    pub intrinsics: TransformsIntrinsics,
    /// nerfstudio's `colmap_im_id`, when present.
    pub image_id: Option<ImageId>,
}

/// COLMAP's camera axes are OpenGL's with y and z negated.
fn flip_yz() -> Matrix4<f64> {
    Matrix4::from_diagonal(&Vector4::new(1.0, -1.0, -1.0, 1.0))
}

impl TransformsFrame {
    /// COLMAP-convention pose of this frame.
    pub fn cam_from_world(&self) -> Rigid3 {
        Rigid3::from_matrix4(&(self.world_from_cam_opengl * flip_yz())).inverse()
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct TransformsDataset {
    pub frames: Vec<TransformsFrame>,
}

/// Intrinsic keys of one JSON object, each perhaps missing.
#[derive(Default, Clone, Copy)]
struct PartialIntrinsics {
    fl_x: Option<f64>,
    fl_y: Option<f64>,
    cx: Option<f64>,
    cy: Option<f64>,
    w: Option<f64>,
    h: Option<f64>,
    angle_x: Option<f64>,
    angle_y: Option<f64>,
    k: [Option<f64>; 4],
}

impl PartialIntrinsics {
    fn of(object: &Json) -> Self {
        let num = |key: &str| object.get(key).and_then(Json::as_f64);
        Self {
            fl_x: num("fl_x"),
            fl_y: num("fl_y"),
            cx: num("cx"),
            cy: num("cy"),
            w: num("w"),
            h: num("h"),
            angle_x: num("camera_angle_x"),
            angle_y: num("camera_angle_y"),
            k: [num("k1"), num("k2"), num("p1"), num("p2")],
        }
    }

    /// `self`'s keys where present, else `base`'s.
    fn over(self, base: Self) -> Self {
        Self {
            fl_x: self.fl_x.or(base.fl_x),
            fl_y: self.fl_y.or(base.fl_y),
            cx: self.cx.or(base.cx),
            cy: self.cy.or(base.cy),
            w: self.w.or(base.w),
            h: self.h.or(base.h),
            angle_x: self.angle_x.or(base.angle_x),
            angle_y: self.angle_y.or(base.angle_y),
            k: [0, 1, 2, 3].map(|i| self.k[i].or(base.k[i])),
        }
    }

    fn resolve(&self, file: &str, frame: usize, fallback_size: Option<(u32, u32)>) -> Result<TransformsIntrinsics> {
        let missing = |what: &str| Error::CorruptFile {
            file: file.to_string(),
            detail: format!(
                "frame {frame}: {what} is missing; give the image size for files that only carry camera_angle_x"
            ),
        };
        let size = |v: Option<f64>, fallback: Option<u32>, what: &str| -> Result<u32> {
            match v {
                Some(x) if x >= 1.0 && x <= u32::MAX as f64 && x.fract() == 0.0 => Ok(x as u32),
                Some(x) => Err(Error::CorruptFile {
                    file: file.to_string(),
                    detail: format!("frame {frame}: {what} = {x} is not an image size"),
                }),
                None => fallback.ok_or_else(|| missing(what)),
            }
        };
        let w = size(self.w, fallback_size.map(|s| s.0), "w")?;
        let h = size(self.h, fallback_size.map(|s| s.1), "h")?;
        let from_angle = |angle: f64, side: u32| 0.5 * side as f64 / (0.5 * angle).tan();
        let fl_x =
            self.fl_x.or(self.angle_x.map(|a| from_angle(a, w))).ok_or_else(|| missing("fl_x (or camera_angle_x)"))?;
        let fl_y = self.fl_y.or(self.angle_y.map(|a| from_angle(a, h))).unwrap_or(fl_x);
        if !(fl_x > 0.0 && fl_y > 0.0 && fl_x.is_finite() && fl_y.is_finite()) {
            return Err(Error::CorruptFile {
                file: file.to_string(),
                detail: format!("frame {frame}: focal lengths {fl_x}, {fl_y} must be positive"),
            });
        }
        let [k1, k2, p1, p2] = self.k.map(|k| k.unwrap_or(0.0));
        let intrinsics = TransformsIntrinsics {
            fl_x,
            fl_y,
            cx: self.cx.unwrap_or(w as f64 / 2.0),
            cy: self.cy.unwrap_or(h as f64 / 2.0),
            w,
            h,
            k1,
            k2,
            p1,
            p2,
        };
        // cx = 1e999 is infinity once parsed: it would train at 0 samples/s and still report a PSNR.
        intrinsics
            .to_camera()
            .check()
            .map_err(|e| Error::CorruptFile { file: file.to_string(), detail: format!("frame {frame}: {e}") })?;
        Ok(intrinsics)
    }
}

fn matrix4(file: &str, frame: usize, value: Option<&Json>) -> Result<Matrix4<f64>> {
    let bad = || Error::CorruptFile {
        file: file.to_string(),
        detail: format!("frame {frame}: transform_matrix must be 4 rows of 4 numbers"),
    };
    let rows = value.and_then(Json::as_array).filter(|r| r.len() == 4).ok_or_else(bad)?;
    let mut out = Matrix4::zeros();
    for (i, row) in rows.iter().enumerate() {
        let row = row.as_array().filter(|r| r.len() == 4).ok_or_else(bad)?;
        for (j, v) in row.iter().enumerate() {
            out[(i, j)] = v.as_f64().filter(|x| x.is_finite()).ok_or_else(bad)?;
        }
    }
    Ok(out)
}

/// Reads a transforms.json. `fallback_size` is the image size (w, h) for
/// files that do not say it (NeRF-synthetic: 800x800, or 400x400 downscaled).
pub fn read_transforms_json(
    file_name: &str,
    text: &str,
    fallback_size: Option<(u32, u32)>,
) -> Result<TransformsDataset> {
    let root = Json::parse(text)
        .map_err(|e| Error::CorruptFile { file: file_name.to_string(), detail: format!("not valid JSON at {e}") })?;
    if let Some(model) = root.get("camera_model").and_then(Json::as_str) {
        if model != "OPENCV" && model != "PINHOLE" && model != "SIMPLE_PINHOLE" {
            return Err(Error::UnsupportedFormat {
                file: file_name.to_string(),
                format: format!("camera_model {model}"),
                hint: "Instant3D reads pinhole and OPENCV-distorted cameras; undistort the images first (e.g. with nerfstudio's ns-process-data).".into(),
            });
        }
    }
    let global = PartialIntrinsics::of(&root);
    let frames_json = root
        .get("frames")
        .and_then(Json::as_array)
        .ok_or_else(|| Error::CorruptFile { file: file_name.to_string(), detail: "no \"frames\" array".into() })?;
    crate::limits::at_most(file_name, "frames", frames_json.len() as u64, crate::limits::MAX_FRAMES)?;
    let mut frames = Vec::with_capacity(frames_json.len());
    for (i, frame) in frames_json.iter().enumerate() {
        let file_path = frame
            .get("file_path")
            .and_then(Json::as_str)
            .ok_or_else(|| Error::CorruptFile {
                file: file_name.to_string(),
                detail: format!("frame {i}: no file_path"),
            })?
            .to_string();
        let world_from_cam_opengl = matrix4(file_name, i, frame.get("transform_matrix"))?;
        let intrinsics = PartialIntrinsics::of(frame).over(global).resolve(file_name, i, fallback_size)?;
        let image_id = frame
            .get("colmap_im_id")
            .and_then(Json::as_f64)
            .filter(|v| *v >= 0.0 && v.fract() == 0.0)
            .map(|v| v as ImageId);
        frames.push(TransformsFrame { file_path, world_from_cam_opengl, intrinsics, image_id });
    }
    Ok(TransformsDataset { frames })
}

/// Writes a reconstruction's registered images as transforms.json. The
/// first camera's intrinsics go at the top level (what instant-ngp reads);
/// frames whose camera differs carry their own (what nerfstudio reads).
/// `image_dir` is prefixed to each image name (e.g. `"images/"`).
pub fn write_transforms_json(recon: &Reconstruction, image_dir: &str) -> Result<String> {
    let first_camera =
        recon.images.values().next().and_then(|image| recon.cameras.get(&image.camera_id)).ok_or_else(|| {
            Error::InvalidInput { detail: "transforms.json needs at least one image with its camera".into() }
        })?;
    let global = TransformsIntrinsics::from_camera(first_camera);
    let mut root: Vec<(String, Json)> = vec![("camera_model".into(), "OPENCV".into())];
    root.push(("camera_angle_x".into(), (2.0 * (0.5 * global.w as f64 / global.fl_x).atan()).into()));
    root.push(("camera_angle_y".into(), (2.0 * (0.5 * global.h as f64 / global.fl_y).atan()).into()));
    root.extend(global.entries().into_iter().map(|(k, v)| (k.to_string(), v)));
    let mut frames = Vec::with_capacity(recon.images.len());
    for (image_id, image) in &recon.images {
        let camera = recon.cameras.get(&image.camera_id).ok_or_else(|| Error::InvalidInput {
            detail: format!("image {image_id} uses camera {} which does not exist", image.camera_id),
        })?;
        let world_from_cam_opengl = image.cam_from_world.inverse().matrix4() * flip_yz();
        let rows =
            (0..4).map(|i| Json::Array((0..4).map(|j| world_from_cam_opengl[(i, j)].into()).collect())).collect();
        let mut frame: Vec<(String, Json)> = vec![
            ("file_path".into(), format!("{image_dir}{}", image.name).into()),
            ("transform_matrix".into(), Json::Array(rows)),
            ("colmap_im_id".into(), (*image_id).into()),
        ];
        let own = TransformsIntrinsics::from_camera(camera);
        if own != global {
            frame.extend(own.entries().into_iter().map(|(k, v)| (k.to_string(), v)));
        }
        frames.push(Json::Object(frame));
    }
    root.push(("frames".into(), Json::Array(frames)));
    Ok(Json::Object(root).to_pretty_string())
}

/// A reconstruction with one image per frame (no points). Frames with equal
/// intrinsics share a camera. Image ids come from `colmap_im_id` where every
/// frame has a distinct one, else 1, 2, ... in file order. `strip_prefix` is
/// removed from file paths to give image names.
pub fn reconstruction_from_transforms(dataset: &TransformsDataset, strip_prefix: &str) -> Reconstruction {
    let mut recon = Reconstruction::new();
    let mut ids: Vec<Option<ImageId>> = dataset.frames.iter().map(|f| f.image_id).collect();
    let mut distinct = ids.iter().flatten().copied().collect::<Vec<_>>();
    distinct.sort_unstable();
    distinct.dedup();
    if distinct.len() != dataset.frames.len() {
        ids = (1..=dataset.frames.len() as ImageId).map(Some).collect();
    }
    let mut intrinsics_seen: Vec<TransformsIntrinsics> = Vec::new();
    for (frame, image_id) in dataset.frames.iter().zip(ids) {
        let camera_index = match intrinsics_seen.iter().position(|k| *k == frame.intrinsics) {
            Some(i) => i,
            None => {
                intrinsics_seen.push(frame.intrinsics);
                intrinsics_seen.len() - 1
            }
        };
        let camera_id = camera_index as CameraId + 1;
        recon.cameras.entry(camera_id).or_insert_with(|| frame.intrinsics.to_camera());
        let name = frame.file_path.strip_prefix(strip_prefix).unwrap_or(&frame.file_path).to_string();
        let image_id = image_id.unwrap_or(0);
        recon
            .images
            .insert(image_id, Image { name, camera_id, cam_from_world: frame.cam_from_world(), keypoints: Vec::new() });
    }
    recon
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::scene::{synthetic_scene, SyntheticSceneOptions};

    /// Pose round trips go through matrix -> quaternion conversions, a few ulps each.
    const POSE_TOL: f64 = 1e-12;

    fn model() -> Reconstruction {
        let mut recon = synthetic_scene(&SyntheticSceneOptions { num_points: 10, num_images: 5, ..Default::default() })
            .unwrap()
            .truth;
        recon.points3d.clear();
        for image in recon.images.values_mut() {
            image.keypoints.clear();
        }
        recon.cameras.insert(1, Camera::pinhole(500.0, 505.0, 320.5, 240.25, 640, 480));
        recon.cameras.insert(
            2,
            Camera::new(CameraModel::Opencv, 800, 600, vec![700.0, 701.0, 400.0, 300.0, -0.1, 0.02, 0.001, -0.002])
                .unwrap(),
        );
        recon.images.get_mut(&3).unwrap().camera_id = 2;
        recon
    }

    #[test]
    fn write_then_read_gives_the_same_cameras_and_poses() {
        let recon = model();
        let text = write_transforms_json(&recon, "images/").unwrap();
        let dataset = read_transforms_json("transforms.json", &text, None).unwrap();
        let back = reconstruction_from_transforms(&dataset, "images/");
        assert_eq!(back.images.len(), recon.images.len());
        for (id, image) in &recon.images {
            let theirs = &back.images[id];
            assert_eq!(theirs.name, image.name);
            assert_eq!(back.cameras[&theirs.camera_id], recon.cameras[&image.camera_id]);
            let delta = image.cam_from_world * theirs.cam_from_world.inverse();
            assert!(delta.rotation.angle() < POSE_TOL && delta.translation.norm() < POSE_TOL, "image {id}");
        }
    }

    #[test]
    fn opengl_axes_are_colmap_axes_with_y_and_z_flipped() {
        let recon = model();
        let text = write_transforms_json(&recon, "").unwrap();
        let dataset = read_transforms_json("t.json", &text, None).unwrap();
        let image = &recon.images[&1];
        let frame = &dataset.frames[0];
        // The OpenGL camera looks down its -z column; COLMAP's down +z.
        let look_gl = -frame.world_from_cam_opengl.fixed_view::<3, 1>(0, 2).into_owned();
        let look_colmap = image.cam_from_world.rotation.inverse() * nalgebra::Vector3::z();
        assert!((look_gl - look_colmap).norm() < POSE_TOL);
        let centre = frame.world_from_cam_opengl.fixed_view::<3, 1>(0, 3).into_owned();
        assert!((centre - image.centre_in_world()).norm() < POSE_TOL);
    }

    #[test]
    fn nerf_synthetic_style_needs_and_uses_the_image_size() {
        let text = r#"{"camera_angle_x": 1.5707963267948966, "frames": [{"file_path": "./train/r_0", "rotation": 0.1,
            "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,4],[0,0,0,1]]}]}"#;
        let err = read_transforms_json("transforms_train.json", text, None).unwrap_err();
        assert!(err.to_string().contains("image size"), "{err}");
        let dataset = read_transforms_json("transforms_train.json", text, Some((400, 400))).unwrap();
        let k = dataset.frames[0].intrinsics;
        // 90 degrees across 400 px: f = 200 / tan(45 deg) = 200.
        assert!((k.fl_x - 200.0).abs() < 1e-9 && k.fl_y == k.fl_x && (k.cx, k.cy) == (200.0, 200.0));
        let bad = read_transforms_json(
            "t.json",
            r#"{"frames": [{"file_path": "a", "transform_matrix": [[1,0,0]]}]}"#,
            Some((4, 4)),
        )
        .unwrap_err();
        assert!(bad.to_string().contains("transform_matrix"), "{bad}");
        let fisheye =
            read_transforms_json("t.json", r#"{"camera_model": "OPENCV_FISHEYE", "frames": []}"#, None).unwrap_err();
        assert_eq!(fisheye.kind(), "unsupported-format");
    }
}
