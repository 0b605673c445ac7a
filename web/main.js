// The page shell: DOM, files, the two workers and pointer input. The view
// worker draws; the compute worker decodes, reconstructs and exports. Both
// are the same Rust core; this file only routes messages (typed in
// protocol.js) and shows state. Policy lives in the core: even for a video,
// played here where the browser can decode it, the core says which frames
// to keep (its module is loaded on this thread only when a video comes).

import initCore, { Engine, VideoSampler, video_frame_size, video_frames_per_second, video_probe_px, video_sharpness } from './pkg/instant3d.js';
import { unknownMessage } from './protocol.js';
import { REFINE_AFTER_S, goesHome } from './field-schedule.js';

const statusEl = document.getElementById('status');
const noticeEl = document.getElementById('notice');
const logEl = document.getElementById('log');
const canvas = document.getElementById('view');
const dropZone = document.getElementById('drop-zone');
const reconstructButton = document.getElementById('reconstruct');
const sampleButton = document.getElementById('sample');
const progressEl = document.getElementById('stage-progress');
const downloadsEl = document.getElementById('downloads');
const cancelButton = document.getElementById('cancel');
const fieldCanvas = document.getElementById('field-view');
const modesEl = document.getElementById('view-modes');
const radianceEl = document.getElementById('radiance');
const radianceStatusEl = document.getElementById('radiance-status');
const radianceProgressEl = document.getElementById('radiance-progress');
const pauseButton = document.getElementById('radiance-pause');
const radianceDownloadsEl = document.getElementById('radiance-downloads');
const radianceCurveEl = document.getElementById('radiance-curve');
const cameraInput = document.getElementById('camera-input');
const feedbackEl = document.getElementById('capture-feedback');

// Phones and tablets: a coarse primary pointer shows the camera control and
// the touch hint, and makes every control at least 44 px tall (web/style.css).
const TOUCH = matchMedia('(pointer: coarse)').matches || (navigator.maxTouchPoints > 0 && matchMedia('(hover: none)').matches);
document.documentElement.classList.toggle('touch', TOUCH);

// Page options for automation and for people who want them:
// ?nerf=cpu trains the radiance field on the CPU even with WebGPU,
// ?nerf=off skips it, ?nerfSteps=N trains N steps (by default training
// stops when the held-out score stops improving, or after ten minutes),
// ?refineAfter=S sharpens the resting view to full size only after S seconds
// of training (20 by default; a suite that checks the sharp view once sets it
// past its training, so the view is not sharpened twice).
const params = new URLSearchParams(location.search);
const NERF_MODE = params.get('nerf') || 'auto';
const NERF_STEPS = Math.max(0, Number(params.get('nerfSteps')) || 0);
const REFINE_AFTER = Math.max(0, Number(params.get('refineAfter')) || 0);
// ?pairs=primary matches and verifies every pair in the primary alone (the
// path before the pool took the per-pair stage), for comparisons.
const PAIRS_IN_POOL = params.get('pairs') !== 'primary';
// The device's memory (src/session/budget.rs plans for it): Chromium's
// navigator.deviceMemory, none on iOS (whose tabs Safari closes near 1 to
// 1.5 GB: the plan assumes that). ?deviceMemory=GB and ?ios=1 stand in for
// them, to measure and test the plans on a desktop.
const IOS = params.get('ios') === '1' || /iPhone|iPad|iPod/.test(navigator.userAgent) || (navigator.platform === 'MacIntel' && navigator.maxTouchPoints > 1);
const DEVICE_MEMORY = Number(params.get('deviceMemory')) || navigator.deviceMemory || 0;
// What the memory estimate compares with: twice the tab's budget.
const ESTIMATE_MEMORY = DEVICE_MEMORY || (IOS ? 2.5 : 0);

const state = {
  stage: 'loading', images: 0, rejected: 0, pending: 0, points: 0, registered: 0,
  backend: '', error: '', seconds: '',
  // Whether the last model passed the core's sanity checks: yes, no, or '' before one.
  reliable: '',
  // The radiance field: off, starting, training, paused, trained, failed.
  nerf: 'off', nerfBackend: '', nerfSteps: 0, nerfPsnr: '', nerfSamplesPerSecond: 0, mesh: 0,
  memoryMiB: 0,
};
const ready = { view: false, compute: false };
// Clouds sent to the view and not yet shown: 'ready' waits for them, so the
// state a test or a person reads matches the picture.
let cloudsInFlight = 0;

function maybeReady() {
  if (state.stage === 'decoding' && state.pending === 0 && cloudsInFlight === 0) setState({ stage: 'ready' }, idleText());
}
let startedAt = 0;
let lastCamera = null;
// The memory estimate's last warning, and whether it said to take no more photos.
let memoryWarning = null;
let memoryFull = false;
let softwareAdapter = false;
const loggedStages = new Set();

function setState(changes, text) {
  Object.assign(state, changes);
  for (const [key, value] of Object.entries(state)) statusEl.dataset[key] = String(value);
  if (text !== undefined) statusEl.textContent = text;
  const running = !['idle', 'ready', 'done', 'failed'].includes(state.stage);
  reconstructButton.disabled = running || state.images < 1;
  sampleButton.disabled = running || sampleLoaded;
  cancelButton.hidden = !running || state.stage === 'loading' || state.stage === 'error' || state.stage === 'decoding';
  document.getElementById('file-input').disabled = running;
  document.getElementById('folder-input').disabled = running;
  cameraInput.disabled = running;
}

function log(text, kind = 'good') {
  const item = document.createElement('li');
  item.textContent = text;
  item.className = kind;
  logEl.appendChild(item);
  // On a touch screen the log is its own scroll box (web/style.css): keep
  // it at its end without moving the sheet away from its buttons.
  if (TOUCH) logEl.scrollTop = logEl.scrollHeight;
  else item.scrollIntoView({ block: 'nearest' });
}

// --- capture feedback ---------------------------------------------------------
// While photos arrive (from the camera on a phone, or any other way on a
// touch screen): how many are in, which could not be used or look weak and
// what to do, and after a reconstruction how many were placed. It reads the
// session's own per-photo events and the summary's reasons.

