// The worker that runs the wasm core, so the page never freezes. Messages
// are handled one at a time, in order; frames are drawn at most once per
// animation frame. A panic in Rust is reported to the page, never swallowed.

import init, { App, has_panicked, panic_message } from './pkg/instant3d.js';

let app = null;
const queue = [];
let busy = false;
let frameRequested = false;
let stopped = false;

self.onmessage = ({ data }) => {
  queue.push(data);
  pump();
};

async function pump() {
  if (busy) return;
  busy = true;
  while (queue.length && !stopped) {
    const message = queue.shift();
    try {
      await handle(message);
    } catch (err) {
      report(err);
    }
  }
  busy = false;
}

function report(err) {
  let panicked = false;
  try { panicked = has_panicked(); } catch (_) { /* the module never started */ }
  if (panicked) {
    stopped = true;
    self.postMessage({ type: 'panic', message: panic_message() });
  } else {
    self.postMessage({ type: 'error', message: String((err && err.message) || err) });
  }
}

function requestFrame() {
  if (frameRequested || !app || stopped) return;
  frameRequested = true;
  const schedule = self.requestAnimationFrame ? self.requestAnimationFrame.bind(self) : (f) => setTimeout(f, 16);
  schedule(() => {
    frameRequested = false;
    try {
      app.render();
    } catch (err) {
      report(err);
    }
  });
}

async function handle(message) {
  if (message.type === 'init') {
    await init();
    app = await App.create(message.canvas, (event) => self.postMessage({ type: 'event', event }));
    app.resize(message.width, message.height);
    self.postMessage({ type: 'ready', backend: app.backend(), points: app.point_count() });
    requestFrame();
    return;
  }
  if (!app) throw new Error('the engine is not ready yet');
  switch (message.type) {
    case 'file':
      app.add_file(message.name, new Uint8Array(message.bytes));
      self.postMessage({ type: 'file-done', name: message.name, images: app.image_count(), points: app.point_count() });
      break;
    case 'drag':
      app.drag(message.dx, message.dy, message.pan);
      break;
    case 'wheel':
      app.wheel(message.delta);
      break;
    case 'reset':
      app.reset_view();
      break;
    case 'resize':
      app.resize(message.width, message.height);
      break;
    case 'debug-panic':
      app.debug_panic();
      break;
    default:
      throw new Error(`unknown message ${message.type}`);
  }
  requestFrame();
}
