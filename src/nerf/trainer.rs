//! Training: each step draws a batch of random rays across all training
//! images (random pixel, random sub-pixel offset, random start jitter, and a
//! random background colour that images with alpha are composited on, so
//! the field cannot paint the background into empty space), renders them,
//! and takes one Adam step (beta 0.9 / 0.99, eps 1e-15, as instant-ngp) on
//! the mean squared colour error. The occupancy grid follows its own
//! schedule. The batch is cut into [`TrainOptions::gradient_chunks`]
//! contiguous chunks, each with its own gradient buffer, summed in chunk
//! order; natively the chunks run on the trainer's thread pool (built once,
//! [`crate::parallel::Pool`]), under wasm32 one after another. All
//! randomness comes from one seeded generator drawn on the calling thread,
//! and the cut does not depend on the threads, so a run is deterministic
//! for a seed whatever the thread count. Natively, training may also learn
//! per-photo corrections beside the field ([`TrainOptions::corrections`]:
//! appearance codes, pose refinement; see [`super::photo_corrections`]).

use nalgebra::Vector2;

use super::adam::{Adam, AdamSettings};
use super::eval::{render_view, RgbImage};
use super::field::{Field, FieldGrads, FieldOptions};
use super::hash_grid::FEATURES_PER_LEVEL;
use super::occupancy::{OccupancyGrid, OccupancyOptions};
pub use super::photo_corrections::CorrectionKinds;
use super::photo_corrections::PhotoCorrections;
use super::render::{
    backward_ray_corrected, colour_code_backward, march_ray, recolour, ColourCode, MarchOptions, Ray, RayScratch,
};
use super::scene::SceneBox;
pub use super::scene::TrainView;
use super::weights;
use crate::error::{Error, Result};
use crate::geometry::{Camera, Rigid3};
use crate::parallel;
use crate::synthetic::rng::Rng;

/// [`TrainOptions::gradient_chunks`] by default: enough for the cores of a
/// desktop, few enough that zeroing and summing the buffers stays a small
/// share of a step.
pub const DEFAULT_GRADIENT_CHUNKS: usize = 8;

/// The fewest rays a step takes under a sample budget.
pub const MIN_RAYS_PER_BATCH: usize = 16;
/// A sample budget for an object in its box (the mesh command uses it):
/// 2048 rays a step once the grid prunes (lego: ~4 samples a ray), ~300
/// before, instead of 2048 rays of ~200 samples.
pub const OBJECT_SAMPLES_PER_BATCH: usize = 1 << 16;
/// Scenes with background ([`TrainOptions::with_aabb_scale`]): samples a step aims at,
const BACKGROUND_SAMPLES_PER_BATCH: usize = 1 << 14;
/// the most rays a step takes,
const BACKGROUND_MAX_RAYS: usize = 4096;
/// occupancy cells per side of each cascade,
const BACKGROUND_OCCUPANCY_RESOLUTION: usize = 64;
/// and updates that evaluate every cell.
const BACKGROUND_FULL_UPDATES: usize = 4;
/// How far from a camera the march starts where cameras stand inside the
/// cube, in sides of the object's box (the innermost cascade). On the
/// sample's 32 views (1 thread, 300 s, the page's options) one seed in
/// three grew a haze just in front of the held-out camera without it:
/// 20.91 dB held out, 26.56 dB with it.
const NEAR_IN_OBJECT_SIDES: f32 = 0.16;
/// instant-ngp's occupancy cascades for a box `aabb_scale` times the
/// object's size: `ceil(log2(aabb_scale)) + 1`, one up to a scale of 1.
fn cascades_for(aabb_scale: f64) -> usize {
    if aabb_scale > 1.0 {
        (aabb_scale.log2().ceil() as usize + 1).min(super::occupancy::MAX_CASCADES)
    } else {
        1
    }
}

/// Occupancy cells per side of a contracted scene's one grid.
const CONTRACTED_OCCUPANCY_RESOLUTION: usize = 96;

#[derive(Debug, Clone, PartialEq)]
pub struct TrainOptions {
    pub field: FieldOptions,
    pub march: MarchOptions,
    pub occupancy: OccupancyOptions,
    /// Rays per step (with a sample budget, the most). instant-ngp aims at
    /// 2^18 samples a step on a GPU; on two CPU cores 2048 rays make a step
    /// of ~0.1 s on lego-400 once the occupancy grid skips empty space (~5
    /// samples a ray on average, measured), ~1.2 s before it does.
    pub rays_per_batch: usize,
    /// Samples a step aims at (0: always `rays_per_batch` rays). As
    /// instant-ngp, each step takes `samples_per_batch / s` rays, `s` being
    /// the mean samples a ray of the previous step took (the first step
    /// assumes `march.max_samples`), clamped to
    /// `[MIN_RAYS_PER_BATCH, rays_per_batch]`: early steps, before the
    /// occupancy grid skips anything, cost what late ones do.
    pub samples_per_batch: usize,
    /// The colour behind every training ray; `None` (the default): a random
    /// one per ray, so images with alpha teach empty space and opaque ones
    /// must be explained by surfaces. A fixed colour suits photos taken
    /// against a known backdrop (Middlebury's black): rays that see it may
    /// stay empty instead of painting it into the box.
    pub background: Option<[f32; 3]>,
    /// Adam's step size before decay (instant-ngp: 1e-2).
    pub learning_rate: f32,
    /// The rate is multiplied by `lr_decay_factor` every `lr_decay_interval`
    /// steps after `lr_decay_start`, continuously (instant-ngp: x0.33 every
    /// 10k steps from 20k; a CPU run takes a few thousand, so sooner).
    pub lr_decay_start: usize,
    pub lr_decay_interval: usize,
    pub lr_decay_factor: f32,
    pub adam_beta1: f32,
    pub adam_beta2: f32,
    pub adam_eps: f32,
    /// Threads natively: a pool of this size, built once per trainer; 0 =
    /// the pool the caller runs in (all cores unless it chose fewer). Does
    /// not change the result. Ignored (one) in wasm.
    pub threads: usize,
    /// Chunks each batch is cut into, each traced into its own gradient
    /// buffer and summed in order: the most threads a step can use, fixed
    /// so that a seed gives one field on any number of threads. Each costs
    /// a gradient buffer (zeroed and summed every step).
    pub gradient_chunks: usize,
    pub seed: u64,
    /// Error-guided pixel sampling (instant-ngp's): this share of each
    /// batch's rays is drawn from [`ERROR_CELL_PX`]-pixel cells of the
    /// photos in proportion to the error rays there had lately; the rest
    /// uniformly. 0 (the default) draws every ray uniformly.
    pub error_guided_share: f32,
    /// Per-photo corrections learnt beside the field (appearance codes,
    /// pose refinement; see [`super::photo_corrections`]); none by default.
    /// Native training only: a step shared across a page's workers refuses them.
    pub corrections: CorrectionKinds,
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self {
            field: FieldOptions::default(),
            march: MarchOptions::default(),
            occupancy: OccupancyOptions::default(),
            rays_per_batch: 2048,
            samples_per_batch: 0,
            background: None,
            learning_rate: 1e-2,
            lr_decay_start: 1500,
            lr_decay_interval: 1500,
            lr_decay_factor: 0.33,
            adam_beta1: 0.9,
            adam_beta2: 0.99,
            adam_eps: 1e-15,
            threads: 0,
            gradient_chunks: DEFAULT_GRADIENT_CHUNKS,
            seed: 1,
            error_guided_share: 0.0,
            corrections: CorrectionKinds::default(),
        }
    }
}

impl TrainOptions {
    /// The defaults for a transforms.json scene of this `aabb_scale`
    /// (instant-ngp's: the box is that many NeRF units wide).
    ///
    /// Up to 1 this is the default. Above it, as instant-ngp:
    /// `ceil(log2(aabb_scale)) + 1` occupancy cascades, march steps with
    /// cone angle 1/256, the finest step as fine inside the innermost cascade
    /// as the default step is over the whole box, the coarsest step that
    /// default; and the finest hash-grid resolution grows by the same factor
    /// (at most to 4096) so the object in the middle keeps its detail. The
    /// table size is unchanged, so parameters and Adam stay within the same
    /// 64 MB. Each step aims at 2^14 samples (at most 4096 rays), and the
    /// occupancy cascades have 64^3 cells (1.08 MB each), the first 4 updates
    /// evaluating all of them: a full pass over 3 x 128^3 cells would cost
    /// a CPU as much as a few dozen steps. Cameras stand inside such a box,
    /// so the march starts 0.16 of the object's box from each ray's origin
    /// (`MarchOptions::near`).
    pub fn for_scene(aabb_scale: f64) -> Self {
        Self::default().with_aabb_scale(aabb_scale)
    }

