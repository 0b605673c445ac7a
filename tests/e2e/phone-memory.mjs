// A one-off measurement, not a test (run by hand; see the issue 22 note):
// the peak memory of the page's renderer (the page and all its workers) for
// a capture of N phone-sized photos (12 MP, 4032 x 3024 JPEGs made in the
// page from the fox photos, enlarged), under the iOS plan (?ios=1: a
// 1280 MiB tab budget). Prints one JSON line: the plan the page logged, the
// peak RSS while the photos come in and while they reconstruct, and times.
//
// INSTANT3D_URL: the served page; PHONE_MEMORY_PHOTOS (default 60);
// PHONE_MEMORY_RECONSTRUCT=0 to stop after the photos are in;
// PHONE_MEMORY_QUERY (default ?nerf=off&ios=1).
//
// Measured once (2026-12-17, Chromium 156 headless, a shared 2-core machine,
// so 2 decoders: the pool's one and the primary; ?ios=1 kept 1600 px there),
// PHONE_MEMORY_RECONSTRUCT=0: 60 photos in after 159 s; the renderer at
// 391 MiB idle, 955 MiB at its peak while the photos came in (this counts the
// page making the 12 MP JPEGs itself), the core's estimate for the
// reconstructing worker 82 MiB. Reconstructing 60 photos of 8k features
// (1770 pairs) would take far longer than 10 minutes on 2 cores, so the
// reconstruction's peak was not measured.

import { execFileSync } from 'node:child_process';
import { readFileSync, readdirSync } from 'node:fs';
import { chromium } from '../../web/node_modules/playwright-core/index.mjs';
import { dataset, status, URL } from './support.mjs';

const COUNT = Number(process.env.PHONE_MEMORY_PHOTOS || 60);
const RECONSTRUCT = process.env.PHONE_MEMORY_RECONSTRUCT !== '0';
const QUERY = process.env.PHONE_MEMORY_QUERY || '?nerf=off&ios=1';

// This run's Chromium is the child of this process; its renderers (the
// page and its workers) are in its session. Other Chromiums on the machine
// (other test runs) are not counted.
/** RSS (MiB) of this run's Chromium renderer processes, summed. */
function rendererMiB() {
  const rows = execFileSync('ps', ['-eo', 'pid=,ppid=,sid=,rss=,args='], { encoding: 'utf8' }).split('\n').map((line) => line.trim().split(/\s+/));
  const browserPid = rows.find((r) => r[1] === String(process.pid) && (r[4] || '').includes('chromium'))?.[0];
  if (!browserPid) return 0;
  return rows.filter((r) => r[2] === browserPid && r.slice(4).join(' ').includes('--type=renderer')).reduce((kib, r) => kib + Number(r[3]), 0) / 1024;
}

const browser = await chromium.launch({
  executablePath: '/usr/bin/chromium', headless: true,
  args: ['--no-sandbox', '--disable-background-networking', '--disable-component-update', '--disable-sync', '--no-first-run'],
});
const peaks = { intake: 0, reconstruct: 0 };
let phase = 'intake';
let page = null;
const t0 = Date.now();
const timer = setInterval(() => { peaks[phase] = Math.max(peaks[phase], rendererMiB()); }, 200);
// Progress for a run that may not finish in time: photos in and the peaks so far.
const progress = setInterval(async () => {
  if (!page) return;
  const d = await page.evaluate(() => ({ ...document.getElementById('status').dataset })).catch(() => ({}));
  console.log(JSON.stringify({ seconds: Math.round((Date.now() - t0) / 1000), phase, images: d.images, stage: d.stage, nowMiB: Math.round(rendererMiB()), peaks: { intake: Math.round(peaks.intake), reconstruct: Math.round(peaks.reconstruct) }, estimateMiB: d.memoryMiB }));
}, 20_000);
try {
  page = await browser.newPage({ viewport: { width: 390, height: 844 } });
  await page.goto(URL + QUERY);
  await page.waitForFunction(() => document.getElementById('status').dataset.stage === 'idle', null, { timeout: 60_000 });
  const idle = rendererMiB();
  const dir = dataset('fox/images');
  const fox = readdirSync(dir).filter((n) => n.endsWith('.jpg')).sort().map((n) => readFileSync(`${dir}/${n}`).toString('base64'));
  const started = Date.now();
  // Make the photos in the page (12 MP JPEGs, as a phone writes them) and
  // hand them to the page as a camera capture would, a few at a time.
  await page.evaluate(async ({ fox, count }) => {
    const canvas = new OffscreenCanvas(3024, 4032);
    const context = canvas.getContext('2d');
    const input = document.getElementById('camera-input');
    for (let i = 0; i < count; i += 4) {
      const batch = new DataTransfer();
      for (let k = i; k < Math.min(count, i + 4); k++) {
        const bytes = Uint8Array.from(atob(fox[k % fox.length]), (c) => c.charCodeAt(0));
        const bitmap = await createImageBitmap(new Blob([bytes], { type: 'image/jpeg' }));
        // 1080 x 1920 enlarged to 3024 wide and cut to 4032 tall (3:4, 12.2 MP).
        const scale = 3024 / bitmap.width;
        context.drawImage(bitmap, 0, (4032 - bitmap.height * scale) / 2, 3024, bitmap.height * scale);
        bitmap.close();
        const blob = await canvas.convertToBlob({ type: 'image/jpeg', quality: 0.9 });
        batch.items.add(new File([blob], `IMG_${String(k + 1).padStart(4, '0')}.jpg`, { type: 'image/jpeg' }));
      }
      input.files = batch.files;
      input.dispatchEvent(new Event('change'));
      // Like a person taking photos: the next ones while these are decoded.
      await new Promise((resolve) => setTimeout(resolve, 200));
    }
  }, { fox, count: COUNT });
  await page.waitForFunction((n) => { const d = document.getElementById('status').dataset; return d.stage === 'ready' && Number(d.images) + Number(d.rejected) >= n; }, COUNT, { timeout: 1_200_000 });
  const intakeSeconds = (Date.now() - started) / 1000;
  let result = {};
  if (RECONSTRUCT) {
    phase = 'reconstruct';
    const t = Date.now();
    await page.click('#reconstruct');
    await page.waitForFunction(() => ['done', 'failed', 'error'].includes(document.getElementById('status').dataset.stage), null, { timeout: 3_000_000 });
    result = { reconstructSeconds: (Date.now() - t) / 1000 };
  }
  const s = await status(page);
  const log = await page.textContent('#log');
  const plan = (log.match(/Fitting [^.]*\./) || ['(no plan note)'])[0];
  console.log(JSON.stringify({ photos: COUNT, query: QUERY, plan, maxSide: s.maxSide, decoders: s.decoders, idleMiB: Math.round(idle), peakIntakeMiB: Math.round(peaks.intake), peakReconstructMiB: Math.round(peaks.reconstruct), estimateMiB: s.memoryMiB, images: s.images, registered: s.registered, stage: s.stage, intakeSeconds, ...result }));
} finally {
  clearInterval(timer);
  clearInterval(progress);
  await browser.close();
}
