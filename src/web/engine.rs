//! The compute worker's handle: a [`Session`] that takes photos (or the
//! built-in sample), reconstructs them, and hands back what the view shows
//! (flat position and colour arrays) and what the page offers for download.
//! Long calls block this worker only; progress and the growing model leave
//! through the event callback as they happen.

use wasm_bindgen::prelude::*;

use super::{event_object, js_error, js_value};
use crate::geometry::reconstruction::ImageId;
use crate::geometry::Reconstruction;
use crate::io::image::{browser_may_decode, sniff_format, DecodedImage};
use crate::session::protocol::ToJson;
use crate::session::{Event, Progress, Session};
use crate::sfm::pipeline::PipelineOptions;
use crate::view::{model_cloud, PointCloud};

#[wasm_bindgen]
pub struct Engine {
    session: Session,
    on_event: js_sys::Function,
    /// The field a share file brought, until the worker starts showing it.
    opened_radiance: Option<crate::nerf::weights::Model>,
    /// In a pool worker: the pairs another worker planned, to match in batches.
    pair_work: Option<crate::session::PairWork>,
    /// How this device is fitted (see [`Engine::fit_device`]).
    device: Option<crate::session::budget::DevicePlan>,
}

/// `{ positions: Float32Array (x, y, z per point), colors: Uint8Array (r, g, b, a) }`.
fn cloud_arrays(cloud: &PointCloud) -> (js_sys::Float32Array, js_sys::Uint8Array) {
    let positions: Vec<f32> = cloud.positions.iter().flatten().copied().collect();
    let colors: Vec<u8> = cloud.colors.iter().flatten().copied().collect();
    (js_sys::Float32Array::from(positions.as_slice()), js_sys::Uint8Array::from(colors.as_slice()))
}

fn emit(on_event: &js_sys::Function, event: JsValue) {
    let _ = on_event.call1(&JsValue::NULL, &event);
}

struct EventProgress<'a> {
    on_event: &'a js_sys::Function,
    last: (String, usize),
}

impl Progress for EventProgress<'_> {
    fn stage(&mut self, stage: &str, done: usize, total: usize) {
        // One event per whole percent is plenty for a progress bar.
        let percent = (done * 100).checked_div(total).unwrap_or(100);
        if self.last == (stage.to_string(), percent) && done != total {
            return;
        }
        self.last = (stage.to_string(), percent);
        let event = Event::Stage { stage: stage.to_string(), done, total };
        emit(self.on_event, js_value(&event.to_json()));
    }

    fn model(&mut self, model: &Reconstruction, newest: Option<ImageId>) {
        let (cloud, _) = model_cloud(model, newest);
        let (positions, colors) = cloud_arrays(&cloud);
        let event = Event::Model {
            registered: model.images.len(),
            points: model.points3d.len(),
            newest: newest.and_then(|id| model.images.get(&id)).map(|im| im.name.clone()),
        };
        // The cloud rides along; the worker moves it to a `cloud` message for the view.
        let object = js_value(&event.to_json());
        let _ = js_sys::Reflect::set(&object, &"positions".into(), &positions);
        let _ = js_sys::Reflect::set(&object, &"colors".into(), &colors);
        emit(self.on_event, object);
    }
}

#[wasm_bindgen]
impl Engine {
    /// `on_event` hears every event as a plain object with a `type`.
    #[wasm_bindgen(constructor)]
    pub fn new(on_event: js_sys::Function) -> Engine {
        Engine { session: Session::new(), on_event, opened_radiance: None, pair_work: None, device: None }
    }

    /// Sizes the training copies of photos taken in from now on for a
    /// device with this much memory (`navigator.deviceMemory`, or 0).
    pub fn set_device_memory(&mut self, gib: f64) {
        self.session.set_device_memory(gib);
    }

    fn report(&self, event: Event) {
        emit(&self.on_event, js_value(&event.to_json()));
    }