    /// The compact configuration for a browser tab training on one thread
    /// (wasm, no WebGPU): 16 levels of at most 2^15 entries, resolutions
    /// 16-512 (levels 0-2 dense), a 64^3 occupancy grid, 512 rays a step.
    /// Parameters + Adam 11.1 MB (924,876 parameters), one gradient buffer
    /// 3.7 MB, occupancy 1.1 MB: 15.9 MB in all (the `browser_*` test checks it).
    pub fn browser() -> Self {
        let mut options = Self::default();
        options.field.grid = super::hash_grid::HashGridOptions {
            levels: 16,
            log2_table_size: 15,
            base_resolution: 16,
            finest_resolution: 512,
        };
        options.occupancy.resolution = 64;
        options.occupancy.cells_per_update = 1 << 13;
        options.rays_per_batch = 512;
        options.threads = 1;
        options.gradient_chunks = 1;
        options
    }

    /// Like [`TrainOptions::for_scene`], but with scene contraction instead
    /// of cascades: the object's box (the innermost cascade's) is kept and
    /// all space beyond it squeezed into the rest of the cube
    /// ([`super::render::Contraction`]), so far background has a place in
    /// the field however far it is. One 96^3 occupancy grid over the
    /// contracted cube; steps of sqrt(3) / 512 contracted units, as many
    /// across the object's box as the cascades take; the finest hash-grid
    /// resolution doubled, the object's box spanning half the cube.
    pub fn contracted(aabb_scale: f64) -> Self {
        let mut options = Self::default();
        let inner_half = 0.5 / (1u32 << (cascades_for(aabb_scale) - 1)) as f32;
        options.march.contraction = Some(super::render::Contraction { inner_half });
        options.march.step = 3f32.sqrt() / 512.0;
        options.with_background_budget(CONTRACTED_OCCUPANCY_RESOLUTION, 2)
    }

    /// These options adapted to a box `aabb_scale` times the object's size; see [`TrainOptions::for_scene`].
    pub fn with_aabb_scale(self, aabb_scale: f64) -> Self {
        let mut options = self;
        if !(aabb_scale > 1.0) {
            return options;
        }
        let cascades = cascades_for(aabb_scale);
        let inner = 1u32 << (cascades - 1);
        options.occupancy.cascades = cascades;
        options.march.max_step = options.march.step;
        options.march.step /= inner as f32;
        options.march.cone_angle = 1.0 / 256.0;
        options.march.near = NEAR_IN_OBJECT_SIDES / inner as f32;
        options.with_background_budget(BACKGROUND_OCCUPANCY_RESOLUTION, inner)
    }

    /// What every scene with background takes: until the grid skips
    /// anything a ray marches the whole box (fox: ~250 samples a ray), so a
    /// sample budget keeps those steps as cheap as later ones, and the first
    /// updates evaluate every cell, as instant-ngp; an occupancy grid of
    /// `resolution` cells a side; the finest hash-grid resolution
    /// `finest_factor` times the object's (at most 4096).
    fn with_background_budget(mut self, resolution: usize, finest_factor: u32) -> Self {
        self.samples_per_batch = BACKGROUND_SAMPLES_PER_BATCH;
        self.rays_per_batch = BACKGROUND_MAX_RAYS;
        self.occupancy.resolution = resolution;
        self.occupancy.full_updates = BACKGROUND_FULL_UPDATES;
        self.occupancy.cells_per_update = self.occupancy.cells_per_update.min(resolution.pow(3) / 4);
        let grid = &mut self.field.grid;
        grid.finest_resolution = (grid.finest_resolution * finest_factor).clamp(grid.base_resolution, 4096);
        self
    }

    pub fn check(&self) -> Result<()> {
        self.field.check()?;
        self.march.check()?;
        self.occupancy.check()?;
        let ok = self.rays_per_batch >= 1
            && self.gradient_chunks >= 1
            && self.learning_rate > 0.0
            && self.lr_decay_interval >= 1
            && self.lr_decay_factor > 0.0
            && (0.0..1.0).contains(&self.adam_beta1)
            && (0.0..1.0).contains(&self.adam_beta2)
            && self.adam_eps > 0.0
            && (0.0..=1.0).contains(&self.error_guided_share);
        if ok {
            Ok(())
        } else {
            Err(Error::InvalidInput { detail: format!("training options: need rays per batch >= 1, at least one gradient chunk, a positive learning rate and decay, Adam betas in [0, 1), a positive eps and an error-guided share in [0, 1] ({self:?})") })
        }
    }

    /// Adam's betas and epsilon.
    pub fn adam_settings(&self) -> AdamSettings {
        AdamSettings { beta1: self.adam_beta1, beta2: self.adam_beta2, eps: self.adam_eps }
    }

    /// The learning rate at `step`.
    pub fn learning_rate_at(&self, step: usize) -> f32 {
        let past = step.saturating_sub(self.lr_decay_start) as f32 / self.lr_decay_interval as f32;
        self.learning_rate * self.lr_decay_factor.powf(past)
    }
}

/// What one step did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepReport {
    pub step: usize,
    /// Mean squared error per channel over the batch (against the composited target).
    pub loss: f64,
    pub rays: usize,
    pub samples: usize,
    pub learning_rate: f32,
    pub occupancy_updated: bool,
}

/// What [`Trainer::step_for`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrainReport {
    /// Steps this call took and all steps so far.
    pub steps: usize,
    pub steps_done: usize,
    /// Mean of the steps' losses (MSE per channel).
    pub loss: f64,
    pub rays: usize,
    pub samples: usize,
    /// Wall time of the call.
    pub seconds: f64,
    pub rays_per_second: f64,
    pub samples_per_second: f64,
    pub learning_rate: f32,
    pub occupied_fraction: f64,
}

/// Steps added up into a [`TrainReport`]: what [`Trainer::step_for`] and
/// the page's timed loops (CPU and GPU) share.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct TrainTally {
    steps: usize,
    loss_sum: f64,
    rays: usize,
    samples: usize,
    learning_rate: f32,
}

impl TrainTally {
    pub fn add(&mut self, step: &StepReport) {
        self.add_steps(step, 1);
    }

    /// A report that stands for `steps` steps: its loss their mean, its rays
    /// and samples their sums (the GPU trainer's `steps`).
    pub fn add_steps(&mut self, report: &StepReport, steps: usize) {
        self.steps += steps;
        self.loss_sum += report.loss * steps as f64;
        self.rays += report.rays;
        self.samples += report.samples;
        self.learning_rate = report.learning_rate;
    }

    pub fn steps(&self) -> usize {
        self.steps
    }

    /// The report for steps that took `seconds` in all.
    pub fn report(&self, seconds: f64, steps_done: usize, occupied_fraction: f64) -> TrainReport {
        let per_second = |n: usize| n as f64 / seconds.max(1e-9);
        TrainReport {
            steps: self.steps,
            steps_done,
            loss: self.loss_sum / self.steps.max(1) as f64,
            rays: self.rays,
            samples: self.samples,
            seconds,
            rays_per_second: per_second(self.rays),
            samples_per_second: per_second(self.samples),
            learning_rate: self.learning_rate,
            occupied_fraction,
        }
    }
}

/// Seconds since it was made: `std::time::Instant` natively, `Date.now()`
/// under wasm32 (where `Instant` panics).
pub struct Stopwatch {
    #[cfg(not(target_arch = "wasm32"))]
    start: std::time::Instant,
    #[cfg(target_arch = "wasm32")]
    start_ms: f64,
}

#[cfg(not(target_arch = "wasm32"))]
impl Stopwatch {
    pub fn start() -> Self {
        Self { start: std::time::Instant::now() }
    }

    pub fn seconds(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }
}

#[cfg(target_arch = "wasm32")]
impl Stopwatch {
    pub fn start() -> Self {
        Self { start_ms: js_sys::Date::now() }
    }

    pub fn seconds(&self) -> f64 {
        (js_sys::Date::now() - self.start_ms) / 1000.0
    }
}

/// A batch ray with its target.
#[derive(Debug, Clone, Copy)]
struct RayJob {
    ray: Ray,
    target: [f32; 3],
    background: [f32; 3],
    jitter: f32,
    /// Its cell in the [`ErrorMap`] (NO_CELL without one), and its squared
    /// error (summed over RGB) once traced.
    cell: u32,
    error: f32,
    /// The training photo it came from.
    view: u32,
}

