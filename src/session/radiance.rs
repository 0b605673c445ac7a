//! The radiance field a session trains once its cameras are known: the
//! inputs (each registered photo's small training copy with its camera,
//! one view held out to score the field on), a CPU trainer the page's
//! worker drives in short slices, and what a front end asks of a field,
//! trained here or opened from a share file: a view from the orbit camera,
//! the held-out score, a mesh and the weight file. The WebGPU trainer in
//! `crate::web` uses the same inputs and scoring.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use glam::Vec3;

use super::{budget, Session};
use crate::error::{Error, Result};
use crate::geometry::reconstruction::ImageId;
use crate::geometry::Reconstruction;
use crate::io::image::DecodedImage;
use crate::mesh::{mesh_from_field, FieldMeshOptions, Mesh};
use crate::nerf::eval::{psnr, RgbImage};
use crate::nerf::field::Field as NerfField;
use crate::nerf::occupancy::OccupancyGrid;
use crate::nerf::render::MarchOptions;
use crate::nerf::scene::{views_from_reconstruction, SceneBox};
use crate::nerf::trainer::{
    PartialGradients, SharedStep, StepReport, Stopwatch, TrainOptions, TrainReport, TrainTally, TrainView, Trainer,
};
use crate::nerf::weights::{self, Model};
use crate::view::model::DisplayFrame;

/// The held-out view is scored at most this wide (a CPU tab renders a few
/// thousand rays a second; the score only has to move the right way).
const SCORE_PX: u32 = 80;
/// Grid samples per axis of the mesh the page makes (256 is the CLI's).
pub const PAGE_MESH_RESOLUTION: usize = 128;
/// Faces the page's mesh is decimated to, so it draws and downloads quickly.
pub const PAGE_MESH_FACES: usize = 80_000;

/// The page's training settings: [`TrainOptions::browser`] with a march
/// step matched to its 64^3 occupancy grid and 160 px photos (128 steps
/// across the cube instead of 256), a budget of 2^14 samples a step (so
/// the first steps, before the occupancy grid skips anything, take ~120
/// rays instead of 512 at 140 samples each, and later ones up to 1024),
/// the first occupancy pass after 4 steps and the first 4 passes over
/// every cell.
pub fn page_train_options() -> TrainOptions {
    let mut options = TrainOptions::browser();
    options.march.step = 3f32.sqrt() / 128.0;
    options.march.max_step = options.march.max_step.max(options.march.step);
    options.samples_per_batch = 1 << 14;
    options.rays_per_batch = 1024;
    options.occupancy.warmup_steps = 4;
    options.occupancy.full_updates = 4;
    options
}

/// How many times the object's box the CPU trainer's scene cube spans:
/// photos see the ground and room beyond the points, and with occupancy
/// cascades out there (instant-ngp's aabb_scale) the field puts that
/// background outside the object instead of as haze inside its box. The
/// orbit view and the mesh then show the innermost cascade only. Measured
/// on the sample, natively: 20.15 dB on the held-out photo after 600 steps
/// against 17.69 dB with the plain box, at 176k instead of 99k samples/s.
/// The WebGPU trainer trains on the same cube with the same cascades.
pub const PAGE_AABB_SCALE: f64 = 4.0;

/// The CPU trainer's settings: [`page_train_options`] for a cube
/// [`PAGE_AABB_SCALE`] times the object's box, with occupancy cascades.
pub fn page_cpu_train_options() -> TrainOptions {
    page_train_options().with_aabb_scale(PAGE_AABB_SCALE)
}

/// The WebGPU trainer's settings: the CPU's cube, cascades and march, with
/// batches sized for a GPU: instant-ngp's 2^18 samples a step (within the
/// adapter's limits, [`crate::nerf::gpu::compact::sample_capacity`]) and up
/// to 2^14 rays; on a software adapter (SwiftShader, lavapipe), which runs
/// the kernels on the CPU's cores some 10x slower than the CPU trainer,
/// steps of 2^12 samples and at most 256 rays, so that the page's few
/// seconds of timing both paths cost seconds there too.
pub fn page_gpu_train_options(software: bool) -> TrainOptions {
    let mut options = page_cpu_train_options();
    if software {
        options.samples_per_batch = 1 << 12;
        options.rays_per_batch = 256;
    } else {
        options.samples_per_batch = crate::nerf::gpu::trainer::GPU_SAMPLES_PER_BATCH as usize;
        options.rays_per_batch = 1 << 14;
    }
    options
}

/// What training needs from a reconstruction.
#[derive(Debug, Clone)]
pub struct RadianceInputs {
    pub scene: SceneBox,
    pub views: Vec<TrainView>,
    /// Left out of training and rendered to score the field (when there are four views or more).
    pub held_out: Option<TrainView>,
    /// The frame the orbit view shows the model in.
    pub frame: DisplayFrame,
    /// At what size the photos train and why, for the log.
    pub resolution: String,
    /// The plain backdrop seen at the training photos' borders, if any
    /// ([`border_backdrop`]): the background training holds fixed.
    pub backdrop: Option<[f32; 3]>,
}

impl RadianceInputs {
    /// Where the orbit view starts on the field: the held-out photo's own
    /// viewpoint (else the first photo's), [`DisplayFrame::photo_shot`], as
    /// (eye, target, vertical field of view) in display units. Framed on the
    /// whole model instead, a small object in a wide ring of cameras filled
    /// 80 px of a 940 px canvas (temple-ring), and a room capture showed its
    /// innermost cascade from outside, a box of the room's colours (fox).
    pub fn home_shot(&self) -> Option<(Vec3, Vec3, f32)> {
        let view = self.held_out.as_ref().or(self.views.first())?;
        self.frame.photo_shot(&view.camera, &view.cam_from_world)
    }

    /// The same inputs in a scene cube `aabb_scale` times as wide about the
    /// same centre (the object's box becomes the innermost cascade).
    pub fn with_background(self, aabb_scale: f64) -> Result<Self> {
        let scene = self.background_scene(aabb_scale)?;
        Ok(Self { scene, ..self })
    }

