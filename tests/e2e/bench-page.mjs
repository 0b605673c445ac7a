// `cargo xtask bench page [--only temple-ring|fox|sample] [--pairs primary]`:
// the page's own wall time on a dataset in headless Chromium (CPU path, the
// pool of workers on this machine's cores), from choosing the files to a
// finished model, with the time of each stage as the status shows it, the
// registered count, and a digest of the PLY and the COLMAP model so two
// runs (the per-pair stage in the pool, or in the primary alone with
// `--pairs primary`) can be compared. Prints one JSON line per dataset and
// saves a screenshot and the COLMAP model (target/bench/page/NAME/model.zip);
// not part of the test suite (timings are not tests).
//
// INSTANT3D_BENCH_DATASETS: comma-separated datasets (default temple-ring);
// INSTANT3D_BENCH_QUERY: the page's query string (default ?nerf=off);
// INSTANT3D_BENCH_NERF_MINUTES: with ?nerf=cpu, let the field train this
// many minutes after SfM and report the held-out PSNR along the way
// (`cargo xtask bench page --nerf --minutes N`).

import { mkdirSync, readFileSync, readdirSync, writeFileSync } from 'node:fs';
import { join } from 'node:path';
import { ROOT, dataset, dragFrameRate, launch, openPage, saveScreenshot, status } from './support.mjs';

const DATASETS = {
  'temple-ring': { dir: 'temple-ring', ext: '.png', mimeType: 'image/png' },
  fox: { dir: 'fox/images', ext: '.jpg', mimeType: 'image/jpeg' },
  sample: null,
};

const names = (process.env.INSTANT3D_BENCH_DATASETS || 'temple-ring').split(',').filter(Boolean);
const query = process.env.INSTANT3D_BENCH_QUERY || '?nerf=off';
const nerfMinutes = Number(process.env.INSTANT3D_BENCH_NERF_MINUTES) || 0;

// Follows the radiance field for `minutes` from its start: the held-out
// PSNR at 2, 5 and 10 minutes (those within), at 5 minutes after the click
// that started the run (`clicked`, a Date.now(): what a visitor waits,
// SfM included), the last, and how it ended; then a screenshot of the NeRF
// view once the resting frame is sharp.
async function followField(page, name, minutes, clicked) {
  await page.waitForFunction(() => ['training', 'trained', 'failed'].includes(document.getElementById('status').dataset.nerf), null, { timeout: 600_000 });
  const started = Date.now();
  const marks = [2, 5, 10].filter((m) => m <= minutes).map((m) => ({ key: `${m}min`, at: m * 60_000 }));
  const afterClick = 5 * 60_000 - (started - clicked);
  if (afterClick > 0 && afterClick <= minutes * 60_000) marks.push({ key: '5min_after_click', at: afterClick });
  marks.sort((a, b) => a.at - b.at);
  marks.push({ key: `${minutes}min`, at: minutes * 60_000 });
  const psnr = {};
  const read = async () => status(page);
  for (const mark of marks) {
    while (Date.now() - started < mark.at) {
      const s = await read();
      if (['trained', 'failed'].includes(s.nerf)) break;
      await page.waitForTimeout(2000);
    }
    const s = await read();
    psnr[mark.key] = s.nerfPsnr ? Number(s.nerfPsnr) : null;
    if (['trained', 'failed'].includes(s.nerf)) break;
  }
  let s = await read();
  if (s.nerf === 'training') {
    await page.click('#radiance-pause');
    await page.waitForFunction(() => ['paused', 'trained', 'failed'].includes(document.getElementById('status').dataset.nerf), null, { timeout: 120_000 });
  }
  s = await read();
  const refinedBefore = s.refined || '';
  // The resting frame sharpens tile by tile once training stops (a page
  // from before the tiles, for a comparison, shows its last frame).
  const tiles = await page.evaluate(() => Boolean(document.getElementById('radiance-curve')));
  if (tiles) await page.waitForFunction((before) => (document.getElementById('status').dataset.refined || '') !== before || document.getElementById('status').dataset.nerf === 'failed', refinedBefore, { timeout: 300_000 }).catch(() => {});
  else await page.waitForTimeout(3000);
  s = await read();
  const shot = saveScreenshot(`bench-page-nerf-${name}.png`, await page.locator('#field-view').screenshot());
  // The trained field's frame rate while the camera moves (the journey
  // checks it on a young field): the same drag, about 2 s.
  const { fps, moved } = await dragFrameRate(page);
  const movingFps = Number(fps.toFixed(1));
  const log = await page.evaluate(() => [...document.querySelectorAll('#log li')].map((li) => li.textContent).filter((t) => t.startsWith('Radiance field')));
  return {
    nerf_state: s.nerf, nerf_stop: s.nerfStop || null, nerf_steps: Number(s.nerfSteps), nerf_psnr: psnr, nerf_final_psnr: s.nerfPsnr ? Number(s.nerfPsnr) : null,
    nerf_seconds: (Date.now() - started) / 1000, nerf_refined: s.refined || null, nerf_samples_per_second: Number(s.nerfSamplesPerSecond), nerf_log: log, nerf_screenshot: shot,
    nerf_moving_fps: movingFps, nerf_moving_frame: moved.frame || null, nerf_moving_frame_ms: moved.frameMs ? Number(moved.frameMs) : null,
  };
}
for (const name of names) {
  if (!(name in DATASETS)) throw new Error(`unknown bench dataset ${name}: one of ${Object.keys(DATASETS).join(', ')}`);
}