const NO_CELL: u32 = u32::MAX;

/// Side in pixels of the cells error-guided sampling weighs.
pub const ERROR_CELL_PX: u32 = 16;
/// Steps between rebuilds of the cells' cumulative weights.
const ERROR_REBUILD_STEPS: usize = 16;
/// The error a cell starts with (above what a ray has once the field has
/// learnt anything, so cells not yet seen are drawn first).
const ERROR_UNSEEN: f32 = 1.0;

/// Recent squared error of the training photos' cells, for error-guided
/// sampling: each traced ray moves its cell halfway to its own error.
#[derive(Debug, Clone)]
struct ErrorMap {
    /// For each view, its first cell and its columns of cells.
    views: Vec<(usize, u32)>,
    error: Vec<f32>,
    /// Cumulative weights of `error` as of the last rebuild.
    cumulative: Vec<f64>,
}

impl ErrorMap {
    fn new(views: &[TrainView]) -> Self {
        let mut starts = Vec::with_capacity(views.len());
        let mut cells = 0usize;
        for view in views {
            let (cols, rows) = (view.image.width.div_ceil(ERROR_CELL_PX), view.image.height.div_ceil(ERROR_CELL_PX));
            starts.push((cells, cols));
            cells += cols as usize * rows as usize;
        }
        let mut map = Self { views: starts, error: vec![ERROR_UNSEEN; cells], cumulative: Vec::new() };
        map.rebuild();
        map
    }

    fn rebuild(&mut self) {
        let mut total = 0.0;
        self.cumulative = self
            .error
            .iter()
            .map(|e| {
                total += *e as f64;
                total
            })
            .collect();
    }

    /// A cell drawn in proportion to its weight: (view, cell column, row, cell index).
    fn draw(&self, rng: &mut Rng) -> Option<(usize, u32, u32, u32)> {
        let total = *self.cumulative.last()?;
        if !(total > 0.0) {
            return None;
        }
        let at = rng.next_f64() * total;
        let cell = self.cumulative.partition_point(|&c| c <= at).min(self.error.len() - 1);
        let view = self.views.partition_point(|&(start, _)| start <= cell) - 1;
        let (start, cols) = self.views[view];
        let local = (cell - start) as u32;
        Some((view, local % cols, local / cols, cell as u32))
    }

    fn record(&mut self, cell: u32, error: f32) {
        if let Some(e) = self.error.get_mut(cell as usize) {
            if error.is_finite() {
                *e = 0.5 * (*e + error);
            }
        }
    }

    /// The cell of pixel (x, y) of `view`.
    fn cell_of(&self, view: usize, x: u32, y: u32) -> u32 {
        let (start, cols) = self.views[view];
        (start + (y / ERROR_CELL_PX * cols + x / ERROR_CELL_PX) as usize) as u32
    }
}

/// One worker's gradient buffer, scratch and tallies.
struct Worker {
    grads: FieldGrads,
    scratch: RayScratch,
    squared_error: f64,
    samples: usize,
    /// With per-photo corrections, their gradient (else empty).
    photo_grads: Vec<f32>,
}

pub struct Trainer {
    pub options: TrainOptions,
    pub field: Field,
    pub occupancy: OccupancyGrid,
    pub scene: SceneBox,
    views: Vec<TrainView>,
    adam: [Adam; 3],
    workers: Vec<Worker>,
    pool: crate::parallel::Pool,
    rng: Rng,
    step: usize,
    /// Mean samples a ray of the last step took (before the first, the most a ray may take).
    samples_per_ray: f64,
    /// With error-guided sampling, the photos' cells' recent error.
    errors: Option<ErrorMap>,
    /// With per-photo corrections, every training photo's.
    corrections: Option<PhotoCorrections>,
}

impl Trainer {
    /// Views whose image size differs from their camera's get the camera scaled to the image.
    pub fn new(options: &TrainOptions, scene: SceneBox, mut views: Vec<TrainView>) -> Result<Self> {
        options.check()?;
        if options.corrections.poses && options.march.contraction.is_some() {
            return Err(Error::InvalidInput {
                detail: "pose refinement does not yet differentiate through scene contraction: choose one".into(),
            });
        }
        if views.is_empty() {
            return Err(Error::InvalidInput { detail: "NeRF training needs at least one image with a camera".into() });
        }
        for view in &mut views {
            let (w, h) = (view.image.width, view.image.height);
            if view.image.rgba.len() != (w * h * 4) as usize || w == 0 || h == 0 {
                return Err(Error::InvalidInput {
                    detail: format!("a {w}x{h} training image has {} bytes of RGBA", view.image.rgba.len()),
                });
            }
            if (view.camera.width, view.camera.height) != (w, h) {
                view.camera = view.camera.scaled(w as f64 / view.camera.width as f64, w, h);
            }
        }
        let field = Field::new(&options.field)?;
        let occupancy = OccupancyGrid::new(&options.occupancy)?;
        let adam = [
            Adam::new(field.grid.num_params()),
            Adam::new(field.density.num_params()),
            Adam::new(field.colour.num_params()),
        ];
        let chunks = options.gradient_chunks.clamp(1, options.rays_per_batch);
        let corrections = options.corrections.any().then(|| PhotoCorrections::new(views.len(), options.corrections));
        let photo_values = corrections.as_ref().map_or(0, PhotoCorrections::gradient_len);
        let workers = (0..chunks)
            .map(|_| Worker {
                grads: field.zero_grads(),
                scratch: RayScratch::default(),
                squared_error: 0.0,
                samples: 0,
                photo_grads: vec![0.0; photo_values],
            })
            .collect();
        Ok(Self {
            options: options.clone(),
            field,
            occupancy,
            scene,
            adam,
            workers,
            pool: crate::parallel::Pool::new(options.threads),
            rng: Rng::new(options.seed),
            step: 0,
            samples_per_ray: options.march.max_samples as f64,
            errors: (options.error_guided_share > 0.0).then(|| ErrorMap::new(&views)),
            corrections,
            views,
        })
    }

    pub fn steps_done(&self) -> usize {
        self.step
    }

    /// Takes `steps` steps (at least one) and reports them together: what a
    /// page's worker calls between progress messages and preview frames.
    pub fn step_for(&mut self, steps: usize) -> TrainReport {
        let clock = Stopwatch::start();
        let mut tally = TrainTally::default();
        for _ in 0..steps.max(1) {
            tally.add(&self.step());
        }
        tally.report(clock.seconds(), self.step, self.occupancy.occupied_fraction())
    }

    /// A preview frame of the field as it is now, on white (the camera is
    /// scaled to `width` x `height`).
    pub fn render(&self, camera: &Camera, cam_from_world: &Rigid3, width: u32, height: u32) -> Result<RgbImage> {
        self.render_over(camera, cam_from_world, width, height, [1.0; 3])
    }

    /// Like [`Trainer::render`] over another background colour.
    pub fn render_over(
        &self,
        camera: &Camera,
        cam_from_world: &Rigid3,
        width: u32,
        height: u32,
        background: [f32; 3],
    ) -> Result<RgbImage> {
        self.pool.install(|| {
            render_view(
                &self.field,
                &self.occupancy,
                &self.scene,
                camera,
                cam_from_world,
                width,
                height,
                background,
                &self.options.march,
                0,
            )
        })
    }

    /// The field, its occupancy bits, scene box and shaping options as one
    /// binary (see [`super::weights`]): the page's download and share file.
    pub fn save_weights(&self) -> Vec<u8> {
        weights::encode(
            &self.field,
            &self.options.field,
            &self.occupancy,
            &self.options.march,
            &self.scene,
            self.step as u64,
        )
    }

    /// Replaces the field, occupancy bits, scene box and the options that
    /// shape them with a weight file's; Adam restarts from zero moments at
    /// the file's step count, and the training views stay.
    pub fn load_weights(&mut self, bytes: &[u8]) -> Result<()> {
        let model = weights::decode(bytes)?;
        self.options.field = model.field_options;
        self.options.occupancy.resolution = model.occupancy.options.resolution;
        self.options.occupancy.cascades = model.occupancy.options.cascades;
        self.options.occupancy.threshold = model.occupancy.options.threshold;
        self.options.occupancy.decay = model.occupancy.options.decay;
        let mut occupancy = OccupancyGrid::new(&self.options.occupancy)?;
        occupancy.set_bits(model.occupancy.bits())?;
        self.options.march = model.march;
        self.scene = model.scene;
        self.field = model.field;
        self.occupancy = occupancy;
        self.adam = [
            Adam::new(self.field.grid.num_params()),
            Adam::new(self.field.density.num_params()),
            Adam::new(self.field.colour.num_params()),
        ];
        for worker in &mut self.workers {
            worker.grads = self.field.zero_grads();
        }
        self.step = usize::try_from(model.steps).unwrap_or(usize::MAX);
        Ok(())
    }

