// The page end to end in headless Chromium, with WebGPU (SwiftShader) and
// without it (CPU fallback): photos go in through the file input, the
// worker reports their decoded sizes, a junk file gets its message while
// the photos still load, and the canvas shows them.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { basename } from 'node:path';
import { dataset, decodePng, dropFiles, imageStats, launch, openPage, pixelDifference, saveScreenshot, status } from './support.mjs';

// Playwright takes either paths or buffers in one call, not both.
const fileFrom = (path, mimeType) => ({ name: basename(path), mimeType, buffer: readFileSync(path) });

for (const webgpu of [true, false]) {
  const mode = webgpu ? 'with WebGPU' : 'without WebGPU';

  test(`page ${mode}: photos decode in the worker and the canvas draws them`, async () => {
    const browser = await launch({ webgpu });
    try {
      const { page, errors } = await openPage(browser);
      let state = await status(page);
      assert.equal(state.stage, 'idle', `engine failed to start: ${state.error}`);
      assert.equal(state.backend, webgpu ? 'webgpu' : 'cpu');
      if (!webgpu) {
        const notice = await page.textContent('#notice');
        assert.match(notice, /WebGPU is not available/, 'the page says in plain words that WebGPU is missing');
      }
      const before = Number(state.points);

      await page.setInputFiles('#file-input', [
        fileFrom(dataset('temple-ring/templeR0001.png'), 'image/png'),
        { name: 'notes.txt', mimeType: 'text/plain', buffer: Buffer.from('not a photo') },
        fileFrom(dataset('fox/images/0001.jpg'), 'image/jpeg'),
      ]);
      await page.waitForFunction(() => document.getElementById('status').dataset.stage === 'ready', null, { timeout: 60_000 });
      state = await status(page);
      assert.equal(state.images, '2', 'both photos are accepted');
      assert.equal(state.rejected, '1', 'the text file is rejected');
      assert.ok(Number(state.points) > before + 2 * 1000, `the photos add points to the view (${before} -> ${state.points})`);

      const log = await page.textContent('#log');
      assert.match(log, /templeR0001\.png: 640 × 480, \d{3,} features/);
      assert.match(log, /0001\.jpg: 1080 × 1920/);
      assert.match(log, /notes\.txt: .*not a photo Instant3D can read/);

      // Turn the view a little, as a person would, then look at it.
      const box = await page.locator('#view').boundingBox();
      await page.mouse.move(box.x + box.width / 2, box.y + box.height / 2);
      await page.mouse.down();
      await page.mouse.move(box.x + box.width / 2 + 60, box.y + box.height / 2 + 10, { steps: 5 });
      await page.mouse.up();
      await page.waitForTimeout(500);

      const shot = await page.screenshot();
      const file = saveScreenshot(`page-${webgpu ? 'webgpu' : 'cpu'}.png`, shot);
      const canvasShot = decodePng(await page.locator('#view').screenshot());
      const stats = imageStats(canvasShot);
      assert.ok(stats.nonBackground > 0.03 && stats.colours > 200,
        `the canvas is not blank (${(stats.nonBackground * 100).toFixed(1)} % drawn, ${stats.colours} colours; see ${file})`);
      assert.deepEqual(errors, [], 'no errors in the console');
    } finally {
      await browser.close();
    }
  });

  test(`page ${mode}: dropped photos load, and the orbit view turns, zooms and resets`, async () => {
    const browser = await launch({ webgpu });
    try {
      const { page, errors } = await openPage(browser);
      await dropFiles(page, '#drop-zone', [
        fileFrom(dataset('temple-ring/templeR0002.png'), 'image/png'),
        fileFrom(dataset('temple-ring/templeR0003.png'), 'image/png'),
      ]);
      await page.waitForFunction(() => document.getElementById('status').dataset.stage === 'ready', null, { timeout: 60_000 });
      assert.equal((await status(page)).images, '2');

      const view = page.locator('#view');
      const settle = () => page.waitForTimeout(400);
      await settle();
      const home = decodePng(await view.screenshot());
      const box = await view.boundingBox();
      const [cx, cy] = [box.x + box.width / 2, box.y + box.height / 2];
      await page.mouse.move(cx, cy);
      await page.mouse.down();
      await page.mouse.move(cx + 120, cy + 30, { steps: 6 });
      await page.mouse.up();
      await settle();
      const turned = decodePng(await view.screenshot());
      await page.mouse.wheel(0, 400);
      await settle();
      const zoomed = decodePng(await view.screenshot());
      await page.keyboard.down('Shift');
      await page.mouse.move(cx, cy);
      await page.mouse.down();
      await page.mouse.move(cx + 50, cy, { steps: 3 });
      await page.mouse.up();
      await page.keyboard.up('Shift');
      await settle();
      const panned = decodePng(await view.screenshot());
      await view.dblclick();
      await settle();
      const reset = decodePng(await view.screenshot());
      saveScreenshot(`orbit-${webgpu ? 'webgpu' : 'cpu'}.png`, await page.screenshot());

      // Each move changes much of the picture; the reset restores the first one.
      assert.ok(pixelDifference(home, turned) > 0.01, 'dragging turns the view');
      assert.ok(pixelDifference(turned, zoomed) > 0.01, 'the wheel zooms');
      assert.ok(pixelDifference(zoomed, panned) > 0.01, 'shift-drag pans');
      assert.ok(pixelDifference(home, reset) < 0.001, `double-click resets the view (${pixelDifference(home, reset)})`);
      assert.deepEqual(errors, [], 'no errors in the console');
    } finally {
      await browser.close();
    }
  });
}