    /// The scene cube `aabb_scale` times as wide about the same centre.
    pub fn background_scene(&self, aabb_scale: f64) -> Result<SceneBox> {
        SceneBox::new(self.scene.centre, self.scene.side * aabb_scale.max(1.0))
    }
}

impl Session {
    /// The training inputs of the last reconstruction's largest model: each
    /// placed photo's training copy, stepped down together when the set is
    /// larger than this device's budget for them ([`budget::training_px`]).
    pub fn radiance_inputs(&self) -> Result<RadianceInputs> {
        let model = self.require_model()?;
        let entries: Vec<(ImageId, &super::ImageEntry)> = model
            .recon
            .images
            .keys()
            .filter_map(|&id| self.images.get((id as usize).checked_sub(1)?).map(|entry| (id, entry)))
            .collect();
        if entries.iter().any(|(_, e)| e.radiance_image.width == 0) {
            return Err(Error::InvalidInput {
                detail: "these photos were taken in without training copies (SessionOptions::keep_training_copies), so there are no pixels to train a radiance field on".into(),
            });
        }
        let sizes: Vec<(u32, u32)> =
            entries.iter().map(|(_, e)| (e.radiance_image.width, e.radiance_image.height)).collect();
        let gib = self.options.device_memory_gib;
        let budget_bytes = budget::training_budget_bytes(gib);
        let (px, stepped) = budget::training_px(&sizes, budget_bytes);
        let images: BTreeMap<ImageId, DecodedImage> = entries
            .iter()
            .map(|&(id, e)| {
                (id, if stepped { super::box_downscale(&e.radiance_image, px) } else { e.radiance_image.clone() })
            })
            .collect();
        let mut inputs = radiance_inputs_of(&model.recon, &images)?;
        let device = if gib > 0.0 {
            format!("a device that reports {gib} GiB")
        } else {
            "a desktop (the browser does not say its memory)".to_string()
        };
        let copy_px = budget::training_copy_px(gib);
        let working_larger = entries.iter().any(|(_, e)| e.working_size.0.max(e.working_size.1) > copy_px);
        let why = if stepped {
            format!(
                "stepped down from the photos' {}-px copies so that {} photos fit the {} MiB kept for them on {device}",
                sizes.iter().map(|&(w, h)| w.max(h)).max().unwrap_or(0),
                sizes.len(),
                budget_bytes >> 20
            )
        } else if working_larger {
            format!("the working copies downscaled to {copy_px} px for {device}")
        } else {
            format!("the photos' working resolution, on {device}")
        };
        inputs.resolution = format!(
            "{} photos at {} x {} px ({why})",
            images.len(),
            inputs.views[0].image.width,
            inputs.views[0].image.height
        );
        Ok(inputs)
    }
}

/// The training inputs for the images of `recon` that `images` holds
/// pixels for (keyed by image id, downscaled as they like); the middle view
/// is held out when there are four or more.
pub fn radiance_inputs_of(recon: &Reconstruction, images: &BTreeMap<ImageId, DecodedImage>) -> Result<RadianceInputs> {
    if images.len() < 2 {
        return Err(Error::InvalidInput { detail: "a radiance field needs at least two placed photos with their pixels; this model has fewer (was it opened from a file?)".into() });
    }
    let (scene, mut views) = views_from_reconstruction(recon, images)?;
    let held_out = held_out_index(views.len()).map(|i| views.remove(i));
    let resolution = format!("{} photos at {} x {} px", images.len(), views[0].image.width, views[0].image.height);
    let backdrop = border_backdrop(&views.iter().map(|v| &v.image).collect::<Vec<_>>());
    Ok(RadianceInputs { scene, views, held_out, frame: DisplayFrame::of(recon), resolution, backdrop })
}

/// Which of `n` training views the page holds out for its score: the
/// middle one, when there are four or more (fewer leave too little to
/// train on). `nerf --page` holds out the same one.
pub fn held_out_index(n: usize) -> Option<usize> {
    (n >= 4).then_some(n / 2)
}

/// Border pixels that must lie near their median colour for the photos to
/// count as taken against a plain backdrop,
const BACKDROP_SHARE: f64 = 0.75;
/// and how near (per channel, of 255).
const BACKDROP_TOLERANCE: i32 = 24;

/// The colour of a plain backdrop the photos were taken against (black
/// for Middlebury's temple, white for a studio), estimated from a band
/// along each photo's border: when at least `BACKDROP_SHARE` of its
/// opaque pixels lie within `BACKDROP_TOLERANCE` of their per-channel
/// median, that median (RGB in 0..1); else `None`, for photos of a room or
/// a street, whose borders see the world. Training then holds the
/// background at that colour, as the CLI's `--background`, so rays that
/// see the backdrop may stay empty instead of painting it into the scene.
pub fn border_backdrop(images: &[&DecodedImage]) -> Option<[f32; 3]> {
    let mut histogram = [[0u64; 256]; 3];
    let mut pixels: Vec<[u8; 3]> = Vec::new();
    for image in images {
        let (w, h) = (image.width, image.height);
        if w == 0 || h == 0 || image.rgba.len() != (w * h * 4) as usize {
            continue;
        }
        let band = (w.min(h) / 40).max(1);
        // Every other pixel of the band is plenty (a 1024 px photo gives ~20k).
        for y in (0..h).step_by(2) {
            for x in (0..w).step_by(2) {
                if !(x < band || y < band || x >= w - band || y >= h - band) {
                    continue;
                }
                let px = &image.rgba[((y * w + x) * 4) as usize..((y * w + x) * 4 + 4) as usize];
                if px[3] < 250 {
                    continue;
                }
                for k in 0..3 {
                    histogram[k][px[k] as usize] += 1;
                }
                pixels.push([px[0], px[1], px[2]]);
            }
        }
    }
    if pixels.len() < 16 {
        return None;
    }
    let median = histogram.map(|bins| {
        let half = pixels.len() as u64 / 2;
        let mut seen = 0;
        bins.iter()
            .position(|&n| {
                seen += n;
                seen > half
            })
            .unwrap_or(0) as i32
    });
    let near =
        pixels.iter().filter(|px| (0..3).all(|k| (px[k] as i32 - median[k]).abs() <= BACKDROP_TOLERANCE)).count();
    (near as f64 >= BACKDROP_SHARE * pixels.len() as f64).then(|| median.map(|c| c as f32 / 255.0))
}

