//! glTF 2.0 binary (GLB) export: a mesh as one indexed triangle primitive
//! with POSITION, NORMAL and COLOR_0, and a point cloud as a POINTS
//! primitive together with one perspective camera node per SfM camera, so
//! one file shows the cloud and where the photos were taken. A GLB is a
//! 12-byte header, a JSON chunk (padded with spaces) and a BIN chunk
//! (padded with zeros), every chunk 4-byte aligned. Colours are stored as
//! normalised unsigned-byte VEC4 (vertex attributes must be 4-byte
//! aligned, which a VEC3 of bytes is not). [`read_glb`] splits a file back
//! into its JSON and binary chunk, for tests and for checking exports.
//!
//! Coordinates are written as they are (glTF says +Y up; SfM worlds have
//! no fixed up). A glTF camera looks down its local -Z with +Y up, a
//! COLMAP camera down +Z with +Y down, so each camera node's rotation is
//! `world_from_cam` times a half turn about x.

use nalgebra::{UnitQuaternion, Vector3};

use super::json::Json;
use super::ply::OrientedPoint;
use crate::error::{Error, Result};
use crate::geometry::Mesh;
use crate::geometry::{Camera, Rigid3};

const GLB_MAGIC: u32 = 0x4654_6c67; // "glTF"
const CHUNK_JSON: u32 = 0x4e4f_534a; // "JSON"
const CHUNK_BIN: u32 = 0x004e_4942; // "BIN\0"
const FLOAT: u32 = 5126;
const UNSIGNED_BYTE: u32 = 5121;
const UNSIGNED_INT: u32 = 5125;
const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;
const MODE_POINTS: u32 = 0;
const MODE_TRIANGLES: u32 = 4;
/// Near plane of exported cameras, in world units (a viewer only uses it to clip).
const CAMERA_ZNEAR: f64 = 0.01;

/// Builds the BIN chunk and the bufferViews / accessors that describe it.
#[derive(Default)]
struct Builder {
    bin: Vec<u8>,
    views: Vec<Json>,
    accessors: Vec<Json>,
}

impl Builder {
    /// Appends one tightly packed bufferView; returns its accessor's index.
    fn add(&mut self, bytes: &[u8], target: u32, accessor: Vec<(&str, Json)>) -> u32 {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        let view = self.views.len() as u32;
        self.views.push(Json::object([
            ("buffer", Json::from(0u32)),
            ("byteOffset", Json::from(self.bin.len() as f64)),
            ("byteLength", Json::from(bytes.len() as f64)),
            ("target", Json::from(target)),
        ]));
        self.bin.extend_from_slice(bytes);
        let mut entries = vec![("bufferView".to_string(), Json::from(view))];
        entries.extend(accessor.into_iter().map(|(k, v)| (k.to_string(), v)));
        self.accessors.push(Json::Object(entries));
        (self.accessors.len() - 1) as u32
    }

    fn vec3_f32(&mut self, values: &[[f32; 3]], with_bounds: bool) -> u32 {
        let bytes: Vec<u8> = values.iter().flatten().flat_map(|c| c.to_le_bytes()).collect();
        let mut accessor = vec![
            ("componentType", Json::from(FLOAT)),
            ("count", Json::from(values.len() as f64)),
            ("type", Json::from("VEC3")),
        ];
        if with_bounds {
            // glTF requires min and max on POSITION.
            let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
            for v in values {
                for k in 0..3 {
                    lo[k] = lo[k].min(v[k]);
                    hi[k] = hi[k].max(v[k]);
                }
            }
            accessor.push(("min", numbers(&lo.map(|v| v as f64))));
            accessor.push(("max", numbers(&hi.map(|v| v as f64))));
        }
        self.add(&bytes, ARRAY_BUFFER, accessor)
    }

    fn colours(&mut self, values: &[[u8; 3]]) -> u32 {
        let bytes: Vec<u8> = values.iter().flat_map(|c| [c[0], c[1], c[2], 255]).collect();
        self.add(
            &bytes,
            ARRAY_BUFFER,
            vec![
                ("componentType", Json::from(UNSIGNED_BYTE)),
                ("normalized", Json::Bool(true)),
                ("count", Json::from(values.len() as f64)),
                ("type", Json::from("VEC4")),
            ],
        )
    }

