// The compute worker, in one of two roles. Its messages, both ways, are
// typed in protocol.js (mirroring src/session/protocol.rs). The primary holds the session:
// photos in, the reconstruction and the exports; long calls block only this
// worker, and progress and the growing model are posted as they happen (the
// page forwards clouds to the view worker). Pool workers decode photos
// (here, or by the browser for HEIC/AVIF/WebP) and find their features, so
// the per-image stage runs on every core; their results go to the primary.
// For the per-pair stage the primary plans the pairs, and every worker,
// the primary too, matches and verifies batches of them that the page
// hands out; the results go back to the primary in pair order.

import init, { Engine, Radiance, RayTracer, TileRenderer, frame_tiles, has_panicked } from './pkg/instant3d.js';
import { serveMessages } from './worker-queue.js';
import { reportUnknown } from './protocol.js';
import { REFINE_AFTER_S, REFRESH_EVERY_MS, passGuessS, previewDueMs, refreshDueMs, scoreDueMs, tooYoungToRefine } from './field-schedule.js';

let engine = null;

// --- the radiance field ------------------------------------------------------
// After SfM the primary trains a radiance field in slices, and between
// slices renders it (or its mesh) from the orbit camera the view reports.
// While the camera moves, training waits and frames come as fast as they
// can at a size that keeps them near 20 a second; once it rests, a quick
// preview, then the canvas's full size a tile at a time, centre first
// (training waits for that too). Training stops by itself when the
// held-out score stops improving, or after a time budget; "Train more"
// goes on. Every call on the field goes through one chain, so a download
// or the mesh waits for the slice in progress instead of colliding with it.

const SLICE_MS = 400;
// With WebGPU and no ?nerf= choice, each path trains this long at the start, timed.
const MEASURE_MS = 3000;
const MOVING_PX = 64;
const REST_AFTER_MS = 350;
// A moving frame aims at this many milliseconds: with the camera hops and
// the drawing around it, 15 frames a second or more on 2 busy cores.
const MOVING_FRAME_MS = 35;
const TILE_PX = 64;
// Tiles rendered before queued messages are let in.
const TILE_TURN_MS = 100;
// Tiles each pool worker has in hand while a resting frame sharpens.
const TILES_AHEAD = 4;
// A pool worker that holds a tile longer than this has died or hung: its
// tiles go back in line, and the rest are drawn here.
const TILE_TIMEOUT_MS = 60_000;
// Seconds of training before the field stops by itself, and what "Train more" adds.
const TRAIN_BUDGET_S = 600;
const TRAIN_MORE_S = 300;
// What runs beside training while nobody moves the camera (the held-out
// score, the young field's previews, sharpening an unchanged view after the
// field has changed) waits until training has had many times its last
// cost: field-schedule.js.

const nerf = {
  field: null, backend: '', note: '', running: false, paused: false, maxSteps: 0, stepsDone: 0,
  mode: 'points', camera: null, cameraAt: 0, shownKey: '', restPx: 160, scoredAt: 0, psnr: null,
  mesh: null, chain: Promise.resolve(), movingPx: MOVING_PX, pass: null, refinedKey: '', refinedAt: 0,
  refreshMs: REFRESH_EVERY_MS, budgetSeconds: TRAIN_BUDGET_S, stopReason: '', viewLooping: false,
  shownAt: 0, trainedSeconds: 0, refine: true, trainedAt: 0, refineAfterS: REFINE_AFTER_S,
  // Milliseconds the last score and preview took, and the preview's pixels.
  scoreMs: 0, previewMs: 0, previewPixels: 1,
  // Changes whenever the field does (a training slice, a new field): the pool's copy for tiles follows it.
  fieldVersion: 0,
};

function withField(task) {
  const run = nerf.chain.then(task);
  nerf.chain = run.catch(() => {});
  return run;
}

function errorText(err) {
  return String((err && err.message) || err);
}

function cameraKey(size) {
  const c = nerf.camera;
  return c ? `${c.eye}|${c.target}|${c.fovY}|${c.width}x${c.height}|${size}|${nerf.mode}` : '';
}

const sleep = (ms) => new Promise((resolve) => setTimeout(resolve, ms));
const cameraMoving = () => performance.now() - nerf.cameraAt < REST_AFTER_MS;

function scaled(c, longest) {
  const scale = Math.min(1, longest / Math.max(c.width, c.height));
  return [Math.max(1, Math.round(c.width * scale)), Math.max(1, Math.round(c.height * scale))];
}

