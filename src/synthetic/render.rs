//! A small textured scene rendered on the CPU with exact cameras: a ground
//! plane, a few boxes turned about the vertical, and two standing panels,
//! each covered in rich, non-repeating procedural texture (multi-octave
//! value noise, random coloured discs and line strokes, all hashed from
//! surface coordinates, so no two places look alike and SIFT-like features
//! find many distinct keypoints). Shading is Lambertian, so a surface point
//! has the same colour from every view, which makes photo-consistency a
//! test of the cameras. This is what end-to-end tests reconstruct and what
//! the page offers as its built-in demo sample (it is made here, so it may ship).
//!
//! World axes: z up, the ground at z = 0. Cameras use COLMAP's convention.

use nalgebra::{Rotation3, Vector2, Vector3};

use super::rng::{splitmix64, Rng};
use super::scene::camera_ring;
use crate::error::{Error, Result};
use crate::geometry::reconstruction::ImageId;
use crate::geometry::{Camera, Image, Reconstruction, Rigid3};
use crate::io::image::DecodedImage;

/// Rays closer than this are ignored, so a ray never hits the surface it leaves.
const MIN_HIT_DISTANCE: f64 = 1e-6;
const GROUND_HALF_EXTENT: f64 = 6.0;
/// The boxes and panels lie within about 3.4 m of the centre.
const MIN_RING_RADIUS: f64 = 3.5;

#[derive(Debug, Clone, PartialEq)]
pub struct RenderOptions {
    pub width: u32,
    pub height: u32,
    pub num_views: usize,
    /// Focal length in pixels (PINHOLE, principal point at the image centre).
    pub focal_px: f64,
    /// Cameras on a ring around the scene centre, looking at it.
    pub ring_radius: f64,
    pub ring_height: f64,
    /// Chooses the layout of the boxes and all texture.
    pub seed: u64,
    /// Samples per pixel along each axis (2 means 4 samples a pixel).
    pub supersampling: u32,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            width: 320,
            height: 240,
            num_views: 16,
            focal_px: 280.0,
            ring_radius: 5.5,
            ring_height: 2.6,
            seed: 7,
            supersampling: 2,
        }
    }
}

impl RenderOptions {
    pub fn check(&self) -> Result<()> {
        let ok = self.width >= 8
            && self.height >= 8
            && self.num_views >= 1
            && self.focal_px > 0.0
            && self.ring_radius > 0.0
            && (1..=8).contains(&self.supersampling);
        if !ok {
            return Err(Error::InvalidInput { detail: format!("render options {self:?}: need at least 8x8 pixels, one view, positive focal and radius, supersampling 1-8") });
        }
        if self.ring_radius <= MIN_RING_RADIUS {
            return Err(Error::InvalidInput {
                detail: format!(
                    "ring_radius must exceed {MIN_RING_RADIUS} m, or cameras stand among the boxes and panels"
                ),
            });
        }
        Ok(())
    }
}

/// One rendered view: the picture and its depth map.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderedView {
    pub name: String,
    pub image: DecodedImage,
    /// Camera-frame z of the surface seen at each pixel centre; infinity for sky.
    pub depth: Vec<f32>,
}

/// The views and the exact reconstruction they come from (cameras and
/// poses; no points, the scene is surfaces).
#[derive(Debug, Clone)]
pub struct RenderedScene {
    pub views: Vec<RenderedView>,
    pub truth: Reconstruction,
}

impl RenderedScene {
    /// `(file name, PNG bytes)` for every view, as the page offers them for download or intake.
    pub fn png_files(&self) -> Result<Vec<(String, Vec<u8>)>> {
        self.views.iter().map(|view| Ok((view.name.clone(), encode_png(&view.image)?))).collect()
    }
}

/// A box standing on the ground, turned by `yaw` about z.
#[derive(Debug, Clone)]
struct SceneBox {
    centre: Vector3<f64>,
    half: Vector3<f64>,
    world_from_box: Rotation3<f64>,
    /// `world_from_box.inverse()`, kept: every ray needs it.
    box_from_world: Rotation3<f64>,
    /// The squared radius of the sphere about `centre` that holds the box.
    bound_sq: f64,
}

impl SceneBox {
    fn new(centre: Vector3<f64>, half: Vector3<f64>, world_from_box: Rotation3<f64>) -> Self {
        Self { centre, half, world_from_box, box_from_world: world_from_box.inverse(), bound_sq: half.norm_squared() }
    }

