// The page shell: DOM, files, the worker and pointer input. Everything
// else (decoding, geometry, rendering) is Rust in the worker.

const statusEl = document.getElementById('status');
const noticeEl = document.getElementById('notice');
const logEl = document.getElementById('log');
const canvas = document.getElementById('view');
const dropZone = document.getElementById('drop-zone');

const state = { stage: 'loading', images: 0, rejected: 0, pending: 0, points: 0, backend: '', error: '' };

function setState(changes, text) {
  Object.assign(state, changes);
  for (const [key, value] of Object.entries(state)) statusEl.dataset[key] = String(value);
  if (text !== undefined) statusEl.textContent = text;
}

function log(text, kind = 'good') {
  const item = document.createElement('li');
  item.textContent = text;
  item.className = kind;
  logEl.appendChild(item);
  item.scrollIntoView({ block: 'nearest' });
}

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
  if (state.images === 0) return 'Ready: drop photos to begin';
  const rejected = state.rejected ? `, ${state.rejected} skipped` : '';
  return `${state.images} photo${state.images === 1 ? '' : 's'} loaded${rejected}`;
}

// --- the worker ------------------------------------------------------------

const worker = new Worker(new URL('./worker.js', import.meta.url), { type: 'module' });

function canvasSize() {
  const ratio = window.devicePixelRatio || 1;
  return { width: Math.max(1, Math.round(canvas.clientWidth * ratio)), height: Math.max(1, Math.round(canvas.clientHeight * ratio)) };
}

if (!canvas.transferControlToOffscreen) {
  fail('This browser cannot draw from a worker (no OffscreenCanvas); use a current Chrome, Edge, Firefox or Safari.');
} else {
  const offscreen = canvas.transferControlToOffscreen();
  worker.postMessage({ type: 'init', canvas: offscreen, ...canvasSize() }, [offscreen]);
}

worker.onerror = (event) => fail(`the engine could not start (${event.message || 'worker error'}).`);

worker.onmessage = ({ data }) => {
  switch (data.type) {
    case 'ready':
      setState({ stage: 'idle', backend: data.backend, points: data.points }, idleText());
      break;
    case 'event':
      onCoreEvent(data.event);
      break;
    case 'file-done':
      setState({ pending: state.pending - 1, images: data.images, points: data.points });
      if (state.pending === 0 && state.stage !== 'error') setState({ stage: 'ready' }, idleText());
      break;
    case 'panic':
    case 'error':
      fail(data.message);
      break;
  }
};

function onCoreEvent(event) {
  switch (event.type) {
    case 'backend':
      if (event.backend === 'webgpu') {
        log(`GPU: ${event.adapter}`);
        if (event.software) showNotice('WebGPU is running on a software adapter here, so the GPU steps will be slow.');
      } else {
        showNotice(event.message);
        log('Running on the CPU: this browser offers no WebGPU adapter');
        console.info(`Instant3D: no WebGPU adapter (${event.detail})`);
      }
      break;
    case 'image-decoded':
      log(`${event.name}: ${event.width} × ${event.height}, ${event.features} features`);
      break;
    case 'image-rejected':
      setState({ rejected: state.rejected + 1 });
      log(event.message, 'bad');
      break;
  }
}

// --- files in ----------------------------------------------------------------

async function addFiles(files) {
  const list = [...files].filter((file) => !file.name.startsWith('.'));
  if (list.length === 0) return;
  setState({ stage: 'decoding', pending: state.pending + list.length }, `Reading ${list.length} file${list.length === 1 ? '' : 's'}…`);
  for (const file of list) {
    const name = file.webkitRelativePath || file.name;
    try {
      const bytes = await file.arrayBuffer();
      worker.postMessage({ type: 'file', name, bytes }, [bytes]);
    } catch (err) {
      setState({ pending: state.pending - 1, rejected: state.rejected + 1 });
      log(`${name}: the browser could not read this file (${err.message}).`, 'bad');
    }
  }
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

let last = null;
canvas.addEventListener('pointerdown', (e) => {
  last = { x: e.clientX, y: e.clientY };
  canvas.setPointerCapture(e.pointerId);
});
canvas.addEventListener('pointermove', (e) => {
  if (!last) return;
  const pan = e.shiftKey || (e.buttons & 2) !== 0 || (e.buttons & 4) !== 0;
  worker.postMessage({ type: 'drag', dx: e.clientX - last.x, dy: e.clientY - last.y, pan });
  last = { x: e.clientX, y: e.clientY };
});
for (const type of ['pointerup', 'pointercancel']) canvas.addEventListener(type, () => { last = null; });
canvas.addEventListener('wheel', (e) => { e.preventDefault(); worker.postMessage({ type: 'wheel', delta: e.deltaY }); }, { passive: false });
canvas.addEventListener('dblclick', () => worker.postMessage({ type: 'reset' }));
canvas.addEventListener('contextmenu', (e) => e.preventDefault());
new ResizeObserver(() => worker.postMessage({ type: 'resize', ...canvasSize() })).observe(canvas);

// For automation and bug reports: state and a deliberate panic.
window.instant3d = { state, debugPanic: () => worker.postMessage({ type: 'debug-panic' }) };