// The next piece of the view for the view mode: a moving frame, a preview,
// some tiles of the full-size frame, or nothing when what is shown holds.
// Returns whether it drew anything.
async function drawView(force = false) {
  if (!nerf.field || !nerf.camera || nerf.mode === 'points') return false;
  const c = nerf.camera;
  const mode = nerf.mode;
  if (mode === 'mesh') {
    const [width, height] = scaled(c, 480);
    const key = cameraKey(`${width}x${height}`);
    if (!force && key === nerf.shownKey) return false;
    if (!nerf.mesh) {
      post({ type: 'mesh-making' });
      nerf.mesh = await nerf.field.make_mesh();
      post({ ...nerf.mesh, type: 'mesh-made' });
    }
    const rgba = nerf.field.render_mesh(c.eye, c.target, c.fovY, width, height);
    nerf.shownKey = key;
    post({ type: 'radiance-frame', mode, width, height, rgba }, [rgba.buffer]);
    return true;
  }
  const fullKey = cameraKey('full');
  if (cameraMoving()) {
    nerf.pass = null;
    const [width, height] = scaled(c, nerf.movingPx);
    const key = cameraKey(`${width}x${height}`);
    if (!force && key === nerf.shownKey) return false;
    const started = performance.now();
    const rgba = await nerf.field.render(c.eye, c.target, c.fovY, width, height);
    const ms = performance.now() - started;
    // Keep moving frames near MOVING_FRAME_MS: cost goes with the pixel count.
    // The floor is 16 px: on a 2-core machine a 32 px frame of the CPU field
    // took 67 ms, and the drag fell to 9.4 frames a second.
    const factor = Math.min(1.25, Math.max(0.7, Math.sqrt(MOVING_FRAME_MS / Math.max(1, ms))));
    nerf.movingPx = Math.min(480, Math.max(16, Math.round(nerf.movingPx * factor)));
    nerf.shownKey = key;
    nerf.refinedKey = '';
    post({ type: 'radiance-frame', mode, width, height, rgba, ms }, [rgba.buffer]);
    return true;
  }
  if (nerf.pass && nerf.pass.key === fullKey) return refineTiles();
  const now = performance.now();
  // A field that has barely trained is mostly haze, slow to march and not
  // worth full size: previews only, refreshed, until it has had a while.
  // Nor is the first full-size frame worth more than an eighth of the
  // training so far (its cost guessed from the preview's, over the workers).
  const guessS = passGuessS(nerf.previewMs, nerf.previewPixels, c.width * c.height, tileWorkers() + 1);
  const young = !nerf.refine || (nerf.running && tooYoungToRefine(nerf.trainedSeconds, nerf.refineAfterS, guessS));
  const [width, height] = scaled(c, nerf.restPx);
  const previewKey = cameraKey(`${width}x${height}`);
  const previewStale = young && nerf.running && now - nerf.shownAt > previewDueMs(nerf.previewMs);
  if (force || previewStale || (nerf.refinedKey !== fullKey && nerf.shownKey !== previewKey)) {
    // A quick preview first, then the tiles sharpen it in place.
    const rgba = await nerf.field.render(c.eye, c.target, c.fovY, width, height);
    nerf.shownKey = previewKey;
    nerf.shownAt = performance.now();
    nerf.previewMs = nerf.shownAt - now;
    nerf.previewPixels = width * height;
    nerf.refinedKey = '';
    post({ type: 'radiance-frame', mode, width, height, rgba, ms: nerf.shownAt - now }, [rgba.buffer]);
    if (!young) startPass(fullKey);
    return true;
  }
  if (young) return false;
  const stale = nerf.running && now - nerf.refinedAt > nerf.refreshMs;
  if (nerf.refinedKey === fullKey && !stale) return false;
  startPass(fullKey);
  return true;
}

let passes = 0;
function startPass(key) {
  const c = nerf.camera;
  const tiles = frame_tiles(c.width, c.height, TILE_PX);
  nerf.pass = { id: ++passes, key, camera: { ...c }, tiles, total: tiles.length / 4, next: 0, done: 0, retry: [], handed: new Map(), started: performance.now() };
}

// A tile of `pass` is in (from here or a pool worker): to the page, and
// the pass ends with its last.
function tileDone(pass, index, rgba) {
  const c = pass.camera;
  const [x, y, w, h] = pass.tiles.subarray(index * 4, index * 4 + 4);
  pass.done += 1;
  const done = pass.done === pass.total;
  const seconds = (performance.now() - pass.started) / 1000;
  post({ type: 'radiance-tile', width: c.width, height: c.height, x, y, tileWidth: w, tileHeight: h, rgba, done, tiles: pass.total, seconds }, [rgba.buffer]);
  if (done && nerf.pass === pass) {
    nerf.pass = null;
    nerf.refinedKey = pass.key;
    nerf.refinedAt = performance.now();
    // While training, refresh the sharp frame, but let training have most
    // of the time (a pass of 30 s on the CPU: every 4 minutes).
    nerf.refreshMs = refreshDueMs(nerf.refinedAt - pass.started);
  }
}

// The next tile of `pass` to draw: one handed back first, else the next in order; -1 when none is left.
function takeTile(pass) {
  if (pass.retry.length) return pass.retry.shift();
  return pass.next < pass.total ? pass.next++ : -1;
}

// Renders tiles of the resting frame for about TILE_TURN_MS, with the pool
// drawing tiles beside it; whether it drew any here.
async function refineTiles() {
  const pass = nerf.pass;
  const c = pass.camera;
  feedTiles(pass, true);
  const until = performance.now() + TILE_TURN_MS;
  let drew = false;
  while (nerf.pass === pass && performance.now() < until) {
    const index = takeTile(pass);
    if (index < 0) break;
    const [x, y, w, h] = pass.tiles.subarray(index * 4, index * 4 + 4);
    const rgba = await nerf.field.render_tile(c.eye, c.target, c.fovY, c.width, c.height, x, y, w, h);
    drew = true;
    tileDone(pass, index, rgba);
  }
  return drew;
}

