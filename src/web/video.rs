//! The video policy ([`crate::session::video`]) for the page, which plays a
//! dropped video where the browser can decode it (the main thread) and asks
//! these which frames to keep: JS draws and reads pixels, Rust decides.

use wasm_bindgen::prelude::*;

use crate::session::video::{self, FrameSampler, Verdict};

/// The sharpness of a frame's small grey copy (RGBA8, at most
/// [`video_probe_px`] on its longest side): higher is sharper.
#[wasm_bindgen]
pub fn video_sharpness(rgba: &[u8], width: u32, height: u32) -> Result<f64, JsError> {
    video::sharpness(rgba, width, height).map_err(|e| JsError::new(&e.to_string()))
}

/// Longest side of the copy a frame is scored on.
#[wasm_bindgen]
pub fn video_probe_px() -> u32 {
    video::PROBE_PX
}

/// Frames kept per second of a video of ordinary length.
#[wasm_bindgen]
pub fn video_frames_per_second() -> f64 {
    video::FRAMES_PER_SECOND
}

/// `[width, height]` a frame of this video is sampled at, for a device
/// whose working copies are at most `max_side_px` (the device plan's `maxSidePx`).
#[wasm_bindgen]
pub fn video_frame_size(width: u32, height: u32, max_side_px: u32) -> Vec<u32> {
    let (w, h) = video::frame_size(width, height, max_side_px);
    vec![w, h]
}

/// Chooses the frames of one video as it plays ([`FrameSampler`]).
#[wasm_bindgen]
pub struct VideoSampler {
    inner: FrameSampler,
}

fn verdict_object(verdict: Option<Verdict>) -> JsValue {
    let object = js_sys::Object::new();
    let (closed, time) = match verdict {
        Some(Verdict::Kept { time }) => (JsValue::from_str("kept"), time),
        Some(Verdict::Blurred { time }) => (JsValue::from_str("blurred"), time),
        None => (JsValue::NULL, 0.0),
    };
    let _ = js_sys::Reflect::set(&object, &"closed".into(), &closed);
    let _ = js_sys::Reflect::set(&object, &"time".into(), &time.into());
    object.into()
}

#[wasm_bindgen]
impl VideoSampler {
    /// For a video this many seconds long (0 when the browser does not know).
    #[wasm_bindgen(constructor)]
    pub fn new(duration_s: f64) -> VideoSampler {
        VideoSampler { inner: FrameSampler::new(duration_s) }
    }

    /// A decoded frame at `time` with `score` ([`video_sharpness`]): returns
    /// `{ closed: 'kept' | 'blurred' | null, time, capture }`. `closed` is
    /// the verdict on the slot this frame closed, whose best frame (held by
    /// the caller, taken at `time`) becomes a photo when kept; `capture`
    /// says this frame is now its slot's best, to hold until its slot closes.
    pub fn offer(&mut self, time: f64, score: f64) -> JsValue {
        let offer = self.inner.offer(time, score);
        let object = verdict_object(offer.closed);
        let _ = js_sys::Reflect::set(&object, &"capture".into(), &offer.capture.into());
        object
    }

    /// The video ended: `{ closed, time }` for its last slot.
    pub fn finish(&mut self) -> JsValue {
        verdict_object(self.inner.finish())
    }

    /// Frames kept so far.
    pub fn kept(&self) -> usize {
        self.inner.kept()
    }

    /// True once the most frames a video gives are kept.
    pub fn full(&self) -> bool {
        self.inner.full()
    }
}
