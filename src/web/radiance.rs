//! The compute worker's radiance field: trained after SfM on WebGPU (or
//! on the CPU where there is no adapter), or opened from a share file. The
//! worker's loop calls [`Radiance::train`] in short slices and, between
//! them, [`Radiance::render`] for the orbit view, so the view stays live and
//! pause, downloads and the mesh can come in between. Every call returns a
//! Promise (a GPU step waits on the device); calls must not overlap, which
//! the worker's loop ensures (an overlapping call is an error, not a panic).

use std::cell::RefCell;
use std::rc::Rc;

use glam::Vec3;
use wasm_bindgen::prelude::*;

use super::{event_object, gpu_detail};
use crate::error::{Error, Result};
use crate::gpu::GpuContext;
use crate::io::image::DecodedImage;
use crate::mesh::Mesh;
use crate::nerf::gpu::limits::choose_table_size;
use crate::nerf::gpu::trainer::GpuTrainer;
use crate::nerf::trainer::{PartialGradients, ShareTracer, SharedStep, Stopwatch, TrainReport, TrainTally, TrainView};
use crate::nerf::weights::{self, Model};
use crate::session::radiance::{
    backdrop_note, page_cpu_train_options, page_gpu_train_options, page_mesh, render_mesh, render_model,
    render_model_tile, undistorted, FieldTiles, InnermostGrid, OrbitShot, Plateau, RadianceInputs, RadianceTrainer,
    Tile, PAGE_AABB_SCALE,
};
use crate::view::model::DisplayFrame;

/// GPU memory the page lets the field's state take (parameters, gradients
/// and Adam); mobile browsers cap WebGPU near 1 GB in all.
const GPU_STATE_BUDGET: u64 = 256 << 20;
/// Training steps the GPU runs between two reads of their tallies.
const GPU_STEPS_PER_READ: usize = 4;

/// The tiles of `size` pixels that cover a `width` x `height` frame, centre
/// first ([`crate::session::radiance::tiles_centre_first`]), as flat
/// (x, y, width, height) quadruples: the order a resting view sharpens in.
#[wasm_bindgen]
pub fn frame_tiles(width: u32, height: u32, size: u32) -> Vec<u32> {
    crate::session::radiance::tiles_centre_first(width.min(8192), height.min(8192), size.clamp(8, 1024))
        .iter()
        .flat_map(|t| [t.x, t.y, t.width, t.height])
        .collect()
}

/// A pool worker's share of the CPU field's training steps: the field's
/// shape from [`Radiance::tracer_weights`], then for every step the
/// parameters, the occupancy bits when they changed, and a share of the
/// batch ([`Radiance::share_step`]), traced to its gradient.
#[wasm_bindgen]
pub struct RayTracer {
    tracer: ShareTracer,
}

#[wasm_bindgen]
impl RayTracer {
    #[wasm_bindgen(constructor)]
    pub fn new(weights: &[u8]) -> std::result::Result<RayTracer, JsValue> {
        Ok(RayTracer { tracer: ShareTracer::from_weights(weights).map_err(js)? })
    }

    pub fn set_occupancy(&mut self, bits: &[u64]) -> std::result::Result<(), JsValue> {
        self.tracer.set_occupancy(bits).map_err(js)
    }

    /// `{ grads: Float32Array, entries: Uint32Array | null, squaredError,
    /// samples, errors: Float32Array }` of `share` (of a batch of `rays`) at
    /// the field's parameters `params`; `entries`: the hash-table entries
    /// `grads` holds when it holds only some ([`PartialGradients`]);
    /// `errors`: each ray's, for error-guided sampling.
    pub fn trace(&mut self, params: &[f32], rays: usize, share: &[f32]) -> std::result::Result<JsValue, JsValue> {
        let traced = self.tracer.trace(params, rays, share).map_err(js)?;
        let entries: JsValue = match &traced.grid_entries {
            Some(entries) => js_sys::Uint32Array::from(entries.as_slice()).into(),
            None => JsValue::NULL,
        };
        Ok(event_object(
            "traced",
            &[
                ("grads", js_sys::Float32Array::from(traced.values.as_slice()).into()),
                ("entries", entries),
                ("squaredError", traced.squared_error.into()),
                ("samples", (traced.samples as f64).into()),
                ("errors", js_sys::Float32Array::from(traced.ray_errors.as_slice()).into()),
            ],
        ))
    }
}

/// A pool worker's copy of the field for the tiles of a resting view
/// ([`Radiance::tiles_setup`]): each tile is the one
/// [`Radiance::render_tile`] draws, bit for bit.
#[wasm_bindgen]
pub struct TileRenderer {
    tiles: FieldTiles,
}

