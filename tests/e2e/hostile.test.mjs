// Issue 20: share files from a stranger, dropped into the page. Each gets a
// message naming what is wrong, within bounded time, and the page keeps
// working: a good share file dropped after them opens. The files in
// tests/e2e/hostile/ are written by the project (`cargo test --test
// hostile_inputs -- --ignored write_fuzz_seeds`), each one damaged as the
// issue found; the browser suite (tests/web.rs) runs the same cases in wasm.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { join } from 'node:path';
import { ROOT, dropFiles, launch, openPage, status } from './support.mjs';

const HOSTILE = join(ROOT, 'tests/e2e/hostile');
const file = (name) => ({ name, mimeType: 'application/octet-stream', buffer: readFileSync(join(HOSTILE, name)) });

// Each file and the words its message must hold.
const CASES = [
  ['table-2-24.instant3d', /table parameters/],
  ['march-step-1e-30.instant3d', /smallest march step/],
  ['samples-u32-max.instant3d', /samples per ray/],
  ['zero-quaternion.instant3d', /quaternion/],
  ['damaged.instant3d', /fresh copy/],
];

test('hostile share files dropped into the page each get a message, and the page keeps working', { timeout: 180_000 }, async () => {
  const browser = await launch({ webgpu: false });
  try {
    const { page, errors } = await openPage(browser);
    assert.equal((await status(page)).stage, 'idle');
    for (const [name, words] of CASES) {
      const started = Date.now();
      await dropFiles(page, '#drop-zone', [file(name)]);
      await page.waitForFunction((n) => [...document.querySelectorAll('#log li')].some((li) => li.textContent.startsWith(`${n}:`)), name, { timeout: 30_000 });
      const line = await page.evaluate((n) => [...document.querySelectorAll('#log li')].find((li) => li.textContent.startsWith(`${n}:`)).textContent, name);
      assert.match(line, words, `${name}: ${line}`);
      assert.doesNotMatch(line, /from the camera/, `${name}: a share file is not told to be copied from the camera`);
      assert.ok(Date.now() - started < 30_000, `${name} took ${Date.now() - started} ms`);
      const state = await status(page);
      assert.notEqual(state.stage, 'error', `${name} stopped the page: ${state.error}`);
    }
    // Still working: the good share file opens, with its field.
    await dropFiles(page, '#drop-zone', [file('good.instant3d')]);
    await page.waitForFunction(() => [...document.querySelectorAll('#log li')].some((li) => li.textContent.startsWith('Opened good.instant3d')), null, { timeout: 60_000 });
    const state = await status(page);
    assert.equal(state.stage, 'done', `after the hostile files: ${state.error}`);
    assert.equal(state.registered, '3');
    assert.deepEqual(errors.filter((e) => !/WebGPU|adapter/i.test(e)), [], 'no uncaught errors in the page or its workers');
  } finally {
    await browser.close();
  }
});