// Fewer SIFT features than this: the photo is probably blurred or of a plain surface.
const FEW_FEATURES = 300;
const capture = {
  taken: 0, images: 0, placed: null, total: 0, problems: new Map(),
  onTaken(count) { this.taken += count; this.render(); },
  onDecoded({ name, features }) {
    this.images += 1;
    if (features < FEW_FEATURES) this.problems.set(name, `only ${features} features: blurred or a plain surface. Hold still for the shot, step closer, or frame more texture.`);
    this.render();
  },
  onRejected({ name, message }) { this.problems.set(name, message); this.render(); },
  onReconstructed(summary) {
    this.placed = summary.registered;
    this.total = summary.images;
    for (const { name, reason } of summary.unregistered) this.problems.set(name, `not placed: ${reason}. Take one or two more photos between it and its neighbours, a smaller step apart.`);
    this.render();
  },
  render() {
    if (!(TOUCH || this.taken > 0) || this.images + this.problems.size === 0) return;
    feedbackEl.hidden = false;
    feedbackEl.dataset.taken = String(this.taken);
    feedbackEl.dataset.images = String(this.images);
    feedbackEl.dataset.problems = String(this.problems.size);
    feedbackEl.dataset.placed = this.placed == null ? '' : String(this.placed);
    const head = document.createElement('div');
    const placed = this.placed == null ? '' : `, ${this.placed} of ${this.total} placed`;
    const next = this.placed == null && this.images < 8 ? ' Keep going: the next photo a small step round (about 15°).' : '';
    head.textContent = `${this.images} photo${this.images === 1 ? '' : 's'} in${placed}.${next}`;
    const list = document.createElement('ul');
    for (const [name, why] of this.problems) {
      const item = document.createElement('li');
      item.className = 'bad';
      item.textContent = `${name}: ${why}`;
      list.appendChild(item);
    }
    feedbackEl.replaceChildren(head, ...(this.problems.size ? [list] : []));
  },
};
// A new run places the photos afresh.
function resetPlacement() { capture.placed = null; for (const [name, why] of capture.problems) if (why.startsWith('not placed')) capture.problems.delete(name); }

function showNotice(text, isError = false) {
  noticeEl.textContent = text;
  noticeEl.classList.toggle('error', isError);
  noticeEl.hidden = false;
}

function fail(message) {
  setState({ stage: 'error', error: message }, 'Stopped: an internal error');
  showNotice(`Instant3D hit an internal error and stopped: ${message} Reload the page to start again; nothing was uploaded anywhere.`, true);
  log(message, 'bad');
}

function idleText() {
  if (state.images === 0) return 'Ready: drop photos, or try the sample';
  const rejected = state.rejected ? `, ${state.rejected} skipped` : '';
  const next = state.images >= 2 ? ': press Reconstruct' : ': add at least one more photo';
  return `${state.images} photo${state.images === 1 ? '' : 's'} loaded${rejected}${next}`;
}

// --- the workers -------------------------------------------------------------

const viewWorker = new Worker(new URL('./view-worker.js', import.meta.url), { type: 'module' });
let computeWorker = null;
// What the primary was given, in order, so that Cancel can start a fresh one
// with the same photos: the work stops at once and nothing loaded is lost.
const kept = [];
let sampleLoaded = false;
// Whether the reconstruction starts by itself once the sample's views are in.
let sampleStarting = false;
// Whether the log said that the field's training fell back to one worker.
let radianceSharingFailed = false;

// Photos are decoded and their features found by a pool of workers, one per
// spare core (one wasm instance each), and the primary, and handed to it in the
// order the files were given, so the same photos give the same model.
const POOL_SIZE = Math.max(1, Math.min(4, (navigator.hardwareConcurrency || 2) - 1));
const pool = Array.from({ length: POOL_SIZE }, () => new Worker(new URL('./compute-worker.js', import.meta.url), { type: 'module' }));
let poolNext = 0;
// How many of the pool and the primary decode photos: all, unless the device plan says fewer.
let decoders = POOL_SIZE + 1;
const DEVICE = { memory: DEVICE_MEMORY, ios: IOS, workers: POOL_SIZE + 1 };
let nextSeq = 0;
let forwardSeq = 0;
const finished = new Map();

function sendKept(message) {
  const copy = message.type === 'entry' ? { ...message, entry: message.entry.slice() } : { ...message, bytes: message.bytes.slice(0) };
  computeWorker.postMessage(copy, [copy.type === 'entry' ? copy.entry.buffer : copy.bytes]);
}

function forwardInOrder() {
  while (finished.has(forwardSeq)) {
    const data = finished.get(forwardSeq);
    finished.delete(forwardSeq);
    forwardSeq += 1;
    if (data.type === 'skip') continue;
    const deviceMemory = ESTIMATE_MEMORY;
    const message = data.type === 'prepared' ? { type: 'entry', name: data.name, entry: data.entry, deviceMemory } : { type: 'file', name: data.name, bytes: data.bytes, deviceMemory };
    kept.push(message);
    sendKept(message);
  }
}

// A photo's features from any worker (the primary takes its share too, as
// it waits for photos anyway); true when `data` was one.
function onPrepared(data) {
  if (data.type === 'prepared' || data.type === 'unprepared') {
    finished.set(data.seq, data);
    forwardInOrder();
  } else if (data.type === 'unprepared-frame') {
    // A video frame the core could not use: skip its place in the order.
    finished.set(data.seq, { type: 'skip' });
    setState({ pending: state.pending - 1, rejected: state.rejected + 1 });
    log(`${data.name}: ${data.message}`, 'bad');
    forwardInOrder();
    maybeReady();
  } else {
    return false;
  }
  return true;
}

// The next worker to find a photo's features: the pool and the primary in turn.
function featureWorker() {
  const k = poolNext++ % Math.min(decoders, pool.length + 1);
  return k < pool.length ? pool[k] : computeWorker;
}

for (const member of pool) {
  member.onerror = (event) => fail(`a feature worker could not start (${event.message || 'worker error'}).`);
  member.onmessage = (/** @type {MessageEvent<import('./protocol.js').FromCompute>} */ { data }) => {
    if (onPrepared(data)) return;
    switch (data.type) {
      case 'ready':
        break;
      case 'pair-step':
      case 'pairs-matched':
      case 'pairs-failed':
        onPairMessage(member, data);
        break;
      case 'panic':
      case 'error':
        fail(data.message);
        break;
      case 'protocol-error':
        log(data.message, 'bad');
        break;
      default:
        log(unknownMessage('the page (from a feature worker)', data), 'bad');
    }
  };
  member.postMessage({ type: 'init', role: 'pool', device: DEVICE });
}

function canvasSize() {
  const ratio = window.devicePixelRatio || 1;
  return { width: Math.max(1, Math.round(canvas.clientWidth * ratio)), height: Math.max(1, Math.round(canvas.clientHeight * ratio)) };
}

if (!canvas.transferControlToOffscreen) {
  fail('This browser cannot draw from a worker (no OffscreenCanvas); use a current Chrome, Edge, Firefox or Safari.');
} else {
  const offscreen = canvas.transferControlToOffscreen();
  viewWorker.postMessage({ type: 'init', canvas: offscreen, ...canvasSize() }, [offscreen]);
  startPrimary();
}

function onStarted(which) {
  ready[which] = true;
  if (ready.view && ready.compute && state.stage === 'loading') setState({ stage: 'idle' }, idleText());
}

viewWorker.onerror = (event) => fail(`the view could not start (${event.message || 'worker error'}).`);

viewWorker.onmessage = (/** @type {MessageEvent<import('./protocol.js').FromView>} */ { data }) => {
  switch (data.type) {
    case 'ready':
      setState({ backend: data.backend, points: data.points });
      onStarted('view');
      break;
    case 'camera':
      lastCamera = data;
      showCamera(data);
      computeWorker.postMessage({ type: 'view-camera', camera: data });
      break;
    case 'shown':
      cloudsInFlight -= 1;
      setState({ points: data.points });
      maybeReady();
      break;
    case 'event':
      onCoreEvent(data.event);
      break;
    case 'panic':
    case 'error':
      fail(data.message);
      break;
    case 'protocol-error':
      log(data.message, 'bad');
      break;
    default:
      log(unknownMessage('the page (from the view worker)', data), 'bad');
  }
};

