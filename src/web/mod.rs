//! The wasm-bindgen surface: the only module that touches js-sys/web-sys.
//! The page runs two kinds of Web Worker on one wasm module: the view worker
//! holds an [`view::App`] (the canvas, orbit camera and renderer) and stays
//! responsive while a compute worker holds an [`engine::Engine`] (photos,
//! features, the reconstruction, exports) and may block for minutes, and
//! a [`radiance::Radiance`] once SfM is done (the field it trains and
//! shows). Both have an explicit life cycle (`create`/`new`, calls, `has_panicked` /
//! `panic_message`); bytes come in as `&[u8]`, events go out through one
//! callback as plain JS objects whose `type` mirrors
//! [`crate::session::Event::type_name`].

// A handle's state is a RefCell borrowed with `try_borrow(_mut)` for the
// whole of an async call, on purpose: JS is single-threaded, and a second
// call while one is awaiting gets a "busy" error instead of seeing a state
// half changed. The lint that warns of a RefCell held across an await is
// therefore off for the wasm-bindgen surface.
#![allow(clippy::await_holding_refcell_ref)]

pub mod engine;
pub mod radiance;
pub mod video;
pub mod view;

use std::sync::Mutex;

use wasm_bindgen::prelude::*;

static PANIC_MESSAGE: Mutex<Option<String>> = Mutex::new(None);

/// Runs when the module is instantiated: route panics to a message the shell
/// can show, and `log` records (wgpu's shader and validation errors among
/// them) to the worker's console at warning level and above.
#[wasm_bindgen(start)]
pub fn start() {
    // Each worker instantiates the module once; a second call finds the
    // logger set and changes nothing.
    let _ = console_log::init_with_level(log::Level::Warn);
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

/// The adapter request's own words, without the user-facing advice around them.
pub(crate) fn gpu_detail(err: &crate::Error) -> String {
    match err {
        crate::Error::GpuUnavailable { detail } | crate::Error::Gpu { detail } => detail.clone(),
        other => other.to_string(),
    }
}

pub(crate) fn js_error(context: &str, err: impl std::fmt::Display) -> JsError {
    JsError::new(&format!("{context}: {err}"))
}

/// The JS value of a message or event the core builds
/// ([`crate::session::protocol`]): objects keep their key order.
pub(crate) fn js_value(json: &crate::io::json::Json) -> JsValue {
    use crate::io::json::Json;
    match json {
        Json::Null => JsValue::NULL,
        Json::Bool(b) => (*b).into(),
        Json::Number(n) => (*n).into(),
        Json::String(s) => s.into(),
        Json::Array(items) => items.iter().map(js_value).collect::<js_sys::Array>().into(),
        Json::Object(fields) => {
            let object = js_sys::Object::new();
            for (key, value) in fields {
                let _ = js_sys::Reflect::set(&object, &key.into(), &js_value(value));
            }
            object.into()
        }
    }
}

/// Builds `{ type, ...fields }` for the shell.
pub(crate) fn event_object(kind: &str, fields: &[(&str, JsValue)]) -> JsValue {
    let object = js_sys::Object::new();
    let _ = js_sys::Reflect::set(&object, &"type".into(), &kind.into());
    for (key, value) in fields {
        let _ = js_sys::Reflect::set(&object, &(*key).into(), value);
    }
    object.into()
}