// How many pool workers draw tiles of a resting frame beside this one.
function tileWorkers() {
  return sharing.tilesFailed || nerf.backend === 'webgpu' ? 0 : sharing.ports.length;
}

// Hands tiles of `pass` to the pool, TILES_AHEAD at a time each, after
// sending the field as it is now when it changed (only with `setup`:
// inside the field's chain, which the setup call needs).
function feedTiles(pass, setup) {
  const ports = sharing.ports;
  if (tileWorkers() === 0) return;
  if (sharing.tilesVersion !== nerf.fieldVersion) {
    if (!setup) return;
    const made = nerf.field.tiles_setup();
    if (!made) return;
    ports.forEach((port, k) => {
      const last = k === ports.length - 1;
      const weights = last ? made.weights : made.weights.slice();
      const frame = last ? made.frame : made.frame.slice();
      port.postMessage({ type: 'tiles-setup', weights: weights.buffer, frame: frame.buffer }, [weights.buffer, frame.buffer]);
    });
    sharing.tilesVersion = nerf.fieldVersion;
  }
  const c = pass.camera;
  const inHand = (port) => [...pass.handed.values()].filter((h) => h.port === port).length;
  for (const port of ports) {
    for (let held = inHand(port); held < TILES_AHEAD; held++) {
      const index = takeTile(pass);
      if (index < 0) return;
      pass.handed.set(index, { port, at: performance.now() });
      const [x, y, w, h] = pass.tiles.subarray(index * 4, index * 4 + 4);
      port.postMessage({ type: 'render-tile', pass: pass.id, index, eye: c.eye, target: c.target, fovY: c.fovY, width: c.width, height: c.height, x, y, tileWidth: w, tileHeight: h });
    }
  }
}

/** @param {MessagePort} port @param {import('./protocol.js').Tracing} data */
function onTileReply(port, data) {
  const pass = nerf.pass;
  // A tile of an old pass, or one taken back from a worker that was late.
  if (!pass || pass.id !== data.pass || pass.handed.get(data.index)?.port !== port) return;
  pass.handed.delete(data.index);
  if (data.type === 'tile-rendered') {
    tileDone(pass, data.index, new Uint8Array(data.rgba));
  } else {
    // This worker draws the rest here: the tile goes back in line.
    tilesFailed(pass, `a worker could not draw a tile of the view (${data.message})`);
    pass.retry.push(data.index);
  }
  if (nerf.pass === pass) {
    feedTiles(pass, false);
    if (!nerf.running) viewLoop().catch((err) => worker.report(err));
  }
}

// The pool draws no more tiles (the first reason is told on the page); the
// tiles it still holds are drawn here.
function tilesFailed(pass, reason) {
  if (sharing.tilesFailed) return;
  sharing.tilesFailed = reason;
  post({ type: 'radiance-notice', message: `The view is drawn in one worker: ${reason}.` });
  for (const index of pass.handed.keys()) pass.retry.push(index);
  pass.handed.clear();
}

// Every few seconds: a pool worker that has held a tile of the resting pass
// for TILE_TIMEOUT_MS has died or hung, and without this the pass would
// wait for it for ever.
setInterval(() => {
  const pass = nerf.pass;
  if (!pass || !pass.handed.size) return;
  const now = performance.now();
  const late = [...pass.handed].filter(([, held]) => now - held.at > TILE_TIMEOUT_MS).map(([index]) => index);
  if (!late.length) return;
  tilesFailed(pass, `a worker did not answer within ${TILE_TIMEOUT_MS / 1000} s`);
  // After an earlier failure, tilesFailed left the tiles still out alone.
  for (const index of late) if (pass.handed.delete(index)) pass.retry.push(index);
  if (!nerf.running) viewLoop().catch((err) => worker.report(err));
}, 5_000);

// Draws while training is not running (paused, trained, opened): until the
// camera rests and the frame is sharp.
async function viewLoop() {
  if (nerf.viewLooping) return;
  nerf.viewLooping = true;
  try {
    while (!nerf.running && nerf.field && nerf.mode !== 'points') {
      const drew = await withField(() => drawView());
      if (!drew && !cameraMoving()) break;
      await sleep(drew ? 0 : 10);
    }
  } finally {
    nerf.viewLooping = false;
  }
}

// --- training over the pool ----------------------------------------------------
// The primary cuts each CPU training step into shares, its own and one for
// each pool worker; a pool worker gets the field's parameters (and its
// occupancy bits when they changed) with its share over its own channel,
// and sends the gradient back. The primary sums them in share order and
// takes the step: the field is the CPU trainer's with as many gradient
// chunks as workers, bit for bit, so a seed still gives one result. If a
// pool worker fails, the primary trains on alone and the page says why.

// A pool worker that takes longer than this over one share has failed.
const TRACE_TIMEOUT_MS = 60_000;
const sharing = { ports: [], replies: new Map(), field: null, failed: '', step: 0, tilesVersion: -1, tilesFailed: '' };