/// When training stops by itself: the held-out PSNR over training time,
/// stalled once the best score of the last `window_seconds` of training is
/// not `min_gain_db` above the best before them. "Train more" starts a new
/// judgement ([`Plateau::restart`]); the curve is kept whole for the page.
#[derive(Debug, Clone, PartialEq)]
pub struct Plateau {
    pub window_seconds: f64,
    pub min_gain_db: f64,
    points: Vec<(f64, f64)>,
    since: usize,
}

impl Plateau {
    /// The page's: 0.1 dB within two minutes of training.
    pub fn page() -> Self {
        Self::new(120.0, 0.1)
    }

    pub fn new(window_seconds: f64, min_gain_db: f64) -> Self {
        Self { window_seconds, min_gain_db, points: Vec::new(), since: 0 }
    }

    /// A score (dB) after `seconds` of training in all; non-finite scores are left out.
    pub fn record(&mut self, seconds: f64, psnr: f64) {
        if seconds.is_finite() && psnr.is_finite() {
            self.points.push((seconds, psnr));
        }
    }

    /// Whether the scores since the last restart have stopped improving.
    pub fn stalled(&self) -> bool {
        let points = &self.points[self.since..];
        let (Some(first), Some(last)) = (points.first(), points.last()) else {
            return false;
        };
        let cut = last.0 - self.window_seconds;
        if first.0 > cut {
            return false;
        }
        let best = |keep: &dyn Fn(f64) -> bool| {
            points.iter().filter(|p| keep(p.0)).map(|p| p.1).fold(f64::NEG_INFINITY, f64::max)
        };
        best(&|t| t > cut) < best(&|t| t <= cut) + self.min_gain_db
    }

    /// Judges only scores recorded from now on ("Train more").
    pub fn restart(&mut self) {
        self.since = self.points.len();
    }

    /// Every score recorded, as (training seconds, dB).
    pub fn curve(&self) -> &[(f64, f64)] {
        &self.points
    }
}

/// The log's words for a backdrop choice.
pub fn backdrop_note(backdrop: Option<[f32; 3]>) -> String {
    match backdrop {
        Some(c) => {
            let [r, g, b] = c.map(|v| (v * 255.0).round() as u8);
            format!("a plain backdrop ({r}, {g}, {b}) at the photos' borders, held as the background")
        }
        None => "no plain backdrop at the photos' borders: random backgrounds".to_string(),
    }
}

/// A view to render from the orbit camera: where it is and what it looks
/// at, in display units, its vertical field of view and the image size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrbitShot {
    pub eye: Vec3,
    pub target: Vec3,
    pub fov_y: f32,
    pub width: u32,
    pub height: u32,
}

impl OrbitShot {
    /// The camera and pose of this shot's `tile` (the whole frame: [`Tile::whole`]):
    /// the full frame's pinhole with its principal point moved to the tile's corner.
    pub fn camera(&self, frame: &DisplayFrame, tile: Tile) -> (crate::geometry::Camera, crate::geometry::Rigid3) {
        let (camera, pose) = frame.world_camera(self.eye, self.target, self.fov_y, self.width, self.height);
        if tile == Tile::whole(self.width, self.height) {
            return (camera, pose);
        }
        let (f, c) = (camera.focal_xy(), camera.principal_point());
        (
            crate::geometry::Camera::pinhole(
                f.x,
                f.y,
                c.x - tile.x as f64,
                c.y - tile.y as f64,
                tile.width,
                tile.height,
            ),
            pose,
        )
    }
}

/// A rectangle of a frame, in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tile {
    pub x: u32,
    pub y: u32,
    pub width: u32,
    pub height: u32,
}

impl Tile {
    pub fn whole(width: u32, height: u32) -> Self {
        Self { x: 0, y: 0, width, height }
    }
}

/// The tiles of `size` pixels (smaller at the right and bottom edges) that
/// cover a `width` x `height` frame, each pixel once, nearest the centre
/// first: the order the orbit view refines a resting frame in, so what a
/// person looks at sharpens first.
pub fn tiles_centre_first(width: u32, height: u32, size: u32) -> Vec<Tile> {
    let size = size.max(1);
    let mut tiles = Vec::new();
    for y in (0..height).step_by(size as usize) {
        for x in (0..width).step_by(size as usize) {
            tiles.push(Tile { x, y, width: size.min(width - x), height: size.min(height - y) });
        }
    }
    let (cx, cy) = (width as f64 / 2.0, height as f64 / 2.0);
    let distance =
        |t: &Tile| (t.x as f64 + t.width as f64 / 2.0 - cx).powi(2) + (t.y as f64 + t.height as f64 / 2.0 - cy).powi(2);
    tiles.sort_by(|a, b| distance(a).total_cmp(&distance(b)).then((a.y, a.x).cmp(&(b.y, b.x))));
    tiles
}

