//! The messages between the page (`web/main.js`) and its workers
//! (`web/compute-worker.js`, `web/view-worker.js`), one enum per channel, each
//! variant one `type` with its fields under the names JS uses. `web/protocol.js`
//! mirrors them as a JSDoc `@typedef` union that every worker and the page
//! import, and a test here reads that file and fails when the two disagree
//! on a type or a field, so they cannot drift. What the core builds itself
//! (the [`super::Event`]s) is serialised from these types ([`ToJson`]); what
//! only JS holds (transferred buffers, the canvas) is typed [`Bytes`] or
//! [`JsOnly`] here, to name it.

use crate::io::json::Json;

/// A value as the JS object that carries it has it.
pub trait ToJson {
    fn to_json(&self) -> Json;
}

impl ToJson for f64 {
    fn to_json(&self) -> Json {
        Json::Number(*self)
    }
}

impl ToJson for u32 {
    fn to_json(&self) -> Json {
        Json::Number(*self as f64)
    }
}

impl ToJson for usize {
    fn to_json(&self) -> Json {
        Json::Number(*self as f64)
    }
}

impl ToJson for bool {
    fn to_json(&self) -> Json {
        Json::Bool(*self)
    }
}

impl ToJson for String {
    fn to_json(&self) -> Json {
        Json::String(self.clone())
    }
}

impl ToJson for &str {
    fn to_json(&self) -> Json {
        Json::String(self.to_string())
    }
}

impl<T: ToJson> ToJson for Option<T> {
    fn to_json(&self) -> Json {
        self.as_ref().map_or(Json::Null, ToJson::to_json)
    }
}

impl<T: ToJson> ToJson for Vec<T> {
    fn to_json(&self) -> Json {
        Json::Array(self.iter().map(ToJson::to_json).collect())
    }
}

/// Bytes JS moves between threads (an `ArrayBuffer` or a typed array,
/// transferred): checked bytes the core made or reads ([`super::ImageEntry::to_bytes`],
/// [`super::PairWork::to_bytes`]), a photo's file, pixels. In JSON, their length.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Bytes(pub Vec<u8>);

impl ToJson for Bytes {
    fn to_json(&self) -> Json {
        Json::Number(self.0.len() as f64)
    }
}

/// A value only JS builds and reads (the canvas, an object a wasm call
/// returned and JS passes on): named here, null in JSON.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct JsOnly;

impl ToJson for JsOnly {
    fn to_json(&self) -> Json {
        Json::Null
    }
}