#[wasm_bindgen]
impl TileRenderer {
    #[wasm_bindgen(constructor)]
    pub fn new(weights: &[u8], frame: &[f64]) -> std::result::Result<TileRenderer, JsValue> {
        let frame = DisplayFrame::from_floats(frame)
            .ok_or_else(|| JsError::new("a display frame is 13 finite numbers with a positive scale"))?;
        Ok(TileRenderer { tiles: FieldTiles::new(weights, frame).map_err(js)? })
    }

    /// The tile at (`x`, `y`) of the `width` x `height` frame from the orbit camera, RGBA8.
    #[allow(clippy::too_many_arguments)]
    pub fn render_tile(
        &self,
        eye: Vec<f32>,
        target: Vec<f32>,
        fov_y: f32,
        width: u32,
        height: u32,
        x: u32,
        y: u32,
        tile_width: u32,
        tile_height: u32,
    ) -> std::result::Result<js_sys::Uint8Array, JsValue> {
        let shot = shot(&eye, &target, fov_y, width, height).map_err(js)?;
        let tile = Tile { x, y, width: tile_width, height: tile_height };
        let image = self.tiles.render_tile(&shot, tile, background()).map_err(js)?;
        Ok(js_sys::Uint8Array::from(image.rgba.as_slice()))
    }
}

/// What [`Radiance::start`] begins from: a model to train on, or a field opened from a file.
#[wasm_bindgen]
pub struct RadianceStart {
    pub(super) inner: StartFrom,
    /// The device's limits for the field (see [`crate::session::budget::device_plan`]):
    /// the largest table (log2 entries a level) and GPU state in bytes.
    pub(super) max_log2_table: Option<u32>,
    pub(super) gpu_state_bytes: Option<u64>,
}

pub(super) enum StartFrom {
    Train(RadianceInputs),
    Open(Box<Model>, DisplayFrame),
}

struct GpuRadiance {
    trainer: GpuTrainer,
    held_out: Option<TrainView>,
    frame: DisplayFrame,
    /// Steps between two reads of their tallies: [`GPU_STEPS_PER_READ`], one on a
    /// software adapter, whose steps take seconds each.
    steps_per_read: usize,
}

// One field per page for its whole life: boxing the CPU trainer would buy nothing.
#[allow(clippy::large_enum_variant)]
enum Field {
    Cpu(RadianceTrainer),
    Gpu(Box<GpuRadiance>),
    Opened(Box<Model>, DisplayFrame, InnermostGrid),
}

struct State {
    field: Field,
    mesh: Option<Mesh>,
    /// Seconds spent in training slices, and the held-out scores over them.
    trained_seconds: f64,
    plateau: Plateau,
    /// A step shared with the pool's tracers, between `share_step` and
    /// `finish_shared_step`, and the slice its steps are tallied in.
    shared: Option<SharedStep>,
    slice: Option<(Stopwatch, TrainTally)>,
    /// The occupancy revision the tracers were last sent.
    sent_revision: Option<u64>,
}

#[wasm_bindgen]
pub struct Radiance {
    state: Rc<RefCell<State>>,
    info: JsValue,
}

fn js(err: Error) -> JsValue {
    JsError::new(&err.to_string()).into()
}

fn busy() -> JsValue {
    JsError::new("the radiance field is busy with another call; wait for it to finish").into()
}

fn report_object(report: &TrainReport) -> JsValue {
    event_object(
        "trained",
        &[
            ("steps", (report.steps as f64).into()),
            ("stepsDone", (report.steps_done as f64).into()),
            ("loss", report.loss.into()),
            ("seconds", report.seconds.into()),
            ("raysPerSecond", report.rays_per_second.into()),
            ("samplesPerSecond", report.samples_per_second.into()),
            ("occupied", report.occupied_fraction.into()),
        ],
    )
}

fn shot(eye: &[f32], target: &[f32], fov_y: f32, width: u32, height: u32) -> Result<OrbitShot> {
    if eye.len() != 3 || target.len() != 3 || !(width >= 1 && height >= 1 && width <= 4096 && height <= 4096) {
        return Err(Error::InvalidInput { detail: format!("a view needs a 3-vector eye and target and a size of 1..4096 pixels, got {eye:?} {target:?} {width}x{height}") });
    }
    Ok(OrbitShot { eye: Vec3::from_slice(eye), target: Vec3::from_slice(target), fov_y, width, height })
}

