//! The wasm-bindgen surface: the only module that touches js-sys/web-sys.
//! One [`App`] handle lives in the page's Web Worker with an explicit life
//! cycle (`create`, calls, `has_panicked` / `panic_message`); bytes come in
//! as `&[u8]`, events go out through one callback as plain JS objects whose
//! `type` mirrors [`crate::session::Event::type_name`].

use std::sync::Mutex;

use wasm_bindgen::prelude::*;
use wasm_bindgen::JsCast;
use web_sys::{OffscreenCanvas, OffscreenCanvasRenderingContext2d};

use crate::gpu::GpuContext;
use crate::io::image::{browser_may_decode, sniff_format, DecodedImage};
use crate::session::{Event, Session};
use crate::view::{cpu_points, gpu_points::GpuPointRenderer, OrbitCamera, PointCloud, BACKGROUND_RGBA, DEFAULT_POINT_PX};

/// What the page tells a person whose browser has no WebGPU.
const NO_WEBGPU_MESSAGE: &str = "WebGPU is not available in this browser, so Instant3D works on the CPU: \
everything still runs, only slower. For full speed use a current Chrome or Edge, or turn WebGPU on in Safari or Firefox.";

static PANIC_MESSAGE: Mutex<Option<String>> = Mutex::new(None);

/// Runs when the module is instantiated: route panics to a message the shell can show.
#[wasm_bindgen(start)]
pub fn start() {
    std::panic::set_hook(Box::new(|info| {
        let what = info
            .payload()
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| info.payload().downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "unknown panic".into());
        let message = match info.location() {
            Some(at) => format!("{what} (at {}:{})", at.file(), at.line()),
            None => what,
        };
        web_sys::console::error_1(&JsValue::from_str(&format!("instant3d panicked: {message}")));
        if let Ok(mut slot) = PANIC_MESSAGE.lock() {
            slot.get_or_insert(message);
        }
    }));
}

/// True once any call has panicked; the module must then be reloaded.
#[wasm_bindgen]
pub fn has_panicked() -> bool {
    PANIC_MESSAGE.lock().map(|slot| slot.is_some()).unwrap_or(true)
}

/// The first panic's message, if there was one.
#[wasm_bindgen]
pub fn panic_message() -> Option<String> {
    PANIC_MESSAGE.lock().ok().and_then(|slot| slot.clone())
}

enum Renderer {
    Gpu { gpu: GpuContext, surface: wgpu::Surface<'static>, config: wgpu::SurfaceConfiguration, points: GpuPointRenderer },
    Cpu { context: OffscreenCanvasRenderingContext2d },
}

#[wasm_bindgen]
pub struct App {
    session: Session,
    camera: OrbitCamera,
    renderer: Renderer,
    canvas: OffscreenCanvas,
    cloud: PointCloud,
    cloud_changed: bool,
    on_event: js_sys::Function,
}

/// The adapter request's own words, without the user-facing advice around them.
fn gpu_detail(err: &crate::Error) -> String {
    match err {
        crate::Error::GpuUnavailable { detail } | crate::Error::Gpu { detail } => detail.clone(),
        other => other.to_string(),
    }
}

fn js_error(context: &str, err: impl std::fmt::Display) -> JsError {
    JsError::new(&format!("{context}: {err}"))
}

/// Builds `{ type, ...fields }` for the shell.
fn event_object(kind: &str, fields: &[(&str, JsValue)]) -> JsValue {
    let object = js_sys::Object::new();
    let _ = js_sys::Reflect::set(&object, &"type".into(), &kind.into());
    for (key, value) in fields {
        let _ = js_sys::Reflect::set(&object, &(*key).into(), value);
    }
    object.into()
}

#[wasm_bindgen]
impl App {
    /// Takes the page's canvas (transferred to the worker) and a callback
    /// for events. Uses WebGPU when the browser has it, else the CPU renderer.
    pub async fn create(canvas: OffscreenCanvas, on_event: js_sys::Function) -> Result<App, JsError> {
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor {
            backends: wgpu::Backends::BROWSER_WEBGPU,
            ..wgpu::InstanceDescriptor::new_without_display_handle()
        });
        // The adapter is requested before the surface exists: creating a
        // surface claims the canvas for WebGPU, and without an adapter the
        // CPU renderer needs it for a 2D context instead.
        let (renderer, backend_event) = match GpuContext::request_with(instance.clone()).await {
            Ok(gpu) => {
                let surface = instance
                    .create_surface(wgpu::SurfaceTarget::OffscreenCanvas(canvas.clone()))
                    .map_err(|err| js_error("WebGPU canvas", err))?;
                let config = surface
                    .get_default_config(&gpu.adapter, canvas.width().max(1), canvas.height().max(1))
                    .ok_or_else(|| JsError::new("WebGPU canvas: the adapter cannot present to this canvas"))?;
                surface.configure(&gpu.device, &config);
                let points = GpuPointRenderer::new(&gpu.device, config.format);
                let event = event_object(
                    "backend",
                    &[
                        ("backend", "webgpu".into()),
                        ("adapter", gpu.report.to_string().into()),
                        ("software", gpu.report.is_software.into()),
                        ("maxBufferMiB", ((gpu.report.max_buffer_size >> 20) as f64).into()),
                    ],
                );
                (Renderer::Gpu { gpu, surface, config, points }, event)
            }
            Err(err) => {
                let context = canvas
                    .get_context("2d")
                    .map_err(|_| JsError::new("the canvas refused a 2D context"))?
                    .ok_or_else(|| JsError::new("the canvas has no 2D context"))?
                    .dyn_into::<OffscreenCanvasRenderingContext2d>()
                    .map_err(|_| JsError::new("the canvas's 2D context has an unexpected type"))?;
                let event = event_object(
                    "backend",
                    &[
                        ("backend", "cpu".into()),
                        ("message", NO_WEBGPU_MESSAGE.into()),
                        ("detail", gpu_detail(&err).into()),
                    ],
                );
                (Renderer::Cpu { context }, event)
            }
        };
        let session = Session::new();
        let cloud = session.preview_cloud();
        let app = App { session, camera: OrbitCamera::new(glam::Vec3::new(0.0, 0.4, 0.0), 5.5), renderer, canvas, cloud, cloud_changed: true, on_event };
        app.emit(backend_event);
        Ok(app)
    }