/// Declares one channel's messages: the enum, [`Self::TYPES`] (every type
/// with its JS field names, what the test compares with `web/protocol.js`),
/// `type_name` and `to_json`.
macro_rules! messages {
    (
        $(#[$meta:meta])*
        $vis:vis enum $name:ident {
            $( $(#[$vmeta:meta])* $variant:ident = $type:literal { $( $field:ident $js:literal : $ty:ty ),* $(,)? } ),* $(,)?
        }
    ) => {
        $(#[$meta])*
        $vis enum $name {
            $( $(#[$vmeta])* $variant { $( $field: $ty ),* } ),*
        }

        impl $name {
            /// Every message type of this channel with its fields, as JS names them.
            pub const TYPES: &'static [(&'static str, &'static [&'static str])] = &[ $( ($type, &[ $( $js ),* ]) ),* ];

            /// The JS `type` string.
            pub fn type_name(&self) -> &'static str {
                match self {
                    $( Self::$variant { .. } => $type ),*
                }
            }

            /// The JS object: `{ type, ...fields }`.
            #[allow(unused_variables)]
            pub fn to_json(&self) -> $crate::io::json::Json {
                match self {
                    $( Self::$variant { $( $field ),* } => {
                        let fields: Vec<(String, $crate::io::json::Json)> = vec![
                            ("type".to_string(), $crate::io::json::Json::String($type.to_string())),
                            $( ($js.to_string(), $crate::session::protocol::ToJson::to_json($field)) ),*
                        ];
                        $crate::io::json::Json::Object(fields)
                    } ),*
                }
            }
        }

        impl $crate::session::protocol::ToJson for $name {
            fn to_json(&self) -> $crate::io::json::Json {
                $name::to_json(self)
            }
        }
    };
}

pub(crate) use messages;

/// What the page says of the device (`navigator.deviceMemory` or 0, iOS,
/// how many workers decode), the same to every compute worker.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DeviceFacts {
    pub memory: f64,
    pub ios: bool,
    pub workers: usize,
}

impl ToJson for DeviceFacts {
    fn to_json(&self) -> Json {
        Json::object([
            ("memory", self.memory.to_json()),
            ("ios", self.ios.to_json()),
            ("workers", self.workers.to_json()),
        ])
    }
}

/// What a finished reconstruction comes to ([`super::Session::summary`]),
/// the `summary` of a `reconstructed` message: the counts, the photos left
/// out with the reason, and whether the model passed the sanity checks
/// (`sfm::sanity`): when not, `reliability` says why, for the page to show.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Summary {
    pub images: usize,
    pub registered: usize,
    pub points: usize,
    pub models: usize,
    /// Each photo in no model, with why: `{ name, reason }` in JS.
    pub unregistered: Vec<(String, String)>,
    /// Every reason the model is not to be trusted; empty when it passed.
    pub reasons: Vec<String>,
    /// One sentence of the reasons for the page; empty when reliable.
    pub reliability: String,
}

impl ToJson for Summary {
    fn to_json(&self) -> Json {
        let unregistered = self
            .unregistered
            .iter()
            .map(|(name, reason)| Json::object([("name", name.to_json()), ("reason", reason.to_json())]))
            .collect();
        Json::object([
            ("images", self.images.to_json()),
            ("registered", self.registered.to_json()),
            ("points", self.points.to_json()),
            ("models", self.models.to_json()),
            ("unregistered", Json::Array(unregistered)),
            ("reliable", self.reasons.is_empty().to_json()),
            ("reasons", self.reasons.to_json()),
            ("reliability", self.reliability.to_json()),
        ])
    }
}