    pub fn views(&self) -> &[TrainView] {
        &self.views
    }

    /// The per-photo corrections learnt so far (none unless asked for).
    pub fn corrections(&self) -> Option<&PhotoCorrections> {
        self.corrections.as_ref()
    }

    fn draw_ray(&mut self) -> RayJob {
        // With error-guided sampling, a share of the rays from a cell drawn by its
        // error, a pixel of it uniformly; the rest (and every ray without) uniformly.
        let share = self.options.error_guided_share as f64;
        let guided = match &self.errors {
            Some(map) if self.rng.next_f64() < share => map.draw(&mut self.rng),
            _ => None,
        };
        let (index, x, y, cell) = match guided {
            Some((index, col, row, cell)) => {
                let image = &self.views[index].image;
                let (x0, y0) = (col * ERROR_CELL_PX, row * ERROR_CELL_PX);
                let (cw, ch) = (ERROR_CELL_PX.min(image.width - x0), ERROR_CELL_PX.min(image.height - y0));
                (index, x0 + self.rng.below(cw as u64) as u32, y0 + self.rng.below(ch as u64) as u32, cell)
            }
            None => {
                let index = self.rng.below(self.views.len() as u64) as usize;
                let image = &self.views[index].image;
                let (x, y) = (self.rng.below(image.width as u64) as u32, self.rng.below(image.height as u64) as u32);
                let cell = self.errors.as_ref().map_or(NO_CELL, |map| map.cell_of(index, x, y));
                (index, x, y, cell)
            }
        };
        let view = &self.views[index];
        let w = view.image.width;
        let pixel = Vector2::new(x as f64 + self.rng.next_f64(), y as f64 + self.rng.next_f64());
        let mut ray = self.scene.ray_through_pixel(&view.camera, &view.cam_from_world, pixel);
        if let Some(corrections) = &self.corrections {
            ray = corrections.correct_ray(index, ray);
        }
        // Drawn even when fixed, so the rest of the batch is the same either way.
        let random = [0; 3].map(|_| self.rng.next_f64() as f32);
        let background = self.options.background.unwrap_or(random);
        let texel = &view.image.rgba[((y * w + x) * 4) as usize..((y * w + x) * 4 + 4) as usize];
        let alpha = texel[3] as f32 / 255.0;
        let target = [0, 1, 2].map(|k| texel[k] as f32 / 255.0 * alpha + background[k] * (1.0 - alpha));
        let view = index as u32;
        RayJob { ray, target, background, jitter: self.rng.next_f64() as f32, cell, error: 0.0, view }
    }

    /// Each traced ray's error into its cell (with error-guided sampling),
    /// and on schedule the cells' weights rebuilt.
    fn record_errors(&mut self, errors: impl IntoIterator<Item = (u32, f32)>) {
        if let Some(map) = &mut self.errors {
            for (cell, error) in errors {
                map.record(cell, error);
            }
            if self.step.is_multiple_of(ERROR_REBUILD_STEPS) {
                map.rebuild();
            }
        }
    }

    /// Rays the next step takes: `rays_per_batch`, or under a sample budget
    /// the budget over the mean samples a ray of the last step took.
    pub fn rays_next_step(&self) -> usize {
        let most = self.options.rays_per_batch;
        if self.options.samples_per_batch == 0 {
            return most;
        }
        let rays = (self.options.samples_per_batch as f64 / self.samples_per_ray.max(1.0)).round() as usize;
        rays.clamp(MIN_RAYS_PER_BATCH.min(most), most)
    }

    /// One training step.
    pub fn step(&mut self) -> StepReport {
        let n = self.rays_next_step();
        let mut jobs: Vec<RayJob> = (0..n).map(|_| self.draw_ray()).collect();
        let (field, occupancy, march, workers) = (&self.field, &self.occupancy, &self.options.march, &mut self.workers);
        let corrections = self.corrections.as_ref();
        self.pool.install(|| {
            parallel::for_each_chunk_with(&mut jobs, workers, |_, chunk, worker| {
                trace_chunk(field, occupancy, march, corrections, n, chunk, worker)
            })
        });
        // Small batches may fill fewer chunks than there are workers; the
        // others did not run this step and hold stale sums.
        let used = n.div_ceil(n.div_ceil(self.workers.len()));
        let (first, rest) = self.workers[..used].split_at_mut(1);
        let others: Vec<&FieldGrads> = rest.iter().map(|worker| &worker.grads).collect();
        self.pool.install(|| first[0].grads.add_all(&others));
        for worker in rest.iter() {
            for (a, b) in first[0].photo_grads.iter_mut().zip(&worker.photo_grads) {
                *a += b;
            }
        }
        let squared_error: f64 = self.workers[..used].iter().map(|w| w.squared_error).sum();
        let samples: usize = self.workers[..used].iter().map(|w| w.samples).sum();
        self.record_errors(jobs.iter().map(|job| (job.cell, job.error)));
        self.finish_step(n, squared_error, samples)
    }

    /// Adam on the gradients in worker 0, then the occupancy schedule.
    fn finish_step(&mut self, n: usize, squared_error: f64, samples: usize) -> StepReport {
        self.samples_per_ray = samples as f64 / n as f64;
        let lr = self.options.learning_rate_at(self.step);
        let t = super::adam::count(self.step);
        let grads = &self.workers[0].grads;
        let (adam, table, settings) = (&mut self.adam[0], &mut self.field.grid.table, self.options.adam_settings());
        self.pool.install(|| adam.step_parallel(table, grads.grid.values(), lr, t, settings));
        self.adam[1].step(&mut self.field.density.weights, &grads.density, lr, t, self.options.adam_settings());
        self.adam[2].step(&mut self.field.colour.weights, &grads.colour, lr, t, self.options.adam_settings());
        if let Some(corrections) = &mut self.corrections {
            let schedule = lr / self.options.learning_rate;
            corrections.step(&self.workers[0].photo_grads, self.step, schedule, self.options.adam_settings());
        }
        let field = &self.field;
        let densities = |points: &[[f32; 3]], out: &mut [f32]| field.densities(points, out);
        let (occupancy, rng, step, march_step) =
            (&mut self.occupancy, &mut self.rng, self.step, self.options.march.step);
        let occupancy_updated =
            self.pool.install(|| occupancy.maybe_update_batched(step, &densities, march_step, rng, 0));
        let report = StepReport {
            step: self.step,
            loss: squared_error / (3 * n) as f64,
            rays: n,
            samples,
            learning_rate: lr,
            occupancy_updated,
        };
        self.step += 1;
        report
    }

    /// Splitting a step across Web Workers, first half: draws the step's
    /// batch (the generator moves as [`Trainer::step`] moves it) and cuts it
    /// in `parts` contiguous shares, as `step` cuts it in `gradient_chunks`.
    /// Share 0 is this trainer's ([`Trainer::trace_own_share`]); the others
    /// are [`SHARED_RAY_FLOATS`] floats a ray, for a [`ShareTracer`] each.
    pub fn share_step(&mut self, parts: usize) -> Result<SharedStep> {
        if parts == 0 || parts > MAX_STEP_PARTS {
            return Err(Error::InvalidInput { detail: format!("a step in {parts} parts: need 1..={MAX_STEP_PARTS}") });
        }
        if self.corrections.is_some() {
            return Err(Error::InvalidInput {
                detail: "per-photo corrections (appearance codes, pose refinement) train natively only: a step shared across workers cannot carry them yet".into(),
            });
        }
        let n = self.rays_next_step();
        let mut jobs: Vec<RayJob> = (0..n).map(|_| self.draw_ray()).collect();
        // The cells the rays came from, for their errors; none without error-guided sampling.
        let cells = if self.errors.is_some() { jobs.iter().map(|job| job.cell).collect() } else { Vec::new() };
        let chunk = n.div_ceil(parts);
        let mut shares = Vec::with_capacity(parts - 1);
        for part in (1..parts).rev() {
            let from = (part * chunk).min(jobs.len());
            let share: Vec<f32> = jobs.drain(from..).flat_map(|job| job.to_floats()).collect();
            shares.push(share);
        }
        shares.reverse();
        Ok(SharedStep { rays: n, own: jobs, own_traced: false, shares, cells })
    }