test('a WebP Chromium made is decoded (by the core since issue 22), an undecodable HEIC is told to export JPEG', async () => {
  const browser = await launch({ webgpu: false });
  try {
    const { page, errors } = await openPage(browser);
    // Chromium encodes WebP itself; HEIC it cannot decode on Linux, which is
    // the case a person on such a browser meets.
    const webp = await page.evaluate(async () => {
      const canvas = new OffscreenCanvas(64, 48);
      const context = canvas.getContext('2d');
      const gradient = context.createLinearGradient(0, 0, 64, 48);
      gradient.addColorStop(0, '#f00');
      gradient.addColorStop(1, '#00f');
      context.fillStyle = gradient;
      context.fillRect(0, 0, 64, 48);
      const blob = await canvas.convertToBlob({ type: 'image/webp' });
      return [...new Uint8Array(await blob.arrayBuffer())];
    });
    const heic = Buffer.concat([Buffer.from([0, 0, 0, 24]), Buffer.from('ftypheic\0\0\0\0mif1heic', 'latin1'), Buffer.alloc(64)]);
    await dropFiles(page, '#drop-zone', [
      { name: 'gradient.webp', mimeType: 'image/webp', buffer: Buffer.from(webp) },
      { name: 'IMG_0042.HEIC', mimeType: 'image/heic', buffer: heic },
    ]);
    await page.waitForFunction(() => document.getElementById('status').dataset.stage === 'ready', null, { timeout: 30_000 });
    const state = await status(page);
    assert.equal(state.images, '1', 'the WebP is accepted');
    assert.equal(state.rejected, '1', 'the HEIC is not');
    const log = await page.textContent('#log');
    assert.match(log, /gradient\.webp: 64 × 48/);
    assert.match(log, /IMG_0042\.HEIC: HEIC\/AVIF is not supported\. Export the photo as JPEG/);
    saveScreenshot('formats-cpu.png', await page.screenshot());
    assert.deepEqual(errors, [], 'no errors in the console');
  } finally {
    await browser.close();
  }
});