    /// Decodes one dropped file and finds its features; a bad file is
    /// reported and skipped. Returns false, reporting nothing, for a format
    /// the browser may decode better (HEIC, AVIF): the shell then tries
    /// `createImageBitmap` and calls [`Engine::add_photo_pixels`] or [`Engine::reject_file`].
    pub fn add_file(&mut self, name: &str, bytes: &[u8]) -> bool {
        if browser_may_decode(sniff_format(bytes)) {
            return false;
        }
        let event = self.session.add_image(name, bytes);
        self.report(event);
        true
    }

    /// A photo the browser decoded: RGBA8 rows, top first.
    pub fn add_pixels(&mut self, name: &str, width: u32, height: u32, rgba: &[u8]) {
        let event = self.session.add_decoded(name, DecodedImage { width, height, rgba: rgba.to_vec() });
        self.report(event);
    }

    /// A photo the browser decoded from `original` (HEIC, AVIF), whose
    /// EXIF (focal length) the core reads from those bytes.
    pub fn add_photo_pixels(&mut self, name: &str, width: u32, height: u32, rgba: &[u8], original: &[u8]) {
        let event =
            self.session.add_browser_decoded(name, DecodedImage { width, height, rgba: rgba.to_vec() }, original);
        self.report(event);
    }

    /// A file the browser could not decode either: the core says why and what to do.
    pub fn reject_file(&mut self, name: &str, bytes: &[u8]) {
        let event = self.session.add_image(name, bytes);
        self.report(event);
    }

    /// Whether the core leaves this file to the browser's decoder (HEIC,
    /// AVIF): then call [`Engine::prepare_photo_pixels`] with what
    /// `createImageBitmap` gives, or hand the bytes to [`Engine::reject_file`].
    pub fn browser_decodes(bytes: &[u8]) -> bool {
        browser_may_decode(sniff_format(bytes))
    }

    /// For a pool worker: decodes one file and finds its features without
    /// keeping anything, and returns the result as bytes for
    /// [`Engine::add_entry`] in the worker that reconstructs. Throws with
    /// the reason for a file that cannot be used.
    pub fn prepare_file(&self, name: &str, bytes: &[u8]) -> Result<js_sys::Uint8Array, JsError> {
        let entry = self.session.prepare_image(name, bytes).map_err(|e| JsError::new(&e.to_string()))?;
        Ok(js_sys::Uint8Array::from(entry.to_bytes().as_slice()))
    }

    /// [`Engine::prepare_file`] for pixels the browser decoded.
    pub fn prepare_pixels(
        &self,
        name: &str,
        width: u32,
        height: u32,
        rgba: &[u8],
    ) -> Result<js_sys::Uint8Array, JsError> {
        let entry = self
            .session
            .prepare_decoded(name, DecodedImage { width, height, rgba: rgba.to_vec() })
            .map_err(|e| JsError::new(&e.to_string()))?;
        Ok(js_sys::Uint8Array::from(entry.to_bytes().as_slice()))
    }

    /// [`Engine::prepare_pixels`] for a photo the browser decoded from
    /// `original`, whose EXIF the core reads.
    pub fn prepare_photo_pixels(
        &self,
        name: &str,
        width: u32,
        height: u32,
        rgba: &[u8],
        original: &[u8],
    ) -> Result<js_sys::Uint8Array, JsError> {
        let entry = self
            .session
            .prepare_browser_decoded(name, DecodedImage { width, height, rgba: rgba.to_vec() }, original)
            .map_err(|e| JsError::new(&e.to_string()))?;
        Ok(js_sys::Uint8Array::from(entry.to_bytes().as_slice()))
    }

    /// Takes in a photo a pool worker prepared.
    pub fn add_entry(&mut self, bytes: &[u8]) -> Result<(), JsError> {
        let entry = crate::session::ImageEntry::from_bytes(bytes).map_err(|e| JsError::new(&e.to_string()))?;
        let event = self.session.add_entry(entry);
        self.report(event);
        Ok(())
    }

    /// How many views the project's own sample has.
    pub fn sample_views() -> usize {
        crate::synthetic::render::DEMO_SAMPLE_VIEWS
    }

