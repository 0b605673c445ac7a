//! COLMAP's sparse model files, text (`cameras.txt`, `images.txt`,
//! `points3D.txt`) and binary (`*.bin`, little-endian), read and written to
//! the layout of COLMAP 3.8 so that COLMAP, and every tool that reads
//! COLMAP models (nerfstudio, gaussian splatting trainers, OpenMVS), takes
//! what we write. Numbers are written with the shortest text that parses
//! back to the same f64, so a text round trip is exact.
//!
//! The byte-level functions work on strings and byte slices (and so in the
//! page); the folder helpers at the end are native only.

use std::fmt::Write as _;

use nalgebra::{Vector2, Vector3};

use crate::error::{Error, Result};
use crate::geometry::reconstruction::{CameraId, ImageId, Point3DId};
use crate::geometry::{Camera, CameraModel, Image, Keypoint, Point3D, Reconstruction, Rigid3, TrackElement};
use crate::limits::{MAX_CAMERAS, MAX_IMAGES, MAX_KEYPOINTS_PER_IMAGE, MAX_POINTS, MAX_TRACK_LENGTH};

/// COLMAP's `kInvalidPoint3DId` in binary files (and -1 in text).
const INVALID_POINT3D_ID: u64 = u64::MAX;

/// The three text files of a model.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TextModel {
    pub cameras: String,
    pub images: String,
    pub points3d: String,
}

/// The three binary files of a model.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BinaryModel {
    pub cameras: Vec<u8>,
    pub images: Vec<u8>,
    pub points3d: Vec<u8>,
}

fn corrupt(file: &str, detail: impl Into<String>) -> Error {
    Error::CorruptFile { file: file.to_string(), detail: detail.into() }
}

fn check_name(name: &str) -> Result<()> {
    if name.is_empty() || name.chars().any(|c| c.is_whitespace() || c == '\0') {
        return Err(Error::InvalidInput {
            detail: format!("image name {name:?} cannot be stored in a COLMAP model: rename the file without spaces"),
        });
    }
    Ok(())
}

/// A model read from a file must be whole: finite numbers, valid rotations
/// and references that resolve (see [`Reconstruction::check`]).
fn checked(file: &str, recon: Reconstruction) -> Result<Reconstruction> {
    recon.check().map_err(|e| corrupt(file, e.to_string()))?;
    Ok(recon)
}

// ---------------------------------------------------------------- text

/// Writes the three text files, with COLMAP's comment headers.
pub fn write_text(recon: &Reconstruction) -> Result<TextModel> {
    let mut cameras = String::new();
    cameras
        .push_str("# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n");
    let _ = writeln!(cameras, "# Number of cameras: {}", recon.cameras.len());
    for (id, camera) in &recon.cameras {
        camera.check()?;
        let _ = write!(cameras, "{id} {} {} {}", camera.model.name(), camera.width, camera.height);
        for p in &camera.params {
            let _ = write!(cameras, " {p}");
        }
        cameras.push('\n');
    }

    let mut images = String::new();
    images.push_str("# Image list with two lines of data per image:\n#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n#   POINTS2D[] as (X, Y, POINT3D_ID)\n");
    let mean_obs =
        if recon.images.is_empty() { 0.0 } else { recon.num_observations() as f64 / recon.images.len() as f64 };
    let _ = writeln!(images, "# Number of images: {}, mean observations per image: {mean_obs}", recon.images.len());
    for (id, image) in &recon.images {
        check_name(&image.name)?;
        let [qw, qx, qy, qz] = image.cam_from_world.wxyz();
        let t = &image.cam_from_world.translation;
        let _ = writeln!(images, "{id} {qw} {qx} {qy} {qz} {} {} {} {} {}", t.x, t.y, t.z, image.camera_id, image.name);
        let mut first = true;
        for keypoint in &image.keypoints {
            if !first {
                images.push(' ');
            }
            first = false;
            match keypoint.point3d_id {
                Some(pid) => write!(images, "{} {} {pid}", keypoint.xy.x, keypoint.xy.y),
                None => write!(images, "{} {} -1", keypoint.xy.x, keypoint.xy.y),
            }
            .ok();
        }
        images.push('\n');
    }

    let mut points3d = String::new();
    points3d.push_str("# 3D point list with one line of data per point:\n#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n");
    let mean_track = if recon.points3d.is_empty() {
        0.0
    } else {
        recon.points3d.values().map(|p| p.track.len()).sum::<usize>() as f64 / recon.points3d.len() as f64
    };
    let _ = writeln!(points3d, "# Number of points: {}, mean track length: {mean_track}", recon.points3d.len());
    for (id, point) in &recon.points3d {
        let [r, g, b] = point.rgb;
        let _ = write!(points3d, "{id} {} {} {} {r} {g} {b} {}", point.xyz.x, point.xyz.y, point.xyz.z, point.error);
        for el in &point.track {
            let _ = write!(points3d, " {} {}", el.image_id, el.point2d_idx);
        }
        points3d.push('\n');
    }
    Ok(TextModel { cameras, images, points3d })
}