/// The view as a pinhole camera with the same focal length and principal
/// point would have taken it (the WebGPU trainer takes pinhole cameras
/// only): each pixel looks up, bilinearly, where the real lens put that
/// ray; lookups past the border take the nearest edge pixel.
pub fn undistorted(view: &TrainView) -> TrainView {
    use crate::geometry::{Camera, CameraModel};
    let camera = &view.camera;
    let (w, h) = (view.image.width, view.image.height);
    let (f, c) = (camera.focal_xy(), camera.principal_point());
    let pinhole = Camera::pinhole(f.x, f.y, c.x, c.y, w, h);
    if matches!(camera.model, CameraModel::SimplePinhole | CameraModel::Pinhole) {
        return TrainView { camera: pinhole, ..view.clone() };
    }
    let src = &view.image;
    let texel = |x: i64, y: i64, k: usize| {
        src.rgba[((y.clamp(0, h as i64 - 1) as u32 * w + x.clamp(0, w as i64 - 1) as u32) * 4) as usize + k] as f64
    };
    let mut rgba = Vec::with_capacity(src.rgba.len());
    for y in 0..h {
        for x in 0..w {
            let uv = pinhole.cam_from_img(&nalgebra::Vector2::new(x as f64 + 0.5, y as f64 + 0.5));
            let p = camera
                .img_from_cam(&nalgebra::Vector3::new(uv.x, uv.y, 1.0))
                .unwrap_or(nalgebra::Vector2::new(x as f64 + 0.5, y as f64 + 0.5));
            let (px, py) = (p.x - 0.5, p.y - 0.5);
            let (x0, y0) = (px.floor(), py.floor());
            let (fx, fy) = (px - x0, py - y0);
            let (x0, y0) = (x0 as i64, y0 as i64);
            for k in 0..4 {
                let top = texel(x0, y0, k) * (1.0 - fx) + texel(x0 + 1, y0, k) * fx;
                let bottom = texel(x0, y0 + 1, k) * (1.0 - fx) + texel(x0 + 1, y0 + 1, k) * fx;
                rgba.push((top * (1.0 - fy) + bottom * fy).round().clamp(0.0, 255.0) as u8);
            }
        }
    }
    TrainView {
        camera: pinhole,
        cam_from_world: view.cam_from_world,
        image: DecodedImage { width: w, height: h, rgba },
    }
}

/// The held-out view's camera at scoring size and its pixels there.
pub fn score_view(view: &TrainView) -> (crate::geometry::Camera, RgbImage) {
    let small = super::box_downscale(&view.image, SCORE_PX);
    let camera = view.camera.scaled(small.width as f64 / view.camera.width as f64, small.width, small.height);
    (camera, RgbImage::from_rgba_over(&small, [0.0; 3]))
}

/// PSNR of a render of `view` against its pixels, both at scoring size;
/// `render` draws a camera and pose at a size over black.
pub fn score_held_out(
    view: &TrainView,
    render: impl FnOnce(&crate::geometry::Camera, &crate::geometry::Rigid3, u32, u32) -> Result<RgbImage>,
) -> Result<f64> {
    let (camera, target) = score_view(view);
    let image = render(&camera, &view.cam_from_world, target.width, target.height)?;
    psnr(&image, &target)
}

/// The page's score of `trainer` on its held-out `view`: [`score_held_out`]
/// over the backdrop training held fixed (the photo shows it there), else
/// over black.
pub fn page_score(trainer: &Trainer, view: &TrainView) -> Result<f64> {
    let background = trainer.options.background.unwrap_or([0.0; 3]);
    score_held_out(view, |camera, pose, w, h| trainer.render_over(camera, pose, w, h, background))
}

/// A mesh of a field for the page: [`PAGE_MESH_RESOLUTION`], decimated to
/// [`PAGE_MESH_FACES`], one thread.
/// Only the innermost cascade is meshed (the object, not its background).
pub fn page_mesh(model: &Model) -> Result<Mesh> {
    let bounds = model.occupancy.innermost_bounds();
    let options = FieldMeshOptions {
        resolution: PAGE_MESH_RESOLUTION,
        target_faces: Some(PAGE_MESH_FACES),
        threads: 1,
        march: model.march.clone(),
        bounds,
        ..Default::default()
    };
    mesh_from_field(&model.field, &model.occupancy.innermost_only(), &model.scene, &options)
}

/// The innermost-only copy of an occupancy grid
/// ([`OccupancyGrid::innermost_only`]) that the orbit view draws, kept
/// until the grid's bits change ([`OccupancyGrid::revision`]), so frames
/// between occupancy updates, and every frame of an opened file, share one
/// copy instead of cloning the grid each.
#[derive(Debug, Default)]
pub struct InnermostGrid(Mutex<Option<(u64, Arc<OccupancyGrid>)>>);

impl InnermostGrid {
    /// The clipped copy of `grid`, made again only when `grid` changed
    /// since the last call. One cache serves one grid.
    pub fn of(&self, grid: &OccupancyGrid) -> Arc<OccupancyGrid> {
        let mut cached = self.0.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        match &*cached {
            Some((revision, clipped)) if *revision == grid.revision() => clipped.clone(),
            _ => {
                let clipped = Arc::new(grid.innermost_only());
                *cached = Some((grid.revision(), clipped.clone()));
                clipped
            }
        }
    }
}

/// A field from the orbit camera over `background`, drawn through the
/// innermost cascade only, so the room around the object does not fill
/// the view (the trainer's view and an opened file's alike): the frame's
/// `tile` ([`Tile::whole`] for all of it).
#[allow(clippy::too_many_arguments)]
fn render_innermost(
    field: &NerfField,
    occupancy: &OccupancyGrid,
    innermost: &InnermostGrid,
    scene: &SceneBox,
    march: &MarchOptions,
    frame: &DisplayFrame,
    shot: &OrbitShot,
    tile: Tile,
    background: [f32; 3],
    threads: usize,
) -> Result<DecodedImage> {
    check_tile(shot, tile)?;
    let (camera, pose) = shot.camera(frame, tile);
    let image = crate::nerf::eval::render_view(
        field,
        &innermost.of(occupancy),
        scene,
        &camera,
        &pose,
        tile.width,
        tile.height,
        background,
        march,
        threads,
    )?;
    Ok(image.to_rgba8())
}