    /// The flat parameters (hash table, density MLP, colour MLP) a
    /// [`ShareTracer`] traces with: 4 bytes each, 3.7 MB with
    /// [`TrainOptions::browser`].
    pub fn params(&self) -> Vec<f32> {
        self.param_parts().concat()
    }

    /// [`Trainer::params`] in its three parts, uncopied.
    pub fn param_parts(&self) -> [&[f32]; 3] {
        let f = &self.field;
        [&f.grid.table, &f.density.weights, &f.colour.weights]
    }

    /// Traces share 0 of `step` into this trainer's first gradient buffer
    /// (while the other workers trace theirs).
    pub fn trace_own_share(&mut self, step: &mut SharedStep) {
        let worker = &mut self.workers[0];
        trace_chunk(&self.field, &self.occupancy, &self.options.march, None, step.rays, &mut step.own, worker);
        step.own_traced = true;
    }

    /// Second half: share 0's gradient plus `others` (shares 1.. in order,
    /// as [`ShareTracer::trace`] returned them), then Adam and the occupancy
    /// schedule. The field ends exactly as [`Trainer::step`] leaves it with
    /// `gradient_chunks` = the parts (a test checks it, bit for bit).
    pub fn finish_shared_step(&mut self, step: SharedStep, others: &[PartialGradients]) -> Result<StepReport> {
        if !step.own_traced || others.len() != step.shares.len() {
            return Err(Error::InvalidInput {
                detail: format!(
                    "a shared step needs its own share traced and {} others, got {} (traced: {})",
                    step.shares.len(),
                    others.len(),
                    step.own_traced
                ),
            });
        }
        let expected = self.field.num_params();
        if let Some((bad, share)) = others
            .iter()
            .zip(&step.shares)
            .find(|(o, share)| !o.ray_errors.is_empty() && o.ray_errors.len() * SHARED_RAY_FLOATS != share.len())
        {
            return Err(Error::InvalidInput {
                detail: format!(
                    "{} ray errors for a share of {} rays",
                    bad.ray_errors.len(),
                    share.len() / SHARED_RAY_FLOATS
                ),
            });
        }
        let worker = &mut self.workers[0];
        let grads = &mut worker.grads;
        let (a, b) = (grads.grid.values().len(), grads.density.len());
        let mlps = expected - a;
        // The length of a gradient's table part: all of it, or its listed entries'.
        let table_part = |other: &PartialGradients| match &other.grid_entries {
            Some(entries) => entries.len().checked_mul(FEATURES_PER_LEVEL),
            None => Some(a),
        };
        if let Some(bad) =
            others.iter().find(|o| table_part(o).and_then(|t| t.checked_add(mlps)) != Some(o.values.len()))
        {
            return Err(Error::InvalidInput {
                detail: format!(
                    "{} gradient values ({} table entries listed) for a field of {expected} parameters: was it traced with this field?",
                    bad.values.len(),
                    bad.grid_entries.as_ref().map_or("all".to_string(), |e| e.len().to_string()),
                ),
            });
        }
        let (mut squared_error, mut samples) = (worker.squared_error, worker.samples);
        // Shares past the batch's end (fewer rays than parts) traced nothing.
        for (other, share) in others.iter().zip(&step.shares) {
            if share.is_empty() {
                continue;
            }
            let rest = match &other.grid_entries {
                // Entry by entry the same additions, in the same order, as the
                // dense sum, less those of an untouched zero.
                Some(entries) => {
                    let (table, rest) = other.values.split_at(entries.len() * FEATURES_PER_LEVEL);
                    grads.grid.add_listed(entries, table).map_err(|detail| Error::InvalidInput {
                        detail: format!("a shared step's table gradient: {detail}"),
                    })?;
                    rest
                }
                None => {
                    let (table, rest) = other.values.split_at(a);
                    for (x, y) in grads.grid.values_mut().iter_mut().zip(table) {
                        *x += y;
                    }
                    rest
                }
            };
            for (into, from) in [(&mut grads.density[..], &rest[..b]), (&mut grads.colour[..], &rest[b..])] {
                for (x, y) in into.iter_mut().zip(from) {
                    *x += y;
                }
            }
            squared_error += other.squared_error;
            samples += other.samples;
        }
        // The rays' errors in batch order: this share's, then the others' (a
        // share without them, from an older worker, leaves its cells as they were).
        if self.errors.is_some() {
            let mut errors: Vec<f32> = step.own.iter().map(|job| job.error).collect();
            for (other, share) in others.iter().zip(&step.shares) {
                let rays = share.len() / SHARED_RAY_FLOATS;
                errors.extend((0..rays).map(|i| other.ray_errors.get(i).copied().unwrap_or(f32::NAN)));
            }
            self.record_errors(step.cells.iter().copied().zip(errors));
        }
        Ok(self.finish_step(step.rays, squared_error, samples))
    }
}

/// The most parts a step is shared in (workers of a page).
pub const MAX_STEP_PARTS: usize = 64;

/// Floats a ray of a shared step travels as: origin, direction, target
/// colour, background colour, start jitter.
pub const SHARED_RAY_FLOATS: usize = 13;

impl RayJob {
    fn to_floats(self) -> [f32; SHARED_RAY_FLOATS] {
        let (o, d, t, b) = (self.ray.origin, self.ray.dir, self.target, self.background);
        [o[0], o[1], o[2], d[0], d[1], d[2], t[0], t[1], t[2], b[0], b[1], b[2], self.jitter]
    }

    fn from_floats(f: &[f32]) -> Self {
        RayJob {
            ray: Ray { origin: [f[0], f[1], f[2]], dir: [f[3], f[4], f[5]] },
            target: [f[6], f[7], f[8]],
            background: [f[9], f[10], f[11]],
            jitter: f[12],
            cell: NO_CELL,
            error: 0.0,
            view: 0,
        }
    }
}

/// A step shared across workers ([`Trainer::share_step`]).
#[derive(Debug)]
pub struct SharedStep {
    /// Rays in the whole batch (the loss is their mean).
    pub rays: usize,
    own: Vec<RayJob>,
    own_traced: bool,
    /// The other workers' shares, [`SHARED_RAY_FLOATS`] floats a ray, in part order.
    pub shares: Vec<Vec<f32>>,
    /// Every ray's error-map cell, in batch order.
    cells: Vec<u32>,
}

/// Another worker's half of a shared step: a field of the trainer's shape
/// and its occupancy grid, whose parameters ([`Trainer::params`]) and bits
/// come with every share. It holds no photos and no optimiser state.
pub struct ShareTracer {
    field: Field,
    occupancy: OccupancyGrid,
    march: MarchOptions,
    worker: Worker,
}

impl ShareTracer {
    /// Shaped as the field of a weight file ([`Trainer::save_weights`]),
    /// with its parameters and occupancy to start from.
    pub fn from_weights(bytes: &[u8]) -> Result<Self> {
        let model = weights::decode(bytes)?;
        let worker = Worker {
            grads: model.field.zero_grads(),
            scratch: RayScratch::default(),
            squared_error: 0.0,
            samples: 0,
            photo_grads: Vec::new(),
        };
        Ok(Self { field: model.field, occupancy: model.occupancy, march: model.march, worker })
    }

    /// The occupancy bits the trainer has now (after an update).
    pub fn set_occupancy(&mut self, bits: &[u64]) -> Result<()> {
        self.occupancy.set_bits(bits)
    }

