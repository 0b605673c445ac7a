// The whole journey as a person makes it, in headless Chromium with WebGPU
// (SwiftShader) and without: the sample button runs the pipeline to a model
// whose points and camera frusta the view shows; bad input (junk files, a
// single photo) gets its message while the good photos still reconstruct;
// the downloads hold real models. Screenshots land in target/e2e-screenshots.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { dataset, decodePng, dragFrameRate, launch, openPage, saveScreenshot, status } from './support.mjs';

const waitForStage = (page, stages, timeout) =>
  page.waitForFunction((stages) => stages.includes(document.getElementById('status').dataset.stage), stages, { timeout });

/** Pixels of a canvas shot that differ from the view's background (24, 28, 36). */
function litPixels({ width, height, pixels }) {
  let lit = 0;
  for (let i = 0; i < width * height; i++) {
    const d = Math.abs(pixels[i * 4] - 24) + Math.abs(pixels[i * 4 + 1] - 28) + Math.abs(pixels[i * 4 + 2] - 36);
    if (d > 40) lit++;
  }
  return lit / (width * height);
}

const waitForNerf = (page, timeout) =>
  page.waitForFunction(() => ['trained', 'failed'].includes(document.getElementById('status').dataset.nerf), null, { timeout });

/** Pixels of the frustum orange (255, 160, 40) and of anything not background in a canvas shot. */
function frustumPixels({ width, height, pixels }) {
  let orange = 0;
  for (let i = 0; i < width * height; i++) {
    const [r, g, b] = [pixels[i * 4], pixels[i * 4 + 1], pixels[i * 4 + 2]];
    if (r > 230 && g > 130 && g < 190 && b < 80) orange++;
  }
  return orange;
}