/// A tile must lie inside its frame and hold a pixel.
pub fn check_tile(shot: &OrbitShot, tile: Tile) -> Result<()> {
    let inside = tile.width >= 1
        && tile.height >= 1
        && tile.x.checked_add(tile.width).is_some_and(|r| r <= shot.width)
        && tile.y.checked_add(tile.height).is_some_and(|b| b <= shot.height);
    if inside {
        Ok(())
    } else {
        Err(Error::InvalidInput {
            detail: format!(
                "a tile {tile:?} must hold a pixel and lie inside its {}x{} frame",
                shot.width, shot.height
            ),
        })
    }
}

/// A model from the orbit camera, over `background`, on one thread;
/// `innermost` is the model's display cache (one per model).
pub fn render_model(
    model: &Model,
    innermost: &InnermostGrid,
    frame: &DisplayFrame,
    shot: &OrbitShot,
    background: [f32; 3],
) -> Result<DecodedImage> {
    render_model_tile(model, innermost, frame, shot, Tile::whole(shot.width, shot.height), background)
}

/// [`render_model`] for one tile of the frame.
pub fn render_model_tile(
    model: &Model,
    innermost: &InnermostGrid,
    frame: &DisplayFrame,
    shot: &OrbitShot,
    tile: Tile,
    background: [f32; 3],
) -> Result<DecodedImage> {
    render_innermost(
        &model.field,
        &model.occupancy,
        innermost,
        &model.scene,
        &model.march,
        frame,
        shot,
        tile,
        background,
        1,
    )
}

/// A field drawn in another worker from its weight file and display frame,
/// so the tiles of a resting view spread over the page's workers: a tile
/// is bit for bit the one the trainer ([`RadianceTrainer::render_tile`])
/// or the opened file draws from the same weights (a test checks it).
pub struct FieldTiles {
    model: Model,
    frame: DisplayFrame,
    innermost: InnermostGrid,
}

impl FieldTiles {
    pub fn new(weights: &[u8], frame: DisplayFrame) -> Result<Self> {
        Ok(Self { model: weights::decode(weights)?, frame, innermost: InnermostGrid::default() })
    }

    pub fn render_tile(&self, shot: &OrbitShot, tile: Tile, background: [f32; 3]) -> Result<DecodedImage> {
        check_tile(shot, tile)?;
        render_model_tile(&self.model, &self.innermost, &self.frame, shot, tile, background)
    }
}

/// A shaded picture of `mesh` from the orbit camera, over `background`.
pub fn render_mesh(mesh: &Mesh, frame: &DisplayFrame, shot: &OrbitShot, background: [u8; 3]) -> Result<DecodedImage> {
    let (camera, pose) = frame.world_camera(shot.eye, shot.target, shot.fov_y, shot.width, shot.height);
    let raster = crate::mesh::raster::rasterize(mesh, &camera, &pose)?;
    Ok(crate::mesh::raster::shade(mesh, &raster, &camera, &pose, background))
}

/// The CPU trainer the page drives when it has no WebGPU (and natively in tests).
pub struct RadianceTrainer {
    trainer: Trainer,
    held_out: Option<TrainView>,
    pub frame: DisplayFrame,
    innermost: InnermostGrid,
}

impl RadianceTrainer {
    pub fn new(inputs: RadianceInputs, options: &TrainOptions) -> Result<Self> {
        let trainer = Trainer::new(options, inputs.scene, inputs.views)?;
        Ok(Self { trainer, held_out: inputs.held_out, frame: inputs.frame, innermost: InnermostGrid::default() })
    }

    pub fn steps_done(&self) -> usize {
        self.trainer.steps_done()
    }

    /// Parameters of the field (hash table and both networks).
    pub fn num_params(&self) -> usize {
        self.trainer.field.num_params()
    }

    /// Exactly `steps` steps (at least one).
    pub fn train_steps(&mut self, steps: usize) -> TrainReport {
        self.trainer.step_for(steps)
    }

    /// Steps until about `seconds` have passed (at least one step).
    pub fn train_for(&mut self, seconds: f64) -> TrainReport {
        let clock = Stopwatch::start();
        let mut tally = TrainTally::default();
        while tally.steps() == 0 || clock.seconds() < seconds {
            tally.add(&self.trainer.step());
        }
        tally.report(clock.seconds(), self.trainer.steps_done(), self.trainer.occupancy.occupied_fraction())
    }

    /// A step shared with other workers: see [`Trainer::share_step`].
    pub fn share_step(&mut self, parts: usize) -> Result<SharedStep> {
        self.trainer.share_step(parts)
    }

    /// The flat parameters the other workers trace a shared step with, in
    /// their three parts ([`Trainer::param_parts`]).
    pub fn param_parts(&self) -> [&[f32]; 3] {
        self.trainer.param_parts()
    }

    /// The occupancy bits the other workers march with, and their revision.
    pub fn occupancy_bits(&self) -> (&[u64], u64) {
        (self.trainer.occupancy.bits(), self.trainer.occupancy.revision())
    }

    pub fn trace_own_share(&mut self, step: &mut SharedStep) {
        self.trainer.trace_own_share(step)
    }

    pub fn finish_shared_step(&mut self, step: SharedStep, others: &[PartialGradients]) -> Result<StepReport> {
        self.trainer.finish_shared_step(step, others)
    }

    /// Fraction of the occupancy grid's reachable cells that are occupied.
    pub fn occupied_fraction(&self) -> f64 {
        self.trainer.occupancy.occupied_fraction()
    }

    /// PSNR on the held-out view, when there is one.
    pub fn held_out_psnr(&self) -> Result<Option<f64>> {
        let Some(view) = &self.held_out else {
            return Ok(None);
        };
        page_score(&self.trainer, view).map(Some)
    }

    /// The field from the orbit camera, over `background` (RGB in 0..1):
    /// the innermost cascade only, as [`render_model`].
    pub fn render(&self, shot: &OrbitShot, background: [f32; 3]) -> Result<DecodedImage> {
        self.render_tile(shot, Tile::whole(shot.width, shot.height), background)
    }