fn rgba_array(image: &DecodedImage) -> JsValue {
    js_sys::Uint8Array::from(image.rgba.as_slice()).into()
}

/// Background of NeRF renders, the view's own (RGB 0..1).
fn background() -> [f32; 3] {
    let [r, g, b, _] = crate::view::BACKGROUND_RGBA;
    [r, g, b].map(|c| c as f32 / 255.0)
}

async fn start_gpu(
    inputs: &RadianceInputs,
    max_log2_table: Option<u32>,
    gpu_state_bytes: Option<u64>,
) -> Result<(GpuRadiance, String, bool)> {
    let gpu = GpuContext::request().await?;
    let mut options = page_gpu_train_options(gpu.report.is_software);
    cap_table(&mut options, max_log2_table);
    options.background = inputs.backdrop;
    let choice = choose_table_size(
        &gpu.report,
        &options.field.grid,
        gpu_state_bytes.map_or(GPU_STATE_BUDGET, |b| b.min(GPU_STATE_BUDGET)),
    )?;
    options.field.grid.log2_table_size = choice.log2_table_size;
    let views: Vec<TrainView> = inputs.views.iter().map(undistorted).collect();
    let scene = inputs.background_scene(PAGE_AABB_SCALE)?;
    let trainer = GpuTrainer::new(&gpu, &options, scene, views).await?;
    let note = format!(
        "WebGPU, up to {} rays and {} samples a step (compacted), {} occupancy cascades over a cube {PAGE_AABB_SCALE} times the points' box, {} on {}; {}; {}",
        options.rays_per_batch,
        trainer.sample_capacity(),
        options.occupancy.cascades,
        choice,
        gpu.report,
        inputs.resolution,
        backdrop_note(inputs.backdrop)
    );
    Ok((
        GpuRadiance {
            trainer,
            held_out: inputs.held_out.as_ref().map(undistorted),
            frame: inputs.frame,
            steps_per_read: if gpu.report.is_software { 1 } else { GPU_STEPS_PER_READ },
        },
        note,
        gpu.report.is_software,
    ))
}

/// A smaller hash table on a small device (the plan says so in the log).
fn cap_table(options: &mut crate::nerf::trainer::TrainOptions, max_log2_table: Option<u32>) {
    if let Some(cap) = max_log2_table {
        options.field.grid.log2_table_size = options.field.grid.log2_table_size.min(cap);
    }
}

impl State {
    async fn snapshot(&self) -> Result<Model> {
        match &self.field {
            Field::Cpu(t) => t.snapshot(),
            Field::Gpu(g) => g.trainer.snapshot().await,
            Field::Opened(model, ..) => Ok((**model).clone()),
        }
    }

    fn frame(&self) -> DisplayFrame {
        match &self.field {
            Field::Cpu(t) => t.frame,
            Field::Gpu(g) => g.frame,
            Field::Opened(_, frame, _) => *frame,
        }
    }
}

#[wasm_bindgen]
impl Radiance {
    /// Begins: with `prefer_gpu`, trains on WebGPU when an adapter is
    /// there and the field fits it, else on the CPU (`info().notice` says
    /// why); a field from a file is only shown.
    pub async fn start(from: RadianceStart, prefer_gpu: bool) -> std::result::Result<Radiance, JsValue> {
        let mut software = false;
        let (max_log2_table, gpu_state_bytes) = (from.max_log2_table, from.gpu_state_bytes);
        let mut home = None;
        let (field, backend, note, notice) = match from.inner {
            StartFrom::Open(model, frame) => {
                let note = format!("opened from a file: {} training steps", model.steps);
                (Field::Opened(model, frame, InnermostGrid::default()), "file", note, String::new())
            }
            StartFrom::Train(inputs) => {
                home = inputs.home_shot();
                let gpu =
                    if prefer_gpu { Some(start_gpu(&inputs, max_log2_table, gpu_state_bytes).await) } else { None };
                match gpu {
                    Some(Ok((g, note, is_software))) => {
                        software = is_software;
                        (Field::Gpu(Box::new(g)), "webgpu", note, String::new())
                    }
                    other => {
                        let notice = match other {
                            Some(Err(err)) => format!("The radiance field trains on the CPU: WebGPU could not take it ({}). It is slower, and works the same.", gpu_detail(&err)),
                            _ => "The radiance field trains on the CPU (no WebGPU here): slower, and it works the same.".to_string(),
                        };
                        let mut options = page_cpu_train_options();
                        cap_table(&mut options, max_log2_table);
                        options.background = inputs.backdrop;
                        let resolution = format!("{}; {}", inputs.resolution, backdrop_note(inputs.backdrop));
                        let trainer =
                            RadianceTrainer::new(inputs.with_background(PAGE_AABB_SCALE).map_err(js)?, &options)
                                .map_err(js)?;
                        let mb = (trainer.num_params() * 12) as f64 / 1e6;
                        let note = format!("CPU, each step shared over the page's workers: 2^{} table entries a level, {mb:.1} MB with Adam, {} occupancy cascades over a cube {PAGE_AABB_SCALE} times the points' box; {resolution}", options.field.grid.log2_table_size, options.occupancy.cascades);
                        (Field::Cpu(trainer), "cpu", note, notice)
                    }
                }
            }
        };
        let info = event_object(
            "radiance",
            &[
                ("backend", backend.into()),
                ("software", software.into()),
                ("note", note.into()),
                ("notice", notice.into()),
                (
                    "home",
                    home.map_or(JsValue::NULL, |(eye, target, fov_y)| {
                        let numbers = [eye.x, eye.y, eye.z, target.x, target.y, target.z, fov_y];
                        js_sys::Float32Array::from(numbers.as_slice()).into()
                    }),
                ),
            ],
        );
        Ok(Radiance {
            state: Rc::new(RefCell::new(State {
                field,
                mesh: None,
                trained_seconds: 0.0,
                plateau: Plateau::page(),
                shared: None,
                slice: None,
                sent_revision: None,
            })),
            info,
        })
    }