/** @param {MessagePort} port @param {import('./protocol.js').Tracing} data */
function onTracerReply(port, data) {
  if (data.type === 'tile-rendered' || data.type === 'render-failed') {
    onTileReply(port, data);
    return;
  }
  const waiting = sharing.replies.get(port);
  if (data.type !== 'rays-traced' && data.type !== 'trace-failed') {
    reportUnknown('the primary (from a pool worker)', data);
    return;
  }
  if (!waiting || waiting.step !== data.step) return;
  sharing.replies.delete(port);
  clearTimeout(waiting.timer);
  if (data.type === 'rays-traced') waiting.resolve(data);
  else waiting.reject(new Error(`a pool worker could not trace its share: ${data.message}`));
}

function tracerReply(port, step) {
  return new Promise((resolve, reject) => {
    const timer = setTimeout(() => {
      sharing.replies.delete(port);
      reject(new Error(`a pool worker did not answer within ${TRACE_TIMEOUT_MS / 1000} s`));
    }, TRACE_TIMEOUT_MS);
    sharing.replies.set(port, { step, resolve, reject, timer });
  });
}

// Trains for about `ms`: over the pool on the CPU field, else here alone.
async function trainSlice(ms) {
  const field = nerf.field;
  const ports = sharing.ports;
  if (nerf.backend !== 'cpu' || !ports.length || sharing.failed) return field.train(ms);
  let stepped = false;
  try {
    if (sharing.field !== field) {
      const weights = field.tracer_weights();
      ports.forEach((port, k) => {
        const copy = k === ports.length - 1 ? weights : weights.slice();
        port.postMessage({ type: 'tracer-setup', weights: copy.buffer }, [copy.buffer]);
      });
      sharing.field = field;
    }
    const until = performance.now() + ms;
    do {
      const step = field.share_step(ports.length + 1);
      const id = ++sharing.step;
      const replies = ports.map((port, k) => {
        const reply = tracerReply(port, id);
        const last = k === ports.length - 1;
        const params = last ? step.params : step.params.slice();
        const occupancy = step.occupancy && (last ? step.occupancy : step.occupancy.slice());
        const share = step.shares[k];
        const transfer = [params.buffer, share.buffer, ...(occupancy ? [occupancy.buffer] : [])];
        port.postMessage({ type: 'trace-rays', step: id, params: params.buffer, occupancy: occupancy ? occupancy.buffer : null, rays: step.rays, share: share.buffer }, transfer);
        return reply;
      });
      field.trace_own_share();
      const traced = await Promise.all(replies);
      field.finish_shared_step(traced.map((t) => new Float32Array(t.grads)), traced.map((t) => (t.entries ? new Uint32Array(t.entries) : null)), traced.map((t) => t.squaredError), traced.map((t) => t.samples), traced.map((t) => new Float32Array(t.errors)));
      stepped = true;
    } while (performance.now() < until);
    return field.end_slice();
  } catch (err) {
    if (has_panicked()) throw err;
    sharing.failed = errorText(err);
    for (const waiting of sharing.replies.values()) clearTimeout(waiting.timer);
    sharing.replies.clear();
    field.drop_shared_step();
    if (stepped) return field.end_slice();
    return field.train(ms);
  }
}

async function trainLoop() {
  if (nerf.running) return;
  nerf.running = true;
  nerf.stopReason = '';
  try {
    while (nerf.field && !nerf.paused && nerf.stepsDone < nerf.maxSteps) {
      // The view first: while the camera moves or a frame sharpens, training waits.
      const drew = await withField(() => drawView());
      if (nerf.mode === 'nerf' && (cameraMoving() || nerf.pass)) {
        await sleep(drew ? 0 : 10);
        continue;
      }
      const report = await withField(() => trainSlice(SLICE_MS));
      nerf.stepsDone = report.stepsDone;
      nerf.fieldVersion += 1;
      nerf.mesh = null;
      const now = performance.now();
      nerf.trainedAt = now;
      if (now - nerf.scoredAt > scoreDueMs(nerf.scoreMs) || nerf.stepsDone >= nerf.maxSteps) {
        nerf.psnr = await withField(() => nerf.field.score());
        nerf.scoredAt = performance.now();
        nerf.scoreMs = nerf.scoredAt - now;
      }
      const progress = await withField(() => nerf.field.progress());
      nerf.trainedSeconds = progress.trainedSeconds;
      const workers = nerf.backend === 'cpu' && !sharing.failed ? sharing.ports.length + 1 : 1;
      post({ ...report, type: 'radiance-progress', psnr: nerf.psnr, maxSteps: nerf.maxSteps, trainedSeconds: progress.trainedSeconds, budgetSeconds: nerf.budgetSeconds, curve: progress.curve, workers, sharingFailed: sharing.failed || null });
      if (nerf.stepsDone >= nerf.maxSteps) nerf.stopReason = 'steps';
      else if (progress.stalled) nerf.stopReason = 'plateau';
      else if (progress.trainedSeconds >= nerf.budgetSeconds) nerf.stopReason = 'budget';
      if (nerf.stopReason) break;
      // Let queued messages (camera moves, pause, downloads) in.
      await sleep(0);
    }
  } catch (err) {
    if (has_panicked()) throw err;
    post({ type: 'radiance-failed', message: errorText(err) });
    nerf.running = false;
    return;
  }
  nerf.running = false;
  if (nerf.field && nerf.stopReason) {
    if (nerf.stopReason !== 'steps' || nerf.psnr == null) nerf.psnr = await withField(() => nerf.field.score());
    post({ type: 'radiance-trained', stepsDone: nerf.stepsDone, psnr: nerf.psnr, reason: nerf.stopReason, trainedSeconds: nerf.trainedSeconds });
  } else if (nerf.paused) post({ type: 'radiance-paused', stepsDone: nerf.stepsDone });
  // The field as it stopped, sharp.
  if (nerf.refinedAt < nerf.trainedAt) nerf.refinedKey = '';
  viewLoop().catch((err) => worker.report(err));
}

