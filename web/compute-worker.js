// The compute worker, in one of two roles. The primary holds the session:
// photos in, the reconstruction and the exports; long calls block only this
// worker, and progress and the growing model are posted as they happen (the
// page forwards clouds to the view worker). Pool workers only decode photos
// (here, or by the browser for HEIC/AVIF/WebP) and find their features, so
// the per-image stage runs on every core; their results go to the primary.

import init, { Engine, has_panicked } from './pkg/instant3d.js';
import { serveMessages } from './worker-queue.js';

let engine = null;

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

const worker = serveMessages(async (message) => {
  if (message.type === 'init') {
    await init();
    engine = new Engine(onEngineEvent);
    post({ type: 'ready', role: message.role || 'primary' });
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
          if (pixels) entry = engine.prepare_pixels(message.name, pixels.width, pixels.height, new Uint8Array(pixels.data.buffer));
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
    case 'entry': {
      engine.add_entry(new Uint8Array(message.entry));
      if (worker.pending() === 0 || engine.image_count() % 8 === 0) sendPreview();
      post({ type: 'file-done', name: message.name, images: engine.image_count(), rejected: engine.rejected_count() });
      break;
    }
    case 'file': {
      const bytes = new Uint8Array(message.bytes);
      if (!engine.add_file(message.name, bytes)) {
        const pixels = await decodeInBrowser(bytes);
        if (pixels) engine.add_pixels(message.name, pixels.width, pixels.height, new Uint8Array(pixels.data.buffer));
        else engine.reject_file(message.name, bytes);
      }
      // The preview is redrawn once a batch of files is in, not per file.
      if (worker.pending() === 0 || engine.image_count() % 8 === 0) sendPreview();
      post({ type: 'file-done', name: message.name, images: engine.image_count(), rejected: engine.rejected_count() });
      break;
    }
    case 'sample': {
      engine.add_sample();
      sendPreview();
      post({ type: 'sample-done', start: Boolean(message.start), images: engine.image_count(), rejected: engine.rejected_count() });
      break;
    }
    case 'reconstruct': {
      let summary;
      try {
        summary = engine.reconstruct();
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
    case 'export': {
      const bytes = engine.export(message.kind);
      post({ type: 'export', kind: message.kind, silent: Boolean(message.silent), bytes }, [bytes.buffer]);
      break;
    }
    case 'debug-panic':
      engine.debug_panic();
      break;
    default:
      throw new Error(`unknown compute message ${message.type}`);
  }
});