    fn emit(&self, event: JsValue) {
        let _ = self.on_event.call1(&JsValue::NULL, &event);
    }

    /// "webgpu" or "cpu".
    pub fn backend(&self) -> String {
        match self.renderer {
            Renderer::Gpu { .. } => "webgpu".into(),
            Renderer::Cpu { .. } => "cpu".into(),
        }
    }

    /// Decodes one dropped file and reports it; a bad file is reported and
    /// skipped. Returns false, without reporting anything, for a format the
    /// browser may decode better (HEIC, AVIF, WebP): the shell then tries
    /// `createImageBitmap` and calls [`App::add_pixels`] or [`App::reject_file`].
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

    /// A file the browser could not decode either: the core says why and what to do.
    pub fn reject_file(&mut self, name: &str, bytes: &[u8]) {
        let event = self.session.add_image(name, bytes);
        self.report(event);
    }

    fn report(&mut self, event: Event) {
        let object = match event {
            Event::ImageDecoded { index, name, width, height, features } => event_object(
                "image-decoded",
                &[
                    ("index", (index as f64).into()),
                    ("name", name.into()),
                    ("width", width.into()),
                    ("height", height.into()),
                    ("features", (features as f64).into()),
                ],
            ),
            Event::ImageRejected { name, kind, message } => {
                event_object("image-rejected", &[("name", name.into()), ("kind", kind.into()), ("message", message.into())])
            }
        };
        self.emit(object);
        self.cloud = self.session.preview_cloud();
        self.cloud_changed = true;
    }

    /// How many images were accepted so far.
    pub fn image_count(&self) -> usize {
        self.session.images().len()
    }

    /// Points currently shown.
    pub fn point_count(&self) -> usize {
        self.cloud.len()
    }

    /// Pointer drag by (dx, dy) CSS pixels; `pan` for shift/right drag.
    pub fn drag(&mut self, dx: f32, dy: f32, pan: bool) {
        if pan {
            self.camera.pan(dx, dy, self.canvas.height() as f32);
        } else {
            self.camera.rotate(dx, dy);
        }
    }

    pub fn wheel(&mut self, delta: f32) {
        self.camera.zoom(delta);
    }

    pub fn reset_view(&mut self) {
        self.camera.reset();
    }

    /// The canvas's new size in device pixels.
    pub fn resize(&mut self, width: u32, height: u32) {
        let (width, height) = (width.clamp(1, 8192), height.clamp(1, 8192));
        self.canvas.set_width(width);
        self.canvas.set_height(height);
        if let Renderer::Gpu { gpu, surface, config, .. } = &mut self.renderer {
            config.width = width;
            config.height = height;
            surface.configure(&gpu.device, config);
        }
    }

    /// Draws one frame.
    pub fn render(&mut self) -> Result<(), JsError> {
        let (width, height) = (self.canvas.width().max(1), self.canvas.height().max(1));
        let clip_from_world = self.camera.clip_from_world(width as f32 / height as f32);
        match &mut self.renderer {
            Renderer::Gpu { gpu, surface, config, points } => {
                if self.cloud_changed {
                    points.set_cloud(&gpu.device, &gpu.queue, &self.cloud);
                    self.cloud_changed = false;
                }
                let frame = match surface.get_current_texture() {
                    wgpu::CurrentSurfaceTexture::Success(frame) | wgpu::CurrentSurfaceTexture::Suboptimal(frame) => frame,
                    _ => {
                        // Lost or outdated: configure again and skip this frame.
                        surface.configure(&gpu.device, config);
                        return Ok(());
                    }
                };
                let view = frame.texture.create_view(&Default::default());
                points.draw(&gpu.device, &gpu.queue, &view, (config.width, config.height), &clip_from_world, DEFAULT_POINT_PX, BACKGROUND_RGBA);
                gpu.queue.present(frame);
            }
            Renderer::Cpu { context } => {
                let rgba = cpu_points::render(&self.cloud, &clip_from_world, width, height, DEFAULT_POINT_PX, BACKGROUND_RGBA);
                let image = web_sys::ImageData::new_with_u8_clamped_array_and_sh(wasm_bindgen::Clamped(&rgba), width, height)
                    .map_err(|_| JsError::new("could not wrap the frame as ImageData"))?;
                context.put_image_data(&image, 0.0, 0.0).map_err(|_| JsError::new("could not draw the frame"))?;
            }
        }
        Ok(())
    }

    /// Panics on purpose, so tests can check that the page shows it.
    pub fn debug_panic(&self) {
        panic!("debug_panic was called: this is the panic path under test");
    }
}