const STAGE_TEXT = {
  features: 'Finding features',
  matching: 'Matching photo pairs',
  verification: 'Checking matches against two-view geometry',
  registration: 'Placing cameras',
  'bundle-adjustment': 'Refining (bundle adjustment)',
};

function startPrimary() {
  ready.compute = false;
  computeWorker = new Worker(new URL('./compute-worker.js', import.meta.url), { type: 'module' });
  computeWorker.onerror = (event) => primaryDied(event.message || 'worker error');
  computeWorker.onmessage = onComputeMessage;
  computeWorker.postMessage({ type: 'init', device: DEVICE });
  // A channel of its own to each pool worker, over which the primary shares
  // the CPU field's training steps (a new primary gets new ones).
  const channels = pool.map(() => new MessageChannel());
  computeWorker.postMessage({ type: 'pool-ports', ports: channels.map((c) => c.port1) }, channels.map((c) => c.port1));
  pool.forEach((member, k) => member.postMessage({ type: 'tracer-port', port: channels[k].port2 }, [channels[k].port2]));
}

// A compute worker that dies after it started (out of memory, a trap, a
// panic) is replaced and says so; the photos are sent to the new one. One
// that cannot start, or dies again and again, stops the page as before.
const MAX_PRIMARY_RESTARTS = 3;
let primaryRestarts = 0;
function primaryDied(why) {
  if (!ready.compute || primaryRestarts >= MAX_PRIMARY_RESTARTS) {
    fail(ready.compute ? `the engine stopped ${primaryRestarts + 1} times (${why}).` : `the engine could not start (${why}).`);
    return;
  }
  primaryRestarts += 1;
  restartPrimary();
  const message = `The engine stopped (${why}) and was restarted; the ${state.images} photos are loaded again.`;
  showNotice(message, false);
  log(message, 'bad');
  const pending = kept.length;
  // With nothing to send again, the new engine's 'ready' brings the page back to idle.
  setState({ stage: pending ? 'decoding' : 'loading', pending, registered: 0 }, 'Restarted the engine: reloading the photos…');
}

function restartPrimary() {
  stopPairRun();
  computeWorker.terminate();
  startPrimary();
  resetRadiance();
  for (const message of kept) sendKept(message);
}

function resetRadiance() {
  radianceEl.hidden = true;
  modesEl.hidden = true;
  radianceDownloadsEl.hidden = true;
  pauseButton.textContent = 'Pause';
  if (viewMode !== 'points') setViewMode('points');
  setState({ nerf: 'off', nerfBackend: '', nerfSteps: 0, nerfPsnr: '', nerfSamplesPerSecond: 0, mesh: 0 });
}

function cancel() {
  sampleStarting = false;
  restartPrimary();
  progressEl.hidden = true;
  log(`Cancelled. The ${state.images} photos stay loaded; press Reconstruct to start again.`, 'bad');
  setState({ stage: 'decoding', pending: kept.length, registered: 0 }, 'Cancelled: reloading the photos…');
}

/** @param {MessageEvent<import('./protocol.js').FromCompute>} event */
function onComputeMessage({ data }) {
  if (onPrepared(data)) return;
  switch (data.type) {
    case 'ready':
      if (data.device && !ready.compute) {
        decoders = Math.max(1, data.device.decoders);
        statusEl.dataset.maxSide = String(data.device.maxSidePx);
        workingSide = data.device.maxSidePx;
        statusEl.dataset.decoders = String(decoders);
        if (data.device.note) log(data.device.note);
      }
      onStarted('compute');
      break;
    case 'event':
      onCoreEvent(data.event);
      break;
    case 'cloud':
      cloudsInFlight += 1;
      viewWorker.postMessage({ type: 'cloud', positions: data.positions, colors: data.colors, frame: data.frame }, [data.positions.buffer, data.colors.buffer]);
      break;
    case 'file-done':
      setState({ pending: state.pending - 1, images: data.images, rejected: data.rejected, memoryMiB: Math.round(data.memory.totalMiB) });
      if (data.memory.warning && data.memory.warning !== memoryWarning) {
        memoryWarning = data.memory.warning;
        memoryFull = data.memory.stop;
        showNotice(data.memory.warning, data.memory.stop);
        log(data.memory.warning, 'bad');
      }
      maybeReady();
      if (sampleStarting && state.pending === 0) {
        sampleStarting = false;
        log(`The sample: ${Engine.sample_views()} rendered views of a textured scene, made by Instant3D itself`);
        startReconstruction();
      }
      break;
    case 'pairs-planned':
      onPairsPlanned(data);
      break;
    case 'pair-step':
    case 'pairs-matched':
    case 'pairs-failed':
      onPairMessage(computeWorker, data);
      break;
    case 'reconstructed':
      onReconstructed(data.summary);
      break;
    case 'reconstruct-failed':
      setState({ stage: 'failed', error: data.message }, `Could not reconstruct: ${data.message}`);
      showNotice(data.message, true);
      log(data.message, 'bad');
      break;
    case 'export':
      if (!data.silent) saveDownload(data.kind, data.bytes);
      break;
    case 'export-failed':
      showNotice(`${DOWNLOAD_NAMES[data.kind] || data.kind}: ${data.message}`, true);
      log(`${DOWNLOAD_NAMES[data.kind] || data.kind} could not be made: ${data.message}`, 'bad');
      break;
    case 'opened':
      onOpened(data);
      break;
    case 'open-failed':
      setState({ pending: Math.max(0, state.pending - 1), rejected: state.rejected + 1 });
      log(`${data.name}: ${data.message}`, 'bad');
      maybeReady();
      break;
    case 'radiance-starting':
      radianceSharingFailed = false;
      radianceEl.hidden = false;
      setState({ nerf: 'starting' });
      radianceStatusEl.textContent = 'Starting the radiance field…';
      break;
    case 'radiance-started':
      setState({ nerf: data.backend === 'file' ? 'trained' : 'training', nerfBackend: data.backend });
      log(`Radiance field: ${data.note}`);
      if (data.notice) showNotice(data.notice);
      modesEl.hidden = false;
      radianceDownloadsEl.hidden = false;
      pauseButton.hidden = data.backend === 'file';
      if (data.backend !== 'file' && viewMode === 'points') setViewMode('nerf');
      fieldHome = data.backend === 'file' ? null : data.home;
      cameraMovedByHand = false;
      break;
    case 'radiance-progress': {
      maybeGoHome(data.trainedSeconds);
      const psnr = data.psnr == null ? '' : data.psnr.toFixed(2);
      if (data.sharingFailed && !radianceSharingFailed) {
        radianceSharingFailed = true;
        log(`The radiance field trains on in one worker: ${data.sharingFailed}`, 'bad');
      }
      setState({ nerfSteps: data.stepsDone, nerfPsnr: psnr, nerfSamplesPerSecond: Math.round(data.samplesPerSecond), nerfWorkers: data.workers });
      const score = psnr ? `, held-out view ${psnr} dB` : '';
      const steps = Number.isFinite(data.maxSteps) ? `step ${data.stepsDone} of ${data.maxSteps}` : `step ${data.stepsDone}, ${Math.round(data.trainedSeconds)} of at most ${Math.round(data.budgetSeconds)} s`;
      const [done, of] = Number.isFinite(data.maxSteps) ? [data.stepsDone, data.maxSteps] : [data.trainedSeconds, data.budgetSeconds];
      radianceProgressEl.max = of;
      radianceProgressEl.value = done;
      const where = state.nerfBackend === 'webgpu' ? 'WebGPU' : data.workers > 1 ? `the CPU (${data.workers} workers)` : 'the CPU';
      radianceStatusEl.textContent = `Training on ${where}: ${steps}${score}, ${Math.round(data.samplesPerSecond).toLocaleString()} samples/s`;
      drawCurve(data.curve);
      break;
    }
    case 'radiance-paused':
      // The field as it stopped is sharpened again: the last sharp frame is old.
      delete statusEl.dataset.refined;
      setState({ nerf: 'paused' });
      pauseButton.textContent = 'Resume';
      radianceStatusEl.textContent = `Paused at step ${data.stepsDone}. Resume to train further; downloads work now.`;
      break;
    case 'radiance-trained': {
      const psnr = data.psnr == null ? state.nerfPsnr : data.psnr.toFixed(2);
      setState({ nerf: 'trained', nerfPsnr: psnr });
      pauseButton.textContent = 'Train more';
      const why = { plateau: 'it stopped improving', budget: 'its time budget is spent', steps: 'the steps asked for are done' }[data.reason];
      radianceStatusEl.textContent = data.opened ? 'Opened from the share file.' : `Trained: ${data.stepsDone} steps${psnr ? `, held-out view ${psnr} dB` : ''}${why ? ` (${why}; Train more goes on)` : ''}.`;
      if (!data.opened) log(`Radiance field trained: ${data.stepsDone} steps in ${Math.round(data.trainedSeconds || 0)} s${psnr ? `, ${psnr} dB on a held-out photo` : ''}${why ? `; ${why}` : ''}`);
      statusEl.dataset.nerfStop = data.reason || '';
      if (!data.opened) delete statusEl.dataset.refined;
      break;
    }
    case 'radiance-failed':
      setState({ nerf: 'failed' });
      radianceStatusEl.textContent = `The radiance field stopped: ${data.message}`;
      log(`Radiance field: ${data.message}`, 'bad');
      if (data.mode === 'mesh') setViewMode('points');
      break;
    case 'turntable-progress':
      radianceStatusEl.textContent = `Rendering the turntable: frame ${data.done} of ${data.total}…`;
      break;
    case 'mesh-making':
      radianceStatusEl.dataset.before = radianceStatusEl.textContent;
      radianceStatusEl.textContent = 'Making the mesh (marching tetrahedra on the density)…';
      break;
    case 'mesh-made':
      setState({ mesh: data.faces });
      log(`Mesh: ${data.vertices.toLocaleString()} vertices, ${data.faces.toLocaleString()} faces`);
      radianceStatusEl.textContent = radianceStatusEl.dataset.before || radianceStatusEl.textContent;
      break;
    case 'radiance-frame':
      if (data.mode === viewMode) drawFieldFrame(data);
      break;
    case 'radiance-tile':
      if (viewMode === 'nerf') drawFieldTile(data);
      break;
    case 'radiance-notice':
      log(data.message, 'bad');
      break;
    case 'panic':
    case 'error':
      primaryDied(data.message);
      break;
    case 'protocol-error':
      log(data.message, 'bad');
      break;
    default:
      log(unknownMessage('the page (from the compute worker)', data), 'bad');
  }
}