messages! {
    /// The page to a compute worker (the primary, or one of the pool).
    #[derive(Debug, Clone, PartialEq)]
    pub enum ToCompute {
        /// Start the module; `role` is `pool` for a pool worker, else the primary.
        Init = "init" { role "role": Option<String>, device "device": Option<DeviceFacts> },
        /// Pool: features for one file, as entry bytes (or the bytes back when it cannot be used).
        Prepare = "prepare" { seq "seq": usize, name "name": String, bytes "bytes": Bytes },
        /// Pool: a video frame the page sampled, as RGBA.
        PreparePixels = "prepare-pixels" {
            seq "seq": usize, name "name": String, width "width": u32, height "height": u32, rgba "rgba": Bytes,
        },
        /// Primary: a photo a pool worker prepared.
        Entry = "entry" { name "name": String, entry "entry": Bytes, device_memory "deviceMemory": f64 },
        /// Primary: a file no pool worker could use, to take in (or reject with its reason) itself.
        File = "file" { name "name": String, bytes "bytes": Bytes, device_memory "deviceMemory": f64 },
        /// Any worker: view `index` of the built-in sample, rendered and prepared as a photo.
        PrepareSample = "prepare-sample" { seq "seq": usize, index "index": usize },
        /// Primary: the whole reconstruction in one worker; `videoFrames` of the photos came from one video.
        Reconstruct = "reconstruct" { video_frames "videoFrames": usize },
        /// Primary: choose the pairs (see [`super::video::pair_window`]), and share the work with the pool.
        PlanPairs = "plan-pairs" { video_frames "videoFrames": usize, run "run": usize, share "share": bool },
        /// Pool: the planned pairs with every image's features, once a run.
        LoadPairs = "load-pairs" { work "work": Bytes },
        DropPairs = "drop-pairs" {},
        /// Either role: match and verify planned pairs `start..end`.
        MatchPairs = "match-pairs" { run "run": usize, start "start": usize, end "end": usize },
        /// Primary: one batch of pair results, from any worker.
        PairResults = "pair-results" { run "run": usize, bytes "bytes": Bytes },
        ReconstructPlanned = "reconstruct-planned" {},
        /// `path`: "webgpu", "cpu", or "measure" (train a few seconds on each, keep the faster).
        RadianceStart = "radiance-start" { path "path": String, max_steps "maxSteps": Option<f64>, refine_after "refineAfter": Option<f64> },
        RadiancePause = "radiance-pause" {},
        /// `more`: "Train more" after training stopped by itself.
        RadianceResume = "radiance-resume" { more "more": bool, more_steps "moreSteps": usize },
        /// The orbit camera as the view worker reported it (a `camera` message).
        ViewCamera = "view-camera" { camera "camera": JsOnly },
        /// `points`, `nerf` or `mesh`.
        ViewMode = "view-mode" { mode "mode": String },
        RadianceExport = "radiance-export" { kind "kind": String, silent "silent": bool },
        Turntable = "turntable" { silent "silent": bool, frames "frames": usize, longest "longest": Option<u32> },
        Share = "share" { silent "silent": bool },
        OpenShare = "open-share" { name "name": String, bytes "bytes": Bytes },
        Export = "export" { kind "kind": String, silent "silent": bool },
        DebugPanic = "debug-panic" {},
        /// Primary: one end of a channel to each pool worker, for the field's shared training steps.
        PoolPorts = "pool-ports" { ports "ports": JsOnly },
        /// Pool: the other end, on which [`Tracing`] messages come.
        TracerPort = "tracer-port" { port "port": JsOnly },
    }
}

messages! {
    /// Between the primary and a pool worker, over their own channel (a
    /// MessagePort the page made): the CPU field's steps shared over the
    /// workers (`Radiance.share_step`, `RayTracer`).
    #[derive(Debug, Clone, PartialEq)]
    pub enum Tracing {
        /// The field's weight file, once a field: the tracer's shape and first occupancy bits.
        TracerSetup = "tracer-setup" { weights "weights": Bytes },
        /// One step's share: the parameters, the occupancy bits when they changed, the share's rays.
        TraceRays = "trace-rays" {
            step "step": usize, params "params": Bytes, occupancy "occupancy": Option<Bytes>, rays "rays": usize,
            share "share": Bytes,
        },
        /// A share's gradient (`entries`: the hash-table entries it holds when only some), error and samples.
        RaysTraced = "rays-traced" {
            step "step": usize, grads "grads": Bytes, entries "entries": Option<Bytes>, squared_error "squaredError": f64,
            samples "samples": usize, errors "errors": Bytes,
        },
        TraceFailed = "trace-failed" { step "step": usize, message "message": String },
        /// The CPU or opened field as it is now (weight file, display frame), for the tiles of a resting view.
        TilesSetup = "tiles-setup" { weights "weights": Bytes, frame "frame": Bytes },
        /// Tile `index` of resting pass `pass`: the orbit camera, the frame's size and the tile.
        RenderTile = "render-tile" {
            pass "pass": usize, index "index": usize, eye "eye": Vec<f64>, target "target": Vec<f64>, fov_y "fovY": f64,
            width "width": u32, height "height": u32, x "x": u32, y "y": u32, tile_width "tileWidth": u32,
            tile_height "tileHeight": u32,
        },
        TileRendered = "tile-rendered" { pass "pass": usize, index "index": usize, rgba "rgba": Bytes },
        RenderFailed = "render-failed" { pass "pass": usize, index "index": usize, message "message": String },
    }
}