    /// View `index` of the project's own sample (a textured scene it
    /// renders itself), prepared as [`Engine::prepare_file`] prepares a
    /// photo: the page's workers render a view each, in parallel, and the
    /// primary takes the entries in ([`Engine::add_entry`]).
    pub fn prepare_sample_view(&self, index: usize) -> Result<js_sys::Uint8Array, JsError> {
        let view = crate::synthetic::render::demo_sample_view(index).map_err(|e| js_error("the sample", e))?;
        let entry = self.session.prepare_decoded(&view.name, view.image).map_err(|e| JsError::new(&e.to_string()))?;
        Ok(js_sys::Uint8Array::from(entry.to_bytes().as_slice()))
    }

    /// Fits this device (see [`crate::session::budget::device_plan`]):
    /// `device_memory_gib` is `navigator.deviceMemory` or 0, `ios` whether
    /// the page runs on iOS, `workers` how many would decode photos at once.
    /// Photos taken in from now on get the plan's working-copy size, and the
    /// field its table. Returns `{ tabMiB (0 when unknown), maxSidePx, decoders, note (or null) }`.
    pub fn fit_device(&mut self, device_memory_gib: f64, ios: bool, workers: usize) -> JsValue {
        let plan = crate::session::budget::device_plan(device_memory_gib, ios, workers);
        self.session.fit_device(&plan);
        let object = event_object(
            "device-plan",
            &[
                ("tabMiB", (plan.tab_bytes.unwrap_or(0) as f64 / (1u64 << 20) as f64).into()),
                ("maxSidePx", plan.max_side_px.into()),
                ("decoders", (plan.decoders as f64).into()),
                ("note", plan.note.clone().map(JsValue::from).unwrap_or(JsValue::NULL)),
            ],
        );
        self.device = Some(plan);
        object
    }

    fn radiance_from(&self, inner: super::radiance::StartFrom) -> super::radiance::RadianceStart {
        let plan = self.device.as_ref();
        super::radiance::RadianceStart {
            inner,
            max_log2_table: plan.and_then(|p| p.max_log2_table),
            gpu_state_bytes: plan.and_then(|p| p.gpu_state_bytes),
        }
    }

    /// `{ totalMiB, decodeMiB, warning (null when all is well), stop }`
    /// for the photos taken in so far (see [`crate::session::budget`]);
    /// `device_memory_gib` is `navigator.deviceMemory` or 0.
    pub fn memory_estimate(&self, device_memory_gib: f64) -> JsValue {
        let e = self.session.memory_estimate(device_memory_gib);
        let mib = |b: u64| (b as f64 / (1u64 << 20) as f64).into();
        event_object(
            "memory",
            &[
                ("totalMiB", mib(e.total_bytes)),
                ("decodeMiB", mib(e.decode_peak_bytes)),
                ("warning", e.warning.map(JsValue::from).unwrap_or(JsValue::NULL)),
                ("stop", e.stop.into()),
            ],
        )
    }

    pub fn image_count(&self) -> usize {
        self.session.images().len()
    }

    pub fn rejected_count(&self) -> usize {
        self.session.rejected().len()
    }

    /// The cloud to show before a reconstruction: each photo as a card.
    pub fn preview(&self) -> JsValue {
        let (positions, colors) = cloud_arrays(&self.session.preview_cloud());
        event_object("cloud", &[("positions", positions.into()), ("colors", colors.into())])
    }

    /// The pipeline's options for these photos, `video_frames` of which
    /// were sampled from one video ([`crate::session::video::pair_strategy`]).
    fn options(&self, video_frames: usize) -> PipelineOptions {
        let mut options = PipelineOptions::default();
        if let Some(pairs) = crate::session::video::pair_strategy(video_frames, self.session.images().len()) {
            options.pairs = pairs;
        }
        options
    }