    /// `{ backend: "webgpu" | "cpu" | "file", software (a software GPU adapter), note, notice,
    /// home }`: `home` is where the orbit view starts on the field (eye x, y, z, target x, y, z,
    /// vertical field of view; a photo's viewpoint) or null.
    pub fn info(&self) -> JsValue {
        self.info.clone()
    }

    /// Trains for about `ms` milliseconds (at least one step); resolves to
    /// `{ steps, stepsDone, loss, seconds, raysPerSecond, samplesPerSecond, occupied }`.
    pub fn train(&self, ms: f64) -> js_sys::Promise {
        let state = self.state.clone();
        wasm_bindgen_futures::future_to_promise(async move {
            let mut state = state.try_borrow_mut().map_err(|_| busy())?;
            state.mesh = None;
            let report = match &mut state.field {
                Field::Cpu(t) => t.train_for(ms / 1000.0),
                Field::Gpu(g) => {
                    let clock = Stopwatch::start();
                    let mut tally = TrainTally::default();
                    // A few steps a read-back: the GPU runs ahead of the tab meanwhile.
                    while tally.steps() == 0 || clock.seconds() * 1000.0 < ms {
                        let steps = g.steps_per_read;
                        tally.add_steps(&g.trainer.steps(steps).await.map_err(js)?, steps);
                    }
                    let seconds = clock.seconds();
                    let occupied = g.trainer.occupied_fraction().await.unwrap_or(1.0);
                    tally.report(seconds, g.trainer.steps_done(), occupied)
                }
                Field::Opened(..) => {
                    return Err(JsError::new("a field opened from a file is shown, not trained further").into())
                }
            };
            state.trained_seconds += report.seconds;
            Ok(report_object(&report))
        })
    }

    /// The CPU field's weight file, to set up a pool worker's
    /// [`RayTracer`] with (its occupancy bits included).
    pub fn tracer_weights(&self) -> std::result::Result<js_sys::Uint8Array, JsValue> {
        let mut state = self.state.try_borrow_mut().map_err(|_| busy())?;
        let Field::Cpu(t) = &state.field else {
            return Err(JsError::new("only the CPU field trains over the pool's workers").into());
        };
        let (bytes, revision) = (t.save_weights(), t.occupancy_bits().1);
        state.sent_revision = Some(revision);
        Ok(js_sys::Uint8Array::from(bytes.as_slice()))
    }