    /// The gradient of `share` (of a batch of `rays`) at the field's
    /// parameters `params`.
    pub fn trace(&mut self, params: &[f32], rays: usize, share: &[f32]) -> Result<PartialGradients> {
        let f = &mut self.field;
        let (a, b, c) = (f.grid.table.len(), f.density.weights.len(), f.colour.weights.len());
        if params.len() != a + b + c
            || !share.len().is_multiple_of(SHARED_RAY_FLOATS)
            || share.len() / SHARED_RAY_FLOATS > rays
        {
            return Err(Error::InvalidInput {
                detail: format!(
                    "a share of {} floats of a {rays}-ray batch at {} parameters, for a field of {}",
                    share.len(),
                    params.len(),
                    a + b + c
                ),
            });
        }
        f.grid.table.copy_from_slice(&params[..a]);
        f.density.weights.copy_from_slice(&params[a..a + b]);
        f.colour.weights.copy_from_slice(&params[a + b..]);
        let mut jobs: Vec<RayJob> = share.chunks_exact(SHARED_RAY_FLOATS).map(RayJob::from_floats).collect();
        trace_chunk(&self.field, &self.occupancy, &self.march, None, rays, &mut jobs, &mut self.worker);
        let g = &self.worker.grads;
        // The table's gradient goes as its touched entries where that is the
        // shorter message (a late step touches a few per cent of the table).
        let table = g.grid.values();
        let grid_entries = g
            .grid
            .touched()
            .filter(|touched| touched.len() * (FEATURES_PER_LEVEL + 1) < table.len())
            .map(<[u32]>::to_vec);
        let mut values = Vec::with_capacity(a + b + c);
        match &grid_entries {
            Some(entries) => {
                for &entry in entries {
                    let at = entry as usize * FEATURES_PER_LEVEL;
                    values.extend_from_slice(&table[at..at + FEATURES_PER_LEVEL]);
                }
            }
            None => values.extend_from_slice(table),
        }
        values.extend_from_slice(&g.density);
        values.extend_from_slice(&g.colour);
        let ray_errors = jobs.iter().map(|job| job.error).collect();
        Ok(PartialGradients {
            values,
            grid_entries,
            squared_error: self.worker.squared_error,
            samples: self.worker.samples,
            ray_errors,
        })
    }
}

/// One worker's share of a step's gradient, or the sum of all shares.
#[derive(Debug, Clone, PartialEq)]
pub struct PartialGradients {
    /// The hash table's gradient, then the density MLP's, then the colour
    /// MLP's. The table's is every entry's (`[entry][feature]`), or with
    /// `grid_entries` only those entries' features, in that order.
    pub values: Vec<f32>,
    /// The table entries `values` holds, when it holds only some.
    pub grid_entries: Option<Vec<u32>>,
    pub squared_error: f64,
    pub samples: usize,
    /// Each ray's squared error (summed over RGB), in share order, for
    /// error-guided sampling; may be empty.
    pub ray_errors: Vec<f32>,
}