/** @param {import('./protocol.js').CoreEvent} event */
function onCoreEvent(event) {
  switch (event.type) {
    case 'backend':
      if (event.backend === 'webgpu') {
        log(`GPU: ${event.adapter}`);
        softwareAdapter = Boolean(event.software);
        if (event.software) showNotice('WebGPU is running on a software adapter here, so the GPU steps will be slow.');
      } else {
        showNotice(event.message);
        log('Running on the CPU: this browser offers no WebGPU adapter');
        console.info(`Instant3D: no WebGPU adapter (${event.detail})`);
      }
      break;
    case 'image-decoded':
      log(`${event.name}: ${event.width} × ${event.height}, ${event.features} features`);
      capture.onDecoded(event);
      break;
    case 'image-rejected':
      log(event.message, 'bad');
      capture.onRejected(event);
      break;
    case 'stage': {
      const text = STAGE_TEXT[event.stage] || event.stage;
      // Registration and bundle adjustment alternate per image; log each stage once a run.
      if (!loggedStages.has(event.stage)) log(`${text}…`);
      loggedStages.add(event.stage);
      progressEl.hidden = false;
      progressEl.max = Math.max(1, event.total);
      progressEl.value = event.done;
      const count = event.total ? ` (${event.done} of ${event.total})` : '';
      setState({ stage: event.stage }, `${text}${count}`);
      break;
    }
    case 'model':
      setState({ registered: event.registered }, `Placing cameras: ${event.registered} of ${state.images} registered, ${event.points} points`);
      break;
    default:
      log(unknownMessage('the page (a core event)', event), 'bad');
  }
}

// --- reconstruction ----------------------------------------------------------

function startReconstruction() {
  if (state.images < 1) return;
  downloadsEl.hidden = true;
  noticeEl.hidden = noticeEl.classList.contains('error') ? true : noticeEl.hidden;
  startedAt = performance.now();
  loggedStages.clear();
  resetRadiance();
  resetPlacement();
  setState({ stage: 'matching', registered: 0, error: '', seconds: '', reliable: '' }, 'Starting the reconstruction…');
  // How many photos are frames of a video: the core matches the frames of a
  // long one in sequence (src/session/video.rs, pair_window).
  if (PAIRS_IN_POOL) computeWorker.postMessage({ type: 'plan-pairs', videoFrames, run: ++pairRunId, share: pool.length > 0 });
  else computeWorker.postMessage({ type: 'reconstruct', videoFrames });
}

// --- the per-pair stage over every worker -------------------------------------
// The primary plans the pairs and sends what the pool needs to match them
// (the pair list, each image's keypoints and descriptors) once; the page then
// hands out batches of pairs to the pool and the primary alike, a few at a
// time each, and forwards each batch's results to the primary, which keeps
// them by their place in the pair list and maps them in that order: the same
// photos give the same model, whichever worker did which batch.

const PAIR_BATCH = 8;
const BATCHES_AHEAD = 2;
let pairRunId = 0;
let pairRun = null;

function stopPairRun() {
  if (!pairRun) return;
  pairRun = null;
  for (const member of pool) member.postMessage({ type: 'drop-pairs' });
}