    /// Whether the line of the ray passes clear of the box's bounding
    /// sphere (with a margin far above rounding), so that the slab test
    /// would miss too: most rays miss most boxes, and this is cheaper.
    fn surely_missed(&self, origin: &Vector3<f64>, direction: &Vector3<f64>) -> bool {
        let oc = origin - self.centre;
        let (dd, od, oo) = (direction.norm_squared(), oc.dot(direction), oc.norm_squared());
        oo * dd - od * od > self.bound_sq * dd * (1.0 + 1e-6) + 1e-9 * oo * dd
    }
}

/// A rectangle: corner + two perpendicular edge vectors.
#[derive(Debug, Clone)]
struct Panel {
    corner: Vector3<f64>,
    edge_u: Vector3<f64>,
    edge_v: Vector3<f64>,
    /// Derived once, as every ray would otherwise: the unit normal, the
    /// edges' squared lengths and lengths.
    normal: Vector3<f64>,
    edge_u_sq: f64,
    edge_v_sq: f64,
    edge_u_len: f64,
    edge_v_len: f64,
}

impl Panel {
    fn new(corner: Vector3<f64>, edge_u: Vector3<f64>, edge_v: Vector3<f64>) -> Self {
        Self {
            corner,
            edge_u,
            edge_v,
            normal: edge_u.cross(&edge_v).normalize(),
            edge_u_sq: edge_u.norm_squared(),
            edge_v_sq: edge_v.norm_squared(),
            edge_u_len: edge_u.norm(),
            edge_v_len: edge_v.norm(),
        }
    }
}

/// What a ray hit.
#[derive(Debug, Clone, Copy)]
pub struct Hit {
    pub distance: f64,
    pub point: Vector3<f64>,
    pub normal: Vector3<f64>,
    /// Which surface, for texturing.
    surface: u64,
    /// Metric coordinates on that surface.
    uv: Vector2<f64>,
}

/// The scene's geometry and texture.
#[derive(Debug, Clone)]
pub struct TexturedScene {
    seed: u64,
    boxes: Vec<SceneBox>,
    panels: Vec<Panel>,
    light_dir: Vector3<f64>,
}