/**
 * Trains `field` on `backend` for MEASURE_MS (the CPU field after a first
 * untimed slice, in which the pool gets its weights; the GPU's kernels are
 * compiled when it starts, and a software adapter's steps take seconds):
 * its rays a second.
 */
async function timeField(field, backend) {
  nerf.field = field;
  nerf.backend = backend;
  if (backend === 'cpu') await trainSlice(SLICE_MS);
  const report = await trainSlice(MEASURE_MS);
  return report.raysPerSecond;
}

/**
 * The path that trains faster here, by training on each for a few seconds
 * (rays a second: both fit one photo pixel a ray): resolves to the field
 * kept, its backend and a sentence saying why. The other field is freed.
 */
async function fasterField(makeFrom) {
  const gpuField = await Radiance.start(makeFrom(), true);
  const gpuInfo = gpuField.info();
  if (gpuInfo.backend !== 'webgpu') return { field: gpuField, info: gpuInfo, why: '' };
  const gpuRays = await timeField(gpuField, 'webgpu');
  const cpuField = await Radiance.start(makeFrom(), false);
  const cpuRays = await timeField(cpuField, 'cpu');
  const gpuWins = gpuRays > cpuRays;
  (gpuWins ? cpuField : gpuField).free();
  // The pool's tracers hold the CPU field's weights: stale once it is freed.
  if (gpuWins) sharing.field = null;
  const [field, info] = gpuWins ? [gpuField, gpuInfo] : [cpuField, cpuField.info()];
  const rate = (r) => `${Math.round(r).toLocaleString('en')} rays/s`;
  const why = `trains on ${gpuWins ? 'WebGPU' : 'the CPU'}, the faster here: WebGPU${gpuInfo.software ? ' (a software adapter)' : ''} ${rate(gpuRays)}, the CPU ${rate(cpuRays)}, timed for ${MEASURE_MS / 1000} s each`;
  return { field, info, why };
}

/**
 * @param {() => any} makeFrom  the RadianceStart to begin from (called once a field)
 * @param {'webgpu'|'cpu'|'measure'} path  WebGPU where it can take the field, the CPU, or whichever trains faster
 */
async function startField(makeFrom, path, maxSteps) {
  nerf.field = null;
  nerf.fieldVersion += 1;
  sharing.failed = '';
  sharing.tilesFailed = '';
  nerf.mesh = null;
  nerf.pass = null;
  nerf.refinedKey = '';
  nerf.stepsDone = 0;
  nerf.psnr = null;
  // The first score after SCORE_EVERY_MS of training, not of a blank field.
  nerf.scoredAt = performance.now();
  nerf.scoreMs = 0;
  nerf.previewMs = 0;
  nerf.maxSteps = maxSteps;
  nerf.budgetSeconds = TRAIN_BUDGET_S;
  post({ type: 'radiance-starting' });
  let field, info, why = '';
  if (path === 'measure') {
    ({ field, info, why } = await fasterField(makeFrom));
  } else {
    field = await Radiance.start(makeFrom(), path === 'webgpu');
    info = field.info();
  }
  nerf.field = field;
  nerf.backend = info.backend;
  nerf.note = why ? `${why}. ${info.note}` : info.note;
  // The preview before the tiles: a software adapter renders a few thousand rays a second.
  nerf.restPx = info.backend === 'webgpu' ? (info.software ? MOVING_PX : 256) : 160;
  // Nor is a software adapter asked for full-size frames.
  nerf.refine = !(info.backend === 'webgpu' && info.software);
  nerf.trainedSeconds = 0;
  // A measured choice explains itself in the note; the CPU field's own notice would say there is no WebGPU.
  const notice = why ? '' : info.notice;
  post({ type: 'radiance-started', backend: info.backend, note: nerf.note, notice, home: info.home ? Array.from(info.home) : null });
  if (info.backend === 'file') {
    post({ type: 'radiance-trained', stepsDone: 0, psnr: null, opened: true });
    await withField(() => drawView(true));
    viewLoop().catch((err) => worker.report(err));
  } else {
    nerf.paused = false;
    trainLoop().catch((err) => worker.report(err));
  }
}

/**
 * @param {import('./protocol.js').FromCompute} message
 * @param {Transferable[]} [transfer]
 */
function post(message, transfer = []) {
  self.postMessage(message, transfer);
}

function onEngineEvent(event) {
  if (event.type === 'model') {
    const { positions, colors, ...rest } = event;
    post({ type: 'event', event: rest });
    post({ type: 'cloud', positions, colors, frame: event.registered <= 2 }, [positions.buffer, colors.buffer]);
  } else {
    post({ type: 'event', event });
  }
}