    /// The document around `meshes`, `nodes` and `cameras`, as GLB bytes.
    fn finish(mut self, meshes: Vec<Json>, nodes: Vec<Json>, cameras: Vec<Json>) -> Vec<u8> {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        let node_ids: Vec<Json> = (0..nodes.len()).map(|i| Json::from(i as u32)).collect();
        let mut root = vec![
            ("asset", Json::object([("version", Json::from("2.0")), ("generator", Json::from("Instant3D"))])),
            ("scene", Json::from(0u32)),
            ("scenes", Json::Array(vec![Json::object([("nodes", Json::Array(node_ids))])])),
            ("nodes", Json::Array(nodes)),
            ("meshes", Json::Array(meshes)),
        ];
        if !cameras.is_empty() {
            root.push(("cameras", Json::Array(cameras)));
        }
        root.push(("accessors", Json::Array(self.accessors)));
        root.push(("bufferViews", Json::Array(self.views)));
        root.push(("buffers", Json::Array(vec![Json::object([("byteLength", Json::from(self.bin.len() as f64))])])));
        let mut json = Json::object(root).to_compact_string().into_bytes();
        while !json.len().is_multiple_of(4) {
            json.push(b' ');
        }
        let total = 12 + 8 + json.len() + 8 + self.bin.len();
        let mut out = Vec::with_capacity(total);
        for word in [GLB_MAGIC, 2, total as u32, json.len() as u32, CHUNK_JSON] {
            out.extend_from_slice(&word.to_le_bytes());
        }
        out.extend_from_slice(&json);
        for word in [self.bin.len() as u32, CHUNK_BIN] {
            out.extend_from_slice(&word.to_le_bytes());
        }
        out.extend_from_slice(&self.bin);
        out
    }
}

fn numbers(values: &[f64]) -> Json {
    Json::Array(values.iter().map(|v| Json::from(*v)).collect())
}

/// A mesh as a GLB with one triangle primitive (NORMAL and COLOR_0 where the mesh has them).
pub fn write_glb_mesh(mesh: &Mesh) -> Result<Vec<u8>> {
    let n = mesh.positions.len();
    if n == 0 || mesh.triangles.is_empty() {
        return Err(Error::InvalidInput { detail: "the mesh is empty: nothing to write to a GLB".into() });
    }
    let mut builder = Builder::default();
    let mut attributes = vec![("POSITION", Json::from(builder.vec3_f32(&mesh.positions, true)))];
    if mesh.normals.len() == n {
        attributes.push(("NORMAL", Json::from(builder.vec3_f32(&mesh.normals, false))));
    }
    if mesh.colours.len() == n {
        attributes.push(("COLOR_0", Json::from(builder.colours(&mesh.colours))));
    }
    let indices: Vec<u8> = mesh.triangles.iter().flatten().flat_map(|v| v.to_le_bytes()).collect();
    let index_accessor = builder.add(
        &indices,
        ELEMENT_ARRAY_BUFFER,
        vec![
            ("componentType", Json::from(UNSIGNED_INT)),
            ("count", Json::from((mesh.triangles.len() * 3) as f64)),
            ("type", Json::from("SCALAR")),
        ],
    );
    let primitive = Json::object([
        ("attributes", Json::object(attributes)),
        ("indices", Json::from(index_accessor)),
        ("mode", Json::from(MODE_TRIANGLES)),
    ]);
    let meshes = vec![Json::object([("name", Json::from("surface")), ("primitives", Json::Array(vec![primitive]))])];
    let nodes = vec![Json::object([("name", Json::from("surface")), ("mesh", Json::from(0u32))])];
    Ok(builder.finish(meshes, nodes, Vec::new()))
}

/// One camera to place in a GLB: its intrinsics (for the field of view)
/// and pose.
#[derive(Debug, Clone)]
pub struct GltfCamera {
    pub name: String,
    pub camera: Camera,
    pub cam_from_world: Rigid3,
}