test('a 50-megapixel photo is taken in at working size, with its memory estimated', { timeout: 300_000 }, async () => {
  const browser = await launch({ webgpu: false });
  try {
    const { page, errors } = await openPage(browser);
    // 8660 x 5773 (50.0 MP), a JPEG with texture, made by the browser itself.
    const jpeg = await page.evaluate(async () => {
      const canvas = new OffscreenCanvas(8660, 5773);
      const context = canvas.getContext('2d');
      context.fillStyle = '#7a8a9a';
      context.fillRect(0, 0, canvas.width, canvas.height);
      let seed = 7;
      const random = () => ((seed = (seed * 1103515245 + 12345) % 2147483648) / 2147483648);
      for (let i = 0; i < 3000; i++) {
        context.fillStyle = `hsl(${Math.floor(random() * 360)}, 60%, ${Math.floor(20 + random() * 60)}%)`;
        context.beginPath();
        context.arc(random() * canvas.width, random() * canvas.height, 20 + random() * 120, 0, Math.PI * 2);
        context.fill();
      }
      const blob = await canvas.convertToBlob({ type: 'image/jpeg', quality: 0.85 });
      return [...new Uint8Array(await blob.arrayBuffer())];
    });
    const started = Date.now();
    await page.setInputFiles('#file-input', [{ name: 'huge.jpg', mimeType: 'image/jpeg', buffer: Buffer.from(jpeg) }]);
    await page.waitForFunction(() => ['ready', 'error'].includes(document.getElementById('status').dataset.stage), null, { timeout: 240_000 });
    const state = await status(page);
    assert.equal(state.stage, 'ready', state.error);
    assert.equal(state.images, '1');
    const log = await page.textContent('#log');
    const features = Number((log.match(/huge\.jpg: 8660 × 5773, (\d+) features/) || [])[1]);
    assert.ok(features > 1000, `the photo is described at working size (${log.slice(-200)})`);
    // The estimate counts the full-size decode and stays far from the limits for one photo.
    assert.ok(Number(state.memoryMiB) > 0 && Number(state.memoryMiB) < 1024, `estimate ${state.memoryMiB} MiB`);
    console.log(`50 MP JPEG (${jpeg.length} bytes) taken in with ${features} features in ${((Date.now() - started) / 1000).toFixed(1)} s`);
    saveScreenshot('huge-photo-cpu.png', await page.screenshot());
    assert.deepEqual(errors, [], 'no errors in the console');
  } finally {
    await browser.close();
  }
});

test('a panic in the core is shown on the page, and the engine is restarted, not left hung', async () => {
  const browser = await launch({ webgpu: false });
  try {
    const { page } = await openPage(browser);
    await page.evaluate(() => window.instant3d.debugPanic());
    await page.waitForFunction(() => /restarted/.test(document.getElementById('notice').textContent), null, { timeout: 30_000 });
    assert.match(await page.textContent('#notice'), /engine stopped \(.*debug_panic was called.*\) and was restarted/s);
    await page.waitForFunction(() => document.getElementById('status').dataset.stage === 'idle', null, { timeout: 60_000 });
    saveScreenshot('page-panic.png', await page.screenshot());
  } finally {
    await browser.close();
  }
});

test('a message of a type no worker knows is reported on the page, and the work goes on', async () => {
  const browser = await launch({ webgpu: false });
  try {
    const { page, errors } = await openPage(browser);
    await page.evaluate(() => {
      window.instant3d.debugMessage('compute', { type: 'no-such-message' });
      window.instant3d.debugMessage('view', { type: 'nor-this-one' });
    });
    await page.waitForFunction(() => (document.getElementById('log').textContent.match(/unknown type/g) || []).length >= 2, null, { timeout: 30_000 });
    const log = await page.textContent('#log');
    assert.match(log, /the compute worker got a message of unknown type "no-such-message"/);
    assert.match(log, /the view worker got a message of unknown type "nor-this-one"/);
    // Neither worker stopped: the engine was not restarted, and photos still load.
    assert.doesNotMatch(await page.textContent('#notice'), /restarted/);
    await page.setInputFiles('#file-input', [fileFrom(dataset('temple-ring/templeR0001.png'), 'image/png')]);
    await page.waitForFunction(() => document.getElementById('status').dataset.stage === 'ready', null, { timeout: 60_000 });
    assert.equal((await status(page)).images, '1');
    assert.deepEqual(errors.filter((e) => !/unknown type/.test(e)), [], 'no other errors in the console');
  } finally {
    await browser.close();
  }
});