messages! {
    /// A compute worker to the page.
    #[derive(Debug, Clone, PartialEq)]
    pub enum FromCompute {
        /// Started; `device` is the device plan (`Engine.fit_device`).
        Ready = "ready" { role "role": String, device "device": JsOnly },
        Prepared = "prepared" { seq "seq": usize, name "name": String, entry "entry": Bytes },
        Unprepared = "unprepared" { seq "seq": usize, name "name": String, bytes "bytes": Bytes },
        UnpreparedFrame = "unprepared-frame" { seq "seq": usize, name "name": String, message "message": String },
        /// One of the core's [`super::Event`]s.
        Event = "event" { event "event": super::Event },
        Cloud = "cloud" { positions "positions": Bytes, colors "colors": Bytes, frame "frame": bool },
        /// `memory` is `Engine.memory_estimate`.
        FileDone = "file-done" { name "name": String, images "images": usize, rejected "rejected": usize, memory "memory": JsOnly },
        PairsPlanned = "pairs-planned" { run "run": usize, total "total": usize, work "work": Option<Bytes> },
        PairStep = "pair-step" { run "run": usize, stage "stage": String, n "n": usize },
        PairsMatched = "pairs-matched" { run "run": usize, start "start": usize, end "end": usize, bytes "bytes": Bytes },
        PairsFailed = "pairs-failed" { run "run": usize, message "message": String },
        Reconstructed = "reconstructed" { summary "summary": Summary },
        ReconstructFailed = "reconstruct-failed" { message "message": String },
        Export = "export" { kind "kind": String, silent "silent": bool, bytes "bytes": Bytes },
        ExportFailed = "export-failed" { kind "kind": String, message "message": String },
        Opened = "opened" { name "name": String, summary "summary": JsOnly },
        OpenFailed = "open-failed" { name "name": String, message "message": String },
        RadianceStarting = "radiance-starting" {},
        /// `home`: where the orbit view starts on the field (eye, target, vertical
        /// field of view: a photo's viewpoint), when there is one.
        RadianceStarted = "radiance-started" { backend "backend": String, note "note": String, notice "notice": Option<String>, home "home": Option<Vec<f64>> },
        /// A training slice's report (`Radiance.train`) with the score and the budget.
        RadianceProgress = "radiance-progress" {
            steps "steps": usize, steps_done "stepsDone": usize, loss "loss": f64, seconds "seconds": f64,
            rays_per_second "raysPerSecond": f64, samples_per_second "samplesPerSecond": f64, occupied "occupied": f64,
            psnr "psnr": Option<f64>, max_steps "maxSteps": f64, trained_seconds "trainedSeconds": f64,
            budget_seconds "budgetSeconds": f64, curve "curve": Vec<f64>, workers "workers": usize,
            sharing_failed "sharingFailed": Option<String>,
        },
        RadiancePaused = "radiance-paused" { steps_done "stepsDone": usize },
        /// `reason`: plateau, budget or steps; `opened` for a field a share file brought.
        RadianceTrained = "radiance-trained" {
            steps_done "stepsDone": usize, psnr "psnr": Option<f64>, reason "reason": Option<String>,
            trained_seconds "trainedSeconds": Option<f64>, opened "opened": Option<bool>,
        },
        RadianceFailed = "radiance-failed" { message "message": String, mode "mode": Option<String> },
        TurntableProgress = "turntable-progress" { done "done": usize, total "total": usize },
        MeshMaking = "mesh-making" {},
        MeshMade = "mesh-made" { vertices "vertices": usize, faces "faces": usize },
        RadianceFrame = "radiance-frame" {
            mode "mode": String, width "width": u32, height "height": u32, rgba "rgba": Bytes, ms "ms": Option<f64>,
        },
        RadianceTile = "radiance-tile" {
            width "width": u32, height "height": u32, x "x": u32, y "y": u32, tile_width "tileWidth": u32,
            tile_height "tileHeight": u32, rgba "rgba": Bytes, done "done": bool, tiles "tiles": usize, seconds "seconds": f64,
        },
        /// The field's work goes on with less help (the pool stopped drawing tiles, and why).
        RadianceNotice = "radiance-notice" { message "message": String },
        /// The core panicked: the worker stops.
        Panic = "panic" { message "message": String },
        /// A call threw.
        Error = "error" { message "message": String },
        /// The worker was sent a message type it does not know (a bug in the shell).
        ProtocolError = "protocol-error" { message "message": String },
    }
}