    /// Begins a training step shared with `parts - 1` pool workers: resolves
    /// nothing, returns `{ rays, params, occupancy, shares }`: the batch's
    /// size, the field's parameters (Float32Array), its occupancy bits
    /// (BigUint64Array) when they changed since the tracers last got them,
    /// else null, and one Float32Array share of the batch per pool worker.
    /// Then [`Radiance::trace_own_share`] and, with the pool's results,
    /// [`Radiance::finish_shared_step`]; [`Radiance::end_slice`] reports.
    pub fn share_step(&self, parts: usize) -> std::result::Result<JsValue, JsValue> {
        let mut state = self.state.try_borrow_mut().map_err(|_| busy())?;
        let state = &mut *state;
        let Field::Cpu(t) = &mut state.field else {
            return Err(JsError::new("only the CPU field trains over the pool's workers").into());
        };
        let step = t.share_step(parts).map_err(js)?;
        let parts = t.param_parts();
        let params = js_sys::Float32Array::new_with_length(parts.iter().map(|p| p.len() as u32).sum());
        let mut at = 0;
        for part in parts {
            params.subarray(at, at + part.len() as u32).copy_from(part);
            at += part.len() as u32;
        }
        let (bits, revision) = t.occupancy_bits();
        let occupancy: JsValue = if state.sent_revision == Some(revision) {
            JsValue::NULL
        } else {
            state.sent_revision = Some(revision);
            js_sys::BigUint64Array::from(bits).into()
        };
        let shares = js_sys::Array::new();
        for share in &step.shares {
            shares.push(&js_sys::Float32Array::from(share.as_slice()));
        }
        let rays = step.rays;
        state.shared = Some(step);
        state.mesh = None;
        if state.slice.is_none() {
            state.slice = Some((Stopwatch::start(), TrainTally::default()));
        }
        Ok(event_object(
            "shared-step",
            &[
                ("rays", (rays as f64).into()),
                ("params", params.into()),
                ("occupancy", occupancy),
                ("shares", shares.into()),
            ],
        ))
    }

    /// Traces this worker's share of the step [`Radiance::share_step`] began.
    pub fn trace_own_share(&self) -> std::result::Result<(), JsValue> {
        let mut state = self.state.try_borrow_mut().map_err(|_| busy())?;
        let state = &mut *state;
        match (&mut state.field, &mut state.shared) {
            (Field::Cpu(t), Some(step)) => {
                t.trace_own_share(step);
                Ok(())
            }
            _ => Err(JsError::new("no shared step is in progress").into()),
        }
    }

    /// Ends the shared step with the pool's gradients (`grads`, one
    /// Float32Array a pool worker, in share order, with `entries`, the
    /// table entries each holds: a Uint32Array, or null for all), their
    /// squared errors and sample counts, and their rays' errors
    /// (`ray_errors`, a Float32Array each): the sum in share order, then Adam.
    pub fn finish_shared_step(
        &self,
        grads: js_sys::Array,
        entries: js_sys::Array,
        squared_errors: Vec<f64>,
        samples: Vec<f64>,
        ray_errors: js_sys::Array,
    ) -> std::result::Result<(), JsValue> {
        let mut state = self.state.try_borrow_mut().map_err(|_| busy())?;
        let state = &mut *state;
        let step = state.shared.take().ok_or_else(|| JsError::new("no shared step is in progress"))?;
        let Field::Cpu(t) = &mut state.field else {
            return Err(JsError::new("only the CPU field trains over the pool's workers").into());
        };
        if grads.length() as usize != squared_errors.len()
            || samples.len() != squared_errors.len()
            || ray_errors.length() != grads.length()
            || entries.length() != grads.length()
        {
            return Err(
                JsError::new("a shared step's results need one gradient, error and sample count a worker").into()
            );
        }
        let mut others = Vec::with_capacity(grads.length() as usize);
        for k in 0..grads.length() {
            let values = grads
                .get(k)
                .dyn_into::<js_sys::Float32Array>()
                .map_err(|_| JsError::new("a pool worker's gradient is not a Float32Array"))?
                .to_vec();
            let listed = entries.get(k);
            let grid_entries = if listed.is_null() || listed.is_undefined() {
                None
            } else {
                Some(
                    listed
                        .dyn_into::<js_sys::Uint32Array>()
                        .map_err(|_| JsError::new("a pool worker's table entries are not a Uint32Array"))?
                        .to_vec(),
                )
            };
            others.push(PartialGradients {
                values,
                grid_entries,
                squared_error: squared_errors[k as usize],
                samples: samples[k as usize].max(0.0) as usize,
                ray_errors: ray_errors
                    .get(k)
                    .dyn_into::<js_sys::Float32Array>()
                    .map_err(|_| JsError::new("a pool worker's ray errors are not a Float32Array"))?
                    .to_vec(),
            });
        }
        let report = t.finish_shared_step(step, &others).map_err(js)?;
        if let Some((_, tally)) = &mut state.slice {
            tally.add(&report);
        }
        Ok(())
    }