    /// Runs the whole sparse reconstruction on the photos taken in so far.
    /// `video_frames`: how many of the photos were sampled from a video;
    /// when all are, and many, each is matched with the next few only
    /// ([`crate::session::video::pair_window`]); else the count chooses.
    /// Emits `stage` and `model` events as it goes; returns the summary
    /// ([`crate::session::protocol::Summary`]: the counts, the photos left
    /// out and why, and whether the model is reliable).
    pub fn reconstruct(&mut self, video_frames: usize) -> Result<JsValue, JsError> {
        let options = self.options(video_frames);
        let mut progress = EventProgress { on_event: &self.on_event, last: (String::new(), usize::MAX) };
        self.session.reconstruct(&options, &mut progress).map_err(|e| JsError::new(&e.to_string()))?;
        self.summary()
    }

    /// The per-pair stage for a pool: chooses the pairs (as
    /// [`Engine::reconstruct`] would) and keeps the plan; returns how many.
    /// Then [`Engine::pair_work`] goes to each pool worker once, batches of
    /// pairs run anywhere ([`Engine::match_pairs`]), their results come back
    /// through [`Engine::add_pair_results`], and
    /// [`Engine::reconstruct_planned`] maps them in pair order.
    pub fn plan_pairs(&mut self, video_frames: usize) -> Result<usize, JsError> {
        let options = self.options(video_frames);
        Ok(self.session.plan_pairs(&options).map_err(|e| JsError::new(&e.to_string()))?.pair_count())
    }

    /// The planned pairs with every image's keypoints and descriptors, as bytes.
    pub fn pair_work(&self) -> Result<js_sys::Uint8Array, JsError> {
        let work = self.session.pair_work().ok_or_else(|| JsError::new("no pairs are planned"))?;
        Ok(js_sys::Uint8Array::from(work.to_bytes().as_slice()))
    }

    /// In a pool worker: takes in [`Engine::pair_work`] from the primary.
    pub fn load_pair_work(&mut self, bytes: &[u8]) -> Result<usize, JsError> {
        let work = crate::session::PairWork::from_bytes(bytes, &PipelineOptions::default().matching)
            .map_err(|e| JsError::new(&e.to_string()))?;
        let count = work.pair_count();
        self.pair_work = Some(work);
        Ok(count)
    }

    /// Lets the loaded pair work go (its descriptors are the bulk of a pool worker's memory).
    pub fn drop_pair_work(&mut self) {
        self.pair_work = None;
    }

    /// Matches and verifies planned pairs `start..end` (the loaded work in
    /// a pool worker, the session's own plan in the primary);
    /// `on_step(stage, pairs)` hears each finished step. Returns the
    /// results as bytes for [`Engine::add_pair_results`].
    pub fn match_pairs(
        &self,
        start: usize,
        end: usize,
        on_step: &js_sys::Function,
    ) -> Result<js_sys::Uint8Array, JsError> {
        let work = self
            .pair_work
            .as_ref()
            .or_else(|| self.session.pair_work())
            .ok_or_else(|| JsError::new("no pair work is loaded"))?;
        let mut step = |stage: &str, n: usize| {
            let _ = on_step.call2(&JsValue::NULL, &JsValue::from_str(stage), &JsValue::from_f64(n as f64));
        };
        let bytes = work.run(start, end, &mut step).map_err(|e| JsError::new(&e.to_string()))?;
        Ok(js_sys::Uint8Array::from(bytes.as_slice()))
    }

    /// Takes in one batch of pair results; returns how many planned pairs have results now.
    pub fn add_pair_results(&mut self, bytes: &[u8]) -> Result<usize, JsError> {
        self.session.add_pair_results(bytes).map_err(|e| JsError::new(&e.to_string()))
    }

    /// [`Engine::reconstruct`] from the planned pairs' results: the same
    /// model, events and summary.
    pub fn reconstruct_planned(&mut self) -> Result<JsValue, JsError> {
        let mut progress = EventProgress { on_event: &self.on_event, last: (String::new(), usize::MAX) };
        self.session.reconstruct_planned(&mut progress).map_err(|e| JsError::new(&e.to_string()))?;
        self.summary()
    }

