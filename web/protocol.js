// The messages between the page (main.js) and its workers, one union per
// channel. This file mirrors src/session/protocol.rs (and session::Event for
// CoreEvent): a Rust test reads it and fails when a type or a field is here
// and not there, or there and not here. Keep one typedef a line.
//
// Types JS alone builds: ArrayBuffer (a transferred buffer), OffscreenCanvas, MessagePort,
// and the objects wasm calls return (DevicePlan, MemoryEstimate, the opened summary),
// passed on as they are.

/** @typedef {{ memory: number, ios: boolean, workers: number }} DeviceFacts */
/** @typedef {{ type: 'camera', eye: number[], target: number[], fovY: number, width: number, height: number }} Camera */

// --- the page to a compute worker -----------------------------------------------
/** @typedef {{ type: 'init', role?: string, device?: DeviceFacts }} ComputeInit */
/** @typedef {{ type: 'prepare', seq: number, name: string, bytes: ArrayBuffer }} Prepare */
/** @typedef {{ type: 'prepare-pixels', seq: number, name: string, width: number, height: number, rgba: ArrayBuffer }} PreparePixels */
/** @typedef {{ type: 'entry', name: string, entry: Uint8Array, deviceMemory: number }} Entry */
/** @typedef {{ type: 'file', name: string, bytes: ArrayBuffer, deviceMemory: number }} FileMessage */
/** @typedef {{ type: 'prepare-sample', seq: number, index: number }} PrepareSample */
/** @typedef {{ type: 'reconstruct', videoFrames: number }} Reconstruct */
/** @typedef {{ type: 'plan-pairs', videoFrames: number, run: number, share: boolean }} PlanPairs */
/** @typedef {{ type: 'load-pairs', work: ArrayBuffer }} LoadPairs */
/** @typedef {{ type: 'drop-pairs' }} DropPairs */
/** @typedef {{ type: 'match-pairs', run: number, start: number, end: number }} MatchPairs */
/** @typedef {{ type: 'pair-results', run: number, bytes: ArrayBuffer }} PairResults */
/** @typedef {{ type: 'reconstruct-planned' }} ReconstructPlanned */
/** @typedef {{ type: 'radiance-start', path: 'webgpu'|'cpu'|'measure', maxSteps?: number, refineAfter?: number }} RadianceStart */
/** @typedef {{ type: 'radiance-pause' }} RadiancePause */
/** @typedef {{ type: 'radiance-resume', more: boolean, moreSteps: number }} RadianceResume */
/** @typedef {{ type: 'view-camera', camera: Camera }} ViewCamera */
/** @typedef {{ type: 'view-mode', mode: 'points'|'nerf'|'mesh' }} ViewMode */
/** @typedef {{ type: 'radiance-export', kind: string, silent: boolean }} RadianceExport */
/** @typedef {{ type: 'turntable', silent: boolean, frames: number, longest?: number }} Turntable */
/** @typedef {{ type: 'share', silent: boolean }} Share */
/** @typedef {{ type: 'open-share', name: string, bytes: ArrayBuffer }} OpenShare */
/** @typedef {{ type: 'export', kind: string, silent: boolean }} ExportRequest */
/** @typedef {{ type: 'debug-panic' }} DebugPanic */
/** @typedef {{ type: 'pool-ports', ports: MessagePort[] }} PoolPorts */
/** @typedef {{ type: 'tracer-port', port: MessagePort }} TracerPort */
/** @typedef {ComputeInit|Prepare|PreparePixels|Entry|FileMessage|PrepareSample|Reconstruct|PlanPairs|LoadPairs|DropPairs|MatchPairs|PairResults|ReconstructPlanned|RadianceStart|RadiancePause|RadianceResume|ViewCamera|ViewMode|RadianceExport|Turntable|Share|OpenShare|ExportRequest|DebugPanic|PoolPorts|TracerPort} ToCompute */