    /// Drops a shared step that cannot finish (a pool worker failed): the
    /// next step is trained here alone.
    pub fn drop_shared_step(&self) -> std::result::Result<(), JsValue> {
        let mut state = self.state.try_borrow_mut().map_err(|_| busy())?;
        state.shared = None;
        state.sent_revision = None;
        Ok(())
    }

    /// The report of the shared steps since the last one, as
    /// [`Radiance::train`] resolves to.
    pub fn end_slice(&self) -> std::result::Result<JsValue, JsValue> {
        let mut state = self.state.try_borrow_mut().map_err(|_| busy())?;
        let state = &mut *state;
        let (clock, tally) = state.slice.take().ok_or_else(|| JsError::new("no shared steps to report"))?;
        let Field::Cpu(t) = &state.field else {
            return Err(JsError::new("only the CPU field trains over the pool's workers").into());
        };
        let report = tally.report(clock.seconds(), t.steps_done(), t.occupied_fraction());
        state.trained_seconds += report.seconds;
        Ok(report_object(&report))
    }

    /// `{ weights, frame }` for a pool worker's [`TileRenderer`]: the CPU
    /// or opened field's weight file (Uint8Array) and its display frame
    /// (Float64Array), so a resting view's tiles spread over the workers.
    /// Null for a WebGPU field, which draws here.
    pub fn tiles_setup(&self) -> std::result::Result<JsValue, JsValue> {
        let state = self.state.try_borrow().map_err(|_| busy())?;
        let (weights, frame) = match &state.field {
            Field::Cpu(t) => (t.save_weights(), t.frame),
            Field::Opened(m, frame, _) => {
                (weights::encode(&m.field, &m.field_options, &m.occupancy, &m.march, &m.scene, m.steps), *frame)
            }
            Field::Gpu(_) => return Ok(JsValue::NULL),
        };
        Ok(event_object(
            "tiles-setup",
            &[
                ("weights", js_sys::Uint8Array::from(weights.as_slice()).into()),
                ("frame", js_sys::Float64Array::from(frame.to_floats().as_slice()).into()),
            ],
        ))
    }

    /// PSNR (dB) on the view held out of training, or null without one;
    /// the score joins the curve [`Radiance::progress`] judges.
    pub fn score(&self) -> js_sys::Promise {
        let state = self.state.clone();
        wasm_bindgen_futures::future_to_promise(async move {
            let mut state = state.try_borrow_mut().map_err(|_| busy())?;
            let psnr = match &state.field {
                Field::Cpu(t) => t.held_out_psnr().map_err(js)?,
                Field::Gpu(g) => match &g.held_out {
                    Some(view) => {
                        let (camera, target) = crate::session::radiance::score_view(view);
                        let background = g.trainer.options.background.unwrap_or([0.0; 3]);
                        let image = g
                            .trainer
                            .render_view(&camera, &view.cam_from_world, target.width, target.height, background)
                            .await
                            .map_err(js)?;
                        Some(crate::nerf::eval::psnr(&image, &target).map_err(js)?)
                    }
                    None => None,
                },
                Field::Opened(..) => None,
            };
            if let Some(p) = psnr {
                let seconds = state.trained_seconds;
                state.plateau.record(seconds, p);
            }
            Ok(psnr.map(JsValue::from).unwrap_or(JsValue::NULL))
        })
    }

    /// `{ trainedSeconds, stalled, curve }`: the seconds spent training,
    /// whether the held-out score has stopped improving (see [`Plateau`]),
    /// and every score as flat (seconds, dB) pairs.
    pub fn progress(&self) -> std::result::Result<JsValue, JsValue> {
        let state = self.state.try_borrow().map_err(|_| busy())?;
        let curve: Vec<f64> = state.plateau.curve().iter().flat_map(|&(t, p)| [t, p]).collect();
        Ok(event_object(
            "progress",
            &[
                ("trainedSeconds", state.trained_seconds.into()),
                ("stalled", state.plateau.stalled().into()),
                ("curve", js_sys::Float64Array::from(curve.as_slice()).into()),
            ],
        ))
    }

    /// "Train more": the plateau is judged afresh on the scores to come.
    pub fn train_more(&self) -> std::result::Result<(), JsValue> {
        self.state.try_borrow_mut().map_err(|_| busy())?.plateau.restart();
        Ok(())
    }

