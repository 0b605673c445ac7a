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

// HEIC (Safari), AVIF and WebP: formats the core leaves to the browser.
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
    case 'file': {
      const bytes = new Uint8Array(message.bytes);
      if (!app.add_file(message.name, bytes)) {
        const pixels = await decodeInBrowser(bytes);
        if (pixels) app.add_pixels(message.name, pixels.width, pixels.height, new Uint8Array(pixels.data.buffer));
        else app.reject_file(message.name, bytes);
      }
      self.postMessage({ type: 'file-done', name: message.name, images: app.image_count(), points: app.point_count() });
      break;
    }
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