/// Parses one whitespace-separated field, naming the file, line and field on failure.
fn field<T: std::str::FromStr>(file: &str, line_no: usize, what: &str, token: Option<&str>) -> Result<T> {
    let token = token.ok_or_else(|| corrupt(file, format!("line {line_no}: {what} is missing")))?;
    // Rust parses "nan", "inf" and "infinity" as floats; COLMAP never writes them.
    if token.bytes().any(|b| b.is_ascii_alphabetic() && !matches!(b, b'e' | b'E')) {
        return Err(corrupt(file, format!("line {line_no}: {what} {token:?} is not a finite number")));
    }
    token.parse().map_err(|_| corrupt(file, format!("line {line_no}: {what} {token:?} is not a valid number")))
}

fn data_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines().enumerate().map(|(i, l)| (i + 1, l.trim())).filter(|(_, l)| !l.is_empty() && !l.starts_with('#'))
}

/// Reads the three text files. Names in errors are the COLMAP file names.
pub fn read_text(cameras_txt: &str, images_txt: &str, points3d_txt: &str) -> Result<Reconstruction> {
    let mut recon = Reconstruction::new();

    const CAMERAS: &str = "cameras.txt";
    for (line_no, line) in data_lines(cameras_txt) {
        let mut tokens = line.split_whitespace();
        let id: CameraId = field(CAMERAS, line_no, "CAMERA_ID", tokens.next())?;
        let model_name = tokens.next().ok_or_else(|| corrupt(CAMERAS, format!("line {line_no}: MODEL is missing")))?;
        let model = CameraModel::from_name(model_name).ok_or_else(|| {
            corrupt(CAMERAS, format!("line {line_no}: camera model {model_name} is not one Instant3D reads (SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV)"))
        })?;
        let width = field(CAMERAS, line_no, "WIDTH", tokens.next())?;
        let height = field(CAMERAS, line_no, "HEIGHT", tokens.next())?;
        let params = tokens.map(|t| field(CAMERAS, line_no, "PARAMS", Some(t))).collect::<Result<Vec<f64>>>()?;
        let camera =
            Camera::new(model, width, height, params).map_err(|e| corrupt(CAMERAS, format!("line {line_no}: {e}")))?;
        if recon.cameras.insert(id, camera).is_some() {
            return Err(corrupt(CAMERAS, format!("line {line_no}: camera {id} appears twice")));
        }
        crate::limits::at_most(CAMERAS, "cameras", recon.cameras.len() as u64, MAX_CAMERAS)?;
    }

    const IMAGES: &str = "images.txt";
    // An image takes two lines; the second (its keypoints) may be empty, so
    // it is taken as it comes rather than skipped like a blank line.
    let mut lines = images_txt.lines().enumerate().map(|(i, l)| (i + 1, l.trim()));
    while let Some((line_no, line)) = lines.next() {
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut tokens = line.split_whitespace();
        let id: ImageId = field(IMAGES, line_no, "IMAGE_ID", tokens.next())?;
        let mut q = [0.0; 4];
        for (slot, name) in q.iter_mut().zip(["QW", "QX", "QY", "QZ"]) {
            *slot = field(IMAGES, line_no, name, tokens.next())?;
        }
        let mut t = [0.0; 3];
        for (slot, name) in t.iter_mut().zip(["TX", "TY", "TZ"]) {
            *slot = field(IMAGES, line_no, name, tokens.next())?;
        }
        let camera_id = field(IMAGES, line_no, "CAMERA_ID", tokens.next())?;
        let name =
            tokens.next().ok_or_else(|| corrupt(IMAGES, format!("line {line_no}: NAME is missing")))?.to_string();
        let (points_line_no, points_line) = lines.next().unwrap_or((line_no + 1, ""));
        let tokens: Vec<&str> = points_line.split_whitespace().collect();
        crate::limits::at_most(IMAGES, "keypoints per image", tokens.len() as u64 / 3, MAX_KEYPOINTS_PER_IMAGE)?;
        if !tokens.len().is_multiple_of(3) {
            return Err(corrupt(
                IMAGES,
                format!("line {points_line_no}: POINTS2D must come in (X, Y, POINT3D_ID) triples"),
            ));
        }
        let keypoints = tokens
            .chunks(3)
            .map(|c| {
                let x = field(IMAGES, points_line_no, "X", Some(c[0]))?;
                let y = field(IMAGES, points_line_no, "Y", Some(c[1]))?;
                let pid: i64 = field(IMAGES, points_line_no, "POINT3D_ID", Some(c[2]))?;
                Ok(Keypoint { xy: Vector2::new(x, y), point3d_id: (pid >= 0).then_some(pid as u64) })
            })
            .collect::<Result<Vec<_>>>()?;
        let cam_from_world = Rigid3::from_wxyz(q, Vector3::from(t));
        if recon.images.insert(id, Image { name, camera_id, cam_from_world, keypoints }).is_some() {
            return Err(corrupt(IMAGES, format!("line {line_no}: image {id} appears twice")));
        }
        crate::limits::at_most(IMAGES, "images", recon.images.len() as u64, MAX_IMAGES)?;
    }

    const POINTS: &str = "points3D.txt";
    for (line_no, line) in data_lines(points3d_txt) {
        let mut tokens = line.split_whitespace();
        let id: Point3DId = field(POINTS, line_no, "POINT3D_ID", tokens.next())?;
        let mut xyz = [0.0; 3];
        for (slot, name) in xyz.iter_mut().zip(["X", "Y", "Z"]) {
            *slot = field(POINTS, line_no, name, tokens.next())?;
        }
        let mut rgb = [0u8; 3];
        for (slot, name) in rgb.iter_mut().zip(["R", "G", "B"]) {
            *slot = field(POINTS, line_no, name, tokens.next())?;
        }
        let error = field(POINTS, line_no, "ERROR", tokens.next())?;
        let rest: Vec<&str> = tokens.collect();
        crate::limits::at_most(POINTS, "observations in a track", rest.len() as u64 / 2, MAX_TRACK_LENGTH)?;
        if !rest.len().is_multiple_of(2) {
            return Err(corrupt(POINTS, format!("line {line_no}: TRACK must come in (IMAGE_ID, POINT2D_IDX) pairs")));
        }
        let track = rest
            .chunks(2)
            .map(|c| {
                Ok(TrackElement {
                    image_id: field(POINTS, line_no, "IMAGE_ID", Some(c[0]))?,
                    point2d_idx: field(POINTS, line_no, "POINT2D_IDX", Some(c[1]))?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        if recon.points3d.insert(id, Point3D { xyz: Vector3::from(xyz), rgb, error, track }).is_some() {
            return Err(corrupt(POINTS, format!("line {line_no}: point {id} appears twice")));
        }
        crate::limits::at_most(POINTS, "3D points", recon.points3d.len() as u64, MAX_POINTS)?;
    }
    checked("COLMAP text model", recon)
}

// ---------------------------------------------------------------- binary

fn put_u32(out: &mut Vec<u8>, v: u32) {
    out.extend_from_slice(&v.to_le_bytes());
}
fn put_u64(out: &mut Vec<u8>, v: u64) {
    out.extend_from_slice(&v.to_le_bytes());
}
fn put_f64(out: &mut Vec<u8>, v: f64) {
    out.extend_from_slice(&v.to_le_bytes());
}

/// Writes the three binary files (COLMAP 3.8 layout, little-endian).
pub fn write_binary(recon: &Reconstruction) -> Result<BinaryModel> {
    let mut cameras = Vec::new();
    put_u64(&mut cameras, recon.cameras.len() as u64);
    for (id, camera) in &recon.cameras {
        camera.check()?;
        put_u32(&mut cameras, *id);
        cameras.extend_from_slice(&camera.model.id().to_le_bytes());
        put_u64(&mut cameras, camera.width as u64);
        put_u64(&mut cameras, camera.height as u64);
        for p in &camera.params {
            put_f64(&mut cameras, *p);
        }
    }

    let mut images = Vec::new();
    put_u64(&mut images, recon.images.len() as u64);
    for (id, image) in &recon.images {
        check_name(&image.name)?;
        put_u32(&mut images, *id);
        for q in image.cam_from_world.wxyz() {
            put_f64(&mut images, q);
        }
        for t in image.cam_from_world.translation.iter() {
            put_f64(&mut images, *t);
        }
        put_u32(&mut images, image.camera_id);
        images.extend_from_slice(image.name.as_bytes());
        images.push(0);
        put_u64(&mut images, image.keypoints.len() as u64);
        for keypoint in &image.keypoints {
            put_f64(&mut images, keypoint.xy.x);
            put_f64(&mut images, keypoint.xy.y);
            put_u64(&mut images, keypoint.point3d_id.unwrap_or(INVALID_POINT3D_ID));
        }
    }

    let mut points3d = Vec::new();
    put_u64(&mut points3d, recon.points3d.len() as u64);
    for (id, point) in &recon.points3d {
        put_u64(&mut points3d, *id);
        for c in point.xyz.iter() {
            put_f64(&mut points3d, *c);
        }
        points3d.extend_from_slice(&point.rgb);
        put_f64(&mut points3d, point.error);
        put_u64(&mut points3d, point.track.len() as u64);
        for el in &point.track {
            put_u32(&mut points3d, el.image_id);
            put_u32(&mut points3d, el.point2d_idx);
        }
    }
    Ok(BinaryModel { cameras, images, points3d })
}

/// A cursor over a binary file that reports truncation with the file name and offset.
struct Reader<'a> {
    file: &'static str,
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        let end = self.pos.checked_add(n).filter(|end| *end <= self.bytes.len()).ok_or_else(|| {
            corrupt(
                self.file,
                format!("truncated: needed {n} more bytes at offset {} of {}", self.pos, self.bytes.len()),
            )
        })?;
        let out = &self.bytes[self.pos..end];
        self.pos = end;
        Ok(out)
    }
    fn array<const N: usize>(&mut self) -> Result<[u8; N]> {
        let mut out = [0u8; N];
        out.copy_from_slice(self.take(N)?);
        Ok(out)
    }
    fn u32(&mut self) -> Result<u32> {
        Ok(u32::from_le_bytes(self.array()?))
    }
    fn i32(&mut self) -> Result<i32> {
        Ok(i32::from_le_bytes(self.array()?))
    }
    fn u64(&mut self) -> Result<u64> {
        Ok(u64::from_le_bytes(self.array()?))
    }
    fn f64(&mut self) -> Result<f64> {
        Ok(f64::from_le_bytes(self.array()?))
    }
    /// A count that must fit in what is left of the file at `min_bytes_each`,
    /// so a corrupt count fails cleanly instead of allocating terabytes.
    fn count(&mut self, min_bytes_each: usize) -> Result<usize> {
        let n = self.u64()?;
        let left = (self.bytes.len() - self.pos) as u64;
        if n.saturating_mul(min_bytes_each as u64) > left {
            return Err(corrupt(
                self.file,
                format!("a count of {n} at offset {} does not fit in the {left} bytes left", self.pos - 8),
            ));
        }
        Ok(n as usize)
    }
    /// [`Reader::count`], refused above `max` (a [`crate::limits`] limit named `limit`).
    fn count_at_most(&mut self, min_bytes_each: usize, limit: &'static str, max: u64) -> Result<usize> {
        let n = self.count(min_bytes_each)?;
        crate::limits::at_most(self.file, limit, n as u64, max)?;
        Ok(n)
    }
    fn finish(&self) -> Result<()> {
        if self.pos != self.bytes.len() {
            return Err(corrupt(
                self.file,
                format!("{} unexpected bytes after the last record", self.bytes.len() - self.pos),
            ));
        }
        Ok(())
    }
}

/// Reads the three binary files.
pub fn read_binary(cameras_bin: &[u8], images_bin: &[u8], points3d_bin: &[u8]) -> Result<Reconstruction> {
    let mut recon = Reconstruction::new();

    let mut r = Reader { file: "cameras.bin", bytes: cameras_bin, pos: 0 };
    for _ in 0..r.count_at_most(24, "cameras", MAX_CAMERAS)? {
        let id = r.u32()?;
        let model_id = r.i32()?;
        let model = CameraModel::from_id(model_id).ok_or_else(|| {
            corrupt(
                "cameras.bin",
                format!("camera {id} has model id {model_id}, not one Instant3D reads (0-4: SIMPLE_PINHOLE to OPENCV)"),
            )
        })?;
        let width =
            u32::try_from(r.u64()?).map_err(|_| corrupt("cameras.bin", format!("camera {id}: width out of range")))?;
        let height =
            u32::try_from(r.u64()?).map_err(|_| corrupt("cameras.bin", format!("camera {id}: height out of range")))?;
        let params = (0..model.num_params()).map(|_| r.f64()).collect::<Result<Vec<_>>>()?;
        let camera = Camera::new(model, width, height, params)
            .map_err(|e| corrupt("cameras.bin", format!("camera {id}: {e}")))?;
        if recon.cameras.insert(id, camera).is_some() {
            return Err(corrupt("cameras.bin", format!("camera {id} appears twice")));
        }
    }
    r.finish()?;

    let mut r = Reader { file: "images.bin", bytes: images_bin, pos: 0 };
    for _ in 0..r.count_at_most(69, "images", MAX_IMAGES)? {
        let id = r.u32()?;
        let q = [r.f64()?, r.f64()?, r.f64()?, r.f64()?];
        let t = Vector3::new(r.f64()?, r.f64()?, r.f64()?);
        let camera_id = r.u32()?;
        let rest = &r.bytes[r.pos..];
        let len = rest
            .iter()
            .position(|b| *b == 0)
            .ok_or_else(|| corrupt("images.bin", format!("image {id}: name is not terminated")))?;
        let name = String::from_utf8(r.take(len)?.to_vec())
            .map_err(|_| corrupt("images.bin", format!("image {id}: name is not UTF-8")))?;
        r.take(1)?;
        let keypoints = (0..r.count_at_most(24, "keypoints per image", MAX_KEYPOINTS_PER_IMAGE)?)
            .map(|_| {
                let xy = Vector2::new(r.f64()?, r.f64()?);
                let pid = r.u64()?;
                Ok(Keypoint { xy, point3d_id: (pid != INVALID_POINT3D_ID).then_some(pid) })
            })
            .collect::<Result<Vec<_>>>()?;
        if recon
            .images
            .insert(id, Image { name, camera_id, cam_from_world: Rigid3::from_wxyz(q, t), keypoints })
            .is_some()
        {
            return Err(corrupt("images.bin", format!("image {id} appears twice")));
        }
    }
    r.finish()?;

    let mut r = Reader { file: "points3D.bin", bytes: points3d_bin, pos: 0 };
    for _ in 0..r.count_at_most(51, "3D points", MAX_POINTS)? {
        let id = r.u64()?;
        let xyz = Vector3::new(r.f64()?, r.f64()?, r.f64()?);
        let rgb = r.array::<3>()?;
        let error = r.f64()?;
        let track = (0..r.count_at_most(8, "observations in a track", MAX_TRACK_LENGTH)?)
            .map(|_| Ok(TrackElement { image_id: r.u32()?, point2d_idx: r.u32()? }))
            .collect::<Result<Vec<_>>>()?;
        if recon.points3d.insert(id, Point3D { xyz, rgb, error, track }).is_some() {
            return Err(corrupt("points3D.bin", format!("point {id} appears twice")));
        }
    }
    r.finish()?;
    checked("COLMAP binary model", recon)
}

// ---------------------------------------------------------------- folders (native)

/// Which files a model folder holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModelFormat {
    Text,
    Binary,
}

/// Writes a model into `dir` (created if needed) as COLMAP would lay it out.
#[cfg(not(target_arch = "wasm32"))]
pub fn write_model_dir(recon: &Reconstruction, dir: &std::path::Path, format: ModelFormat) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let files: Vec<(&str, Vec<u8>)> = match format {
        ModelFormat::Text => {
            let m = write_text(recon)?;
            vec![
                ("cameras.txt", m.cameras.into_bytes()),
                ("images.txt", m.images.into_bytes()),
                ("points3D.txt", m.points3d.into_bytes()),
            ]
        }
        ModelFormat::Binary => {
            let m = write_binary(recon)?;
            vec![("cameras.bin", m.cameras), ("images.bin", m.images), ("points3D.bin", m.points3d)]
        }
    };
    for (name, bytes) in files {
        let path = dir.join(name);
        std::fs::write(&path, bytes).map_err(|e| Error::io(&path, e))?;
    }
    Ok(())
}

