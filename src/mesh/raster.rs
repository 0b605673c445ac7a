//! A small z-buffer rasteriser for meshes seen through a [`Camera`]: the
//! silhouette (which pixel centres a triangle covers) to compare with a
//! photo's alpha mask, and a shaded preview (vertex colour times a
//! head-light Lambert term on the face normal) to look at. Vertices are
//! projected with the camera's own model, distortion included; triangles
//! are then filled as straight-edged in the image, with depth interpolated
//! as 1/z. Pixel centres sit at +0.5, the COLMAP convention the rest of
//! the crate uses. Also a point cloud splatted through a camera (nearest
//! point wins each pixel), with a box's edges drawn over it: what one looks
//! at to judge a dense cloud against a reference box.

use nalgebra::Vector3;

use super::{triangle_cross, Mesh};
use crate::error::{Error, Result};
use crate::geometry::{Camera, Rigid3};
use crate::io::image::DecodedImage;

/// Per pixel: the nearest triangle (or `u32::MAX`) and its depth.
#[derive(Debug, Clone, PartialEq)]
pub struct Raster {
    pub width: u32,
    pub height: u32,
    pub triangle: Vec<u32>,
    pub depth: Vec<f32>,
}

pub const NO_TRIANGLE: u32 = u32::MAX;

impl Raster {
    /// Which pixels some triangle covers.
    pub fn coverage(&self) -> Vec<bool> {
        self.triangle.iter().map(|t| *t != NO_TRIANGLE).collect()
    }
}

/// Rasterises `mesh` (world coordinates) at the camera's size.
pub fn rasterize(mesh: &Mesh, camera: &Camera, cam_from_world: &Rigid3) -> Result<Raster> {
    let (w, h) = (camera.width, camera.height);
    if w == 0 || h == 0 {
        return Err(Error::InvalidInput { detail: format!("cannot rasterise into a {w}x{h} image") });
    }
    let projected: Vec<Option<(f64, f64, f64)>> = mesh
        .positions
        .iter()
        .map(|p| {
            let cam = cam_from_world.transform_point(&Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64));
            camera.img_from_cam(&cam).map(|px| (px.x, px.y, cam.z))
        })
        .collect();
    let mut raster = Raster {
        width: w,
        height: h,
        triangle: vec![NO_TRIANGLE; (w * h) as usize],
        depth: vec![f32::INFINITY; (w * h) as usize],
    };
    for (t, tri) in mesh.triangles.iter().enumerate() {
        let (Some(a), Some(b), Some(c)) =
            (projected[tri[0] as usize], projected[tri[1] as usize], projected[tri[2] as usize])
        else {
            continue;
        };
        let area = (b.0 - a.0) * (c.1 - a.1) - (b.1 - a.1) * (c.0 - a.0);
        if area.abs() < 1e-12 {
            continue;
        }
        let x0 = a.0.min(b.0).min(c.0).floor().max(0.0) as i64;
        let x1 = (a.0.max(b.0).max(c.0).ceil() as i64).min(w as i64 - 1);
        let y0 = a.1.min(b.1).min(c.1).floor().max(0.0) as i64;
        let y1 = (a.1.max(b.1).max(c.1).ceil() as i64).min(h as i64 - 1);
        for y in y0..=y1 {
            let py = y as f64 + 0.5;
            for x in x0..=x1 {
                let px = x as f64 + 0.5;
                // Barycentric weights from the signed areas opposite each vertex.
                let wa = ((b.0 - px) * (c.1 - py) - (b.1 - py) * (c.0 - px)) / area;
                let wb = ((c.0 - px) * (a.1 - py) - (c.1 - py) * (a.0 - px)) / area;
                let wc = 1.0 - wa - wb;
                if wa < 0.0 || wb < 0.0 || wc < 0.0 {
                    continue;
                }
                let depth = 1.0 / (wa / a.2 + wb / b.2 + wc / c.2);
                let i = (y as u32 * w + x as u32) as usize;
                if (depth as f32) < raster.depth[i] {
                    raster.depth[i] = depth as f32;
                    raster.triangle[i] = t as u32;
                }
            }
        }
    }
    Ok(raster)
}

/// Intersection over union of two masks of the same size.
pub fn iou(a: &[bool], b: &[bool]) -> Result<f64> {
    if a.len() != b.len() || a.is_empty() {
        return Err(Error::InvalidInput { detail: format!("comparing masks of {} and {} pixels", a.len(), b.len()) });
    }
    let inter = a.iter().zip(b).filter(|(x, y)| **x && **y).count();
    let union = a.iter().zip(b).filter(|(x, y)| **x || **y).count();
    Ok(if union == 0 { 1.0 } else { inter as f64 / union as f64 })
}

/// Pixels whose alpha is at least half: the object's mask in an RGBA photo.
pub fn alpha_mask(image: &DecodedImage) -> Vec<bool> {
    image.rgba.chunks_exact(4).map(|px| px[3] >= 128).collect()
}