/// Renders and back-propagates `chunk` of a batch of `n` rays into `worker`
/// (with `corrections`, recoloured by their photos' codes and back into
/// the corrections too).
fn trace_chunk(
    field: &Field,
    occupancy: &OccupancyGrid,
    march: &MarchOptions,
    corrections: Option<&PhotoCorrections>,
    n: usize,
    chunk: &mut [RayJob],
    worker: &mut Worker,
) {
    // d mean / d rgb of one ray: 2 (c - target) / (3 n).
    let scale = 2.0 / (3.0 * n as f32);
    worker.grads.zero();
    worker.photo_grads.fill(0.0);
    worker.squared_error = 0.0;
    worker.samples = 0;
    let kinds = corrections.map(PhotoCorrections::kinds).unwrap_or_default();
    for job in chunk.iter_mut() {
        let marched = march_ray(field, occupancy, &job.ray, march, job.jitter, job.background, &mut worker.scratch);
        let photo = job.view as usize;
        let code = match corrections {
            Some(c) if kinds.appearance => c.colour_code(photo),
            _ => ColourCode::IDENTITY,
        };
        let out =
            if kinds.appearance { recolour(&mut worker.scratch, &marched, job.background, &code) } else { marched };
        let diff = [0, 1, 2].map(|k| out.rgb[k] - job.target[k]);
        let error = diff.iter().map(|d| (*d as f64).powi(2)).sum::<f64>();
        job.error = error as f32;
        worker.squared_error += error;
        worker.samples += worker.scratch.num_samples();
        let d_rgb = diff.map(|d| d * scale);
        let ray = kinds.poses.then_some(&job.ray);
        let d_ray = backward_ray_corrected(field, ray, &out, d_rgb, code.gain, &mut worker.scratch, &mut worker.grads);
        if let Some(corrections) = corrections {
            let d_code = colour_code_backward(&marched, job.background, d_rgb);
            corrections.accumulate(photo, &job.ray, &code, &d_code, &d_ray, &mut worker.photo_grads);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::image::DecodedImage;

    /// Parameters of [`TrainOptions::browser`]'s field, as its doc states.
    const BROWSER_PARAMS: usize = 924_876;

    #[test]
    fn options_check_and_the_schedule_decays_after_its_start() {
        let options = TrainOptions::default();
        options.check().unwrap();
        assert_eq!(options.learning_rate_at(0), 1e-2);
        assert_eq!(options.learning_rate_at(1500), 1e-2);
        assert!((options.learning_rate_at(3000) - 0.33e-2).abs() < 1e-7);
        assert!(TrainOptions { adam_beta2: 1.0, ..Default::default() }.check().is_err());
        assert!(Trainer::new(&options, SceneBox::new(nalgebra::Vector3::zeros(), 1.0).unwrap(), vec![]).is_err());
    }

    /// Five rays in four gradient chunks fill three (2, 2, 1): the fourth
    /// buffer must not add what it held from an earlier, larger step.
    /// Four 16 x 16 photos from a ring of cameras inside the scene box (so a
    /// ray's samples sit where its origin and direction put them, with no
    /// entry point in between), a coarse field of rough random entries.
    /// With `one_pose`, every photo from the first camera's pose.
    fn corrected_trainer(kinds: CorrectionKinds, pixels: impl Fn(usize) -> u8, one_pose: bool) -> Trainer {
        let camera = Camera::simple_pinhole(14.0, 16, 16);
        let mut poses = crate::synthetic::scene::camera_ring(4, 0.3, 0.1, &nalgebra::Vector3::zeros());
        if one_pose {
            poses = vec![poses[0]; 4];
        }
        let views: Vec<TrainView> = poses
            .iter()
            .enumerate()
            .map(|(i, p)| TrainView {
                camera: camera.clone(),
                cam_from_world: *p,
                image: DecodedImage {
                    width: 16,
                    height: 16,
                    rgba: (0..16 * 16 * 4).map(|k| if k % 4 == 3 { 255 } else { pixels(i) }).collect(),
                },
            })
            .collect();
        let options = TrainOptions {
            field: FieldOptions {
                grid: crate::nerf::hash_grid::HashGridOptions {
                    levels: 3,
                    log2_table_size: 10,
                    base_resolution: 2,
                    finest_resolution: 8,
                },
                seed: 4,
            },
            march: MarchOptions { step: 0.04, min_transmittance: 0.0, ..Default::default() },
            occupancy: OccupancyOptions { resolution: 8, ..Default::default() },
            rays_per_batch: 64,
            gradient_chunks: 2,
            threads: 1,
            background: Some([0.3, 0.5, 0.7]),
            corrections: kinds,
            ..Default::default()
        };
        let scene = SceneBox::new(nalgebra::Vector3::zeros(), 2.0).unwrap();
        Trainer::new(&options, scene, views).unwrap()
    }

    /// The batch loss's gradient with respect to every photo's corrections
    /// (codes and poses, at the identity, where the first-order rotation is
    /// exact) against central differences of the same rays' loss. A ray
    /// whose sample count the step changes (one more or one fewer sample
    /// before the cube's face) jumps, so each difference sums the rays that
    /// kept theirs, and so does the analytic gradient it is checked against.
    #[test]
    fn photo_correction_gradients_match_finite_differences() {
        let mut trainer =
            corrected_trainer(CorrectionKinds { appearance: true, poses: true }, |i| [40, 90, 160, 220][i], false);
        let mut rng = Rng::new(21);
        for v in &mut trainer.field.grid.table {
            *v = rng.uniform(-1.0, 1.0) as f32;
        }
        let n = 64;
        let jobs: Vec<RayJob> = (0..n).map(|_| trainer.draw_ray()).collect();
        // Per ray: its share of the batch loss, its samples, its gradient.
        let per_ray = |trainer: &Trainer| -> Vec<(f64, usize, Vec<f32>)> {
            let corrections = trainer.corrections.as_ref().unwrap();
            let march = &trainer.options.march;
            jobs.iter()
                .map(|job| {
                    let mut one = [RayJob { ray: corrections.correct_ray(job.view as usize, job.ray), ..*job }];
                    let mut worker = Worker {
                        grads: trainer.field.zero_grads(),
                        scratch: RayScratch::default(),
                        squared_error: 0.0,
                        samples: 0,
                        photo_grads: vec![0.0; corrections.gradient_len()],
                    };
                    trace_chunk(&trainer.field, &trainer.occupancy, march, Some(corrections), n, &mut one, &mut worker);
                    (worker.squared_error / (3 * n) as f64, worker.samples, worker.photo_grads)
                })
                .collect()
        };
        let at = per_ray(&trainer);
        let values = at[0].2.len();
        // Small, so few samples cross a cell face or a ReLU's kink within it.
        let h = 1e-4f32;
        let (mut checked, mut close) = (0, 0);
        for i in 0..values {
            trainer.corrections.as_mut().unwrap().nudge(i, h);
            let plus = per_ray(&trainer);
            trainer.corrections.as_mut().unwrap().nudge(i, -2.0 * h);
            let minus = per_ray(&trainer);
            trainer.corrections.as_mut().unwrap().nudge(i, h);
            let (mut numeric, mut analytic, mut scale) = (0.0f64, 0.0f64, 0.0f64);
            for r in 0..n {
                if plus[r].1 == at[r].1 && minus[r].1 == at[r].1 {
                    let quotient = (plus[r].0 - minus[r].0) / (2.0 * h as f64);
                    numeric += quotient;
                    scale += quotient.abs();
                    analytic += at[r].2[i] as f64;
                }
            }
            if scale < 1e-3 {
                continue;
            }
            // Rays pull a value different ways, so the error is measured
            // against the sum of their pulls: a kink inside the step blurs
            // one ray's slope a little; a wrong chain factor (gain, cross
            // product, origin) misses by a whole pull.
            let relative = (analytic - numeric).abs() / scale;
            assert!(relative < 0.2, "correction value {i}: analytic {analytic} vs finite difference {numeric}");
            checked += 1;
            close += (relative < 0.03) as usize;
        }
        assert!(checked >= 30, "only {checked} of {values} values had a visible gradient");
        assert!(close * 10 >= checked * 9, "only {close} of {checked} within 3%");
    }

    /// Four photos from one pose at four exposures: a field alone can only
    /// learn their mean, a field with appearance codes learns each photo's.
    #[test]
    fn appearance_codes_explain_photos_that_differ_only_in_exposure() {
        let exposures = |i: usize| [60u8, 100, 150, 210][i];
        let final_loss = |kinds: CorrectionKinds| {
            let mut trainer = corrected_trainer(kinds, exposures, true);
            let mut last = 0.0;
            for _ in 0..300 {
                last = trainer.step().loss;
            }
            (last, trainer)
        };
        let (without, _) = final_loss(CorrectionKinds::default());
        let (with, trainer) = final_loss(CorrectionKinds { appearance: true, poses: false });
        // Without codes the floor is the exposures' variance, (59 / 255)^2 = 0.054.
        assert!(without > 0.03, "without codes the loss fell to {without}");
        assert!(with < 0.1 * without, "with codes {with} against {without} without");
        // The brightest photo got the largest gain or offset.
        let corrections = trainer.corrections().unwrap();
        let brightness = |p: usize| {
            let c = corrections.colour_code(p);
            c.gain[1] * 0.5 + c.offset[1]
        };
        assert!(brightness(3) > brightness(2) && brightness(2) > brightness(1) && brightness(1) > brightness(0));
    }

    #[test]
    fn a_batch_smaller_than_the_workers_uses_only_the_workers_that_ran() {
        let camera = Camera::simple_pinhole(20.0, 16, 16);
        let image = DecodedImage { width: 16, height: 16, rgba: vec![200; 16 * 16 * 4] };
        let poses = crate::synthetic::scene::camera_ring(4, 3.0, 1.0, &nalgebra::Vector3::zeros());
        let views: Vec<TrainView> = poses
            .iter()
            .map(|p| TrainView { camera: camera.clone(), cam_from_world: *p, image: image.clone() })
            .collect();
        let small = |rays, gradient_chunks| TrainOptions {
            field: FieldOptions {
                grid: crate::nerf::hash_grid::HashGridOptions {
                    levels: 2,
                    log2_table_size: 8,
                    base_resolution: 4,
                    finest_resolution: 8,
                },
                seed: 1,
            },
            occupancy: OccupancyOptions { resolution: 4, ..Default::default() },
            march: MarchOptions { step: 0.1, ..Default::default() },
            rays_per_batch: rays,
            gradient_chunks,
            threads: 2,
            ..Default::default()
        };
        let scene = SceneBox::new(nalgebra::Vector3::zeros(), 2.0).unwrap();
        let mut four = Trainer::new(&small(5, 4), scene, views.clone()).unwrap();
        for worker in &mut four.workers {
            worker.grads.grid.values_mut().fill(1e3);
            worker.squared_error = 1e9;
        }
        let report = four.step();
        assert!(report.loss < 1.0, "stale worker tallies leaked into the loss: {}", report.loss);
        // Three chunks cut the batch the same way (2, 2, 1) and start clean.
        let mut three = Trainer::new(&small(5, 3), scene, views).unwrap();
        assert_eq!(three.step().loss, report.loss);
        assert_eq!(three.field.grid.table, four.field.grid.table);
    }

    #[test]
    fn browser_options_fit_a_tab_with_the_stated_counts() {
        let options = TrainOptions::browser();
        options.check().unwrap();
        let field = Field::new(&options.field).unwrap();
        let occupancy = OccupancyGrid::new(&options.occupancy).unwrap();
        let occupancy_bytes = occupancy.num_cells() * 4 + occupancy.bits().len() * 8;
        let grads_bytes = field.num_params() * 4;
        eprintln!(
            "browser: {} parameters, {} bytes with Adam, {grads_bytes} of gradients, {occupancy_bytes} of occupancy",
            field.num_params(),
            field.training_state_bytes()
        );
        assert_eq!(field.num_params(), BROWSER_PARAMS);
        assert_eq!((options.threads, options.gradient_chunks), (1, 1), "one gradient buffer");
        assert!(field.training_state_bytes() + grads_bytes + occupancy_bytes < 20_000_000);
    }

    #[test]
    fn background_scenes_get_cascades_finer_steps_and_a_finer_grid() {
        assert_eq!(TrainOptions::for_scene(1.0), TrainOptions::default());
        let fox = TrainOptions::for_scene(4.0);
        fox.check().unwrap();
        assert_eq!(fox.occupancy.cascades, 3);
        assert_eq!(fox.march.step * 4.0, TrainOptions::default().march.step);
        assert_eq!((fox.march.max_step, fox.march.cone_angle), (TrainOptions::default().march.step, 1.0 / 256.0));
        assert_eq!(fox.field.grid.finest_resolution, 4096);
        assert_eq!(
            (fox.samples_per_batch, fox.rays_per_batch, fox.occupancy.resolution, fox.occupancy.full_updates),
            (1 << 14, 4096, 64, 4)
        );
        assert_eq!(TrainOptions::default().samples_per_batch, 0, "objects in a box keep a fixed ray count");
        let field = Field::new(&fox.field).unwrap();
        assert!(field.training_state_bytes() <= 64_000_000, "{} bytes", field.training_state_bytes());
        assert_eq!(TrainOptions::for_scene(16.0).occupancy.cascades, 5);
        assert_eq!(TrainOptions::for_scene(3.0).occupancy.cascades, 3);
    }

    /// Four 16 x 16 views of random pixels on a ring round the origin.
    fn noise_views(seed: u64) -> Vec<TrainView> {
        let camera = Camera::simple_pinhole(20.0, 16, 16);
        let poses = crate::synthetic::scene::camera_ring(4, 3.0, 1.0, &nalgebra::Vector3::zeros());
        let mut rng = Rng::new(seed);
        poses
            .iter()
            .map(|p| TrainView {
                camera: camera.clone(),
                cam_from_world: *p,
                image: DecodedImage {
                    width: 16,
                    height: 16,
                    rgba: (0..16 * 16 * 4).map(|_| rng.below(256) as u8).collect(),
                },
            })
            .collect()
    }

    /// The Web Worker protocol: a trainer sharing every step with two
    /// tracers (each sent the parameters, the occupancy bits when they
    /// changed, and its share of the batch) ends with exactly the field one
    /// trainer gets from three gradient chunks, through occupancy updates,
    /// and a batch of fewer rays than parts leaves the empty share out.
    #[test]
    fn a_step_shared_with_tracers_equals_the_threaded_step() {
        let views = noise_views(9);
        let options = |gradient_chunks, rays_per_batch, error_guided_share| TrainOptions {
            field: FieldOptions {
                grid: crate::nerf::hash_grid::HashGridOptions {
                    levels: 2,
                    log2_table_size: 8,
                    base_resolution: 4,
                    finest_resolution: 8,
                },
                seed: 1,
            },
            occupancy: OccupancyOptions { resolution: 4, warmup_steps: 2, update_interval: 1, ..Default::default() },
            march: MarchOptions { step: 0.1, ..Default::default() },
            rays_per_batch,
            gradient_chunks,
            error_guided_share,
            ..Default::default()
        };
        let scene = SceneBox::new(nalgebra::Vector3::zeros(), 2.0).unwrap();
        // Which forms the tracers' table gradients came in: listed entries, every entry.
        let mut forms = [false; 2];
        // Error-guided sampling too: the tracers' ray errors steer the next draws as the threads' do.
        for (rays, guided) in [(37, 0.0), (2, 0.0), (5, 0.0), (37, 0.5)] {
            let mut threaded = Trainer::new(&options(3, rays, guided), scene, views.clone()).unwrap();
            let mut shared = Trainer::new(&options(1, rays, guided), scene, views.clone()).unwrap();
            let mut tracers: Vec<ShareTracer> =
                (0..2).map(|_| ShareTracer::from_weights(&shared.save_weights()).unwrap()).collect();
            let mut revision = shared.occupancy.revision();
            for _ in 0..5 {
                let expected = threaded.step();
                let mut step = shared.share_step(3).unwrap();
                assert_eq!(step.shares.len(), 2);
                let params = shared.params();
                if shared.occupancy.revision() != revision {
                    revision = shared.occupancy.revision();
                    for tracer in &mut tracers {
                        tracer.set_occupancy(shared.occupancy.bits()).unwrap();
                    }
                }
                let others: Vec<PartialGradients> = tracers
                    .iter_mut()
                    .zip(&step.shares)
                    .map(|(tracer, share)| tracer.trace(&params, step.rays, share).unwrap())
                    .collect();
                for (other, share) in others.iter().zip(&step.shares) {
                    if !share.is_empty() {
                        forms[other.grid_entries.is_none() as usize] = true;
                    }
                }
                shared.trace_own_share(&mut step);
                assert_eq!(shared.finish_shared_step(step, &others).unwrap(), expected);
            }
            assert!(threaded.occupancy.revision() > 1, "the occupancy grid updated along the way");
            assert_eq!(shared.field.grid.table, threaded.field.grid.table);
            assert_eq!(shared.field.density.weights, threaded.field.density.weights);
            assert_eq!(shared.field.colour.weights, threaded.field.colour.weights);
            assert_eq!(shared.occupancy.bits(), threaded.occupancy.bits());
            let errors = |t: &Trainer| t.errors.as_ref().map(|m| m.error.clone());
            assert_eq!(errors(&shared), errors(&threaded));
            assert_eq!(errors(&shared).is_some(), guided > 0.0);
        }
        assert_eq!(forms, [true, true], "the tracers sent listed entries and whole tables");
        // Misuse is an error, not a panic or a wrong field.
        let mut trainer = Trainer::new(&options(1, 2, 0.0), scene, views.clone()).unwrap();
        let mut tracer = ShareTracer::from_weights(&trainer.save_weights()).unwrap();
        let mut step = trainer.share_step(2).unwrap();
        let mut other = tracer.trace(&trainer.params(), step.rays, &step.shares[0]).unwrap();
        let entries = other.grid_entries.as_mut().expect("one ray touches few entries");
        entries[0] = u32::MAX;
        trainer.trace_own_share(&mut step);
        assert!(trainer.finish_shared_step(step, &[other]).is_err(), "a listed entry past the table");
        assert!(trainer.share_step(0).is_err());
        let step = trainer.share_step(2).unwrap();
        assert!(trainer.finish_shared_step(step, &[]).is_err(), "share 0 not traced, a share missing");
        let mut step = trainer.share_step(2).unwrap();
        trainer.trace_own_share(&mut step);
        let short = PartialGradients {
            values: vec![0.0; 3],
            grid_entries: None,
            squared_error: 0.0,
            samples: 0,
            ray_errors: Vec::new(),
        };
        assert!(trainer.finish_shared_step(step, &[short]).is_err());
        let mut tracer = ShareTracer::from_weights(&trainer.save_weights()).unwrap();
        assert!(tracer.trace(&[0.0; 3], 37, &[0.0; SHARED_RAY_FLOATS]).is_err());
        assert!(tracer.trace(&trainer.params(), 37, &[0.0; 5]).is_err());
        assert!(tracer.set_occupancy(&[0; 2]).is_err());
    }

    /// The batch's cut is the options', not the pool's: one, two and four
    /// threads (and a caller's pool of three) train the same field, bit for
    /// bit, through occupancy updates.
    #[test]
    fn error_guided_draws_follow_the_cells_error_and_stay_in_their_cells() {
        // Three 40 x 20 views: 3 x 2 cells of 16 px each, the last column and row partial.
        let views: Vec<TrainView> = noise_views(3)
            .into_iter()
            .take(3)
            .map(|v| TrainView {
                camera: v.camera.scaled(40.0 / v.camera.width as f64, 40, 20),
                image: DecodedImage { width: 40, height: 20, rgba: vec![100; 40 * 20 * 4] },
                ..v
            })
            .collect();
        let mut map = ErrorMap::new(&views);
        assert_eq!(map.error.len(), 18);
        assert_eq!(map.cell_of(1, 39, 19), 6 + 5);
        // Every cell low but one: view 2's middle bottom cell (index 12 + 4).
        map.error.iter_mut().for_each(|e| *e = 0.01);
        map.record(16, 2.0);
        assert!((map.error[16] - 1.005).abs() < 1e-6, "halfway to the ray's error");
        map.record(16, f32::NAN);
        assert!((map.error[16] - 1.005).abs() < 1e-6, "a non-finite error is left out");
        map.rebuild();
        let mut rng = Rng::new(3);
        let draws: Vec<_> = (0..2000).map(|_| map.draw(&mut rng).unwrap()).collect();
        let hot = draws.iter().filter(|d| **d == (2, 1, 1, 16)).count();
        // Its weight is 1.005 of 1.175 in all: 86 %.
        assert!((1600..1820).contains(&hot), "{hot} of 2000 draws in the cell with the error");
        assert!(draws.iter().all(|&(view, col, row, cell)| map.cell_of(view, col * 16, row * 16) == cell));
        // In a trainer, guided rays land inside their cell's pixels (the partial ones too).
        let options = TrainOptions { error_guided_share: 1.0, rays_per_batch: 64, ..Default::default() };
        let scene = SceneBox::new(nalgebra::Vector3::zeros(), 2.0).unwrap();
        let mut trainer = Trainer::new(&options, scene, views.clone()).unwrap();
        trainer.errors = Some(map);
        for _ in 0..500 {
            let job = trainer.draw_ray();
            assert!(job.cell < 18);
        }
        assert!(TrainOptions { error_guided_share: 1.5, ..Default::default() }.check().is_err());
        // Off (the default), no map is kept and every ray is drawn uniformly.
        let plain = Trainer::new(&TrainOptions::default(), scene, views).unwrap();
        assert!(plain.errors.is_none());
    }

    #[test]
    fn the_field_after_steps_does_not_depend_on_the_threads() {
        let views = noise_views(4);
        let options = |threads| TrainOptions {
            field: FieldOptions {
                grid: crate::nerf::hash_grid::HashGridOptions {
                    levels: 4,
                    log2_table_size: 10,
                    base_resolution: 4,
                    finest_resolution: 16,
                },
                seed: 2,
            },
            occupancy: OccupancyOptions { resolution: 8, warmup_steps: 2, update_interval: 2, ..Default::default() },
            march: MarchOptions { step: 0.05, ..Default::default() },
            rays_per_batch: 203,
            threads,
            ..Default::default()
        };
        let scene = SceneBox::new(nalgebra::Vector3::zeros(), 2.0).unwrap();
        let train = |threads| {
            let mut trainer = Trainer::new(&options(threads), scene, views.clone()).unwrap();
            let losses: Vec<f64> = (0..6).map(|_| trainer.step().loss).collect();
            (
                losses,
                trainer.field.grid.table.clone(),
                trainer.field.colour.weights.clone(),
                trainer.occupancy.bits().to_vec(),
            )
        };
        let one = train(1);
        assert!(one.0.iter().all(|l| l.is_finite()) && one.0[5] != one.0[0], "it trains: {:?}", one.0);
        assert!(train(2) == one, "2 threads");
        assert!(train(4) == one, "4 threads");
        assert!(crate::parallel::with_threads(3, || train(0)) == one, "the caller's pool of 3");
    }
}