    /// The field seen from the orbit camera (`eye`, `target` in display
    /// units, vertical field of view in radians), RGBA8 `width` x `height`.
    pub fn render(&self, eye: Vec<f32>, target: Vec<f32>, fov_y: f32, width: u32, height: u32) -> js_sys::Promise {
        let state = self.state.clone();
        wasm_bindgen_futures::future_to_promise(async move {
            let shot = shot(&eye, &target, fov_y, width, height).map_err(js)?;
            let state = state.try_borrow().map_err(|_| busy())?;
            let image = match &state.field {
                Field::Cpu(t) => t.render(&shot, background()).map_err(js)?,
                Field::Gpu(g) => {
                    let (camera, pose) = g.frame.world_camera(shot.eye, shot.target, shot.fov_y, width, height);
                    g.trainer
                        .render_view_innermost(&camera, &pose, width, height, background())
                        .await
                        .map_err(js)?
                        .to_rgba8()
                }
                Field::Opened(model, frame, innermost) => {
                    render_model(model, innermost, frame, &shot, background()).map_err(js)?
                }
            };
            Ok(rgba_array(&image))
        })
    }

    /// The `tile_width` x `tile_height` tile at (`x`, `y`) of
    /// [`Radiance::render`]'s `width` x `height` frame, RGBA8: a resting
    /// view is refined to full size a tile at a time, between other work.
    #[allow(clippy::too_many_arguments)]
    pub fn render_tile(
        &self,
        eye: Vec<f32>,
        target: Vec<f32>,
        fov_y: f32,
        width: u32,
        height: u32,
        x: u32,
        y: u32,
        tile_width: u32,
        tile_height: u32,
    ) -> js_sys::Promise {
        let state = self.state.clone();
        wasm_bindgen_futures::future_to_promise(async move {
            let shot = shot(&eye, &target, fov_y, width, height).map_err(js)?;
            let tile = Tile { x, y, width: tile_width, height: tile_height };
            crate::session::radiance::check_tile(&shot, tile).map_err(js)?;
            let state = state.try_borrow().map_err(|_| busy())?;
            let image = match &state.field {
                Field::Cpu(t) => t.render_tile(&shot, tile, background()).map_err(js)?,
                Field::Gpu(g) => {
                    let (camera, pose) = shot.camera(&g.frame, tile);
                    g.trainer
                        .render_view_innermost(&camera, &pose, tile.width, tile.height, background())
                        .await
                        .map_err(js)?
                        .to_rgba8()
                }
                Field::Opened(model, frame, innermost) => {
                    render_model_tile(model, innermost, frame, &shot, tile, background()).map_err(js)?
                }
            };
            Ok(rgba_array(&image))
        })
    }

    /// Makes the mesh of the field as it is now (kept until training goes
    /// on); resolves to `{ vertices, faces }`.
    pub fn make_mesh(&self) -> js_sys::Promise {
        let state = self.state.clone();
        wasm_bindgen_futures::future_to_promise(async move {
            let mut state = state.try_borrow_mut().map_err(|_| busy())?;
            let model = state.snapshot().await.map_err(js)?;
            let mesh = page_mesh(&model).map_err(js)?;
            let out = event_object(
                "mesh",
                &[("vertices", (mesh.num_vertices() as f64).into()), ("faces", (mesh.num_triangles() as f64).into())],
            );
            state.mesh = Some(mesh);
            Ok(out)
        })
    }

    /// The mesh from the orbit camera, shaded, RGBA8 (call [`Radiance::make_mesh`] first).
    pub fn render_mesh(
        &self,
        eye: Vec<f32>,
        target: Vec<f32>,
        fov_y: f32,
        width: u32,
        height: u32,
    ) -> std::result::Result<js_sys::Uint8Array, JsValue> {
        let shot = shot(&eye, &target, fov_y, width, height).map_err(js)?;
        let state = self.state.try_borrow().map_err(|_| busy())?;
        let mesh =
            state.mesh.as_ref().ok_or_else(|| JsValue::from(JsError::new("there is no mesh yet: make one first")))?;
        let [r, g, b, _] = crate::view::BACKGROUND_RGBA;
        let image = render_mesh(mesh, &state.frame(), &shot, [r, g, b]).map_err(js)?;
        Ok(js_sys::Uint8Array::from(image.rgba.as_slice()))
    }