// --- a compute worker to the page -----------------------------------------------
/** @typedef {{ type: 'ready', role: string, device: Object }} ComputeReady */
/** @typedef {{ type: 'prepared', seq: number, name: string, entry: Uint8Array }} Prepared */
/** @typedef {{ type: 'unprepared', seq: number, name: string, bytes: ArrayBuffer }} Unprepared */
/** @typedef {{ type: 'unprepared-frame', seq: number, name: string, message: string }} UnpreparedFrame */
/** @typedef {{ type: 'event', event: CoreEvent }} ComputeEvent */
/** @typedef {{ type: 'cloud', positions: Float32Array, colors: Uint8Array, frame: boolean }} Cloud */
/** @typedef {{ type: 'file-done', name: string, images: number, rejected: number, memory: Object }} FileDone */
/** @typedef {{ type: 'pairs-planned', run: number, total: number, work: Uint8Array|null }} PairsPlanned */
/** @typedef {{ type: 'pair-step', run: number, stage: string, n: number }} PairStep */
/** @typedef {{ type: 'pairs-matched', run: number, start: number, end: number, bytes: Uint8Array }} PairsMatched */
/** @typedef {{ type: 'pairs-failed', run: number, message: string }} PairsFailed */
/** @typedef {{ images: number, registered: number, points: number, models: number, unregistered: Array<{name: string, reason: string}>, reliable: boolean, reasons: string[], reliability: string }} Summary */
/** @typedef {{ type: 'reconstructed', summary: Summary }} Reconstructed */
/** @typedef {{ type: 'reconstruct-failed', message: string }} ReconstructFailed */
/** @typedef {{ type: 'export', kind: string, silent: boolean, bytes: Uint8Array }} ExportReply */
/** @typedef {{ type: 'export-failed', kind: string, message: string }} ExportFailed */
/** @typedef {{ type: 'opened', name: string, summary: Object }} Opened */
/** @typedef {{ type: 'open-failed', name: string, message: string }} OpenFailed */
/** @typedef {{ type: 'radiance-starting' }} RadianceStarting */
/** @typedef {{ type: 'radiance-started', backend: string, note: string, notice: string|null, home: number[]|null }} RadianceStarted */
/** @typedef {{ type: 'radiance-progress', steps: number, stepsDone: number, loss: number, seconds: number, raysPerSecond: number, samplesPerSecond: number, occupied: number, psnr: number|null, maxSteps: number, trainedSeconds: number, budgetSeconds: number, curve: Float64Array, workers: number, sharingFailed: string|null }} RadianceProgress */
/** @typedef {{ type: 'radiance-paused', stepsDone: number }} RadiancePaused */
/** @typedef {{ type: 'radiance-trained', stepsDone: number, psnr: number|null, reason?: string, trainedSeconds?: number, opened?: boolean }} RadianceTrained */
/** @typedef {{ type: 'radiance-failed', message: string, mode?: string }} RadianceFailed */
/** @typedef {{ type: 'turntable-progress', done: number, total: number }} TurntableProgress */
/** @typedef {{ type: 'mesh-making' }} MeshMaking */
/** @typedef {{ type: 'mesh-made', vertices: number, faces: number }} MeshMade */
/** @typedef {{ type: 'radiance-frame', mode: string, width: number, height: number, rgba: Uint8Array, ms?: number }} RadianceFrame */
/** @typedef {{ type: 'radiance-notice', message: string }} RadianceNotice */
/** @typedef {{ type: 'radiance-tile', width: number, height: number, x: number, y: number, tileWidth: number, tileHeight: number, rgba: Uint8Array, done: boolean, tiles: number, seconds: number }} RadianceTile */
/** @typedef {{ type: 'panic', message: string }} Panic */
/** @typedef {{ type: 'error', message: string }} ErrorMessage */
/** @typedef {{ type: 'protocol-error', message: string }} ProtocolError */
/** @typedef {ComputeReady|Prepared|Unprepared|UnpreparedFrame|ComputeEvent|Cloud|FileDone|PairsPlanned|PairStep|PairsMatched|PairsFailed|Reconstructed|ReconstructFailed|ExportReply|ExportFailed|Opened|OpenFailed|RadianceStarting|RadianceStarted|RadianceProgress|RadiancePaused|RadianceTrained|RadianceFailed|TurntableProgress|MeshMaking|MeshMade|RadianceFrame|RadianceTile|RadianceNotice|Panic|ErrorMessage|ProtocolError} FromCompute */

