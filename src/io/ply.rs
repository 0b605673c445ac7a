//! PLY point clouds: written as binary little-endian with float x, y, z and
//! uchar red, green, blue, the subset MeshLab, CloudCompare and Blender all
//! import. The reader takes any PLY whose vertex element has x, y, z (and
//! optionally red, green, blue) as scalar properties, in ascii or either
//! binary byte order, so clouds from other tools can be loaded too.

use crate::error::{Error, Result};
use crate::geometry::Reconstruction;

/// One point of a cloud, at the precision PLY stores.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ColoredPoint {
    pub xyz: [f32; 3],
    pub rgb: [u8; 3],
}

/// The points of a reconstruction, in id order.
pub fn points_of(recon: &Reconstruction) -> Vec<ColoredPoint> {
    recon
        .points3d
        .values()
        .map(|p| ColoredPoint { xyz: [p.xyz.x as f32, p.xyz.y as f32, p.xyz.z as f32], rgb: p.rgb })
        .collect()
}

/// Binary little-endian PLY, 15 bytes a point after the header.
pub fn write_ply(points: &[ColoredPoint]) -> Vec<u8> {
    let header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment written by Instant3D\nelement vertex {}\n\
         property float x\nproperty float y\nproperty float z\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n",
        points.len()
    );
    let mut out = Vec::with_capacity(header.len() + points.len() * 15);
    out.extend_from_slice(header.as_bytes());
    for point in points {
        for c in point.xyz {
            out.extend_from_slice(&c.to_le_bytes());
        }
        out.extend_from_slice(&point.rgb);
    }
    out
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Encoding {
    Ascii,
    LittleEndian,
    BigEndian,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ScalarType {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl ScalarType {
    fn parse(name: &str) -> Option<Self> {
        Some(match name {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    fn decode(self, bytes: &[u8], encoding: Encoding) -> f64 {
        macro_rules! num {
            ($t:ty) => {{
                let mut raw = [0u8; std::mem::size_of::<$t>()];
                raw.copy_from_slice(bytes);
                if encoding == Encoding::BigEndian {
                    <$t>::from_be_bytes(raw) as f64
                } else {
                    <$t>::from_le_bytes(raw) as f64
                }
            }};
        }
        match self {
            Self::I8 => num!(i8),
            Self::U8 => num!(u8),
            Self::I16 => num!(i16),
            Self::U16 => num!(u16),
            Self::I32 => num!(i32),
            Self::U32 => num!(u32),
            Self::F32 => num!(f32),
            Self::F64 => num!(f64),
        }
    }
}

struct Property {
    name: String,
    scalar: ScalarType,
}

/// Reads the vertices of a PLY file. `file_name` labels errors.
pub fn read_ply(file_name: &str, bytes: &[u8]) -> Result<Vec<ColoredPoint>> {
    let corrupt = |detail: String| Error::CorruptFile { file: file_name.to_string(), detail };
    if !bytes.starts_with(b"ply") {
        return Err(Error::UnsupportedFormat {
            file: file_name.to_string(),
            format: "this file".into(),
            hint: "It is not a PLY file (it does not start with \"ply\").".into(),
        });
    }
    const END: &[u8] = b"end_header";
    let end = bytes.windows(END.len()).position(|w| w == END).ok_or_else(|| corrupt("no end_header line".into()))?;
    let body_start = bytes[end..]
        .iter()
        .position(|b| *b == b'\n')
        .map(|i| end + i + 1)
        .ok_or_else(|| corrupt("header does not end with a newline".into()))?;
    let header = std::str::from_utf8(&bytes[..end]).map_err(|_| corrupt("header is not text".into()))?;

    let mut encoding = None;
    let mut vertex_count = None;
    let mut properties: Vec<Property> = Vec::new();
    let mut in_vertex = false;
    let mut seen_vertex = false;
    for line in header.lines().skip(1) {
        let tokens: Vec<&str> = line.split_whitespace().collect();
        match tokens.as_slice() {
            ["format", kind, _version] => {
                encoding = Some(match *kind {
                    "ascii" => Encoding::Ascii,
                    "binary_little_endian" => Encoding::LittleEndian,
                    "binary_big_endian" => Encoding::BigEndian,
                    other => return Err(corrupt(format!("unknown format {other}"))),
                })
            }
            ["element", name, count] => {
                if *name == "vertex" && !seen_vertex {
                    // u64, not usize: the page (32-bit) and the CLI refuse the same counts.
                    let n = count.parse::<u64>().map_err(|_| corrupt(format!("vertex count {count:?}")))?;
                    crate::limits::at_most(file_name, "PLY vertices", n, crate::limits::MAX_PLY_VERTICES)?;
                    vertex_count = Some(n as usize);
                    in_vertex = true;
                    seen_vertex = true;
                } else if seen_vertex {
                    // Elements after the vertices (faces, edges) are not needed.
                    in_vertex = false;
                } else {
                    return Err(corrupt(format!("element {name} comes before the vertices; Instant3D reads point clouds whose first element is vertex")));
                }
            }
            ["property", "list", ..] if in_vertex => {
                return Err(corrupt("vertex has a list property; expected scalar properties only".into()))
            }
            ["property", kind, name] if in_vertex => {
                let scalar = ScalarType::parse(kind).ok_or_else(|| corrupt(format!("unknown property type {kind}")))?;
                properties.push(Property { name: name.to_string(), scalar });
            }
            _ => {}
        }
    }
    let encoding = encoding.ok_or_else(|| corrupt("no format line".into()))?;
    let count = vertex_count.ok_or_else(|| corrupt("no vertex element".into()))?;
    let index = |name: &str| properties.iter().position(|p| p.name == name);
    let (Some(ix), Some(iy), Some(iz)) = (index("x"), index("y"), index("z")) else {
        return Err(corrupt("vertex has no x, y, z properties".into()));
    };
    let colour = match (index("red"), index("green"), index("blue")) {
        (Some(r), Some(g), Some(b)) => Some([r, g, b]),
        _ => None,
    };
    // Colours stored as floats are in [0, 1]; as integers, in [0, 255].
    let to_u8 = |value: f64, scalar: ScalarType| -> u8 {
        let v = if matches!(scalar, ScalarType::F32 | ScalarType::F64) { value * 255.0 } else { value };
        v.round().clamp(0.0, 255.0) as u8
    };

    let body = &bytes[body_start..];
    let mut out = Vec::with_capacity(count.min(body.len()));
    let mut values = vec![0.0f64; properties.len()];
    let make = |values: &[f64]| ColoredPoint {
        xyz: [values[ix] as f32, values[iy] as f32, values[iz] as f32],
        rgb: colour.map(|c| [0, 1, 2].map(|k| to_u8(values[c[k]], properties[c[k]].scalar))).unwrap_or([255, 255, 255]),
    };
    let finite = |i: usize, point: Option<&ColoredPoint>| match point {
        Some(p) if !p.xyz.iter().all(|v| v.is_finite()) => {
            Err(corrupt(format!("vertex {i} is at {:?}, not a finite position", p.xyz)))
        }
        _ => Ok(()),
    };
    if encoding == Encoding::Ascii {
        let text = std::str::from_utf8(body).map_err(|_| corrupt("ascii body is not text".into()))?;
        let mut lines = text.lines().filter(|l| !l.trim().is_empty());
        for i in 0..count {
            let line =
                lines.next().ok_or_else(|| corrupt(format!("truncated: {count} vertices declared, {i} found")))?;
            let mut tokens = line.split_whitespace();
            for slot in values.iter_mut() {
                let token = tokens.next().ok_or_else(|| corrupt(format!("vertex {i} has too few values")))?;
                *slot = token.parse().map_err(|_| corrupt(format!("vertex {i}: {token:?} is not a number")))?;
            }
            out.push(make(&values));
            finite(i, out.last())?;
        }
    } else {
        let stride: usize = properties.iter().map(|p| p.scalar.size()).sum();
        let needed = stride.checked_mul(count).ok_or_else(|| corrupt("vertex count too large".into()))?;
        if body.len() < needed {
            return Err(corrupt(format!("truncated: {count} vertices need {needed} bytes, {} present", body.len())));
        }
        for record in body[..needed].chunks_exact(stride) {
            let mut offset = 0;
            for (slot, property) in values.iter_mut().zip(&properties) {
                let size = property.scalar.size();
                *slot = property.scalar.decode(&record[offset..offset + size], encoding);
                offset += size;
            }
            out.push(make(&values));
            finite(out.len() - 1, out.last())?;
        }
    }
    Ok(out)
}

/// A point with a unit normal, as dense clouds from the NeRF carry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrientedPoint {
    pub xyz: [f32; 3],
    pub normal: [f32; 3],
    pub rgb: [u8; 3],
}

/// Binary little-endian PLY with float x, y, z, nx, ny, nz and uchar
/// red, green, blue: 27 bytes a point after the header.
pub fn write_ply_oriented(points: &[OrientedPoint]) -> Vec<u8> {
    let header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment written by Instant3D\nelement vertex {}\n\
         property float x\nproperty float y\nproperty float z\n\
         property float nx\nproperty float ny\nproperty float nz\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n",
        points.len()
    );
    let mut out = Vec::with_capacity(header.len() + points.len() * 27);
    out.extend_from_slice(header.as_bytes());
    for point in points {
        for c in point.xyz.iter().chain(&point.normal) {
            out.extend_from_slice(&c.to_le_bytes());
        }
        out.extend_from_slice(&point.rgb);
    }
    out
}

/// Binary little-endian PLY of an indexed mesh: vertices with x, y, z,
/// then nx, ny, nz and red, green, blue where the mesh has them, and faces
/// as `list uchar int vertex_indices` (the layout MeshLab and Blender write).
pub fn write_ply_mesh(mesh: &crate::geometry::Mesh) -> Vec<u8> {
    let n = mesh.positions.len();
    let (with_normals, with_colours) = (mesh.normals.len() == n, mesh.colours.len() == n);
    let mut header = format!("ply\nformat binary_little_endian 1.0\ncomment written by Instant3D\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\n");
    if with_normals {
        header.push_str("property float nx\nproperty float ny\nproperty float nz\n");
    }
    if with_colours {
        header.push_str("property uchar red\nproperty uchar green\nproperty uchar blue\n");
    }
    header.push_str(&format!(
        "element face {}\nproperty list uchar int vertex_indices\nend_header\n",
        mesh.triangles.len()
    ));
    let mut out = Vec::with_capacity(header.len() + n * 27 + mesh.triangles.len() * 13);
    out.extend_from_slice(header.as_bytes());
    for i in 0..n {
        for c in mesh.positions[i] {
            out.extend_from_slice(&c.to_le_bytes());
        }
        if with_normals {
            for c in mesh.normals[i] {
                out.extend_from_slice(&c.to_le_bytes());
            }
        }
        if with_colours {
            out.extend_from_slice(&mesh.colours[i]);
        }
    }
    for tri in &mesh.triangles {
        out.push(3);
        for v in tri {
            out.extend_from_slice(&(*v as i32).to_le_bytes());
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud() -> Vec<ColoredPoint> {
        vec![
            ColoredPoint { xyz: [0.0, -1.5, 3.25], rgb: [255, 0, 17] },
            ColoredPoint { xyz: [1e-7, f32::MAX, -0.0], rgb: [1, 2, 3] },
            ColoredPoint { xyz: [0.1, 0.2, 0.3], rgb: [128, 128, 128] },
        ]
    }

    #[test]
    fn binary_round_trip_is_exact_and_sized_as_declared() {
        let bytes = write_ply(&cloud());
        let text = String::from_utf8_lossy(&bytes);
        assert!(text.starts_with("ply\nformat binary_little_endian 1.0\n") && text.contains("element vertex 3\n"));
        let header_len = text.find("end_header\n").unwrap() + "end_header\n".len();
        assert_eq!(bytes.len(), header_len + 3 * 15);
        let back = read_ply("c.ply", &bytes).unwrap();
        assert_eq!(back.len(), 3);
        for (a, b) in cloud().iter().zip(&back) {
            assert_eq!(a.xyz.map(f32::to_bits), b.xyz.map(f32::to_bits));
            assert_eq!(a.rgb, b.rgb);
        }
    }

    #[test]
    fn reads_ascii_and_big_endian_with_extra_properties_and_faces() {
        let ascii = "ply\nformat ascii 1.0\nelement vertex 2\nproperty double x\nproperty double y\nproperty double z\nproperty float nx\n\
                     property uchar red\nproperty uchar green\nproperty uchar blue\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n\
                     1 2 3 0.5 10 20 30\n-1 -2 -3 0.5 40 50 60\n3 0 1 1\n";
        let points = read_ply("a.ply", ascii.as_bytes()).unwrap();
        assert_eq!(
            points,
            vec![
                ColoredPoint { xyz: [1.0, 2.0, 3.0], rgb: [10, 20, 30] },
                ColoredPoint { xyz: [-1.0, -2.0, -3.0], rgb: [40, 50, 60] }
            ]
        );

        let mut big = b"ply\nformat binary_big_endian 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n".to_vec();
        for c in [1.5f32, -2.0, 4.0] {
            big.extend_from_slice(&c.to_be_bytes());
        }
        assert_eq!(
            read_ply("b.ply", &big).unwrap(),
            vec![ColoredPoint { xyz: [1.5, -2.0, 4.0], rgb: [255, 255, 255] }]
        );
    }

    #[test]
    fn a_reconstruction_writes_one_vertex_per_point() {
        let recon = crate::synthetic::scene::synthetic_scene(&Default::default()).unwrap().truth;
        let back = read_ply("r.ply", &write_ply(&points_of(&recon))).unwrap();
        assert_eq!(back.len(), recon.points3d.len());
        for (point, vertex) in recon.points3d.values().zip(&back) {
            assert_eq!(vertex.rgb, point.rgb);
            assert!((0..3).all(|k| (vertex.xyz[k] as f64 - point.xyz[k]).abs() <= 1e-7 * point.xyz[k].abs().max(1.0)));
        }
    }

    #[test]
    fn truncated_and_foreign_files_are_named() {
        let bytes = write_ply(&cloud());
        let err = read_ply("cut.ply", &bytes[..bytes.len() - 1]).unwrap_err();
        assert_eq!(err.kind(), "corrupt-file");
        assert!(err.to_string().starts_with("cut.ply:") && err.to_string().contains("truncated"), "{err}");
        assert_eq!(read_ply("x.obj", b"v 1 2 3\n").unwrap_err().kind(), "unsupported-format");
    }
}