function feedPairs(worker) {
  const run = pairRun;
  while (run && run.next < run.total && (run.ahead.get(worker) || 0) < BATCHES_AHEAD) {
    const start = run.next;
    const end = Math.min(run.total, start + PAIR_BATCH);
    run.next = end;
    run.ahead.set(worker, (run.ahead.get(worker) || 0) + 1);
    worker.postMessage({ type: 'match-pairs', run: run.id, start, end });
  }
}

function showPairProgress() {
  const { total, matched, verified } = pairRun;
  for (const stage of ['matching', 'verification']) {
    if ((stage === 'matching' ? matched : verified) > 0 && !loggedStages.has(stage)) {
      log(`${STAGE_TEXT[stage]}…`);
      loggedStages.add(stage);
    }
  }
  const stage = matched < total ? 'matching' : 'verification';
  progressEl.hidden = false;
  progressEl.max = Math.max(1, total);
  progressEl.value = stage === 'matching' ? matched : verified;
  setState({ stage, pairs: total, matched, verified },
    `${STAGE_TEXT.matching}: ${matched} of ${total}; checked against two-view geometry: ${verified} of ${total} (${pairRun.workers} workers)`);
}

function onPairsPlanned({ run: id, total, work }) {
  if (id !== pairRunId) return;
  const workers = [computeWorker, ...(work ? pool : [])];
  pairRun = { id, total, next: 0, returned: 0, matched: 0, verified: 0, ahead: new Map(), workers: workers.length };
  if (total === 0) {
    pairRun = null;
    computeWorker.postMessage({ type: 'reconstruct-planned' });
    return;
  }
  if (work) pool.forEach((member, k) => {
    const copy = k === pool.length - 1 ? work : work.slice(0);
    member.postMessage({ type: 'load-pairs', work: copy.buffer }, [copy.buffer]);
  });
  showPairProgress();
  for (const worker of workers) feedPairs(worker);
}

function onPairMessage(worker, data) {
  const run = pairRun;
  if (!run || data.run !== run.id) return;
  if (data.type === 'pair-step') {
    if (data.stage === 'matching') run.matched += data.n;
    else if (data.stage === 'verification') run.verified += data.n;
    showPairProgress();
  } else if (data.type === 'pairs-matched') {
    run.ahead.set(worker, run.ahead.get(worker) - 1);
    run.returned += data.end - data.start;
    computeWorker.postMessage({ type: 'pair-results', run: run.id, bytes: data.bytes.buffer }, [data.bytes.buffer]);
    if (run.returned === run.total) {
      stopPairRun();
      computeWorker.postMessage({ type: 'reconstruct-planned' });
    } else {
      feedPairs(worker);
    }
  } else if (data.type === 'pairs-failed') {
    stopPairRun();
    setState({ stage: 'failed', error: data.message }, `Could not reconstruct: ${data.message}`);
    showNotice(data.message, true);
    log(data.message, 'bad');
  }
}

function onReconstructed(summary) {
  const seconds = ((performance.now() - startedAt) / 1000).toFixed(1);
  progressEl.hidden = true;
  const models = summary.models > 1 ? ` in ${summary.models} separate models` : '';
  setState({ stage: 'done', registered: summary.registered, seconds },
    `Done: ${summary.registered} of ${summary.images} photos placed${models}, ${summary.points} points, ${seconds} s${summary.reliable ? '' : ' (unreliable: see the notice)'}`);
  log(`Reconstructed ${summary.registered} of ${summary.images} photos, ${summary.points} points, in ${seconds} s`);
  for (const { name, reason } of summary.unregistered) log(`${name} was not placed: ${reason}`, 'bad');
  // A model that failed the core's sanity checks is shown, and said to be unreliable, with why.
  setState({ reliable: summary.reliable ? 'yes' : 'no' });
  if (!summary.reliable) {
    showNotice(summary.reliability, false);
    log(summary.reliability, 'bad');
  }
  capture.onReconstructed(summary);
  downloadsEl.hidden = false;
  if (NERF_MODE !== 'off' && summary.registered >= 2) {
    // With WebGPU the compute worker trains a few seconds on each path and
    // keeps the faster (a software adapter is usually the slower); ?nerf=gpu
    // or ?nerf=cpu says which instead.
    let path = 'cpu';
    if (state.backend === 'webgpu' && NERF_MODE === 'gpu') path = 'webgpu';
    else if (state.backend === 'webgpu' && NERF_MODE === 'auto') path = 'measure';
    if (path === 'measure') log(`Radiance field: timing WebGPU${softwareAdapter ? ' (a software adapter)' : ''} and the CPU for a few seconds each, to train on the faster`);
    computeWorker.postMessage({ type: 'radiance-start', path, maxSteps: NERF_STEPS || undefined, refineAfter: REFINE_AFTER || undefined });
  }
}

function onOpened({ name, summary }) {
  setState({ stage: 'done', pending: Math.max(0, state.pending - 1), registered: summary.registered, points: summary.points },
    `Opened ${name}: ${summary.registered} cameras, ${summary.points} points${summary.radiance ? ' and a radiance field' : ''}`);
  log(`Opened ${name}: ${summary.registered} cameras, ${summary.points} points${summary.radiance ? `, radiance field (${summary.settings})` : ''}`);
  downloadsEl.hidden = false;
  radianceDownloadsEl.hidden = false;
}

// --- the view modes: points (the view worker), NeRF and mesh (frames from the compute worker)

// Where the orbit view goes once the field has formed: the held-out photo's
// own viewpoint, where the field is sharpest and the scene fills the view
// (framed on the whole model, temple-ring's object filled 80 px of 940 and
// fox's room showed as a box from outside). Not while the field is young
// haze (seen from inside, each ray marches the whole box: 88 ms for a
// 16 px frame), and never once the visitor has moved the camera.
let fieldHome = null;
let cameraMovedByHand = false;

function moveCamera(message) {
  cameraMovedByHand = true;
  viewWorker.postMessage(message);
}

function maybeGoHome(trainedSeconds) {
  if (!goesHome(fieldHome, cameraMovedByHand, viewMode, trainedSeconds, REFINE_AFTER || REFINE_AFTER_S)) return;
  viewWorker.postMessage({ type: 'look-from', eye: fieldHome.slice(0, 3), target: fieldHome.slice(3, 6), fovY: fieldHome[6] });
  fieldHome = null;
}

let viewMode = 'points';

function setViewMode(mode) {
  viewMode = mode;
  for (const button of modesEl.querySelectorAll('button')) button.setAttribute('aria-pressed', String(button.dataset.mode === mode));
  fieldCanvas.hidden = mode === 'points';
  viewWorker.postMessage({ type: 'covered', covered: mode !== 'points' });
  statusEl.dataset.view = mode;
  computeWorker.postMessage({ type: 'view-mode', mode });
  if (lastCamera) computeWorker.postMessage({ type: 'view-camera', camera: lastCamera });
}

const fieldContext = fieldCanvas.getContext('2d');