for (const webgpu of [true, false]) {
  const mode = webgpu ? 'with WebGPU' : 'without WebGPU';

  test(`journey ${mode}: the sample button reconstructs, the view shows points and frusta, a radiance field trains, downloads work`, { timeout: 900_000 }, async () => {
    const browser = await launch({ webgpu });
    const started = Date.now();
    // Where the time goes, for the suite's budget: each phase's end, in seconds from the start.
    const phase = (what) => console.log(`journey ${mode}: ${what} at ${((Date.now() - started) / 1000).toFixed(1)} s`);
    try {
      // With WebGPU the page times both paths for a few seconds (the GPU
      // field trains on SwiftShader meanwhile) and keeps the faster, which
      // its log names with both rates. The CPU journey checks the full-size
      // resting view once, after training (?refineAfter past the training:
      // one sharpened mid-way cost 30 s more).
      const { page, errors } = await openPage(browser, '?nerfSteps=40&refineAfter=600');
      assert.equal((await status(page)).stage, 'idle');
      assert.ok(await page.isDisabled('#reconstruct'), 'nothing to reconstruct yet');
      await page.click('#sample');
      // The model grows while it registers: catch it part way.
      await page.waitForFunction(() => Number(document.getElementById('status').dataset.registered) >= 3, null, { timeout: 300_000 });
      phase('3 registered');
      await waitForStage(page, ['done', 'error', 'failed'], 300_000);
      phase('reconstructed');
      const state = await status(page);
      assert.equal(state.stage, 'done', `the sample failed: ${state.error}`);
      assert.equal(state.images, '32');
      assert.ok(Number(state.registered) >= 29, `${state.registered} of 32 sample views registered`);
      assert.match(await page.textContent('#status'), /Done: \d+ of 32 photos placed, \d+ points/);
      await page.waitForTimeout(600);
      const file = saveScreenshot(`journey-sample-${webgpu ? 'webgpu' : 'cpu'}.png`, await page.screenshot());
      const canvasShot = decodePng(await page.locator('#view').screenshot());
      assert.ok(frustumPixels(canvasShot) > 300, `camera frusta are drawn (see ${file})`);
      assert.ok(Number(state.points) > 2000, `the view holds the model's points and frusta (${state.points})`);

      assert.ok(await page.isVisible('#downloads'));
      const sizes = {};
      for (const kind of ['colmap', 'ply', 'glb', 'transforms', 'report']) sizes[kind] = await page.evaluate((k) => window.instant3d.exportBytes(k), kind);
      assert.ok(sizes.colmap > 10_000 && sizes.ply > 1000 && sizes.glb > 1000 && sizes.transforms > 1000 && sizes.report > 100, JSON.stringify(sizes));
      const download = page.waitForEvent('download');
      await page.click('#downloads button[data-kind="ply"]');
      assert.equal((await download).suggestedFilename(), 'points.ply');
      phase('downloads checked');

      // The radiance field starts by itself, the view switches to it and it trains to the step budget.
      const ticker = setInterval(() => status(page).then((d) => phase(`field ${d.nerf}, ${d.nerfSteps} steps, ${d.nerfPsnr} dB, view ${d.frame}`)).catch(() => {}), 15_000);
      await waitForNerf(page, 600_000).finally(() => clearInterval(ticker));
      phase('field trained');
      const trained = await status(page);
      assert.equal(trained.nerf, 'trained', await page.textContent('#radiance-status'));
      if (webgpu) {
        const choice = await page.evaluate(() => [...document.querySelectorAll('#log li')].map((li) => li.textContent).find((t) => t.includes('the faster here')) || '');
        const rates = choice.match(/WebGPU(?: \(a software adapter\))? ([\d,]+) rays\/s, the CPU ([\d,]+) rays\/s/);
        assert.ok(rates, `the log names the path the field trains on and both rates: ${choice}`);
        const [gpuRate, cpuRate] = [rates[1], rates[2]].map((r) => Number(r.replaceAll(',', '')));
        phase(`timed: WebGPU ${gpuRate} rays/s, CPU ${cpuRate} rays/s`);
        assert.equal(trained.nerfBackend, gpuRate > cpuRate ? 'webgpu' : 'cpu', choice);
        assert.match(choice, gpuRate > cpuRate ? /trains on WebGPU/ : /trains on the CPU/);
      } else {
        assert.equal(trained.nerfBackend, 'cpu');
      }
      // The CPU field's steps are shared over the pool and the primary (2 workers on 2 cores).
      if (trained.nerfBackend === 'cpu') assert.ok(Number(trained.nerfWorkers) >= 2, `the field trained in ${trained.nerfWorkers} workers`);
      assert.equal(trained.view, 'nerf');
      const psnr = Number(trained.nerfPsnr);
      phase(`${trained.nerfSteps} steps, held-out ${trained.nerfPsnr} dB, ${trained.nerfSamplesPerSecond} samples/s`);
      // Measured in the page: CPU 17.95 dB after 33 steps and 18.9 dB after 100 (the
      // untrained field scores about 10 dB, and a few steps may score less; 100
      // steps cost the suite 75 s more). SwiftShader's WebGPU loses the timing
      // (25-43 rays/s against the CPU's 195-241), so the WebGPU journey trains
      // on the CPU too; a field trained on WebGPU would be held to 10 dB.
      assert.ok(trained.nerfBackend === 'webgpu' ? psnr > 10 : psnr > 15, `held-out PSNR ${trained.nerfPsnr} dB`);
      assert.match(await page.textContent('#radiance-status'), /Trained: \d+ steps, held-out view/);
      await page.waitForFunction(() => (document.getElementById('status').dataset.frame || '').startsWith('nerf'), null, { timeout: 120_000 });
      const nerfFile = saveScreenshot(`journey-nerf-${webgpu ? 'webgpu' : 'cpu'}.png`, await page.screenshot());
      const fieldShot = decodePng(await page.locator('#field-view').screenshot());
      assert.ok(litPixels(fieldShot) > 0.05, `the NeRF view shows the scene (see ${nerfFile})`);
      const weights = await page.evaluate(() => window.instant3d.exportBytes('weights'));
      assert.ok(weights > 1_000_000, `the weight file holds the field (${weights} bytes)`);
      phase('field drawn');

      if (!webgpu) {
        // At rest the NeRF view sharpens to the canvas's full size, tile by tile, centre first.
        await page.waitForFunction(() => Boolean(document.getElementById('status').dataset.refined), null, { timeout: 300_000 });
        phase('view refined');
        const refined = (await status(page)).refined;
        const [, rw, rh] = refined.match(/^(\d+)x(\d+) /).map(Number);
        const fieldSize = await page.evaluate(() => [document.getElementById('field-view').width, document.getElementById('field-view').height]);
        assert.deepEqual(fieldSize, [rw, rh], `the sharp frame fills the field canvas (${refined})`);
        assert.ok(rw >= 600, `the resting frame is the canvas's size, not a thumbnail's (${refined})`);
        const sharpFile = saveScreenshot('journey-nerf-rest-cpu.png', await page.locator('#field-view').screenshot());
        assert.ok(litPixels(decodePng(await page.locator('#field-view').screenshot())) > 0.05, `the sharp view shows the scene (see ${sharpFile})`);
        console.log(`NeRF view at rest: ${refined} (see ${sharpFile})`);
        // While the camera moves, frames come at a reduced size and a steady rate.
        const { fps, seconds: dragSeconds, moved } = await dragFrameRate(page);
        console.log(`NeRF view while moving: ${fps.toFixed(1)} frames/s over ${dragSeconds.toFixed(1)} s, last ${moved.frame} in ${moved.frameMs} ms`);
        assert.ok(fps >= 10, `moving frames: ${fps.toFixed(1)} a second (last ${moved.frame}, ${moved.frameMs} ms)`);
        // The held-out score over training time is drawn.
        assert.ok(Number(await page.getAttribute('#radiance-curve', 'data-points')) >= 1, 'the PSNR curve has points');
        // "Train more" goes on past the steps trained; Pause stops it again.
        assert.equal(await page.textContent('#radiance-pause'), 'Train more');
        await page.click('#radiance-pause');
        await page.waitForFunction((done) => Number(document.getElementById('status').dataset.nerfSteps) > done, Number(trained.nerfSteps), { timeout: 120_000 });
        await page.click('#radiance-pause');
        await page.waitForFunction(() => ['paused', 'trained'].includes(document.getElementById('status').dataset.nerf), null, { timeout: 120_000 });
        phase('trained more');

        // The mesh of the field, drawn from the orbit camera.
        await page.click('#view-modes button[data-mode="mesh"]');
        await page.waitForFunction(() => (document.getElementById('status').dataset.frame || '').startsWith('mesh') || document.getElementById('status').dataset.nerf === 'failed', null, { timeout: 300_000 });
        const meshed = await status(page);
        assert.ok(Number(meshed.mesh) > 1000, `mesh faces: ${meshed.mesh} (${await page.textContent('#radiance-status')})`);
        phase('meshed');
        const meshFile = saveScreenshot('journey-mesh-cpu.png', await page.screenshot());
        assert.ok(litPixels(decodePng(await page.locator('#field-view').screenshot())) > 0.02, `the mesh is drawn (see ${meshFile})`);
        for (const kind of ['mesh-glb', 'mesh-obj', 'dense-ply']) {
          const bytes = await page.evaluate((k) => window.instant3d.exportBytes(k), kind);
          assert.ok(bytes > 1000, `${kind}: ${bytes} bytes`);
          phase(`${kind} exported`);
        }

        // The share file opens in a fresh page as the same model, with its field.
        const share = Buffer.from(await page.evaluate(() => window.instant3d.exportBase64('share')), 'base64');
        phase(`share file made (${share.length} bytes)`);
        const fresh = await openPage(browser, '?nerf=off');
        await fresh.page.setInputFiles('#file-input', [{ name: 'model.instant3d', mimeType: 'application/octet-stream', buffer: share }]);
        await fresh.page.waitForFunction(() => document.getElementById('status').dataset.nerf === 'trained', null, { timeout: 120_000 });
        phase('share file opened');
        const reopened = await status(fresh.page);
        assert.equal(reopened.stage, 'done');
        assert.equal(reopened.registered, state.registered);
        assert.equal(reopened.nerfBackend, 'file');
        await fresh.page.click('#view-modes button[data-mode="nerf"]');
        await fresh.page.waitForFunction(() => (document.getElementById('status').dataset.frame || '').startsWith('nerf'), null, { timeout: 120_000 });
        const reopenFile = saveScreenshot('journey-share-reopened-cpu.png', await fresh.page.screenshot());
        assert.ok(litPixels(decodePng(await fresh.page.locator('#field-view').screenshot())) > 0.05, `the opened field is drawn (see ${reopenFile})`);
        assert.deepEqual(fresh.errors, [], 'no errors in the console of the page that opened the share file');
        phase('share file reopened');
      }
      assert.deepEqual(errors, [], 'no errors in the console');
    } finally {
      await browser.close();
    }
  });
}