// Records when each stage is first shown, and the largest count it reached.
function watchStages() {
  const status = document.getElementById('status');
  window.__stages = [];
  const seen = () => {
    const stage = status.dataset.stage;
    const last = window.__stages[window.__stages.length - 1];
    if (!last || last.stage !== stage) window.__stages.push({ stage, at: performance.now() });
  };
  new MutationObserver(seen).observe(status, { attributes: true, attributeFilter: ['data-stage'] });
  seen();
}

// Seconds per stage: from its first showing to the first showing of a stage
// that comes after it; registration and bundle adjustment alternate, so they
// are summed over their spells.
function stageSeconds(stages, end) {
  const out = {};
  for (let i = 0; i < stages.length; i++) {
    const next = i + 1 < stages.length ? stages[i + 1].at : end;
    out[stages[i].stage] = (out[stages[i].stage] || 0) + (next - stages[i].at) / 1000;
  }
  for (const key of Object.keys(out)) out[key] = Number(out[key].toFixed(1));
  return out;
}

const browser = await launch({ webgpu: process.env.INSTANT3D_BENCH_WEBGPU === '1' });
try {
  for (const name of names) {
    const { page, errors } = await openPage(browser, query);
    await page.evaluate(watchStages);
    const started = Date.now();
    const spec = DATASETS[name];
    let images = 0;
    if (spec) {
      const dir = dataset(spec.dir);
      const files = readdirSync(dir).filter((n) => n.toLowerCase().endsWith(spec.ext)).sort()
        .map((file) => ({ name: file, mimeType: spec.mimeType, buffer: readFileSync(`${dir}/${file}`) }));
      images = files.length;
      await page.setInputFiles('#file-input', files);
      await page.waitForFunction(() => ['ready', 'error'].includes(document.getElementById('status').dataset.stage), null, { timeout: 3_600_000 });
      await page.click('#reconstruct');
    } else {
      await page.click('#sample');
    }
    await page.waitForFunction(() => ['done', 'failed', 'error'].includes(document.getElementById('status').dataset.stage), null, { timeout: 3_600_000 });
    const done = Date.now();
    const end = await page.evaluate(() => performance.now());
    const stages = await page.evaluate(() => window.__stages);
    const state = await status(page);
    await page.waitForTimeout(800);
    const shot = saveScreenshot(`bench-page-${name}${query.includes('pairs=primary') ? '-primary' : ''}.png`, await page.screenshot());
    let ply = null;
    let colmap = null;
    let report = null;
    if (state.stage === 'done') {
      const hash = (kind) => page.evaluate(async (kind) => {
        const bytes = await window.instant3d.exportFile(kind);
        const sum = new Uint8Array(await crypto.subtle.digest('SHA-256', bytes));
        return Array.from(sum.slice(0, 8), (b) => b.toString(16).padStart(2, '0')).join('');
      }, kind);
      ply = await hash('ply');
      colmap = await hash('colmap');
      report = JSON.parse(await page.evaluate(async () => new TextDecoder().decode(await window.instant3d.exportFile('report'))));
      // The COLMAP model as the page's download gives it, for `instant3d eval-sfm` after unzipping.
      const zip = await page.evaluate(async () => btoa(Array.from(await window.instant3d.exportFile('colmap'), (b) => String.fromCharCode(b)).join('')));
      const out = join(ROOT, 'target/bench/page', `${name}${query.includes('pairs=primary') ? '-primary' : ''}`);
      mkdirSync(out, { recursive: true });
      writeFileSync(join(out, 'model.zip'), Buffer.from(zip, 'base64'));
    }
    const field = state.stage === 'done' && nerfMinutes > 0 ? await followField(page, name, nerfMinutes, started) : {};
    console.log(JSON.stringify({
      dataset: name, query, images: Number(state.images) || images, registered: Number(state.registered), points: report && report.points,
      models: report && report.models, stage: state.stage, error: state.error,
      seconds_total: (done - started) / 1000, seconds_per_stage: stageSeconds(stages, end),
      ply_sha256: ply, colmap_sha256: colmap, unregistered: report && report.unregistered.map((u) => `${u.image}: ${u.reason}`),
      console_errors: errors, screenshot: shot, ...field,
    }));
    await page.close();
  }
} finally {
  await browser.close();
}