function drawFieldFrame(data) {
  const { width, height, rgba, mode } = data;
  if (fieldCanvas.width !== width || fieldCanvas.height !== height) {
    fieldCanvas.width = width;
    fieldCanvas.height = height;
  }
  fieldContext.putImageData(new ImageData(new Uint8ClampedArray(rgba.buffer || rgba), width, height), 0, 0);
  statusEl.dataset.frame = `${mode} ${width}x${height}`;
  if (data.ms != null) statusEl.dataset.frameMs = data.ms.toFixed(1);
  statusEl.dataset.frames = String(Number(statusEl.dataset.frames || 0) + 1);
}

// A tile of the resting frame at the canvas's full size: the first one
// puts the preview, scaled up, under the tiles to come.
function drawFieldTile({ width, height, x, y, tileWidth, tileHeight, rgba, done, tiles, seconds }) {
  if (fieldCanvas.width !== width || fieldCanvas.height !== height) {
    const preview = document.createElement('canvas');
    [preview.width, preview.height] = [fieldCanvas.width, fieldCanvas.height];
    preview.getContext('2d').drawImage(fieldCanvas, 0, 0);
    [fieldCanvas.width, fieldCanvas.height] = [width, height];
    fieldContext.drawImage(preview, 0, 0, width, height);
  }
  fieldContext.putImageData(new ImageData(new Uint8ClampedArray(rgba.buffer || rgba), tileWidth, tileHeight), x, y);
  if (done) {
    statusEl.dataset.frame = `nerf ${width}x${height}`;
    statusEl.dataset.refined = `${width}x${height} ${tiles} tiles ${seconds.toFixed(2)} s`;
  }
}

// The held-out PSNR over training time, as a line with its last value.
function drawCurve(curve) {
  if (!radianceCurveEl || !curve || curve.length < 2) return;
  radianceCurveEl.hidden = false;
  const context = radianceCurveEl.getContext('2d');
  const [w, h] = [radianceCurveEl.width, radianceCurveEl.height];
  const points = [];
  for (let i = 0; i + 1 < curve.length; i += 2) points.push([curve[i], curve[i + 1]]);
  const tMax = Math.max(1, points[points.length - 1][0]);
  const lo = Math.floor(Math.min(...points.map((p) => p[1])) - 0.5);
  const hi = Math.ceil(Math.max(...points.map((p) => p[1])) + 0.5);
  context.clearRect(0, 0, w, h);
  context.strokeStyle = '#6aa9ff';
  context.lineWidth = 2;
  context.beginPath();
  points.forEach(([t, p], i) => {
    const [px, py] = [4 + (w - 8) * t / tMax, h - 4 - (h - 16) * (p - lo) / Math.max(1e-9, hi - lo)];
    if (i === 0) context.moveTo(px, py);
    else context.lineTo(px, py);
  });
  context.stroke();
  context.fillStyle = '#9aa4b2';
  context.font = '11px sans-serif';
  context.fillText(`${points[points.length - 1][1].toFixed(2)} dB after ${Math.round(tMax)} s (held-out photo)`, 4, 11);
  radianceCurveEl.dataset.points = String(points.length);
}

for (const button of modesEl.querySelectorAll('button')) button.addEventListener('click', () => setViewMode(button.dataset.mode));

pauseButton.addEventListener('click', () => {
  if (state.nerf === 'training') {
    computeWorker.postMessage({ type: 'radiance-pause' });
    pauseButton.textContent = 'Pausing…';
  } else if (state.nerf === 'paused' || state.nerf === 'trained') {
    // "Train more" after training stopped by itself (read before the state changes).
    const more = state.nerf === 'trained';
    setState({ nerf: 'training' });
    pauseButton.textContent = 'Pause';
    computeWorker.postMessage({ type: 'radiance-resume', more, moreSteps: more ? 1000 : 0 });
  }
});

reconstructButton.addEventListener('click', startReconstruction);
cancelButton.addEventListener('click', cancel);
// The sample's views are rendered a view per worker, like photos' features,
// and the reconstruction starts once the last one is in. Its entries are
// kept like photos', so a restart or Cancel does not render it again.
sampleButton.addEventListener('click', async () => {
  sampleLoaded = true;
  setState({ stage: 'decoding' }, 'Rendering the sample…');
  await coreReady();
  const views = Engine.sample_views();
  sampleStarting = true;
  setState({ pending: state.pending + views }, `Rendering the sample: ${views} views…`);
  for (let index = 0; index < views; index++) featureWorker().postMessage({ type: 'prepare-sample', seq: nextSeq++, index });
});

// --- downloads ---------------------------------------------------------------

const DOWNLOAD_NAMES = {
  colmap: 'colmap-model.zip', ply: 'points.ply', glb: 'model.glb', transforms: 'transforms.json', report: 'report.json',
  share: 'model.instant3d', turntable: 'turntable-frames.zip', weights: 'radiance.i3dnerf', 'mesh-glb': 'mesh.glb', 'mesh-ply': 'mesh.ply', 'mesh-obj': 'mesh.obj', 'dense-ply': 'dense-points.ply',
};
const DOWNLOAD_TYPES = { colmap: 'application/zip', share: 'application/zip', turntable: 'application/zip', glb: 'model/gltf-binary', 'mesh-glb': 'model/gltf-binary', transforms: 'application/json', report: 'application/json', 'mesh-obj': 'text/plain' };

// Which worker message makes a download of this kind.
function exportMessage(kind, silent = false) {
  if (kind === 'share') return { type: 'share', silent };
  if (kind === 'turntable') return { type: 'turntable', silent, frames: 36 };
  if (['weights', 'mesh-glb', 'mesh-ply', 'mesh-obj', 'dense-ply'].includes(kind)) return { type: 'radiance-export', kind, silent };
  return { type: 'export', kind, silent };
}

function saveDownload(kind, bytes) {
  const blob = new Blob([bytes], { type: DOWNLOAD_TYPES[kind] || 'application/octet-stream' });
  const link = document.createElement('a');
  link.href = URL.createObjectURL(blob);
  link.download = DOWNLOAD_NAMES[kind] || kind;
  document.body.appendChild(link);
  link.click();
  link.remove();
  setTimeout(() => URL.revokeObjectURL(link.href), 10_000);
}

for (const button of downloadsEl.querySelectorAll('button[data-kind]')) {
  button.addEventListener('click', () => computeWorker.postMessage(exportMessage(button.dataset.kind)));
}

// --- files in ----------------------------------------------------------------

async function addFiles(files) {
  const list = [...files].filter((file) => !file.name.startsWith('.'));
  if (list.length === 0) return;
  setState({ stage: 'decoding', pending: state.pending + list.length }, `Reading ${list.length} file${list.length === 1 ? '' : 's'}…`);
  for (const file of list) {
    const name = file.webkitRelativePath || file.name;
    if (memoryFull && !name.toLowerCase().endsWith('.instant3d')) {
      setState({ pending: state.pending - 1, rejected: state.rejected + 1 });
      log(`${name}: not taken in, this tab is near its memory limit (${memoryWarning})`, 'bad');
      maybeReady();
      continue;
    }
    try {
      if (isVideo(file)) {
        setState({ pending: state.pending - 1 });
        await addVideo(file);
        continue;
      }
      const bytes = await file.arrayBuffer();
      if (name.toLowerCase().endsWith('.instant3d')) {
        // A share file: the primary opens it in place of photos.
        computeWorker.postMessage({ type: 'open-share', name, bytes }, [bytes]);
        continue;
      }
      const member = featureWorker();
      member.postMessage({ type: 'prepare', seq: nextSeq++, name, bytes }, [bytes]);
    } catch (err) {
      setState({ pending: state.pending - 1, rejected: state.rejected + 1 });
      log(`${name}: the browser could not read this file (${err.message}).`, 'bad');
      maybeReady();
    }
  }
}