function sendPreview() {
  const { positions, colors } = engine.preview();
  post({ type: 'cloud', positions, colors, frame: false }, [positions.buffer, colors.buffer]);
}

// HEIC (Safari) and AVIF: formats the core leaves to the browser (their
// EXIF the core reads from the bytes).
// Returns ImageData, or null when this browser cannot decode the file either.
async function decodeInBrowser(bytes) {
  try {
    const bitmap = await createImageBitmap(new Blob([bytes]));
    const canvas = new OffscreenCanvas(bitmap.width, bitmap.height);
    const context = canvas.getContext('2d');
    context.drawImage(bitmap, 0, 0);
    bitmap.close();
    return context.getImageData(0, 0, canvas.width, canvas.height);
  } catch (_) {
    return null;
  }
}

// Pool role: the primary's shares of the CPU field's steps, on the channel
// the page made (outside the message queue: a share does not wait for photos).
let tracer = null;
let tracerError = '';
let tileRenderer = null;
let tilesError = '';

/** @param {MessagePort} port @param {import('./protocol.js').Tracing} data */
function onTracing(port, data) {
  switch (data.type) {
    case 'tracer-setup':
      // Freed by hand: without weak references the wasm side of a dropped object stays allocated.
      if (tracer) tracer.free();
      tracer = null;
      tracerError = '';
      try {
        tracer = new RayTracer(new Uint8Array(data.weights));
      } catch (err) {
        if (has_panicked()) worker.report(err);
        tracerError = errorText(err);
      }
      break;
    case 'trace-rays':
      try {
        if (!tracer) throw new Error(tracerError || 'no field to trace: the primary has not sent one');
        if (data.occupancy) tracer.set_occupancy(new BigUint64Array(data.occupancy));
        const out = tracer.trace(new Float32Array(data.params), data.rays, new Float32Array(data.share));
        const entries = out.entries ? out.entries.buffer : null;
        port.postMessage({ type: 'rays-traced', step: data.step, grads: out.grads.buffer, entries, squaredError: out.squaredError, samples: out.samples, errors: out.errors.buffer }, [out.grads.buffer, out.errors.buffer, ...(entries ? [entries] : [])]);
      } catch (err) {
        if (has_panicked()) worker.report(err);
        port.postMessage({ type: 'trace-failed', step: data.step, message: errorText(err) });
      }
      break;
    case 'tiles-setup':
      if (tileRenderer) tileRenderer.free();
      tileRenderer = null;
      tilesError = '';
      try {
        tileRenderer = new TileRenderer(new Uint8Array(data.weights), new Float64Array(data.frame));
      } catch (err) {
        if (has_panicked()) worker.report(err);
        tilesError = errorText(err);
      }
      break;
    case 'render-tile':
      try {
        if (!tileRenderer) throw new Error(tilesError || 'no field to draw: the primary has not sent one');
        const rgba = tileRenderer.render_tile(data.eye, data.target, data.fovY, data.width, data.height, data.x, data.y, data.tileWidth, data.tileHeight);
        port.postMessage({ type: 'tile-rendered', pass: data.pass, index: data.index, rgba: rgba.buffer }, [rgba.buffer]);
      } catch (err) {
        if (has_panicked()) worker.report(err);
        port.postMessage({ type: 'render-failed', pass: data.pass, index: data.index, message: errorText(err) });
      }
      break;
    default:
      reportUnknown('a pool worker (from the primary)', data);
  }
}