messages! {
    /// The page to the view worker.
    #[derive(Debug, Clone, PartialEq)]
    pub enum ToView {
        Init = "init" { canvas "canvas": JsOnly, width "width": u32, height "height": u32 },
        Cloud = "cloud" { positions "positions": Bytes, colors "colors": Bytes, frame "frame": bool },
        Drag = "drag" { dx "dx": f64, dy "dy": f64, pan "pan": bool },
        Wheel = "wheel" { delta "delta": f64 },
        Reset = "reset" {},
        /// The orbit camera to a viewpoint (display units), made the home view.
        LookFrom = "look-from" { eye "eye": Vec<f64>, target "target": Vec<f64>, fov_y "fovY": f64 },
        Resize = "resize" { width "width": u32, height "height": u32 },
        /// The field canvas covers the points (NeRF or mesh view): the view
        /// worker keeps the camera but stops drawing what nobody sees.
        Covered = "covered" { covered "covered": bool },
    }
}

messages! {
    /// The view worker to the page.
    #[derive(Debug, Clone, PartialEq)]
    pub enum FromView {
        Ready = "ready" { backend "backend": String, points "points": usize },
        Camera = "camera" { eye "eye": Vec<f64>, target "target": Vec<f64>, fov_y "fovY": f64, width "width": u32, height "height": u32 },
        Shown = "shown" { points "points": usize },
        Event = "event" { event "event": super::Event },
        Panic = "panic" { message "message": String },
        Error = "error" { message "message": String },
        ProtocolError = "protocol-error" { message "message": String },
    }
}

/// A channel's message types, each with its field names as JS spells them.
pub type ChannelTypes = &'static [(&'static str, &'static [&'static str])];

/// Every message of the page, by the channel it travels.
#[derive(Debug, Clone, PartialEq)]
pub enum Message {
    ToCompute(ToCompute),
    FromCompute(FromCompute),
    ToView(ToView),
    FromView(FromView),
    Tracing(Tracing),
}

impl Message {
    /// Each channel's name in `web/protocol.js` with its types.
    pub const CHANNELS: [(&'static str, ChannelTypes); 6] = [
        ("ToCompute", ToCompute::TYPES),
        ("FromCompute", FromCompute::TYPES),
        ("ToView", ToView::TYPES),
        ("FromView", FromView::TYPES),
        ("Tracing", Tracing::TYPES),
        ("CoreEvent", super::Event::TYPES),
    ];

    pub fn type_name(&self) -> &'static str {
        match self {
            Message::ToCompute(m) => m.type_name(),
            Message::FromCompute(m) => m.type_name(),
            Message::ToView(m) => m.type_name(),
            Message::FromView(m) => m.type_name(),
            Message::Tracing(m) => m.type_name(),
        }
    }

    pub fn to_json(&self) -> Json {
        match self {
            Message::ToCompute(m) => m.to_json(),
            Message::FromCompute(m) => m.to_json(),
            Message::ToView(m) => m.to_json(),
            Message::FromView(m) => m.to_json(),
            Message::Tracing(m) => m.to_json(),
        }
    }
}

#[cfg(test)]
mod tests {
    use std::collections::{BTreeMap, BTreeSet};

    use super::*;
    use crate::session::Event;

    const PROTOCOL_JS: &str = include_str!("../../web/protocol.js");