test('journey: a single photo is told to add more; junk files are reported, Cancel keeps the photos, and the temple ring reconstructs', { timeout: 900_000 }, async () => {
  const browser = await launch({ webgpu: false });
  try {
    const { page, errors } = await openPage(browser, '?nerf=off');
    const temple = (n) => {
      const name = `templeR${String(n).padStart(4, '0')}.png`;
      return { name, mimeType: 'image/png', buffer: readFileSync(dataset(`temple-ring/${name}`)) };
    };
    await page.setInputFiles('#file-input', [temple(1)]);
    await waitForStage(page, ['ready'], 60_000);
    await page.click('#reconstruct');
    await waitForStage(page, ['failed', 'error'], 60_000);
    let state = await status(page);
    assert.equal(state.stage, 'failed');
    assert.match(state.error, /at least two overlapping photos/);

    // Every other photo of the ring (24 of 47, 15 degrees apart), a text file and a truncated PNG.
    const good = Array.from({ length: 23 }, (_, i) => temple(2 * i + 3));
    const truncated = { name: 'broken.png', mimeType: 'image/png', buffer: temple(30).buffer.subarray(0, 4000) };
    // And a photo of something else (graffiti) that overlaps none of them.
    const unrelated = { name: 'graffiti.png', mimeType: 'image/png', buffer: readFileSync(dataset('affine-graf/img1.png')) };
    await page.setInputFiles('#file-input', [...good, unrelated, { name: 'notes.txt', mimeType: 'text/plain', buffer: Buffer.from('not a photo') }, truncated]);
    await waitForStage(page, ['ready'], 120_000);
    state = await status(page);
    assert.equal(state.images, '25');
    assert.equal(state.rejected, '2');
    const log = await page.textContent('#log');
    assert.match(log, /notes\.txt: .*not a photo Instant3D can read/);
    assert.match(log, /broken\.png: /);

    // Cancel stops the reconstruction at once and keeps the photos (on these
    // photos rather than the sample, whose views are rendered again after a
    // cancel: that cost the suite a minute).
    await page.click('#reconstruct');
    await waitForStage(page, ['matching', 'verification', 'registration', 'bundle-adjustment'], 300_000);
    assert.ok(await page.isVisible('#cancel'), 'Cancel shows while the work runs');
    const cancelledAt = Date.now();
    await page.click('#cancel');
    await waitForStage(page, ['ready', 'error'], 120_000);
    state = await status(page);
    assert.equal(state.stage, 'ready', state.error);
    assert.equal(state.images, '25', 'the photos are still loaded');
    assert.ok(Date.now() - cancelledAt < 60_000, 'cancelling does not wait for the work to finish');
    assert.ok(!(await page.isDisabled('#reconstruct')), 'Reconstruct can start again');
    assert.ok(!(await page.isVisible('#cancel')));
    assert.match(await page.textContent('#log'), /Cancelled\. The 25 photos stay loaded/);
    saveScreenshot('journey-cancel-cpu.png', await page.screenshot());

    // Started again, the same photos reconstruct.
    await page.click('#reconstruct');
    await waitForStage(page, ['done', 'error', 'failed'], 700_000);
    state = await status(page);
    const shot = saveScreenshot('journey-temple-junk-cpu.png', await page.screenshot());
    assert.equal(state.stage, 'done', state.error);
    // Issue 9's bar: at least 90 % of the temple-ring photos register
    // (the CLI places 24 of 24 of these; the first half of the ring alone, 17 of 24).
    assert.ok(Number(state.registered) >= 22, `${state.registered} of 24 temple photos registered (see ${shot})`);
    assert.match(await page.textContent('#log'), /graffiti\.png was not placed: \S/, 'the photo that overlaps nothing is listed with the reason');
    assert.deepEqual(errors, [], 'no errors in the console');
  } finally {
    await browser.close();
  }
});

