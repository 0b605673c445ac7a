// `cargo xtask bench page`: the page's wall time on the temple-ring photos in
// headless Chromium (CPU path, the pool of feature workers on this
// machine's cores), from choosing the files to a finished model. Prints one
// JSON line; not part of the test suite (timings are not tests).

import { readFileSync, readdirSync } from 'node:fs';
import { dataset, launch, openPage, saveScreenshot, status } from './support.mjs';

const dir = dataset('temple-ring');
const files = readdirSync(dir).filter((n) => n.endsWith('.png')).sort()
  .map((name) => ({ name, mimeType: 'image/png', buffer: readFileSync(`${dir}/${name}`) }));
const browser = await launch({ webgpu: process.env.INSTANT3D_BENCH_WEBGPU === '1' });
try {
  const { page } = await openPage(browser);
  const started = Date.now();
  await page.setInputFiles('#file-input', files);
  await page.waitForFunction(() => document.getElementById('status').dataset.stage === 'ready', null, { timeout: 1_800_000 });
  const decoded = Date.now();
  await page.click('#reconstruct');
  await page.waitForFunction(() => ['done', 'failed', 'error'].includes(document.getElementById('status').dataset.stage), null, { timeout: 3_600_000 });
  const done = Date.now();
  const state = await status(page);
  saveScreenshot('bench-temple-ring.png', await page.screenshot());
  console.log(JSON.stringify({
    dataset: 'temple-ring', images: Number(state.images), registered: Number(state.registered), stage: state.stage, error: state.error,
    seconds_features: (decoded - started) / 1000, seconds_reconstruct: (done - decoded) / 1000, seconds_total: (done - started) / 1000,
  }));
} finally {
  await browser.close();
}