    fn summary(&self) -> Result<JsValue, JsError> {
        let summary = self.session.summary().map_err(|e| JsError::new(&e.to_string()))?;
        Ok(js_value(&summary.to_json()))
    }

    /// The final model as the view shows it.
    pub fn model_cloud(&self) -> Result<JsValue, JsError> {
        let model = self.session.model().ok_or_else(|| JsError::new("no reconstruction yet"))?;
        let (cloud, _) = model_cloud(&model.recon, None);
        let (positions, colors) = cloud_arrays(&cloud);
        Ok(event_object("cloud", &[("positions", positions.into()), ("colors", colors.into())]))
    }

    /// What the radiance field starts from: the last reconstruction's
    /// photos and cameras (see [`super::radiance::Radiance::start`]).
    pub fn radiance_start(&self) -> Result<super::radiance::RadianceStart, JsError> {
        let inputs = self.session.radiance_inputs().map_err(|e| JsError::new(&e.to_string()))?;
        Ok(self.radiance_from(super::radiance::StartFrom::Train(inputs)))
    }

    /// Whether these bytes are a share file (see [`crate::session::share`]).
    pub fn is_share_file(bytes: &[u8]) -> bool {
        crate::session::share::is_share_file(bytes)
    }

    /// Opens a share file: its model replaces the session's; returns
    /// `{ registered, points, radiance, settings }`.
    pub fn open_share(&mut self, name: &str, bytes: &[u8]) -> Result<JsValue, JsError> {
        let opened = self.session.open_share(name, bytes).map_err(|e| JsError::new(&e.to_string()))?;
        let recon = &self.session.model().expect("just opened").recon;
        let summary = event_object(
            "opened",
            &[
                ("registered", (recon.images.len() as f64).into()),
                ("points", (recon.points3d.len() as f64).into()),
                ("radiance", opened.radiance.is_some().into()),
                ("settings", opened.settings.into()),
            ],
        );
        self.opened_radiance = opened.radiance;
        Ok(summary)
    }

    /// The field the last share file brought, to show (once).
    pub fn opened_radiance(&mut self) -> Result<super::radiance::RadianceStart, JsError> {
        let model = self.opened_radiance.take().ok_or_else(|| JsError::new("the share file had no radiance field"))?;
        let frame =
            crate::view::DisplayFrame::of(&self.session.model().ok_or_else(|| JsError::new("no model is open"))?.recon);
        Ok(self.radiance_from(super::radiance::StartFrom::Open(Box::new(model), frame)))
    }

    /// The share file of this model, with the field's weight file when given.
    pub fn export_share(&self, weights: Option<Vec<u8>>, settings: &str) -> Result<js_sys::Uint8Array, JsError> {
        let bytes =
            self.session.export_share(weights.as_deref(), settings).map_err(|e| JsError::new(&e.to_string()))?;
        Ok(js_sys::Uint8Array::from(bytes.as_slice()))
    }

    /// A download: `colmap` (ZIP of sparse/0 text + binary), `ply`, `glb`,
    /// `transforms` (transforms.json) or `report` (report.json).
    pub fn export(&self, kind: &str) -> Result<js_sys::Uint8Array, JsError> {
        let bytes = match kind {
            "colmap" => self.session.export_colmap_zip(),
            "ply" => self.session.export_ply(),
            "glb" => self.session.export_glb(),
            "transforms" => self.session.export_transforms_json().map(String::into_bytes),
            "report" => self.session.report_json().map(String::into_bytes),
            other => {
                return Err(JsError::new(&format!(
                    "unknown export {other:?}; one of colmap, ply, glb, transforms, report"
                )))
            }
        }
        .map_err(|e| JsError::new(&e.to_string()))?;
        Ok(js_sys::Uint8Array::from(bytes.as_slice()))
    }

    /// Panics on purpose, so tests can check that the page shows it.
    pub fn debug_panic(&self) {
        panic!("debug_panic was called: this is the panic path under test");
    }
}