    /// The top-level keys of a JSDoc object type's body (`type: 'x', a?: number, b: {c: T}`).
    fn keys(body: &str) -> Vec<String> {
        let mut out = Vec::new();
        let (mut depth, mut start) = (0i32, 0usize);
        let bytes = body.as_bytes();
        for (i, &b) in bytes.iter().enumerate() {
            match b {
                b'{' | b'[' | b'(' | b'<' => depth += 1,
                b'}' | b']' | b')' | b'>' => depth -= 1,
                b',' if depth == 0 => {
                    out.push(body[start..i].to_string());
                    start = i + 1;
                }
                _ => {}
            }
        }
        out.push(body[start..].to_string());
        out.iter()
            .filter_map(|f| f.split(':').next())
            .map(|k| k.trim().trim_end_matches('?').to_string())
            .filter(|k| !k.is_empty())
            .collect()
    }

    /// `Name */` after a typedef's type: the name.
    fn typedef_name(rest: &str) -> String {
        rest.trim().trim_end_matches("*/").trim().to_string()
    }

    /// From `web/protocol.js`: each union typedef (`@typedef {A|B} Channel`)
    /// with its members' `type` strings and their other fields.
    fn js_channels(text: &str) -> BTreeMap<String, BTreeMap<String, BTreeSet<String>>> {
        let mut objects = BTreeMap::new();
        let mut unions = Vec::new();
        for line in text.lines() {
            let Some(at) = line.find("@typedef {") else { continue };
            let rest = &line[at + "@typedef ".len()..];
            if let Some(body) = rest.strip_prefix("{{") {
                let end = body.rfind("}}").expect("a typedef's object type ends with }}");
                let name = typedef_name(&body[end + 2..]);
                let fields = keys(&body[..end]);
                let Some(type_field) = body[..end].split(',').next().filter(|f| f.trim().starts_with("type:")) else {
                    continue;
                };
                let type_name = type_field.split('\'').nth(1).expect("type: 'name'").to_string();
                let fields: BTreeSet<String> = fields.into_iter().filter(|k| k != "type").collect();
                objects.insert(name, (type_name, fields));
            } else if let Some(body) = rest.strip_prefix('{') {
                let end = body.find('}').unwrap();
                let name = typedef_name(&body[end + 1..]);
                unions.push((name, body[..end].split('|').map(|m| m.trim().to_string()).collect::<Vec<_>>()));
            }
        }
        unions
            .into_iter()
            .filter(|(name, _)| Message::CHANNELS.iter().any(|(channel, _)| channel == name))
            .map(|(name, members)| {
                let types = members
                    .iter()
                    .map(|m| {
                        objects.get(m).cloned().unwrap_or_else(|| panic!("{name} names {m}, which has no typedef"))
                    })
                    .collect();
                (name, types)
            })
            .collect()
    }

    /// Where the channels of `text` (a `web/protocol.js`) and the Rust enums differ, in words.
    fn differences(text: &str) -> Vec<String> {
        let js = js_channels(text);
        let mut out = Vec::new();
        for (channel, types) in Message::CHANNELS {
            let rust: BTreeMap<String, BTreeSet<String>> = types
                .iter()
                .map(|(t, fields)| (t.to_string(), fields.iter().map(|f| f.to_string()).collect()))
                .collect();
            if rust.len() != types.len() {
                out.push(format!("{channel}: a type is declared twice in Rust"));
            }
            let Some(mirrored) = js.get(channel) else {
                out.push(format!("web/protocol.js has no @typedef union {channel}"));
                continue;
            };
            for name in rust.keys().filter(|t| !mirrored.contains_key(*t)) {
                out.push(format!("{channel} '{name}' is in Rust only"));
            }
            for name in mirrored.keys().filter(|t| !rust.contains_key(*t)) {
                out.push(format!("{channel} '{name}' is in web/protocol.js only"));
            }
            for (name, fields) in rust.iter().filter_map(|(t, f)| mirrored.get(t).filter(|m| *m != f).map(|_| (t, f))) {
                out.push(format!(
                    "{channel} '{name}': Rust has fields {fields:?}, web/protocol.js {:?}",
                    mirrored[name]
                ));
            }
        }
        out
    }