// --- the page to the view worker ------------------------------------------------
/** @typedef {{ type: 'init', canvas: OffscreenCanvas, width: number, height: number }} ViewInit */
/** @typedef {{ type: 'drag', dx: number, dy: number, pan: boolean }} Drag */
/** @typedef {{ type: 'wheel', delta: number }} Wheel */
/** @typedef {{ type: 'reset' }} Reset */
/** @typedef {{ type: 'look-from', eye: number[], target: number[], fovY: number }} LookFrom */
/** @typedef {{ type: 'resize', width: number, height: number }} Resize */
/** @typedef {{ type: 'covered', covered: boolean }} Covered */
/** @typedef {ViewInit|Cloud|Drag|Wheel|Reset|LookFrom|Resize|Covered} ToView */

// --- the view worker to the page ------------------------------------------------
/** @typedef {{ type: 'ready', backend: string, points: number }} ViewReady */
/** @typedef {{ type: 'shown', points: number }} Shown */
/** @typedef {{ type: 'event', event: CoreEvent }} ViewEvent */
/** @typedef {ViewReady|Camera|Shown|ViewEvent|Panic|ErrorMessage|ProtocolError} FromView */

// --- the primary and a pool worker, over their MessagePort -----------------------
/** @typedef {{ type: 'tracer-setup', weights: ArrayBuffer }} TracerSetup */
/** @typedef {{ type: 'trace-rays', step: number, params: ArrayBuffer, occupancy: ArrayBuffer|null, rays: number, share: ArrayBuffer }} TraceRays */
/** @typedef {{ type: 'rays-traced', step: number, grads: ArrayBuffer, entries: ArrayBuffer|null, squaredError: number, samples: number, errors: ArrayBuffer }} RaysTraced */
/** @typedef {{ type: 'trace-failed', step: number, message: string }} TraceFailed */
/** @typedef {{ type: 'tiles-setup', weights: ArrayBuffer, frame: ArrayBuffer }} TilesSetup */
/** @typedef {{ type: 'render-tile', pass: number, index: number, eye: number[], target: number[], fovY: number, width: number, height: number, x: number, y: number, tileWidth: number, tileHeight: number }} RenderTile */
/** @typedef {{ type: 'tile-rendered', pass: number, index: number, rgba: ArrayBuffer }} TileRendered */
/** @typedef {{ type: 'render-failed', pass: number, index: number, message: string }} RenderFailed */
/** @typedef {TracerSetup|TraceRays|RaysTraced|TraceFailed|TilesSetup|RenderTile|TileRendered|RenderFailed} Tracing */

// --- the core's events (session::Event), inside an 'event' message --------------
/** @typedef {{ type: 'image-decoded', index: number, name: string, width: number, height: number, features: number }} ImageDecoded */
/** @typedef {{ type: 'image-rejected', name: string, kind: string, message: string }} ImageRejected */
/** @typedef {{ type: 'stage', stage: string, done: number, total: number }} Stage */
/** @typedef {{ type: 'model', registered: number, points: number, newest: string|null }} Model */
/** @typedef {{ type: 'backend', backend: 'webgpu'|'cpu', adapter: string|null, software: boolean|null, maxBufferMiB: number|null, message: string|null, detail: string|null }} Backend */
/** @typedef {ImageDecoded|ImageRejected|Stage|Model|Backend} CoreEvent */

/** @typedef {ToCompute|FromCompute|ToView|FromView|Tracing} Message */

/**
 * What a switch over messages does with a type it does not know: says so in
 * the console, and returns the words for a visible log line.
 * @param {string} where which switch (for example 'the compute worker')
 * @param {{type?: unknown}} message
 * @returns {string}
 */
export function unknownMessage(where, message) {
  const type = message && typeof message === 'object' ? message.type : message;
  const text = `${where} got a message of unknown type ${JSON.stringify(type)}: a bug in the page, please report it`;
  console.error(`Instant3D: ${text}`);
  return text;
}

/**
 * In a worker: report an unknown message to the page, which logs it, and
 * go on with the next one.
 * @param {string} where
 * @param {{type?: unknown}} message
 */
export function reportUnknown(where, message) {
  self.postMessage(/** @type {ProtocolError} */ ({ type: 'protocol-error', message: unknownMessage(where, message) }));
}