    /// A turntable: `frames` views of the field circling the orbit target
    /// at the camera's distance and height, as PNG frames in a ZIP
    /// (`frame_000.png`, ...); `on_frame(done, total)` hears each one.
    #[allow(clippy::too_many_arguments)]
    pub fn turntable(
        &self,
        eye: Vec<f32>,
        target: Vec<f32>,
        fov_y: f32,
        width: u32,
        height: u32,
        frames: u32,
        on_frame: js_sys::Function,
    ) -> js_sys::Promise {
        let state = self.state.clone();
        wasm_bindgen_futures::future_to_promise(async move {
            let first = shot(&eye, &target, fov_y, width, height).map_err(js)?;
            let frames = frames.clamp(1, 360);
            let state = state.try_borrow().map_err(|_| busy())?;
            let mut files = Vec::with_capacity(frames as usize);
            for k in 0..frames {
                let turn = glam::Quat::from_rotation_y(std::f32::consts::TAU * k as f32 / frames as f32);
                let shot = OrbitShot { eye: first.target + turn * (first.eye - first.target), ..first };
                let (camera, pose) = state.frame().world_camera(shot.eye, shot.target, shot.fov_y, width, height);
                let image = match &state.field {
                    Field::Cpu(t) => t.render(&shot, background()).map_err(js)?,
                    Field::Gpu(g) => {
                        let image = g.trainer.render_view_innermost(&camera, &pose, width, height, background());
                        image.await.map_err(js)?.to_rgba8()
                    }
                    Field::Opened(model, frame, innermost) => {
                        render_model(model, innermost, frame, &shot, background()).map_err(js)?
                    }
                };
                files.push((format!("frame_{k:03}.png"), crate::synthetic::render::encode_png(&image).map_err(js)?));
                let _ = on_frame.call2(&JsValue::NULL, &(k + 1).into(), &frames.into());
            }
            let zip = crate::io::zip::write_zip(&files).map_err(js)?;
            Ok(js_sys::Uint8Array::from(zip.as_slice()).into())
        })
    }

    /// A download: `weights` (the field), `mesh-ply`, `mesh-obj`, `mesh-glb`
    /// (the mesh, made first if needed) or `dense-ply` (points with normals
    /// fused from depth at the training views).
    pub fn export(&self, kind: String) -> js_sys::Promise {
        let state = self.state.clone();
        wasm_bindgen_futures::future_to_promise(async move {
            let mut state = state.try_borrow_mut().map_err(|_| busy())?;
            if kind.starts_with("mesh-") && state.mesh.is_none() {
                let model = state.snapshot().await.map_err(js)?;
                state.mesh = Some(page_mesh(&model).map_err(js)?);
            }
            let bytes = match kind.as_str() {
                "weights" => match &state.field {
                    Field::Cpu(t) => t.save_weights(),
                    _ => {
                        let m = state.snapshot().await.map_err(js)?;
                        weights::encode(&m.field, &m.field_options, &m.occupancy, &m.march, &m.scene, m.steps)
                    }
                },
                "mesh-ply" => crate::io::ply::write_ply_mesh(state.mesh.as_ref().expect("made above")),
                "mesh-obj" => crate::io::obj::write_obj(state.mesh.as_ref().expect("made above")).into_bytes(),
                "mesh-glb" => crate::io::gltf::write_glb_mesh(state.mesh.as_ref().expect("made above")).map_err(js)?,
                "dense-ply" => {
                    let views: Vec<TrainView> =
                        match &state.field {
                            Field::Cpu(t) => t.views().to_vec(),
                            Field::Gpu(g) => g.trainer.views().to_vec(),
                            Field::Opened(..) => return Err(JsError::new(
                                "a field opened from a file has no photos to fuse depth from; export its mesh instead",
                            )
                            .into()),
                        };
                    let m = state.snapshot().await.map_err(js)?;
                    // About 80 x 60 rays a view, as with the 160 px copies the
                    // page trained on before: full-size views at the default
                    // stride of 2 would cast 16 times as many on one thread.
                    let longest = views.iter().map(|v| v.image.width.max(v.image.height)).max().unwrap_or(0);
                    let pixel_stride = longest.div_ceil(80).max(2);
                    let options = crate::mesh::DensePointOptions {
                        threads: 1,
                        pixel_stride,
                        march: m.march.clone(),
                        ..Default::default()
                    };
                    // Through the innermost cascade, as the orbit view and the
                    // mesh: the object, not the room around it, whose haze
                    // made every ray march the outer cascades (52 s for the
                    // sample's 16 views on one thread).
                    let object = m.occupancy.innermost_only();
                    let points =
                        crate::mesh::dense_points(&m.field, &object, &m.scene, &views, &options).map_err(js)?;
                    crate::io::ply::write_ply_oriented(&points)
                }
                other => {
                    return Err(JsError::new(&format!(
                        "unknown radiance export {other:?}; one of weights, mesh-ply, mesh-obj, mesh-glb, dense-ply"
                    ))
                    .into())
                }
            };
            Ok(js_sys::Uint8Array::from(bytes.as_slice()).into())
        })
    }
}