    #[test]
    fn every_message_and_field_in_rust_is_in_protocol_js_and_the_other_way_round() {
        assert_eq!(differences(PROTOCOL_JS), Vec::<String>::new());
    }

    /// The page and the workers, which build and read the messages.
    const SHELL: [(&str, &str); 4] = [
        ("web/main.js", include_str!("../../web/main.js")),
        ("web/compute-worker.js", include_str!("../../web/compute-worker.js")),
        ("web/view-worker.js", include_str!("../../web/view-worker.js")),
        ("web/worker-queue.js", include_str!("../../web/worker-queue.js")),
    ];

    /// Every message type a shell file names: `type: 'x'` (a message it
    /// builds), `case 'x'` and `type === 'x'` (one it reads).
    fn shell_types(text: &str) -> BTreeSet<String> {
        let mut out = BTreeSet::new();
        for marker in ["type: '", "case '", "type === '"] {
            for (at, _) in text.match_indices(marker) {
                let rest = &text[at + marker.len()..];
                if let Some(end) = rest.find('\'') {
                    out.insert(rest[..end].to_string());
                }
            }
        }
        // Not messages: a module worker's option, and main.js's mark for a dropped frame's place.
        out.remove("module");
        out.remove("skip");
        out
    }

    /// Where the shell and the protocol differ: types the shell names that no
    /// channel has, and types of the protocol no shell file names.
    fn shell_differences(shell: &[(&str, &str)]) -> Vec<String> {
        let declared: BTreeSet<String> =
            Message::CHANNELS.iter().flat_map(|(_, types)| types.iter().map(|(t, _)| t.to_string())).collect();
        let mut named = BTreeSet::new();
        let mut out = Vec::new();
        for (file, text) in shell {
            for t in shell_types(text) {
                if !declared.contains(&t) {
                    out.push(format!("{file} names message type '{t}', which no channel of session::protocol has"));
                }
                named.insert(t);
            }
        }
        for t in declared.difference(&named) {
            out.push(format!("session::protocol has '{t}', which no shell file builds or reads"));
        }
        out
    }

    #[test]
    fn every_message_type_the_shell_builds_or_reads_is_in_the_protocol() {
        assert_eq!(shell_differences(&SHELL), Vec::<String>::new());
        // A message type added to a worker alone is caught, and so is one the shell no longer uses.
        let mut shell = SHELL;
        let added = SHELL[1].1.replace("post({ type: 'mesh-making' });", "post({ type: 'mesh-started' });");
        shell[1].1 = &added;
        assert_eq!(
            shell_differences(&shell),
            ["web/compute-worker.js names message type 'mesh-started', which no channel of session::protocol has"]
        );
        let unread = SHELL[0].1.replace("case 'mesh-making':", "case 'mesh-started':");
        shell[0].1 = &unread;
        assert_eq!(
            shell_differences(&shell),
            [
                "web/main.js names message type 'mesh-started', which no channel of session::protocol has",
                "web/compute-worker.js names message type 'mesh-started', which no channel of session::protocol has",
                "session::protocol has 'mesh-making', which no shell file builds or reads",
            ]
        );
    }

    /// The fields of a typedef without a `type` (a message's payload) in `text`.
    fn js_payload(text: &str, name: &str) -> Option<BTreeSet<String>> {
        let line =
            text.lines().find(|l| l.contains("@typedef {{") && l.trim_end().ends_with(&format!("}} {name} */")))?;
        let body = &line[line.find("{{")? + 2..line.rfind("}}")?];
        Some(keys(body).into_iter().collect())
    }