/// Reads the model in `dir`: binary files if `cameras.bin` is there, else text.
#[cfg(not(target_arch = "wasm32"))]
pub fn read_model_dir(dir: &std::path::Path) -> Result<Reconstruction> {
    let read = |name: &str| {
        let path = dir.join(name);
        std::fs::read(&path).map_err(|e| Error::io(&path, e))
    };
    if dir.join("cameras.bin").exists() {
        read_binary(&read("cameras.bin")?, &read("images.bin")?, &read("points3D.bin")?)
    } else {
        let text = |name: &str| String::from_utf8(read(name)?).map_err(|_| corrupt(name, "not UTF-8 text"));
        read_text(&text("cameras.txt")?, &text("images.txt")?, &text("points3D.txt")?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::scene::{synthetic_scene, SyntheticSceneOptions};

    /// A model with every camera model, an image without keypoints, an
    /// unlinked keypoint, and awkward numbers (negative zero, tiny, huge).
    fn awkward_model() -> Reconstruction {
        let mut recon = synthetic_scene(&SyntheticSceneOptions { num_points: 40, num_images: 4, ..Default::default() })
            .unwrap()
            .observed;
        for (i, model) in CameraModel::ALL.into_iter().enumerate() {
            let params: Vec<f64> = (0..model.num_params())
                .map(|j| if j == 0 { 400.5 + i as f64 } else { 1.0 / (3.0 + j as f64) })
                .collect();
            recon.cameras.insert(10 + i as u32, Camera::new(model, 640, 480, params).unwrap());
        }
        let image = recon.images.get_mut(&1).unwrap();
        image.keypoints.push(Keypoint { xy: Vector2::new(-0.0, 1e-300), point3d_id: None });
        image.keypoints.push(Keypoint { xy: Vector2::new(1e300, 0.1 + 0.2), point3d_id: None });
        recon.images.insert(
            99,
            Image {
                name: "empty.jpg".into(),
                camera_id: 14,
                cam_from_world: Rigid3::from_wxyz([0.5, 0.5, -0.5, 0.5], Vector3::new(1.0, 2.0, 3.0)),
                keypoints: vec![],
            },
        );
        recon.check().unwrap();
        recon
    }

    fn assert_same(a: &Reconstruction, b: &Reconstruction) {
        assert_eq!(a.cameras, b.cameras);
        assert_eq!(a.points3d, b.points3d);
        assert_eq!(a.images.len(), b.images.len());
        for ((ia, a), (ib, b)) in a.images.iter().zip(&b.images) {
            assert_eq!((ia, &a.name, a.camera_id), (ib, &b.name, b.camera_id));
            // Bit-exact, -0.0 included.
            let bits = |k: &[Keypoint]| {
                k.iter().map(|k| (k.xy.x.to_bits(), k.xy.y.to_bits(), k.point3d_id)).collect::<Vec<_>>()
            };
            assert_eq!(bits(&a.keypoints), bits(&b.keypoints));
            assert_eq!(a.cam_from_world.wxyz(), b.cam_from_world.wxyz());
            assert_eq!(a.cam_from_world.translation, b.cam_from_world.translation);
        }
    }

    #[test]
    fn text_round_trip_is_exact() {
        let recon = awkward_model();
        let text = write_text(&recon).unwrap();
        let back = read_text(&text.cameras, &text.images, &text.points3d).unwrap();
        assert_same(&recon, &back);
        // Writing again gives the same bytes.
        assert_eq!(write_text(&back).unwrap(), text);
    }

    #[test]
    fn binary_round_trip_is_byte_exact() {
        let recon = awkward_model();
        let bin = write_binary(&recon).unwrap();
        let back = read_binary(&bin.cameras, &bin.images, &bin.points3d).unwrap();
        assert_same(&recon, &back);
        assert_eq!(write_binary(&back).unwrap(), bin);
    }

    #[test]
    fn binary_layout_matches_colmap() {
        let mut recon = Reconstruction::new();
        recon.cameras.insert(3, Camera::simple_pinhole(100.0, 64, 48));
        let bin = write_binary(&recon).unwrap();
        // u64 count, u32 id, i32 model, u64 width, u64 height, 3 f64.
        assert_eq!(bin.cameras.len(), 8 + 4 + 4 + 8 + 8 + 3 * 8);
        assert_eq!(&bin.cameras[..8], &1u64.to_le_bytes());
        assert_eq!(&bin.cameras[8..12], &3u32.to_le_bytes());
        assert_eq!(&bin.cameras[12..16], &0i32.to_le_bytes());
        assert_eq!(&bin.cameras[16..24], &64u64.to_le_bytes());
        assert_eq!(&bin.cameras[32..40], &100f64.to_le_bytes());
    }

    #[test]
    fn broken_files_are_named_with_what_is_wrong() {
        let text = write_text(&awkward_model()).unwrap();
        let err =
            read_text(&text.cameras.replace("SIMPLE_RADIAL", "FISHEYE"), &text.images, &text.points3d).unwrap_err();
        assert!(err.to_string().starts_with("cameras.txt:") && err.to_string().contains("FISHEYE"), "{err}");
        let err = read_text(&text.cameras, &text.images, &text.points3d.replacen(" 0 ", " zero ", 1)).unwrap_err();
        assert!(err.to_string().starts_with("points3D.txt: ") && err.to_string().contains("line"), "{err}");

        let bin = write_binary(&awkward_model()).unwrap();
        let err = read_binary(&bin.cameras, &bin.images[..bin.images.len() - 3], &bin.points3d).unwrap_err();
        assert_eq!(err.kind(), "corrupt-file");
        assert!(err.to_string().starts_with("images.bin:") && err.to_string().contains("truncated"), "{err}");
        let mut huge = bin.points3d.clone();
        huge[..8].copy_from_slice(&u64::MAX.to_le_bytes());
        assert!(read_binary(&bin.cameras, &bin.images, &huge).unwrap_err().to_string().contains("does not fit"));
    }

    #[test]
    fn names_with_spaces_are_refused_with_advice() {
        let mut recon = awkward_model();
        recon.images.get_mut(&1).unwrap().name = "my photo.jpg".into();
        assert!(write_text(&recon).unwrap_err().to_string().contains("rename"));
    }
}