    /// One tile of [`RadianceTrainer::render`]'s frame.
    pub fn render_tile(&self, shot: &OrbitShot, tile: Tile, background: [f32; 3]) -> Result<DecodedImage> {
        let t = &self.trainer;
        render_innermost(
            &t.field,
            &t.occupancy,
            &self.innermost,
            &t.scene,
            &t.options.march,
            &self.frame,
            shot,
            tile,
            background,
            t.options.threads,
        )
    }

    /// The training views (for fusing depth into dense points).
    pub fn views(&self) -> &[TrainView] {
        self.trainer.views()
    }

    pub fn save_weights(&self) -> Vec<u8> {
        self.trainer.save_weights()
    }

    /// The field as it is now, as a weight file would open.
    pub fn snapshot(&self) -> Result<Model> {
        weights::decode(&self.trainer.save_weights())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::render::RenderOptions;

    #[test]
    fn tiles_cover_every_pixel_once_centre_first() {
        for (w, h, size) in [(800, 600, 64), (97, 31, 16), (5, 5, 8), (1, 1, 1), (130, 70, 1000)] {
            let tiles = tiles_centre_first(w, h, size);
            let mut seen = vec![0u8; (w * h) as usize];
            for t in &tiles {
                assert!(
                    t.width >= 1
                        && t.height >= 1
                        && t.width <= size
                        && t.height <= size
                        && t.x + t.width <= w
                        && t.y + t.height <= h,
                    "{t:?}"
                );
                for y in t.y..t.y + t.height {
                    for x in t.x..t.x + t.width {
                        seen[(y * w + x) as usize] += 1;
                    }
                }
            }
            assert!(seen.iter().all(|&n| n == 1), "{w}x{h} in {size} px tiles: every pixel exactly once");
            // The first tile holds the centre; the last is a corner's.
            let first = tiles[0];
            assert!(
                first.x <= w / 2
                    && w / 2 <= first.x + first.width
                    && first.y <= h / 2
                    && h / 2 <= first.y + first.height,
                "{first:?}"
            );
            let last = tiles[tiles.len() - 1];
            assert!(
                (last.x == 0 || last.x + last.width == w) && (last.y == 0 || last.y + last.height == h),
                "{last:?}"
            );
        }
        let shot = OrbitShot { eye: Vec3::Z, target: Vec3::ZERO, fov_y: 1.0, width: 10, height: 8 };
        assert!(check_tile(&shot, Tile { x: 4, y: 4, width: 6, height: 4 }).is_ok());
        assert!(check_tile(&shot, Tile { x: 5, y: 0, width: 6, height: 4 }).is_err());
        assert!(check_tile(&shot, Tile { x: u32::MAX, y: 0, width: 2, height: 4 }).is_err());
        assert!(check_tile(&shot, Tile { x: 0, y: 0, width: 0, height: 4 }).is_err());
    }

    /// A photo of a textured blob on a backdrop of `backdrop`, with noise.
    fn photo_on(backdrop: [u8; 3], width: u32, height: u32, seed: u64) -> DecodedImage {
        let mut rng = crate::synthetic::rng::Rng::new(seed);
        let mut rgba = Vec::with_capacity((width * height * 4) as usize);
        for y in 0..height {
            for x in 0..width {
                let (u, v) = (x as f64 / width as f64 - 0.5, y as f64 / height as f64 - 0.5);
                let inside = u * u + v * v < 0.12;
                for k in 0..3 {
                    let base =
                        if inside { ((x * 7 + y * 13 + k * 50) % 256) as f64 } else { backdrop[k as usize] as f64 };
                    rgba.push((base + (rng.next_f64() - 0.5) * 12.0).round().clamp(0.0, 255.0) as u8);
                }
                rgba.push(255);
            }
        }
        DecodedImage { width, height, rgba }
    }

    #[test]
    fn a_plain_backdrop_is_found_at_the_borders_and_a_room_is_not() {
        for backdrop in [[0u8, 0, 0], [250, 250, 245], [40, 90, 160]] {
            let photos: Vec<DecodedImage> = (0..5).map(|i| photo_on(backdrop, 160 + 40 * i, 120, i as u64)).collect();
            let found =
                border_backdrop(&photos.iter().collect::<Vec<_>>()).unwrap_or_else(|| panic!("{backdrop:?} not found"));
            for k in 0..3 {
                assert!((found[k] * 255.0 - backdrop[k] as f32).abs() <= 4.0, "{found:?} for {backdrop:?}");
            }
        }
        // The sample scene's photos see a textured room to their borders.
        let scene = crate::synthetic::render::render_textured_scene(&RenderOptions {
            width: 160,
            height: 120,
            num_views: 4,
            ..Default::default()
        })
        .unwrap();
        assert_eq!(border_backdrop(&scene.views.iter().map(|v| &v.image).collect::<Vec<_>>()), None);
        // Half the photos on black, half on white: no single backdrop.
        let mixed: Vec<DecodedImage> =
            (0..4).map(|i| photo_on(if i % 2 == 0 { [0; 3] } else { [255; 3] }, 160, 120, i)).collect();
        assert_eq!(border_backdrop(&mixed.iter().collect::<Vec<_>>()), None);
        // Transparent borders (a render with alpha) are left to random backgrounds.
        let mut clear = photo_on([0; 3], 64, 64, 9);
        clear.rgba.chunks_exact_mut(4).for_each(|px| px[3] = 0);
        assert_eq!(border_backdrop(&[&clear]), None);
        assert_eq!(border_backdrop(&[]), None);
    }

    #[test]
    fn temple_ring_has_a_black_backdrop_and_fox_a_room() {
        let load = |dir: &str, names: &[&str]| -> Vec<DecodedImage> {
            names
                .iter()
                .map(|name| {
                    let path =
                        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data").join(dir).join(name);
                    let bytes = std::fs::read(&path).unwrap_or_else(|e| {
                        panic!(
                            "missing test data {} ({e}): this test reads ../shared/data beside the repository",
                            path.display()
                        )
                    });
                    crate::io::image::decode(name, &bytes).unwrap()
                })
                .collect()
        };
        let temple = load("temple-ring", &["templeR0001.png", "templeR0012.png", "templeR0024.png", "templeR0036.png"]);
        let found = border_backdrop(&temple.iter().collect::<Vec<_>>()).expect("temple-ring is shot against black");
        assert!(found.iter().all(|&c| c < 0.06), "{found:?}");
        let fox = load("fox/images", &["0001.jpg", "0014.jpg", "0031.jpg", "0052.jpg"]);
        assert_eq!(border_backdrop(&fox.iter().collect::<Vec<_>>()), None, "fox's photos see a room to their borders");
    }

    #[test]
    fn training_stops_on_a_plateau_and_train_more_starts_a_new_judgement() {
        // A curve that climbs as 30 - 12 exp(-t / 60), scored every 8 s:
        // its gain over two minutes, 76.7 exp(-t / 60) dB, falls below
        // 0.1 dB near t = 400 s.
        let mut plateau = Plateau::page();
        let mut stopped_at = None;
        for k in 0..200 {
            let t = 8.0 * k as f64;
            plateau.record(t, 30.0 - 12.0 * (-t / 60.0).exp());
            if plateau.stalled() {
                stopped_at = Some(t);
                break;
            }
        }
        let t = stopped_at.expect("the curve flattens, so training stops");
        assert!((390.0..=420.0).contains(&t), "stopped at {t} s");
        // No judgement before the window has passed, however flat.
        let mut flat = Plateau::page();
        for k in 0..15 {
            flat.record(8.0 * k as f64, 20.0);
        }
        assert!(!flat.stalled(), "112 s of scores: too soon to say");
        flat.record(121.0, 20.05);
        assert!(flat.stalled());
        // "Train more": judged afresh on what comes next; a steady climb does not stop.
        flat.restart();
        assert!(!flat.stalled());
        for k in 0..40 {
            flat.record(130.0 + 8.0 * k as f64, 20.0 + 0.01 * k as f64);
            assert!(!flat.stalled(), "0.01 dB every 8 s is 0.15 dB in two minutes");
        }
        flat.record(500.0, f64::NAN);
        assert_eq!(flat.curve().len(), 16 + 40);
    }

    #[test]
    fn the_page_training_path_scores_better_than_untrained_and_renders_the_orbit_view() {
        // The sample's true cameras stand in for SfM (the page test runs SfM).
        let scene = crate::synthetic::render::render_textured_scene(&RenderOptions {
            width: 320,
            height: 240,
            num_views: 12,
            ..Default::default()
        })
        .unwrap();
        let images: BTreeMap<ImageId, DecodedImage> = scene
            .truth
            .images
            .iter()
            .map(|(&id, im)| {
                (
                    id,
                    crate::session::box_downscale(
                        &scene.views.iter().find(|v| v.name == im.name).unwrap().image,
                        budget::training_copy_px(0.0),
                    ),
                )
            })
            .collect();
        let inputs = radiance_inputs_of(&scene.truth, &images).unwrap();
        assert_eq!(inputs.views.len(), 11);
        // The photos train at their own size (they are smaller than a desktop's 1024 px copies).
        assert_eq!((inputs.views[0].image.width, inputs.views[0].image.height), (320, 240));
        assert_eq!(inputs.backdrop, None, "the sample's photos see a room to their borders");
        // As the page's CPU path: a cube 4x the points' box, with cascades.
        let object_box = inputs.scene;
        let inputs = inputs.with_background(PAGE_AABB_SCALE).unwrap();
        assert!((inputs.scene.side - 4.0 * object_box.side).abs() < 1e-9 && inputs.scene.centre == object_box.centre);
        let mut options = page_cpu_train_options();
        assert_eq!(options.occupancy.cascades, 3);
        options.threads = 2;
        let mut trainer = RadianceTrainer::new(inputs, &options).unwrap();
        let before = trainer.held_out_psnr().unwrap().unwrap();
        let report = trainer.train_steps(24);
        assert!(report.steps_done == 24 && report.samples > 0, "{report:?}");
        let after = trainer.held_out_psnr().unwrap().unwrap();
        eprintln!("held-out PSNR {before:.2} -> {after:.2} dB after {report:?}");
        // Observed 9.70 -> 15.35 dB. The plain box scores 17.97 after 24
        // steps; the cascades pay off later (the page's 200 steps: 20.12
        // against 17.91 dB).
        assert!(
            after > before + 3.0 && after > 14.0,
            "held-out PSNR {before:.2} -> {after:.2} dB after {} steps",
            report.steps
        );

        // The orbit view at its home framing sees the scene: the render is not flat background.
        let shot = OrbitShot {
            eye: Vec3::new(0.0, 0.8, 3.5),
            target: Vec3::ZERO,
            fov_y: 50f32.to_radians(),
            width: 48,
            height: 36,
        };
        let image = trainer.render(&shot, [0.0; 3]).unwrap();
        let lit = image.rgba.chunks_exact(4).filter(|px| px[0] as u32 + px[1] as u32 + px[2] as u32 > 60).count();
        assert!(lit > 48 * 36 / 10, "{lit} lit pixels of {}", 48 * 36);
        // A weight file opens as the same field, and renders the same view.
        let model = trainer.snapshot().unwrap();
        assert_eq!(model.steps as usize, trainer.steps_done());
        assert_eq!(render_model(&model, &InnermostGrid::default(), &trainer.frame, &shot, [0.0; 3]).unwrap(), image);
        // The frame refined tile by tile is the frame rendered whole (to a unit of rounding).
        let mut tiled = vec![0u8; image.rgba.len()];
        for tile in tiles_centre_first(shot.width, shot.height, 20) {
            let part = trainer.render_tile(&shot, tile, [0.0; 3]).unwrap();
            assert_eq!((part.width, part.height), (tile.width, tile.height));
            for row in 0..tile.height {
                let at = (((tile.y + row) * shot.width + tile.x) * 4) as usize;
                tiled[at..at + tile.width as usize * 4].copy_from_slice(
                    &part.rgba[(row * tile.width * 4) as usize..((row + 1) * tile.width * 4) as usize],
                );
            }
        }
        let worst = tiled.iter().zip(&image.rgba).map(|(a, b)| (*a as i32 - *b as i32).abs()).max().unwrap();
        assert!(worst <= 1, "tiles differ from the whole frame by up to {worst}");
        // Another worker, sent the weight file and the frame, draws the same tiles, bit for bit.
        let frame = DisplayFrame::from_floats(&trainer.frame.to_floats()).unwrap();
        assert_eq!(frame, trainer.frame);
        let elsewhere = FieldTiles::new(&trainer.save_weights(), frame).unwrap();
        for tile in tiles_centre_first(shot.width, shot.height, 20) {
            assert_eq!(
                elsewhere.render_tile(&shot, tile, [0.0; 3]).unwrap(),
                trainer.render_tile(&shot, tile, [0.0; 3]).unwrap()
            );
        }
        assert!(elsewhere.render_tile(&shot, Tile { x: 40, y: 0, width: 20, height: 20 }, [0.0; 3]).is_err());
        assert!(DisplayFrame::from_floats(&[1.0; 12]).is_none());
        assert!(DisplayFrame::from_floats(&[f64::NAN; 13]).is_none());

        // The orbit view shows the innermost cascade only: a view that
        // passes beside the object's box but through the outer cascades
        // is plain background, though the whole field is not empty there.
        let beside = OrbitShot {
            eye: Vec3::new(2.6, 0.3, 3.5),
            target: Vec3::new(2.6, 0.3, 0.0),
            fov_y: 10f32.to_radians(),
            width: 24,
            height: 24,
        };
        let clipped = trainer.render(&beside, [0.0; 3]).unwrap();
        let (camera, pose) =
            trainer.frame.world_camera(beside.eye, beside.target, beside.fov_y, beside.width, beside.height);
        let whole =
            trainer.trainer.render_over(&camera, &pose, beside.width, beside.height, [0.0; 3]).unwrap().to_rgba8();
        let lit = |im: &DecodedImage| {
            im.rgba.chunks_exact(4).filter(|px| px[0] as u32 + px[1] as u32 + px[2] as u32 > 30).count()
        };
        eprintln!("beside the object's box: {} lit pixels clipped, {} in the whole field", lit(&clipped), lit(&whole));
        assert_eq!(lit(&clipped), 0);
        assert!(lit(&whole) > 24 * 24 / 4, "the view beside the box should cross the background the field learnt");
    }

    #[test]
    fn the_display_grid_is_copied_once_per_change_of_the_grid() {
        use crate::nerf::occupancy::OccupancyOptions;
        let mut grid =
            OccupancyGrid::new(&OccupancyOptions { resolution: 8, cascades: 3, ..Default::default() }).unwrap();
        let cache = InnermostGrid::default();
        let first = cache.of(&grid);
        assert!(Arc::ptr_eq(&first, &cache.of(&grid)), "an unchanged grid reuses its copy");
        assert_eq!(first.bits(), grid.innermost_only().bits());
        // Every cell empty now: the copy must follow.
        grid.set_all(0.0);
        let second = cache.of(&grid);
        assert!(!Arc::ptr_eq(&first, &second), "a changed grid gets a new copy");
        assert_eq!(second.bits(), grid.innermost_only().bits());
        assert_ne!(first.bits(), second.bits());
    }

    #[test]
    fn undistorting_moves_a_dot_to_where_the_pinhole_camera_sees_its_ray() {
        use crate::geometry::{Camera, CameraModel, Rigid3};
        let camera = Camera::new(CameraModel::SimpleRadial, 160, 120, vec![150.0, 80.0, 60.0, -0.5]).unwrap();
        // A bright dot where the lens images the ray (0.4, 0.25, 1).
        let seen = camera.img_from_cam(&nalgebra::Vector3::new(0.45, 0.3, 1.0)).unwrap();
        let mut rgba = vec![0u8; 160 * 120 * 4];
        for (i, px) in rgba.chunks_exact_mut(4).enumerate() {
            let (x, y) = ((i % 160) as f64 + 0.5, (i / 160) as f64 + 0.5);
            let d2 = (x - seen.x).powi(2) + (y - seen.y).powi(2);
            px.copy_from_slice(&[(255.0 * (-d2 / 4.0).exp()) as u8, 0, 0, 255]);
        }
        let view = TrainView {
            camera,
            cam_from_world: Rigid3::identity(),
            image: DecodedImage { width: 160, height: 120, rgba },
        };
        let flat = undistorted(&view);
        assert_eq!(flat.camera.model, CameraModel::Pinhole);
        let (mut sum, mut sx, mut sy) = (0.0, 0.0, 0.0);
        for (i, px) in flat.image.rgba.chunks_exact(4).enumerate() {
            let v = px[0] as f64;
            sum += v;
            sx += v * ((i % 160) as f64 + 0.5);
            sy += v * ((i / 160) as f64 + 0.5);
        }
        let expected = flat.camera.img_from_cam(&nalgebra::Vector3::new(0.45, 0.3, 1.0)).unwrap();
        let (cx, cy) = (sx / sum, sy / sum);
        assert!(
            (cx - expected.x).abs() < 0.3 && (cy - expected.y).abs() < 0.3,
            "dot at ({cx:.2}, {cy:.2}), pinhole sees it at {expected:?}; the lens put it at {seen:?}"
        );
        assert!((expected - seen).norm() > 5.0, "the distortion must move the dot for this test to mean anything");
    }
}