fn hash3(a: i64, b: i64, c: u64) -> u64 {
    let mut x = c ^ (a as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (b as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    splitmix64(&mut x)
}

fn unit(h: u64) -> f64 {
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Smooth value noise in [0, 1] on the integer lattice.
fn value_noise(p: Vector2<f64>, seed: u64) -> f64 {
    let (ix, iy) = (p.x.floor(), p.y.floor());
    let (fx, fy) = (p.x - ix, p.y - iy);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let (ix, iy) = (ix as i64, iy as i64);
    let corner = |dx: i64, dy: i64| unit(hash3(ix + dx, iy + dy, seed));
    let top = corner(0, 0) + (corner(1, 0) - corner(0, 0)) * sx;
    let bottom = corner(0, 1) + (corner(1, 1) - corner(0, 1)) * sx;
    top + (bottom - top) * sy
}

fn hue_colour(h: u64) -> Vector3<f64> {
    // Saturated colours spread round the hue circle.
    let hue = unit(h) * 6.0;
    let x = 1.0 - (hue % 2.0 - 1.0).abs();
    let (r, g, b) = match hue as u32 {
        0 => (1.0, x, 0.0),
        1 => (x, 1.0, 0.0),
        2 => (0.0, 1.0, x),
        3 => (0.0, x, 1.0),
        4 => (x, 0.0, 1.0),
        _ => (1.0, 0.0, x),
    };
    let light = 0.35 + 0.6 * unit(h.rotate_left(17));
    Vector3::new(r, g, b) * light
}

impl TexturedScene {
    pub fn new(seed: u64) -> Self {
        let mut rng = Rng::new(seed);
        let mut boxes = Vec::new();
        // Boxes around the centre at different sizes and turns; positions are
        // jittered from a loose layout so they neither overlap nor line up.
        let layout = [(-1.1, -0.6), (1.0, -0.9), (0.2, 1.1), (-0.9, 1.3), (1.5, 0.8)];
        for (x, y) in layout {
            let half = Vector3::new(rng.uniform(0.25, 0.5), rng.uniform(0.25, 0.5), rng.uniform(0.2, 0.7));
            let centre = Vector3::new(x + rng.uniform(-0.15, 0.15), y + rng.uniform(-0.15, 0.15), half.z);
            let world_from_box = Rotation3::from_axis_angle(&Vector3::z_axis(), rng.uniform(0.0, std::f64::consts::PI));
            boxes.push(SceneBox::new(centre, half, world_from_box));
        }
        let panels = vec![
            Panel::new(Vector3::new(-2.6, 2.4, 0.0), Vector3::new(2.4, 0.4, 0.0), Vector3::new(0.0, 0.0, 1.0)),
            Panel::new(Vector3::new(2.6, -2.2, 0.0), Vector3::new(-0.6, -1.8, 0.0), Vector3::new(0.0, 0.0, 0.9)),
        ];
        Self { seed, boxes, panels, light_dir: Vector3::new(0.4, 0.3, 0.85).normalize() }
    }

    /// Nearest surface along a ray (`direction` need not be unit length;
    /// `distance` is in units of it).
    pub fn cast(&self, origin: &Vector3<f64>, direction: &Vector3<f64>) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        let mut consider = |hit: Hit| {
            if hit.distance > MIN_HIT_DISTANCE && best.is_none_or(|b| hit.distance < b.distance) {
                best = Some(hit);
            }
        };
        // Ground.
        if direction.z.abs() > 1e-12 {
            let t = -origin.z / direction.z;
            let point = origin + direction * t;
            if point.x.abs() <= GROUND_HALF_EXTENT && point.y.abs() <= GROUND_HALF_EXTENT {
                consider(Hit { distance: t, point, normal: Vector3::z(), surface: 0, uv: point.xy() });
            }
        }
        for (i, b) in self.boxes.iter().enumerate() {
            if b.surely_missed(origin, direction) {
                continue;
            }
            // Into the box frame; slab test.
            let o = b.box_from_world * (origin - b.centre);
            let d = b.box_from_world * direction;
            let (mut t_near, mut t_far, mut axis, mut sign) = (f64::NEG_INFINITY, f64::INFINITY, 0usize, 1.0);
            let mut missed = false;
            for k in 0..3 {
                if d[k].abs() < 1e-15 {
                    if o[k].abs() > b.half[k] {
                        missed = true;
                    }
                    continue;
                }
                let (t0, t1) = ((-b.half[k] - o[k]) / d[k], (b.half[k] - o[k]) / d[k]);
                let (lo, hi) = if t0 < t1 { (t0, t1) } else { (t1, t0) };
                if lo > t_near {
                    t_near = lo;
                    axis = k;
                    sign = if d[k] > 0.0 { -1.0 } else { 1.0 };
                }
                t_far = t_far.min(hi);
            }
            if missed || t_near > t_far || t_far < MIN_HIT_DISTANCE {
                continue;
            }
            let local = o + d * t_near;
            let mut normal_local = Vector3::zeros();
            normal_local[axis] = sign;
            // Face coordinates: the two other axes, metric.
            let (a, c) = ((axis + 1) % 3, (axis + 2) % 3);
            let face = 1 + i as u64 * 6 + axis as u64 * 2 + (sign > 0.0) as u64;
            consider(Hit {
                distance: t_near,
                point: origin + direction * t_near,
                normal: b.world_from_box * normal_local,
                surface: face,
                uv: Vector2::new(local[a], local[c]),
            });
        }
        for (i, p) in self.panels.iter().enumerate() {
            let normal = p.normal;
            let denom = normal.dot(direction);
            if denom.abs() < 1e-12 {
                continue;
            }
            let t = normal.dot(&(p.corner - origin)) / denom;
            let point = origin + direction * t;
            let rel = point - p.corner;
            let (u, v) = (rel.dot(&p.edge_u) / p.edge_u_sq, rel.dot(&p.edge_v) / p.edge_v_sq);
            if (0.0..=1.0).contains(&u) && (0.0..=1.0).contains(&v) {
                let facing = if denom < 0.0 { normal } else { -normal };
                let uv = Vector2::new(u * p.edge_u_len, v * p.edge_v_len);
                consider(Hit { distance: t, point, normal: facing, surface: 100 + i as u64, uv });
            }
        }
        best
    }

    /// Albedo at a surface point: noise, discs and strokes, all hashed.
    fn albedo(&self, surface: u64, uv: Vector2<f64>) -> Vector3<f64> {
        let seed = splitmix64(&mut (self.seed ^ surface.wrapping_mul(0xA24B_AED4_963E_E407)));
        let base = hue_colour(seed) * 0.6 + Vector3::repeat(0.25);
        // Four octaves from 3 to 24 cycles a metre.
        let mut noise = 0.0;
        let mut amplitude = 0.5;
        let mut frequency = 3.0;
        for octave in 0..4u64 {
            noise += amplitude * value_noise(uv * frequency, seed.wrapping_add(octave));
            amplitude *= 0.5;
            frequency *= 2.0;
        }
        let mut colour = base * (0.35 + 0.9 * noise);

        // Discs: at most one per 0.3 m cell, checked in the 3x3 neighbourhood.
        const DISC_CELL: f64 = 0.3;
        let cell = (uv / DISC_CELL).map(f64::floor);
        for dy in -1..=1 {
            for dx in -1..=1 {
                let (cx, cy) = (cell.x as i64 + dx, cell.y as i64 + dy);
                let h = hash3(cx, cy, seed ^ 0xD15C);
                if unit(h) > 0.7 {
                    continue;
                }
                let centre = Vector2::new(
                    (cx as f64 + unit(h.rotate_left(9))) * DISC_CELL,
                    (cy as f64 + unit(h.rotate_left(21))) * DISC_CELL,
                );
                let radius = DISC_CELL * (0.08 + 0.3 * unit(h.rotate_left(33)));
                let d = (uv - centre).norm();
                if d < radius {
                    let ring = unit(h.rotate_left(45)) > 0.5 && d > 0.6 * radius;
                    colour = if ring { hue_colour(h ^ 0xFF) * 0.3 } else { hue_colour(h.rotate_left(3)) };
                }
            }
        }
        // Strokes: one dark segment per 0.5 m cell.
        const STROKE_CELL: f64 = 0.5;
        let cell = (uv / STROKE_CELL).map(f64::floor);
        for dy in -1..=1 {
            for dx in -1..=1 {
                let (cx, cy) = (cell.x as i64 + dx, cell.y as i64 + dy);
                let h = hash3(cx, cy, seed ^ 0x5EC7);
                let a = Vector2::new(
                    (cx as f64 + unit(h)) * STROKE_CELL,
                    (cy as f64 + unit(h.rotate_left(13))) * STROKE_CELL,
                );
                let length = STROKE_CELL * (0.4 + 0.8 * unit(h.rotate_left(39)));
                let width = 0.008 + 0.012 * unit(h.rotate_left(51));
                // Out of the stroke's reach from its start (with a margin far
                // above rounding): the segment test below would say no, so
                // the sine and cosine, a seventh of the render, are skipped.
                if (uv - a).norm() > length * (1.0 + 1e-9) + width + 1e-9 {
                    continue;
                }
                let angle = unit(h.rotate_left(27)) * std::f64::consts::TAU;
                let b = a + Vector2::new(angle.cos(), angle.sin()) * length;
                let ab = b - a;
                let s = ((uv - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
                if (uv - (a + ab * s)).norm() < width {
                    colour = hue_colour(h.rotate_left(7)) * 0.25;
                }
            }
        }
        colour
    }

    /// Linear RGB of what a ray sees; the sky is a plain vertical gradient.
    pub fn shade(&self, origin: &Vector3<f64>, direction: &Vector3<f64>) -> (Vector3<f64>, Option<Hit>) {
        match self.cast(origin, direction) {
            Some(hit) => {
                let lambert = hit.normal.dot(&self.light_dir).max(0.0);
                (self.albedo(hit.surface, hit.uv) * (0.35 + 0.65 * lambert), Some(hit))
            }
            None => {
                let up = direction.normalize().z.clamp(-1.0, 1.0);
                (Vector3::new(0.62, 0.74, 0.9) * (0.8 + 0.2 * up), None)
            }
        }
    }

    /// Renders one view through `camera` at `cam_from_world`.
    pub fn render(&self, camera: &Camera, cam_from_world: &Rigid3, supersampling: u32) -> (DecodedImage, Vec<f32>) {
        let (w, h) = (camera.width, camera.height);
        let world_from_cam = cam_from_world.inverse();
        let origin = world_from_cam.translation;
        let mut rgba = Vec::with_capacity((w * h * 4) as usize);
        let mut depth = Vec::with_capacity((w * h) as usize);
        let n = supersampling.max(1);
        let ray =
            |px: f64, py: f64| world_from_cam.transform_vector(&camera.cam_from_img(&Vector2::new(px, py)).push(1.0));
        for row in 0..h {
            for col in 0..w {
                let mut sum = Vector3::zeros();
                for sy in 0..n {
                    for sx in 0..n {
                        let (px, py) =
                            (col as f64 + (sx as f64 + 0.5) / n as f64, row as f64 + (sy as f64 + 0.5) / n as f64);
                        sum += self.shade(&origin, &ray(px, py)).0;
                    }
                }
                let colour = sum / (n * n) as f64;
                // Camera-frame rays have z = 1, so the hit distance is the depth.
                let centre_depth = self
                    .cast(&origin, &ray(col as f64 + 0.5, row as f64 + 0.5))
                    .map_or(f32::INFINITY, |hit| hit.distance as f32);
                depth.push(centre_depth);
                for c in 0..3 {
                    // sRGB-ish gamma so the picture looks like a photo.
                    rgba.push((colour[c].clamp(0.0, 1.0).powf(1.0 / 2.2) * 255.0).round() as u8);
                }
                rgba.push(255);
            }
        }
        (DecodedImage { width: w, height: h, rgba }, depth)
    }
}

/// The scene and the true cameras of a ring render, without pixels: view
/// `i` is image id `i + 1` of the reconstruction.
fn textured_ring(options: &RenderOptions) -> Result<(TexturedScene, Reconstruction)> {
    options.check()?;
    let scene = TexturedScene::new(options.seed);
    let camera = Camera::pinhole(
        options.focal_px,
        options.focal_px,
        options.width as f64 / 2.0,
        options.height as f64 / 2.0,
        options.width,
        options.height,
    );
    let target = Vector3::new(0.2, 0.3, 0.45);
    let poses = camera_ring(options.num_views, options.ring_radius, options.ring_height, &target);
    let mut truth = Reconstruction::new();
    truth.cameras.insert(1, camera);
    for (i, cam_from_world) in poses.iter().enumerate() {
        let name = format!("synthetic_{:03}.png", i + 1);
        truth.images.insert(
            i as ImageId + 1,
            Image { name, camera_id: 1, cam_from_world: *cam_from_world, keypoints: Vec::new() },
        );
    }
    Ok((scene, truth))
}

fn render_view(scene: &TexturedScene, camera: &Camera, image: &Image, supersampling: u32) -> RenderedView {
    let (picture, depth) = scene.render(camera, &image.cam_from_world, supersampling);
    RenderedView { name: image.name.clone(), image: picture, depth }
}

/// Renders a ring of views of the textured scene, with the exact cameras:
/// a view per task (natively over the thread pool), in order either way.
pub fn render_textured_scene(options: &RenderOptions) -> Result<RenderedScene> {
    let (scene, truth) = textured_ring(options)?;
    let camera = &truth.cameras[&1];
    let images: Vec<&Image> = truth.images.values().collect();
    let views = crate::parallel::map(&images, |image| render_view(&scene, camera, image, options.supersampling));
    Ok(RenderedScene { views, truth })
}

/// Views in [`demo_sample`].
pub const DEMO_SAMPLE_VIEWS: usize = 32;

/// The demo sample's render: 32 views at 640x480. At 320x240 too few
/// features survive for the initial pair to seed a model the other views
/// can register to. With 16 views the field trained in the page's five
/// minutes stays hazy between the boxes (23.3 dB held out, 1 thread, true
/// cameras); 32 views from the same ring give 26.2 dB.
fn demo_options() -> RenderOptions {
    RenderOptions { width: 640, height: 480, focal_px: 560.0, num_views: DEMO_SAMPLE_VIEWS, ..Default::default() }
}

/// The built-in demo sample (the page's "Try the sample" and the CLI's
/// `sample`). Natively it is rendered once per process and copied after
/// that: tests and the CLI ask for it several times, and a render costs
/// seconds (the page renders a view per worker, [`demo_sample_view`]).
pub fn demo_sample() -> Result<RenderedScene> {
    #[cfg(not(target_arch = "wasm32"))]
    {
        static RENDERED: std::sync::OnceLock<std::result::Result<RenderedScene, String>> = std::sync::OnceLock::new();
        RENDERED
            .get_or_init(|| render_textured_scene(&demo_options()).map_err(|e| e.to_string()))
            .clone()
            .map_err(|detail| Error::InvalidInput { detail })
    }
    #[cfg(target_arch = "wasm32")]
    render_textured_scene(&demo_options())
}

/// View `index` (from 0) of [`demo_sample`], alone, as it renders there:
/// the page's workers render the sample a view each.
pub fn demo_sample_view(index: usize) -> Result<RenderedView> {
    let options = demo_options();
    let (scene, truth) = textured_ring(&options)?;
    let image = u32::try_from(index).ok().and_then(|i| truth.images.get(&i.checked_add(1)?)).ok_or_else(|| {
        Error::InvalidInput { detail: format!("the sample has {DEMO_SAMPLE_VIEWS} views; there is no view {index}") }
    })?;
    Ok(render_view(&scene, &truth.cameras[&1], image, options.supersampling))
}

/// Writes a rendered scene as a dataset folder in the layouts other tools
/// take: `images/*.png`, the true cameras as a COLMAP text model in
/// `sparse/0/` (no points), and `transforms.json` (instant-ngp / nerfstudio).
#[cfg(not(target_arch = "wasm32"))]
pub fn write_sample_dir(scene: &RenderedScene, dir: &std::path::Path) -> Result<()> {
    let images = dir.join("images");
    std::fs::create_dir_all(&images).map_err(|e| Error::io(&images, e))?;
    for view in &scene.views {
        let path = images.join(&view.name);
        std::fs::write(&path, encode_png(&view.image)?).map_err(|e| Error::io(&path, e))?;
    }
    crate::io::colmap::write_model_dir(&scene.truth, &dir.join("sparse/0"), crate::io::colmap::ModelFormat::Text)?;
    let path = dir.join("transforms.json");
    std::fs::write(&path, crate::io::transforms_json::write_transforms_json(&scene.truth, "images/")?)
        .map_err(|e| Error::io(&path, e))
}

/// Renders a ring straight to a dataset folder in [`write_sample_dir`]'s
/// layout, one view at a time on `threads` threads, so a large ring (200
/// views at 1600 px for `cargo xtask bench sfm-scale`) never holds more
/// than `threads` pictures. Views whose PNG already exists are kept.
#[cfg(not(target_arch = "wasm32"))]
pub fn write_ring_dir(options: &RenderOptions, dir: &std::path::Path, threads: usize) -> Result<()> {
    let (scene, truth) = textured_ring(options)?;
    let images = dir.join("images");
    std::fs::create_dir_all(&images).map_err(|e| Error::io(&images, e))?;
    let todo: Vec<&Image> = truth.images.values().filter(|image| !images.join(&image.name).is_file()).collect();
    let camera = &truth.cameras[&1];
    // One view per task on a pool of `threads`: at most that many pictures at once.
    let results: Vec<Result<()>> = crate::parallel::with_threads(threads.max(1), || {
        crate::parallel::map(&todo, |image| {
            let (picture, _) = scene.render(camera, &image.cam_from_world, options.supersampling);
            // Written under a temporary name first, so an interrupted run leaves no half PNG to keep.
            let (part, path) = (images.join(format!("{}.part", image.name)), images.join(&image.name));
            std::fs::write(&part, encode_png(&picture)?).map_err(|e| Error::io(&part, e))?;
            std::fs::rename(&part, &path).map_err(|e| Error::io(&path, e))
        })
    });
    results.into_iter().collect::<Result<Vec<()>>>()?;
    crate::io::colmap::write_model_dir(&truth, &dir.join("sparse/0"), crate::io::colmap::ModelFormat::Text)?;
    let path = dir.join("transforms.json");
    std::fs::write(&path, crate::io::transforms_json::write_transforms_json(&truth, "images/")?)
        .map_err(|e| Error::io(&path, e))
}

/// PNG bytes of an RGBA8 image.
pub fn encode_png(image: &DecodedImage) -> Result<Vec<u8>> {
    let buffer = image::RgbaImage::from_raw(image.width, image.height, image.rgba.clone()).ok_or_else(|| {
        Error::InvalidInput {
            detail: format!("{}x{} image with {} bytes of RGBA", image.width, image.height, image.rgba.len()),
        }
    })?;
    // The PNG encoder itself, not `write_to`: its run-time choice of format
    // links every encoder the image crate has (JPEG, WebP, PNM; 112 KB of
    // the page's wasm) unless inlining happens to see the format.
    let mut out = Vec::new();
    image::ImageEncoder::write_image(
        image::codecs::png::PngEncoder::new(&mut out),
        buffer.as_raw(),
        buffer.width(),
        buffer.height(),
        image::ExtendedColorType::Rgba8,
    )
    .map_err(|e| Error::InvalidInput { detail: format!("PNG encoding failed: {e}") })?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> RenderOptions {
        RenderOptions { width: 160, height: 120, focal_px: 140.0, num_views: 8, ..Default::default() }
    }

    #[cfg(not(target_arch = "wasm32"))]
    #[test]
    fn a_ring_written_to_disk_is_the_rendered_scene_and_kept_views_are_not_redrawn() {
        let options = RenderOptions {
            width: 48,
            height: 36,
            focal_px: 42.0,
            num_views: 3,
            supersampling: 1,
            ..Default::default()
        };
        let dir = std::env::temp_dir().join(format!("instant3d-ring-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        write_ring_dir(&options, &dir, 2).unwrap();
        let scene = render_textured_scene(&options).unwrap();
        for view in &scene.views {
            let bytes = std::fs::read(dir.join("images").join(&view.name)).unwrap();
            assert!(
                crate::io::image::decode(&view.name, &bytes).unwrap().rgba == view.image.rgba,
                "{} differs",
                view.name
            );
        }
        let truth = crate::io::colmap::read_model_dir(&dir.join("sparse/0")).unwrap();
        assert_eq!(truth.images.len(), 3);
        let first = dir.join("images/synthetic_001.png");
        std::fs::write(&first, b"kept").unwrap();
        write_ring_dir(&options, &dir, 1).unwrap();
        assert_eq!(std::fs::read(&first).unwrap(), b"kept");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn views_show_texture_not_a_flat_colour() {
        let scene = render_textured_scene(&small()).unwrap();
        assert_eq!(scene.views.len(), 8);
        scene.truth.check().unwrap();
        for view in &scene.views {
            let grey: Vec<f64> =
                view.image.rgba.chunks_exact(4).map(|p| (p[0] as f64 + p[1] as f64 + p[2] as f64) / 3.0).collect();
            let mean = grey.iter().sum::<f64>() / grey.len() as f64;
            let sd = (grey.iter().map(|g| (g - mean).powi(2)).sum::<f64>() / grey.len() as f64).sqrt();
            // Mostly surfaces, with strong contrast (texture), some sky.
            let surface = view.depth.iter().filter(|d| d.is_finite()).count() as f64 / view.depth.len() as f64;
            assert!(sd > 25.0, "{}: grey sd {sd}", view.name);
            assert!(surface > 0.6, "{}: {surface} of pixels on surfaces", view.name);
            // Neighbouring pixels differ: fine texture, not smooth shading.
            let w = view.image.width as usize;
            let gradient =
                (0..grey.len() - 1).filter(|i| (i + 1) % w != 0).map(|i| (grey[i + 1] - grey[i]).abs()).sum::<f64>()
                    / grey.len() as f64;
            assert!(gradient > 4.0, "{}: mean gradient {gradient}", view.name);
        }
    }

    /// Fraction of view-1 pixels whose back-projected surface point lands,
    /// in view 2 through `cam_from_world_b`, within the depth range of the
    /// 3x3 pixels around its projection (1 % margin). Points the ray caster
    /// finds hidden from the true view 2 are left out.
    /// Also returns the mean absolute colour difference (0-255) between each
    /// tested pixel and the view-2 pixel it projects into.
    fn depth_consistency(scene: &RenderedScene, cam_from_world_b: &Rigid3) -> (f64, f64, usize) {
        let camera = &scene.truth.cameras[&1];
        let a = &scene.truth.images[&1];
        let (va, vb) = (&scene.views[0], &scene.views[1]);
        let mut rng = Rng::new(3);
        let (mut consistent, mut tested, mut colour_diff) = (0, 0, 0.0);
        let (w, h) = (camera.width as i64, camera.height as i64);
        let rgb = |view: &RenderedView, i: usize| {
            Vector3::from_iterator(view.image.rgba[4 * i..4 * i + 3].iter().map(|c| *c as f64))
        };
        for _ in 0..2000 {
            let (col, row) = (rng.below(w as u64) as i64, rng.below(h as u64) as i64);
            let d = va.depth[(row * w + col) as usize] as f64;
            if !d.is_finite() {
                continue;
            }
            let pixel = Vector2::new(col as f64 + 0.5, row as f64 + 0.5);
            let world = a.cam_from_world.inverse().transform_point(&(camera.cam_from_img(&pixel).push(1.0) * d));
            let in_b = cam_from_world_b.transform_point(&world);
            let Some(pb) = camera.img_from_cam(&in_b) else { continue };
            let (cx, cy) = (pb.x.floor() as i64, pb.y.floor() as i64);
            if cx < 1 || cy < 1 || cx >= w - 1 || cy >= h - 1 {
                continue;
            }
            // Points hidden from view 2 are not a test of its camera.
            let centre_b = cam_from_world_b.origin_of_target_in_source();
            let visible = TexturedScene::new(RenderOptions::default().seed)
                .cast(&centre_b, &(world - centre_b))
                .is_some_and(|hit| hit.distance > 0.999);
            if !visible {
                continue;
            }
            tested += 1;
            let around = (-1..=1)
                .flat_map(|dy| (-1..=1).map(move |dx| ((cy + dy) * w + cx + dx) as usize))
                .map(|i| vb.depth[i] as f64);
            let (lo, hi) = around.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), d| (lo.min(d), hi.max(d)));
            if in_b.z > lo * 0.99 && in_b.z < hi * 1.01 {
                consistent += 1;
            }
            colour_diff += (rgb(va, (row * w + col) as usize) - rgb(vb, (cy * w + cx) as usize)).abs().mean();
        }
        (consistent as f64 / tested.max(1) as f64, colour_diff / tested.max(1) as f64, tested)
    }

    #[test]
    fn depth_maps_agree_with_the_true_cameras_and_not_with_perturbed_ones() {
        let scene = render_textured_scene(&small()).unwrap();
        let true_b = scene.truth.images[&2].cam_from_world;
        let (fraction, colour_true, tested) = depth_consistency(&scene, &true_b);
        // Only visible points are tested; what fails sits on a depth edge.
        assert!(tested > 800 && fraction > 0.97, "{fraction} of {tested} consistent with the true camera");
        // Lambertian shading: the same surface point has the same colour in
        // both views, up to resampling. A camera 1 degree off sees other texture.
        let nudge = Rigid3::new(
            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 1f64.to_radians()),
            Vector3::zeros(),
        );
        let (_, colour_perturbed, _) = depth_consistency(&scene, &(nudge * true_b));
        println!("depth-consistent {fraction:.3}; colour difference {colour_true:.1} true vs {colour_perturbed:.1} perturbed");
        assert!(
            colour_true < 0.5 * colour_perturbed,
            "colour difference {colour_true} (true) vs {colour_perturbed} (1 degree off)"
        );
    }

    #[test]
    fn a_demo_sized_view_renders_in_well_under_a_second() {
        // Measured ~0.1 s in the dev profile; the bound leaves room for a
        // loaded machine but catches an accidental order-of-magnitude slowdown.
        const MAX_SECONDS: f64 = 2.0;
        let options = RenderOptions::default();
        let scene = TexturedScene::new(options.seed);
        let camera = Camera::pinhole(options.focal_px, options.focal_px, 160.0, 120.0, 320, 240);
        let pose = camera_ring(1, options.ring_radius, options.ring_height, &Vector3::zeros())[0];
        let start = std::time::Instant::now();
        let (image, _) = scene.render(&camera, &pose, options.supersampling);
        let seconds = start.elapsed().as_secs_f64();
        println!("320x240 view with {}x{} supersampling: {seconds:.3} s", options.supersampling, options.supersampling);
        assert_eq!((image.width, image.height), (320, 240));
        assert!(seconds < MAX_SECONDS, "{seconds} s");
    }

    #[test]
    fn a_sample_view_alone_is_the_view_of_the_whole_sample() {
        // The page renders the sample a view per worker; the CLI and the tests render it whole.
        let whole = demo_sample().unwrap();
        assert_eq!(whole.views.len(), DEMO_SAMPLE_VIEWS);
        let view = demo_sample_view(5).unwrap();
        assert_eq!(view, whole.views[5]);
        let err = demo_sample_view(DEMO_SAMPLE_VIEWS).unwrap_err().to_string();
        assert!(err.contains(&format!("{DEMO_SAMPLE_VIEWS} views; there is no view {DEMO_SAMPLE_VIEWS}")), "{err}");
        assert!(demo_sample_view(usize::MAX).is_err());
    }

    #[test]
    fn same_seed_renders_the_same_pixels_and_png_round_trips() {
        let options = RenderOptions { width: 48, height: 32, focal_px: 40.0, num_views: 2, ..Default::default() };
        let a = render_textured_scene(&options).unwrap();
        let b = render_textured_scene(&options).unwrap();
        assert_eq!(a.views, b.views);
        let files = a.png_files().unwrap();
        assert_eq!(files[1].0, "synthetic_002.png");
        assert_eq!(crate::io::image::decode("v.png", &files[1].1).unwrap(), a.views[1].image);
        let other = render_textured_scene(&RenderOptions { seed: 8, ..options }).unwrap();
        assert_ne!(other.views[0].image, a.views[0].image);
    }
}
