// The view worker: owns the canvas (WebGPU, or 2D on the CPU) and the orbit
// camera, and draws at most once per animation frame. It never computes
// anything heavy, so the view turns smoothly while the compute worker
// reconstructs; clouds arrive as flat arrays. Its messages are typed in
// protocol.js.

import init, { App } from './pkg/instant3d.js';
import { serveMessages } from './worker-queue.js';
import { reportUnknown } from './protocol.js';

let app = null;
let frameRequested = false;
// The orbit camera as last reported, so the page hears only of changes
// (the compute worker renders the radiance field and the mesh from it).
let lastCamera = '';
// While the field canvas covers the points (NeRF or mesh view), the camera
// still turns and is reported, but the points are not drawn: on the CPU
// path that drawing took a core from the moving radiance frames.
let covered = false;

function reportCamera() {
  const camera = app.camera_state();
  const key = `${[...camera.eye]}|${[...camera.target]}|${camera.fovY}|${camera.width}|${camera.height}`;
  if (key === lastCamera) return;
  lastCamera = key;
  self.postMessage({ type: 'camera', eye: [...camera.eye], target: [...camera.target], fovY: camera.fovY, width: camera.width, height: camera.height });
}

const worker = serveMessages(async (/** @type {import('./protocol.js').ToView} */ message) => {
  if (message.type === 'init') {
    await init();
    app = await App.create(message.canvas, (event) => self.postMessage({ type: 'event', event }));
    app.resize(message.width, message.height);
    self.postMessage({ type: 'ready', backend: app.backend(), points: app.point_count() });
    requestFrame();
    return;
  }
  if (!app) throw new Error('the view is not ready yet');
  switch (message.type) {
    case 'cloud':
      app.set_cloud(message.positions, message.colors, Boolean(message.frame));
      self.postMessage({ type: 'shown', points: app.point_count() });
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
    case 'look-from':
      app.look_from(new Float32Array(message.eye), new Float32Array(message.target), message.fovY);
      break;
    case 'resize':
      app.resize(message.width, message.height);
      break;
    case 'covered':
      covered = message.covered;
      break;
    default:
      reportUnknown('the view worker', message);
      return;
  }
  requestFrame();
});

function requestFrame() {
  if (frameRequested || !app || worker.stopped) return;
  frameRequested = true;
  const schedule = self.requestAnimationFrame ? self.requestAnimationFrame.bind(self) : (f) => setTimeout(f, 16);
  schedule(() => {
    frameRequested = false;
    try {
      if (!covered) app.render();
      reportCamera();
    } catch (err) {
      worker.report(err);
    }
  });
}