test('journey: a video walking around the temple is sampled into frames that reconstruct with one camera', { timeout: 900_000 }, async () => {
  const browser = await launch({ webgpu: false });
  try {
    const { page, errors } = await openPage(browser, '?nerf=off');
    // The video: a walk around the temple, every other photo of the ring
    // (24, 15 degrees apart), half a second each, recorded by the browser's
    // own MediaRecorder (VP8 WebM). (Part of the ring does not do: SfM splits
    // an open arc of these photos into several models, see issue 6.)
    const photos = Array.from({ length: 24 }, (_, i) => readFileSync(dataset(`temple-ring/templeR${String(2 * i + 1).padStart(4, '0')}.png`)).toString('base64'));
    await page.evaluate(async (photos) => {
      const bitmaps = await Promise.all(photos.map((b64) => createImageBitmap(new Blob([Uint8Array.from(atob(b64), (c) => c.charCodeAt(0))], { type: 'image/png' }))));
      const canvas = document.createElement('canvas');
      canvas.width = 640;
      canvas.height = 480;
      const context = canvas.getContext('2d');
      context.drawImage(bitmaps[0], 0, 0);
      const recorder = new MediaRecorder(canvas.captureStream(30), { mimeType: 'video/webm;codecs=vp8', videoBitsPerSecond: 12_000_000 });
      const chunks = [];
      recorder.ondataavailable = (e) => chunks.push(e.data);
      const done = new Promise((resolve) => { recorder.onstop = resolve; });
      recorder.start();
      for (const bitmap of bitmaps) {
        context.drawImage(bitmap, 0, 0);
        // Redraw through the half second so the stream has frames to carry.
        for (let t = 0; t < 10; t++) {
          context.drawImage(bitmap, 0, 0);
          await new Promise((r) => setTimeout(r, 50));
        }
      }
      // The recorder's last second or so may not reach the file: hold the last photo.
      for (let t = 0; t < 40; t++) {
        context.drawImage(bitmaps[bitmaps.length - 1], 0, 0);
        await new Promise((r) => setTimeout(r, 50));
      }
      recorder.stop();
      await done;
      const file = new File(chunks, 'temple-walk.webm', { type: 'video/webm' });
      const transfer = new DataTransfer();
      transfer.items.add(file);
      const input = document.getElementById('file-input');
      input.files = transfer.files;
      input.dispatchEvent(new Event('change'));
    }, photos);
    await waitForStage(page, ['ready', 'error'], 180_000);
    let state = await status(page);
    const log = await page.textContent('#log');
    const sampled = Number((log.match(/temple-walk\.webm: (\d+) frames sampled/) || [])[1]);
    // 14 s of video at 2 frames a second, the sharpest of each half second
    // (the recording's timing jitters, so a frame or two either way).
    assert.ok(sampled >= 20 && sampled <= 32, `${sampled} frames sampled (${log.slice(-300)})`);
    assert.equal(Number(state.images), sampled);
    await page.click('#reconstruct');
    await waitForStage(page, ['done', 'error', 'failed'], 600_000);
    state = await status(page);
    const shot = saveScreenshot('journey-video-cpu.png', await page.screenshot());
    assert.equal(state.stage, 'done', state.error);
    assert.ok(Number(state.registered) >= Math.floor(0.9 * sampled), `${state.registered} of ${sampled} frames registered (see ${shot})`);
    // The frames share one camera, as frames of one video do.
    const cameras = await page.evaluate(async () => {
      const zip = await window.instant3d.exportFile('colmap');
      const text = new TextDecoder().decode(zip);
      const at = text.indexOf('# Number of cameras:');
      return text.slice(at, at + 40);
    });
    assert.match(cameras, /# Number of cameras: 1\b/);
    assert.deepEqual(errors, [], 'no errors in the console');
  } finally {
    await browser.close();
  }
});