/// A point cloud as a POINTS primitive (COLOR_0, NORMAL) plus one
/// perspective camera node per camera.
pub fn write_glb_points(points: &[OrientedPoint], cameras: &[GltfCamera]) -> Result<Vec<u8>> {
    if points.is_empty() {
        return Err(Error::InvalidInput { detail: "the point cloud is empty: nothing to write to a GLB".into() });
    }
    let mut builder = Builder::default();
    let positions: Vec<[f32; 3]> = points.iter().map(|p| p.xyz).collect();
    let normals: Vec<[f32; 3]> = points.iter().map(|p| p.normal).collect();
    let colours: Vec<[u8; 3]> = points.iter().map(|p| p.rgb).collect();
    let attributes = vec![
        ("POSITION", Json::from(builder.vec3_f32(&positions, true))),
        ("NORMAL", Json::from(builder.vec3_f32(&normals, false))),
        ("COLOR_0", Json::from(builder.colours(&colours))),
    ];
    let primitive = Json::object([("attributes", Json::object(attributes)), ("mode", Json::from(MODE_POINTS))]);
    let meshes = vec![Json::object([("name", Json::from("points")), ("primitives", Json::Array(vec![primitive]))])];
    let mut nodes = vec![Json::object([("name", Json::from("points")), ("mesh", Json::from(0u32))])];
    let mut gltf_cameras = Vec::new();
    let half_turn_x = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    for (i, cam) in cameras.iter().enumerate() {
        let focal = cam.camera.focal_xy();
        let (w, h) = (cam.camera.width as f64, cam.camera.height as f64);
        if !(focal.y > 0.0 && w > 0.0 && h > 0.0) {
            return Err(Error::InvalidInput {
                detail: format!("camera {} has no usable focal length or size", cam.name),
            });
        }
        let yfov = 2.0 * (0.5 * h / focal.y).atan();
        gltf_cameras.push(Json::object([
            ("name", Json::from(cam.name.as_str())),
            ("type", Json::from("perspective")),
            (
                "perspective",
                Json::object([
                    ("yfov", Json::from(yfov)),
                    ("aspectRatio", Json::from(w / h)),
                    ("znear", Json::from(CAMERA_ZNEAR)),
                ]),
            ),
        ]));
        let world_from_cam = cam.cam_from_world.inverse();
        let q = world_from_cam.rotation * half_turn_x;
        let t = world_from_cam.translation;
        nodes.push(Json::object([
            ("name", Json::from(cam.name.as_str())),
            ("camera", Json::from(i as u32)),
            ("rotation", numbers(&[q.i, q.j, q.k, q.w])),
            ("translation", numbers(&[t.x, t.y, t.z])),
        ]));
    }
    Ok(builder.finish(meshes, nodes, gltf_cameras))
}

/// The JSON document and BIN chunk of a GLB file; `file_name` labels errors.
pub fn read_glb(file_name: &str, bytes: &[u8]) -> Result<(Json, Vec<u8>)> {
    let corrupt = |detail: String| Error::CorruptFile { file: file_name.to_string(), detail };
    let word = |at: usize| -> Result<u32> {
        bytes
            .get(at..at + 4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .ok_or_else(|| corrupt(format!("ends at byte {} inside a header", bytes.len())))
    };
    if word(0)? != GLB_MAGIC {
        return Err(Error::UnsupportedFormat {
            file: file_name.to_string(),
            format: "this file".into(),
            hint: "It is not a binary glTF (.glb) file.".into(),
        });
    }
    if word(4)? != 2 || word(8)? as usize != bytes.len() {
        return Err(corrupt(format!(
            "GLB version {} with declared length {} for {} bytes",
            word(4)?,
            word(8)?,
            bytes.len()
        )));
    }
    // Lengths are added in u64: `20 + json_len` wraps a 32-bit usize in wasm.
    let (json_len, json_type) = (word(12)? as u64, word(16)?);
    if json_type != CHUNK_JSON || 20 + json_len > bytes.len() as u64 {
        return Err(corrupt("the first chunk is not a complete JSON chunk".into()));
    }
    let at = 20 + json_len as usize;
    let text = std::str::from_utf8(&bytes[20..at]).map_err(|_| corrupt("the JSON chunk is not UTF-8".into()))?;
    let json = Json::parse(text).map_err(|e| corrupt(format!("the JSON chunk is not JSON at {e}")))?;
    let bin = if at < bytes.len() {
        let (bin_len, bin_type) = (word(at)? as u64, word(at + 4)?);
        if bin_type != CHUNK_BIN || at as u64 + 8 + bin_len > bytes.len() as u64 {
            return Err(corrupt("the second chunk is not a complete BIN chunk".into()));
        }
        bytes[at + 8..at + 8 + bin_len as usize].to_vec()
    } else {
        Vec::new()
    };
    Ok((json, bin))
}