const worker = serveMessages(async (/** @type {import('./protocol.js').ToCompute} */ message) => {
  if (message.type === 'init') {
    await init();
    engine = new Engine(onEngineEvent);
    // The device's memory plan (web/main.js sends the same to every worker).
    const device = message.device ? engine.fit_device(message.device.memory, message.device.ios, message.device.workers) : null;
    // Sizes the photos' training copies (1024 px where memory allows), from the same memory figure.
    engine.set_device_memory(message.device ? message.device.memory : (self.navigator && self.navigator.deviceMemory) || 0);
    post({ type: 'ready', role: message.role || 'primary', device });
    return;
  }
  if (!engine) throw new Error('the engine is not ready yet');
  switch (message.type) {
    case 'prepare': {
      // Pool role: features for one file, or the bytes back when it cannot
      // be used, so that the primary records the reason.
      const bytes = new Uint8Array(message.bytes);
      let entry = null;
      try {
        if (Engine.browser_decodes(bytes)) {
          const pixels = await decodeInBrowser(bytes);
          if (pixels) entry = engine.prepare_photo_pixels(message.name, pixels.width, pixels.height, new Uint8Array(pixels.data.buffer), bytes);
        } else {
          entry = engine.prepare_file(message.name, bytes);
        }
      } catch (err) {
        if (has_panicked()) throw err;
      }
      if (entry) post({ type: 'prepared', seq: message.seq, name: message.name, entry }, [entry.buffer]);
      else post({ type: 'unprepared', seq: message.seq, name: message.name, bytes: message.bytes }, [message.bytes]);
      break;
    }
    case 'prepare-pixels': {
      // Pool role: a video frame the page sampled, as RGBA.
      let entry = null;
      try {
        entry = engine.prepare_pixels(message.name, message.width, message.height, new Uint8Array(message.rgba));
      } catch (err) {
        if (has_panicked()) throw err;
        post({ type: 'unprepared-frame', seq: message.seq, name: message.name, message: errorText(err) });
        break;
      }
      post({ type: 'prepared', seq: message.seq, name: message.name, entry }, [entry.buffer]);
      break;
    }
    case 'prepare-sample': {
      // Pool role: view `index` of the built-in sample, rendered here.
      const name = `sample view ${message.index + 1}`;
      let entry = null;
      try {
        entry = engine.prepare_sample_view(message.index);
      } catch (err) {
        if (has_panicked()) throw err;
        post({ type: 'unprepared-frame', seq: message.seq, name, message: errorText(err) });
        break;
      }
      post({ type: 'prepared', seq: message.seq, name, entry }, [entry.buffer]);
      break;
    }
    case 'entry': {
      engine.add_entry(new Uint8Array(message.entry));
      if (worker.pending() === 0 || engine.image_count() % 8 === 0) sendPreview();
      post({ type: 'file-done', name: message.name, images: engine.image_count(), rejected: engine.rejected_count(), memory: engine.memory_estimate(message.deviceMemory || 0) });
      break;
    }
    case 'file': {
      const bytes = new Uint8Array(message.bytes);
      if (!engine.add_file(message.name, bytes)) {
        const pixels = await decodeInBrowser(bytes);
        if (pixels) engine.add_photo_pixels(message.name, pixels.width, pixels.height, new Uint8Array(pixels.data.buffer), bytes);
        else engine.reject_file(message.name, bytes);
      }
      // The preview is redrawn once a batch of files is in, not per file.
      if (worker.pending() === 0 || engine.image_count() % 8 === 0) sendPreview();
      post({ type: 'file-done', name: message.name, images: engine.image_count(), rejected: engine.rejected_count(), memory: engine.memory_estimate(message.deviceMemory || 0) });
      break;
    }
    case 'reconstruct': {
      // A new reconstruction replaces the field of the last one.
      nerf.paused = true;
      nerf.field = null;
      nerf.mesh = null;
      let summary;
      try {
        summary = engine.reconstruct(message.videoFrames || 0);
      } catch (err) {
        // Bad input (one photo, nothing overlaps) is a message, not a crash.
        if (has_panicked()) throw err;
        post({ type: 'reconstruct-failed', message: String((err && err.message) || err) });
        break;
      }
      const { positions, colors } = engine.model_cloud();
      post({ type: 'cloud', positions, colors, frame: true }, [positions.buffer, colors.buffer]);
      post({ type: 'reconstructed', summary });
      break;
    }
    // --- the per-pair stage, shared by the primary and the pool ---
    case 'plan-pairs': {
      // Primary: choose the pairs and hand out what the pool needs to match them.
      nerf.paused = true;
      nerf.field = null;
      nerf.mesh = null;
      let total;
      let work = null;
      try {
        total = engine.plan_pairs(message.videoFrames || 0);
        if (message.share && total > 0) work = engine.pair_work();
      } catch (err) {
        if (has_panicked()) throw err;
        post({ type: 'reconstruct-failed', message: errorText(err) });
        break;
      }
      post({ type: 'pairs-planned', run: message.run, total, work }, work ? [work.buffer] : []);
      break;
    }
    case 'load-pairs':
      // Pool: the planned pairs, every image's keypoints and descriptors, once a run.
      engine.load_pair_work(new Uint8Array(message.work));
      break;
    case 'drop-pairs':
      engine.drop_pair_work();
      break;
    case 'match-pairs': {
      // Either role: one batch; the results go back to the page as checked bytes.
      let bytes;
      try {
        bytes = engine.match_pairs(message.start, message.end, (stage, n) => post({ type: 'pair-step', run: message.run, stage, n }));
      } catch (err) {
        if (has_panicked()) throw err;
        post({ type: 'pairs-failed', run: message.run, message: errorText(err) });
        break;
      }
      post({ type: 'pairs-matched', run: message.run, start: message.start, end: message.end, bytes }, [bytes.buffer]);
      break;
    }
    case 'pair-results':
      // Primary: a batch from any worker, kept at its place in the pair list.
      try {
        engine.add_pair_results(new Uint8Array(message.bytes));
      } catch (err) {
        if (has_panicked()) throw err;
        post({ type: 'pairs-failed', run: message.run, message: errorText(err) });
      }
      break;
    case 'reconstruct-planned': {
      let summary;
      try {
        summary = engine.reconstruct_planned();
      } catch (err) {
        if (has_panicked()) throw err;
        post({ type: 'reconstruct-failed', message: errorText(err) });
        break;
      }
      const { positions, colors } = engine.model_cloud();
      post({ type: 'cloud', positions, colors, frame: true }, [positions.buffer, colors.buffer]);
      post({ type: 'reconstructed', summary });
      break;
    }
    case 'radiance-start': {
      try {
        // No step count: training stops on a plateau of the held-out score or its time budget.
        nerf.refineAfterS = message.refineAfter || REFINE_AFTER_S;
        await startField(() => engine.radiance_start(), message.path || 'cpu', message.maxSteps || Infinity);
      } catch (err) {
        if (has_panicked()) throw err;
        post({ type: 'radiance-failed', message: errorText(err) });
      }
      break;
    }
    case 'radiance-pause':
      nerf.paused = true;
      if (!nerf.running) post({ type: 'radiance-paused', stepsDone: nerf.stepsDone });
      break;
    case 'radiance-resume':
      if (nerf.field && nerf.backend !== 'file') {
        nerf.paused = false;
        nerf.maxSteps = Math.max(nerf.maxSteps, nerf.stepsDone + (message.moreSteps || 0));
        if (message.more) {
          // "Train more": judge the plateau afresh, and give it more time.
          await withField(() => nerf.field.train_more());
          nerf.budgetSeconds = nerf.trainedSeconds + TRAIN_MORE_S;
        }
        trainLoop().catch((err) => worker.report(err));
      }
      break;
    case 'view-camera':
      nerf.camera = message.camera;
      nerf.cameraAt = performance.now();
      // Draw at once when training is not going to (paused, trained, opened):
      // moving frames, then the resting one sharpens.
      if (!nerf.running && nerf.field) viewLoop().catch((err) => post({ type: 'radiance-failed', message: errorText(err) }));
      break;
    case 'view-mode':
      nerf.mode = message.mode;
      nerf.shownKey = '';
      nerf.refinedKey = '';
      nerf.pass = null;
      if (nerf.field && nerf.mode !== 'points') {
        try {
          await withField(() => drawView(true));
        } catch (err) {
          if (has_panicked()) throw err;
          post({ type: 'radiance-failed', message: errorText(err), mode: nerf.mode });
        }
        if (!nerf.running) viewLoop().catch((err) => post({ type: 'radiance-failed', message: errorText(err), mode: nerf.mode }));
      }
      break;
    case 'radiance-export': {
      let bytes;
      try {
        if (!nerf.field) throw new Error('there is no radiance field yet: it trains after the reconstruction');
        bytes = await withField(() => nerf.field.export(message.kind));
      } catch (err) {
        if (has_panicked()) throw err;
        post({ type: 'export-failed', kind: message.kind, message: errorText(err) });
        break;
      }
      post({ type: 'export', kind: message.kind, silent: Boolean(message.silent), bytes }, [bytes.buffer]);
      break;
    }
    case 'turntable': {
      let bytes;
      try {
        if (!nerf.field || !nerf.camera) throw new Error('there is no radiance field to turn yet');
        const c = nerf.camera;
        const scale = Math.min(1, (message.longest || nerf.restPx) / Math.max(c.width, c.height));
        const [w, h] = [Math.max(1, Math.round(c.width * scale)), Math.max(1, Math.round(c.height * scale))];
        bytes = await withField(() => nerf.field.turntable(c.eye, c.target, c.fovY, w, h, message.frames || 36, (done, total) => post({ type: 'turntable-progress', done, total })));
      } catch (err) {
        if (has_panicked()) throw err;
        post({ type: 'export-failed', kind: 'turntable', message: errorText(err) });
        break;
      }
      post({ type: 'export', kind: 'turntable', silent: Boolean(message.silent), bytes }, [bytes.buffer]);
      break;
    }
    case 'share': {
      const weights = nerf.field ? await withField(() => nerf.field.export('weights')) : undefined;
      const bytes = engine.export_share(weights, nerf.note || nerf.backend);
      post({ type: 'export', kind: 'share', silent: Boolean(message.silent), bytes }, [bytes.buffer]);
      break;
    }
    case 'open-share': {
      let summary;
      try {
        summary = engine.open_share(message.name, new Uint8Array(message.bytes));
      } catch (err) {
        if (has_panicked()) throw err;
        post({ type: 'open-failed', name: message.name, message: errorText(err) });
        break;
      }
      const { positions, colors } = engine.model_cloud();
      post({ type: 'cloud', positions, colors, frame: true }, [positions.buffer, colors.buffer]);
      post({ type: 'opened', name: message.name, summary });
      if (summary.radiance) {
        try {
          await startField(() => engine.opened_radiance(), 'cpu', 0);
        } catch (err) {
          if (has_panicked()) throw err;
          post({ type: 'radiance-failed', message: errorText(err) });
        }
      }
      break;
    }
    case 'export': {
      const bytes = engine.export(message.kind);
      post({ type: 'export', kind: message.kind, silent: Boolean(message.silent), bytes }, [bytes.buffer]);
      break;
    }
    case 'debug-panic':
      engine.debug_panic();
      break;
    case 'pool-ports':
      // Primary: a channel to each pool worker, for the shared training steps.
      for (const waiting of sharing.replies.values()) clearTimeout(waiting.timer);
      sharing.replies.clear();
      sharing.ports = message.ports;
      sharing.field = null;
      sharing.tilesVersion = -1;
      for (const port of sharing.ports) port.onmessage = ({ data }) => onTracerReply(port, data);
      break;
    case 'tracer-port': {
      // Pool: the primary's end of it (a new primary sends a new one).
      const port = message.port;
      if (tracer) tracer.free();
      if (tileRenderer) tileRenderer.free();
      tracer = null;
      tileRenderer = null;
      port.onmessage = ({ data }) => onTracing(port, data);
      break;
    }
    default:
      // A bug in the page, not in this photo set: say so and go on.
      reportUnknown('the compute worker', message);
  }
});
