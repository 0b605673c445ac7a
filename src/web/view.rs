//! The view worker's handle: the canvas (WebGPU, or a 2D context where
//! there is no adapter), the orbit camera and the point cloud on show. It
//! decodes nothing and computes nothing heavy, so it keeps drawing while the
//! compute worker reconstructs; what it shows arrives as flat arrays.

use wasm_bindgen::prelude::*;
use wasm_bindgen::JsCast;
use web_sys::{OffscreenCanvas, OffscreenCanvasRenderingContext2d};

use super::{event_object, gpu_detail, js_error, js_value};
use crate::gpu::GpuContext;
use crate::session::Event;
use crate::view::{
    cpu_points, gpu_points::GpuPointRenderer, OrbitCamera, PointCloud, BACKGROUND_RGBA, DEFAULT_POINT_PX,
};

/// What the page tells a person whose browser has no WebGPU.
const NO_WEBGPU_MESSAGE: &str = "WebGPU is not available in this browser, so Instant3D works on the CPU: \
everything still runs, only slower. For full speed use a current Chrome or Edge, or turn WebGPU on in Safari or Firefox.";

// One renderer per view worker for its whole life: boxing the GPU variant would buy nothing.
#[allow(clippy::large_enum_variant)]
enum Renderer {
    Gpu {
        gpu: GpuContext,
        surface: wgpu::Surface<'static>,
        config: wgpu::SurfaceConfiguration,
        points: GpuPointRenderer,
    },
    Cpu {
        context: OffscreenCanvasRenderingContext2d,
    },
}

#[wasm_bindgen]
pub struct App {
    camera: OrbitCamera,
    renderer: Renderer,
    canvas: OffscreenCanvas,
    cloud: PointCloud,
    cloud_changed: bool,
    on_event: js_sys::Function,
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
                let event = Event::Backend {
                    backend: "webgpu",
                    adapter: Some(gpu.report.to_string()),
                    software: Some(gpu.report.is_software),
                    max_buffer_mib: Some((gpu.report.max_buffer_size >> 20) as f64),
                    message: None,
                    detail: None,
                };
                (Renderer::Gpu { gpu, surface, config, points }, event)
            }
            Err(err) => {
                let context = canvas
                    .get_context("2d")
                    .map_err(|_| JsError::new("the canvas refused a 2D context"))?
                    .ok_or_else(|| JsError::new("the canvas has no 2D context"))?
                    .dyn_into::<OffscreenCanvasRenderingContext2d>()
                    .map_err(|_| JsError::new("the canvas's 2D context has an unexpected type"))?;
                let event = Event::Backend {
                    backend: "cpu",
                    adapter: None,
                    software: None,
                    max_buffer_mib: None,
                    message: Some(NO_WEBGPU_MESSAGE.to_string()),
                    detail: Some(gpu_detail(&err)),
                };
                (Renderer::Cpu { context }, event)
            }
        };
        let cloud = crate::session::Session::new().preview_cloud();
        let app = App {
            camera: OrbitCamera::new(glam::Vec3::new(0.0, 0.4, 0.0), 5.5),
            renderer,
            canvas,
            cloud,
            cloud_changed: true,
            on_event,
        };
        app.emit(js_value(&backend_event.to_json()));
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

    /// Shows a new cloud: `positions` holds x, y, z per point and `colors`
    /// r, g, b, a per point. With `frame`, the view moves to take it all in
    /// (and that becomes the view double-click returns to).
    pub fn set_cloud(&mut self, positions: &[f32], colors: &[u8], frame: bool) -> Result<(), JsError> {
        if !positions.len().is_multiple_of(3) || colors.len() != positions.len() / 3 * 4 {
            return Err(JsError::new(&format!(
                "set_cloud: {} coordinates and {} colour bytes do not describe whole points",
                positions.len(),
                colors.len()
            )));
        }
        let mut cloud = PointCloud::default();
        for (p, c) in positions.chunks_exact(3).zip(colors.chunks_exact(4)) {
            if p.iter().all(|v| v.is_finite()) {
                cloud.push(glam::Vec3::new(p[0], p[1], p[2]), [c[0], c[1], c[2], c[3]]);
            }
        }
        if frame {
            if let Some((min, max)) = cloud.bounds() {
                self.camera = OrbitCamera::framing(min, max);
            }
        }
        self.cloud = cloud;
        self.cloud_changed = true;
        Ok(())
    }

    /// Where the orbit camera is, for the compute worker to render the
    /// radiance field from: `{ eye: [x, y, z], target: [x, y, z], fovY,
    /// width, height }` in display units and canvas pixels.
    pub fn camera_state(&self) -> JsValue {
        let vec = |v: glam::Vec3| js_sys::Float32Array::from(v.to_array().as_slice()).into();
        event_object(
            "camera",
            &[
                ("eye", vec(self.camera.eye())),
                ("target", vec(self.camera.target)),
                ("fovY", self.camera.fov_y.into()),
                ("width", self.canvas.width().into()),
                ("height", self.canvas.height().into()),
            ],
        )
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

    /// Moves the orbit camera to `eye` looking at `target` (display units, 3
    /// numbers each) with vertical field of view `fov_y`, and makes that the
    /// view double-click returns to: the radiance field's start, a photo's
    /// viewpoint. Numbers that do not make a camera are an error, and the
    /// camera stays.
    pub fn look_from(&mut self, eye: &[f32], target: &[f32], fov_y: f32) -> Result<(), JsError> {
        let point = |v: &[f32]| <[f32; 3]>::try_from(v).ok().map(glam::Vec3::from);
        let camera = match (point(eye), point(target)) {
            (Some(eye), Some(target)) => OrbitCamera::looking(eye, target, fov_y),
            _ => None,
        };
        let camera = camera.ok_or_else(|| {
            JsError::new(&format!("look_from: eye {eye:?}, target {target:?} and field of view {fov_y} make no camera"))
        })?;
        self.camera = camera;
        Ok(())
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
                    wgpu::CurrentSurfaceTexture::Success(frame) | wgpu::CurrentSurfaceTexture::Suboptimal(frame) => {
                        frame
                    }
                    _ => {
                        // Lost or outdated: configure again and skip this frame.
                        surface.configure(&gpu.device, config);
                        return Ok(());
                    }
                };
                let view = frame.texture.create_view(&Default::default());
                points.draw(
                    &gpu.device,
                    &gpu.queue,
                    &view,
                    (config.width, config.height),
                    &clip_from_world,
                    DEFAULT_POINT_PX,
                    BACKGROUND_RGBA,
                );
                gpu.queue.present(frame);
            }
            Renderer::Cpu { context } => {
                let rgba =
                    cpu_points::render(&self.cloud, &clip_from_world, width, height, DEFAULT_POINT_PX, BACKGROUND_RGBA);
                let image =
                    web_sys::ImageData::new_with_u8_clamped_array_and_sh(wasm_bindgen::Clamped(&rgba), width, height)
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