// --- video ------------------------------------------------------------------
// A dropped video is sampled here, where the browser can decode it: played
// muted and fast, each frame is scored for sharpness on a small grey copy,
// and the core (src/session/video.rs) says which to keep: the sharpest of
// every half second (fewer for a long video), unless it is much blurrier
// than the frames before it. Frames are drawn at the device's working size
// and go to the feature pool as pixels; they share one camera (same size,
// no EXIF), and the core matches a long video's frames in sequence.

const VIDEO_EXTENSIONS = /\.(mp4|m4v|mov|webm|mkv|ogv)$/i;
let videoFrames = 0;
// The longest side of a working copy on this device (the device plan's; 0 until it comes).
let workingSide = 0;
let coreLoaded = null;
// The core's module on this thread, loaded once, for the video policy.
function coreReady() {
  coreLoaded ||= initCore();
  return coreLoaded;
}

function isVideo(file) {
  return (file.type || '').startsWith('video/') || VIDEO_EXTENSIONS.test(file.name);
}

let probe = null;

function sharpness(source, width, height) {
  const side = video_probe_px();
  probe ||= new OffscreenCanvas(side, side).getContext('2d', { willReadFrequently: true });
  const scale = Math.min(1, side / Math.max(width, height));
  const [w, h] = [Math.max(3, Math.round(width * scale)), Math.max(3, Math.round(height * scale))];
  probe.drawImage(source, 0, 0, w, h);
  return video_sharpness(probe.getImageData(0, 0, w, h).data, w, h);
}

async function sampleVideo(file, onFrame) {
  const url = URL.createObjectURL(file);
  const video = document.createElement('video');
  video.muted = true;
  video.playsInline = true;
  video.preload = 'auto';
  video.src = url;
  let sampler = null;
  try {
    await new Promise((resolve, reject) => {
      video.onloadeddata = resolve;
      video.onerror = () => reject(new Error('this browser cannot decode the video; export it as MP4 (H.264) or WebM, or drop photos instead'));
    });
    const duration = Number.isFinite(video.duration) && video.duration > 0 ? video.duration : 0;
    sampler = new VideoSampler(duration);
    const [width, height] = video_frame_size(video.videoWidth, video.videoHeight, workingSide);
    const canvas = new OffscreenCanvas(width, height);
    const context = canvas.getContext('2d', { willReadFrequently: true });
    // The pixels of the current slot's sharpest frame, until the core's verdict on it.
    let best = null;
    const settle = ({ closed, time }) => {
      if (closed === 'kept') onFrame(best, time);
      else if (closed === 'blurred') log(`${file.name}: skipped a blurred frame at ${time.toFixed(1)} s`, 'bad');
    };
    await new Promise((resolve, reject) => {
      let stalled = setTimeout(() => reject(new Error('the video stopped playing')), 20_000);
      const onVideoFrame = (_, metadata) => {
        clearTimeout(stalled);
        stalled = setTimeout(() => reject(new Error('the video stopped playing')), 20_000);
        const offer = sampler.offer(metadata.mediaTime, sharpness(video, video.videoWidth, video.videoHeight));
        settle(offer);
        if (offer.capture) {
          context.drawImage(video, 0, 0, width, height);
          best = context.getImageData(0, 0, width, height);
        }
        if (!sampler.full() && !video.ended) video.requestVideoFrameCallback(onVideoFrame);
      };
      video.onended = () => { clearTimeout(stalled); settle(sampler.finish()); resolve(); };
      if (!video.requestVideoFrameCallback) {
        reject(new Error('this browser cannot read video frames (no requestVideoFrameCallback); use a current Chrome, Edge or Safari, or drop photos'));
        return;
      }
      video.requestVideoFrameCallback(onVideoFrame);
      video.playbackRate = 2;
      video.play().catch(reject);
    });
    return sampler.kept();
  } finally {
    if (sampler) sampler.free();
    video.removeAttribute('src');
    video.load();
    URL.revokeObjectURL(url);
  }
}

async function addVideo(file) {
  const name = file.name;
  setState({ stage: 'decoding', pending: state.pending + 1 }, `Sampling frames from ${name}…`);
  try {
    await coreReady();
    const perSecond = video_frames_per_second();
    log(`${name}: sampling frames (${perSecond} a second, the sharpest of each ${perSecond === 2 ? 'half second' : `${1 / perSecond} s`})…`);
    const count = await sampleVideo(file, (pixels, time) => {
      const frameName = `${name.replace(/\.[^.]+$/, '')}_${time.toFixed(2).padStart(7, '0')}s.png`;
      setState({ pending: state.pending + 1 });
      videoFrames++;
      const member = featureWorker();
      member.postMessage({ type: 'prepare-pixels', seq: nextSeq++, name: frameName, width: pixels.width, height: pixels.height, rgba: pixels.data.buffer }, [pixels.data.buffer]);
    });
    log(`${name}: ${count} frames sampled`);
    if (count < 2) log(`${name}: too few sharp frames; film a slow walk around the object`, 'bad');
  } catch (err) {
    setState({ rejected: state.rejected + 1 });
    log(`${name}: ${err.message}`, 'bad');
  }
  setState({ pending: state.pending - 1 });
  maybeReady();
}

// Folders dropped in arrive as directory entries; walk them for files.
async function filesFromEntry(entry) {
  if (entry.isFile) return [await new Promise((resolve, reject) => entry.file(resolve, reject))];
  if (!entry.isDirectory) return [];
  const reader = entry.createReader();
  const files = [];
  for (;;) {
    const batch = await new Promise((resolve, reject) => reader.readEntries(resolve, reject));
    if (batch.length === 0) return files;
    for (const child of batch) files.push(...(await filesFromEntry(child)));
  }
}

document.getElementById('file-input').addEventListener('change', (e) => addFiles(e.target.files));
document.getElementById('folder-input').addEventListener('change', (e) => addFiles(e.target.files));
cameraInput.addEventListener('change', (e) => {
  capture.onTaken(e.target.files.length);
  addFiles(e.target.files);
  // The same input takes the next shot: clear it so a repeat pick fires again.
  e.target.value = '';
});

for (const target of [dropZone, canvas]) {
  target.addEventListener('dragover', (e) => { e.preventDefault(); dropZone.classList.add('dragover'); });
  target.addEventListener('dragleave', () => dropZone.classList.remove('dragover'));
  target.addEventListener('drop', async (e) => {
    e.preventDefault();
    dropZone.classList.remove('dragover');
    const entries = [...e.dataTransfer.items].map((item) => item.webkitGetAsEntry && item.webkitGetAsEntry()).filter(Boolean);
    const files = entries.length ? (await Promise.all(entries.map(filesFromEntry))).flat() : [...e.dataTransfer.files];
    addFiles(files);
  });
}

