// What both workers share: one message at a time, in order, and errors
// reported to the page. A panic in Rust stops the worker and says so; it is
// never swallowed.

import { has_panicked, panic_message } from './pkg/instant3d.js';

export function serveMessages(handle) {
  const queue = [];
  let busy = false;
  const state = { stopped: false, pending: () => queue.length };

  function report(err) {
    let panicked = false;
    try { panicked = has_panicked(); } catch (_) { /* the module never started */ }
    if (panicked) {
      state.stopped = true;
      self.postMessage({ type: 'panic', message: panic_message() });
    } else {
      self.postMessage({ type: 'error', message: String((err && err.message) || err) });
    }
  }

  async function pump() {
    if (busy) return;
    busy = true;
    while (queue.length && !state.stopped) {
      const message = queue.shift();
      try {
        await handle(message);
      } catch (err) {
        report(err);
      }
    }
    busy = false;
  }

  self.onmessage = ({ data }) => {
    queue.push(data);
    pump();
  };
  state.report = report;
  return state;
}