    /// Where the payload typedefs of `text` differ from what Rust writes.
    fn payload_differences(text: &str) -> Vec<String> {
        let rust = [("Summary", Summary::default().to_json()), ("DeviceFacts", DeviceFacts::default().to_json())];
        let mut out = Vec::new();
        for (name, json) in rust {
            let Json::Object(fields) = json else { unreachable!("payloads are objects") };
            let fields: BTreeSet<String> = fields.into_iter().map(|(k, _)| k).collect();
            match js_payload(text, name) {
                None => out.push(format!("web/protocol.js has no @typedef {name}")),
                Some(js) if js != fields => {
                    out.push(format!("{name}: Rust writes fields {fields:?}, web/protocol.js has {js:?}"))
                }
                Some(_) => {}
            }
        }
        out
    }

    #[test]
    fn payloads_rust_writes_are_typed_in_protocol_js_field_for_field() {
        assert_eq!(payload_differences(PROTOCOL_JS), Vec::<String>::new());
        let renamed = PROTOCOL_JS.replace("reliable: boolean", "trusted: boolean");
        assert_eq!(payload_differences(&renamed).len(), 1, "{:?}", payload_differences(&renamed));
        assert!(payload_differences(&renamed)[0].starts_with("Summary: Rust writes fields"));
    }

    #[test]
    fn a_field_or_a_type_on_one_side_only_is_caught() {
        let renamed = PROTOCOL_JS.replace("type: 'drag', dx: number", "type: 'drag', deltaX: number");
        assert_eq!(
            differences(&renamed),
            [r#"ToView 'drag': Rust has fields {"dx", "dy", "pan"}, web/protocol.js {"deltaX", "dy", "pan"}"#]
        );
        let dropped = PROTOCOL_JS.replace("|MeshMade|", "|");
        assert_eq!(differences(&dropped), ["FromCompute 'mesh-made' is in Rust only"]);
        let extra = PROTOCOL_JS.replace("type: 'reset' }", "type: 'reset-all' }");
        assert_eq!(
            differences(&extra),
            ["ToView 'reset' is in Rust only", "ToView 'reset-all' is in web/protocol.js only"]
        );
    }

    #[test]
    fn the_parser_of_protocol_js_sees_what_a_typedef_says() {
        assert_eq!(
            keys("type: 'a', b?: number, c: {d: string, e: number}, f: Array<{g: number}>"),
            ["type", "b", "c", "f"]
        );
        let channels = js_channels(PROTOCOL_JS);
        assert_eq!(channels.len(), Message::CHANNELS.len());
        assert_eq!(channels["ToView"]["drag"], BTreeSet::from(["dx".to_string(), "dy".into(), "pan".into()]));
    }

    #[test]
    fn messages_serialise_to_the_objects_js_reads() {
        let message = Message::ToCompute(ToCompute::PlanPairs { video_frames: 60, run: 3, share: true });
        assert_eq!(message.type_name(), "plan-pairs");
        assert_eq!(
            message.to_json().to_compact_string(),
            r#"{"type":"plan-pairs","videoFrames":60,"run":3,"share":true}"#
        );
        let event = FromCompute::Event {
            event: Event::ImageRejected { name: "a.txt".into(), kind: "unsupported-format", message: "no".into() },
        };
        assert_eq!(
            event.to_json().to_compact_string(),
            r#"{"type":"event","event":{"type":"image-rejected","name":"a.txt","kind":"unsupported-format","message":"no"}}"#
        );
        let trained = FromCompute::RadianceTrained {
            steps_done: 0,
            psnr: None,
            reason: None,
            trained_seconds: None,
            opened: Some(true),
        };
        assert_eq!(trained.to_json().get("psnr"), Some(&Json::Null));
        assert_eq!(trained.to_json().get("opened"), Some(&Json::Bool(true)));
        // Every channel's types are distinct, and each variant's name is its type.
        for (channel, types) in Message::CHANNELS {
            let names: BTreeSet<_> = types.iter().map(|(t, _)| t).collect();
            assert_eq!(names.len(), types.len(), "{channel}");
        }
    }
}