// --- orbit input -------------------------------------------------------------
// Mouse: drag turns, shift- or right-drag pans, the wheel zooms, a double
// click resets. Touch: one finger turns, two fingers pinch to zoom and
// drag to pan, a double tap resets. Every pointer is followed by its id,
// so two fingers no longer fight over the view.

// The view's zoom per wheel unit (src/view/orbit.rs ZOOM_PER_WHEEL_UNIT):
// a pinch that spreads the fingers by a factor s zooms by 1/s.
const ZOOM_PER_WHEEL_UNIT = 0.0015;
const DOUBLE_TAP_MS = 350;
const DOUBLE_TAP_PX = 30;
const TAP_MOVE_PX = 10;
const pointers = new Map();
let pinch = null;
let gestureFrame = 0;
let lastTap = null;

function pinchState() {
  const [a, b] = [...pointers.values()];
  return { distance: Math.max(1, Math.hypot(a.x - b.x, a.y - b.y)), x: (a.x + b.x) / 2, y: (a.y + b.y) / 2 };
}

canvas.addEventListener('pointerdown', (e) => {
  pointers.set(e.pointerId, { x: e.clientX, y: e.clientY, startX: e.clientX, startY: e.clientY, at: performance.now(), type: e.pointerType });
  canvas.setPointerCapture(e.pointerId);
  pinch = pointers.size === 2 ? pinchState() : null;
});
canvas.addEventListener('pointermove', (e) => {
  const pointer = pointers.get(e.pointerId);
  if (!pointer) return;
  const [dx, dy] = [e.clientX - pointer.x, e.clientY - pointer.y];
  pointer.x = e.clientX;
  pointer.y = e.clientY;
  if (pointers.size === 1) {
    const pan = e.shiftKey || (e.buttons & 2) !== 0 || (e.buttons & 4) !== 0;
    // Panning is in the canvas's device pixels, so the scene follows the pointer at any pixel ratio.
    const ratio = pan ? window.devicePixelRatio || 1 : 1;
    moveCamera({ type: 'drag', dx: dx * ratio, dy: dy * ratio, pan });
  } else if (pointers.size === 2 && pinch && !gestureFrame) {
    // Both fingers' moves of a frame make one step, so a pinch about a
    // fixed middle does not pan back and forth as each finger reports.
    gestureFrame = requestAnimationFrame(gestureStep);
  }
});
function gestureStep() {
  gestureFrame = 0;
  if (pointers.size !== 2 || !pinch) return;
  const now = pinchState();
  const spread = now.distance / pinch.distance;
  if (Math.abs(spread - 1) > 1e-4) moveCamera({ type: 'wheel', delta: -Math.log(spread) / ZOOM_PER_WHEEL_UNIT });
  const ratio = window.devicePixelRatio || 1;
  if (now.x !== pinch.x || now.y !== pinch.y) moveCamera({ type: 'drag', dx: (now.x - pinch.x) * ratio, dy: (now.y - pinch.y) * ratio, pan: true });
  pinch = now;
}
function pointerEnd(e) {
  const pointer = pointers.get(e.pointerId);
  if (!pointer) return;
  const wasAlone = pointers.size === 1 && !pinch;
  pointers.delete(e.pointerId);
  // Back to one finger after a pinch: it turns the view from where it is now.
  pinch = pointers.size === 2 ? pinchState() : null;
  if (e.type !== 'pointerup' || pointer.type !== 'touch' || !wasAlone) return;
  const now = performance.now();
  const moved = Math.hypot(e.clientX - pointer.startX, e.clientY - pointer.startY);
  if (moved > TAP_MOVE_PX || now - pointer.at > DOUBLE_TAP_MS) { lastTap = null; return; }
  if (lastTap && now - lastTap.at < DOUBLE_TAP_MS && Math.hypot(e.clientX - lastTap.x, e.clientY - lastTap.y) < DOUBLE_TAP_PX) {
    moveCamera({ type: 'reset' });
    lastTap = null;
  } else {
    lastTap = { at: now, x: e.clientX, y: e.clientY };
  }
}
for (const type of ['pointerup', 'pointercancel']) canvas.addEventListener(type, pointerEnd);
canvas.addEventListener('wheel', (e) => { e.preventDefault(); moveCamera({ type: 'wheel', delta: e.deltaY }); }, { passive: false });
canvas.addEventListener('dblclick', () => moveCamera({ type: 'reset' }));
canvas.addEventListener('contextmenu', (e) => e.preventDefault());
// Safari's own pinch-zoom of the page (gesture events) must not start on the view.
canvas.addEventListener('gesturestart', (e) => e.preventDefault());

// The view as the orbit camera last reported it, for tests and bug reports:
// where the eye is, what it looks at, and how far apart they are.
function showCamera({ eye, target }) {
  const round = (v) => v.map((x) => Number(x.toFixed(4))).join(',');
  statusEl.dataset.eye = round(eye);
  statusEl.dataset.target = round(target);
  statusEl.dataset.distance = Math.hypot(eye[0] - target[0], eye[1] - target[1], eye[2] - target[2]).toFixed(4);
}

new ResizeObserver(() => viewWorker.postMessage({ type: 'resize', ...canvasSize() })).observe(canvas);

// For automation and bug reports: state, a deliberate panic, and the exports as bytes.
window.instant3d = {
  state,
  debugPanic: () => computeWorker.postMessage({ type: 'debug-panic' }),
  // Any message, to a worker ('compute' or 'view'): tests of the protocol's unknown-type branches.
  debugMessage: (to, message) => (to === 'view' ? viewWorker : computeWorker).postMessage(message),
  exportBytes: (kind) => new Promise((resolve) => {
    const listener = ({ data }) => {
      if (data.type === 'export' && data.kind === kind) {
        computeWorker.removeEventListener('message', listener);
        resolve((data.bytes.buffer || data.bytes).byteLength);
      }
    };
    computeWorker.addEventListener('message', listener);
    computeWorker.postMessage(exportMessage(kind, true));
  }),
  // The bytes themselves (for tests that open what they saved).
  exportFile: (kind) => new Promise((resolve, reject) => {
    const listener = ({ data }) => {
      if ((data.type === 'export' || data.type === 'export-failed') && data.kind === kind) {
        computeWorker.removeEventListener('message', listener);
        if (data.type === 'export') resolve(new Uint8Array(data.bytes.buffer || data.bytes)); else reject(new Error(data.message));
      }
    };
    computeWorker.addEventListener('message', listener);
    computeWorker.postMessage(exportMessage(kind, true));
  }),
  // The same as base64: page.evaluate carries a string fast, while an array
  // of the share file's 4.7 million numbers took most of 20 s.
  exportBase64: async (kind) => {
    const bytes = await window.instant3d.exportFile(kind);
    let text = '';
    for (let i = 0; i < bytes.length; i += 0x8000) text += String.fromCharCode.apply(null, bytes.subarray(i, i + 0x8000));
    return btoa(text);
  },
};