/// Colours of `points` (world coordinates) seen through the camera on
/// `background`: each point covers the `radius`-pixel square around its
/// projection, the nearest point winning a pixel. Returns the picture and
/// how many points fell inside the frame in front of the camera.
pub fn splat_points(
    points: &[crate::io::ply::OrientedPoint],
    camera: &Camera,
    cam_from_world: &Rigid3,
    radius: u32,
    background: [u8; 3],
) -> (DecodedImage, usize) {
    let (w, h) = (camera.width, camera.height);
    let mut depth = vec![f32::INFINITY; (w * h) as usize];
    let mut rgba: Vec<u8> = (0..w * h).flat_map(|_| [background[0], background[1], background[2], 255]).collect();
    let mut seen = 0;
    for p in points {
        let cam = cam_from_world.transform_point(&Vector3::new(p.xyz[0] as f64, p.xyz[1] as f64, p.xyz[2] as f64));
        let Some(px) = camera.img_from_cam(&cam).filter(|_| cam.z > 0.0) else { continue };
        let (cx, cy) = (px.x.floor() as i64, px.y.floor() as i64);
        if cx < 0 || cy < 0 || cx >= w as i64 || cy >= h as i64 {
            continue;
        }
        seen += 1;
        let r = radius as i64;
        for y in (cy - r).max(0)..=(cy + r).min(h as i64 - 1) {
            for x in (cx - r).max(0)..=(cx + r).min(w as i64 - 1) {
                let i = (y as u32 * w + x as u32) as usize;
                if (cam.z as f32) < depth[i] {
                    depth[i] = cam.z as f32;
                    rgba[i * 4..i * 4 + 3].copy_from_slice(&p.rgb);
                }
            }
        }
    }
    (DecodedImage { width: w, height: h, rgba }, seen)
}

/// Draws the 12 edges of the axis-aligned box `[lo, hi]` (world
/// coordinates) into `image` as seen through the camera, in `colour`; the
/// parts behind the camera are left out.
pub fn draw_box(
    image: &mut DecodedImage,
    camera: &Camera,
    cam_from_world: &Rigid3,
    lo: [f64; 3],
    hi: [f64; 3],
    colour: [u8; 3],
) {
    let corner = |i: usize| {
        Vector3::new(
            if i & 1 == 0 { lo[0] } else { hi[0] },
            if i & 2 == 0 { lo[1] } else { hi[1] },
            if i & 4 == 0 { lo[2] } else { hi[2] },
        )
    };
    for a in 0..8usize {
        for bit in [1, 2, 4] {
            if a & bit != 0 {
                continue;
            }
            let (p, q) = (corner(a), corner(a | bit));
            // Sampled densely along the edge in the world, so lens distortion bends it as it should.
            let steps = 400;
            for k in 0..=steps {
                let world = p + (q - p) * (k as f64 / steps as f64);
                let cam = cam_from_world.transform_point(&world);
                let Some(px) = camera.img_from_cam(&cam).filter(|_| cam.z > 0.0) else { continue };
                let (x, y) = (px.x.floor(), px.y.floor());
                if x >= 0.0 && y >= 0.0 && x < image.width as f64 && y < image.height as f64 {
                    let i = ((y as u32 * image.width + x as u32) * 4) as usize;
                    image.rgba[i..i + 3].copy_from_slice(&colour);
                }
            }
        }
    }
}

/// Light that reaches faces turned away from the head-light.
const AMBIENT: f32 = 0.2;

/// A shaded preview on `background`: vertex colour (grey without colours)
/// times ambient plus head-light Lambert on the face normal.
pub fn shade(
    mesh: &Mesh,
    raster: &Raster,
    camera: &Camera,
    cam_from_world: &Rigid3,
    background: [u8; 3],
) -> DecodedImage {
    let rotation = cam_from_world.rotation;
    let mut rgba = Vec::with_capacity(raster.triangle.len() * 4);
    let with_colours = mesh.colours.len() == mesh.positions.len();
    for (i, &t) in raster.triangle.iter().enumerate() {
        if t == NO_TRIANGLE {
            rgba.extend_from_slice(&[background[0], background[1], background[2], 255]);
            continue;
        }
        let tri = &mesh.triangles[t as usize];
        let n = triangle_cross(&mesh.positions, tri);
        let n_cam = rotation * Vector3::new(n[0] as f64, n[1] as f64, n[2] as f64);
        let pixel =
            nalgebra::Vector2::new((i as u32 % raster.width) as f64 + 0.5, (i as u32 / raster.width) as f64 + 0.5);
        let ray = camera.ray_from_img(&pixel);
        let lambert = (-n_cam.dot(&ray) / n_cam.norm().max(1e-30)).max(0.0) as f32;
        let light = AMBIENT + (1.0 - AMBIENT) * lambert;
        let base = if with_colours {
            let c = tri.map(|v| mesh.colours[v as usize]);
            [0, 1, 2].map(|k| (c[0][k] as f32 + c[1][k] as f32 + c[2][k] as f32) / 3.0)
        } else {
            [200.0; 3]
        };
        rgba.extend(base.map(|c| (c * light).round().clamp(0.0, 255.0) as u8));
        rgba.push(255);
    }
    DecodedImage { width: raster.width, height: raster.height, rgba }
}
