// The page on a phone and a tablet, in headless Chromium with mobile
// emulation (390 x 844, touch, device scale factor 3), in one page load:
// the layout puts the view first and large with every control at least
// 44 px tall, inside the screen and overlapping nothing; one finger turns
// the view, a pinch zooms, two fingers pan and a double tap resets (read
// from the camera the page exposes on #status); photos taken with the
// camera control get live feedback; the sample then runs to a model, and
// the photos that could not be placed are listed with what to do. Then the
// same page at tablet sizes. Screenshots land in target/e2e-screenshots.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { dataset, launch, saveScreenshot, status, URL } from './support.mjs';

const PHONE = { width: 390, height: 844 };
const waitForStage = (page, stages, timeout) =>
  page.waitForFunction((stages) => stages.includes(document.getElementById('status').dataset.stage), stages, { timeout });

/** Every visible control's box, and the view's, the status bar's and the sheet's. */
async function layout(page) {
  return page.evaluate(() => {
    const box = (el) => { const r = el.getBoundingClientRect(); return { x: r.x, y: r.y, w: r.width, h: r.height, name: el.id || el.textContent.trim().slice(0, 30) }; };
    const visible = (el) => { const r = el.getBoundingClientRect(); return r.width > 0 && r.height > 0 && getComputedStyle(el).visibility !== 'hidden'; };
    const controls = [...document.querySelectorAll('button, label.button, summary')].filter(visible).map(box);
    return {
      controls,
      viewport: box(document.getElementById('viewport')),
      statusBar: box(document.getElementById('status-bar')),
      status: box(document.getElementById('status')),
      header: box(document.querySelector('header')),
      aside: box(document.querySelector('aside')),
      scrollWidth: document.documentElement.scrollWidth,
      touch: document.documentElement.classList.contains('touch'),
    };
  });
}

const overlap = (a, b) => Math.max(0, Math.min(a.x + a.w, b.x + b.w) - Math.max(a.x, b.x)) * Math.max(0, Math.min(a.y + a.h, b.y + b.h) - Math.max(a.y, b.y));

/** Layout rules at any size: controls tall enough, on screen, apart; the view and status shown. */
function checkLayout(l, { width, height }, what) {
  assert.ok(l.touch, `${what}: the page knows it is on a touch screen`);
  assert.ok(l.scrollWidth <= width, `${what}: nothing wider than the screen (${l.scrollWidth} px)`);
  for (const c of l.controls) {
    assert.ok(c.h >= 44 - 0.01, `${what}: "${c.name}" is ${c.h.toFixed(1)} px tall`);
    assert.ok(c.x >= -0.5 && c.x + c.w <= width + 0.5, `${what}: "${c.name}" is cut off at the side (${c.x.toFixed(0)}..${(c.x + c.w).toFixed(0)})`);
  }
  // Controls in the sheet may scroll below the fold, but never sit on each other or on the view.
  for (let i = 0; i < l.controls.length; i++) {
    for (let j = i + 1; j < l.controls.length; j++) {
      assert.equal(overlap(l.controls[i], l.controls[j]), 0, `${what}: "${l.controls[i].name}" overlaps "${l.controls[j].name}"`);
    }
  }
  assert.ok(l.viewport.w * l.viewport.h >= 0.3 * width * height, `${what}: the view is large (${l.viewport.w.toFixed(0)} x ${l.viewport.h.toFixed(0)})`);
  assert.equal(overlap(l.viewport, l.header), 0, `${what}: the header does not cover the view`);
  // The sheet is not scrolled under the status bar, so nothing hides beneath it.
  for (const c of l.controls) assert.equal(overlap(c, l.statusBar), 0, `${what}: "${c.name}" is under the status bar`);
  for (const box of [l.statusBar, l.status]) {
    assert.ok(box.y >= 0 && box.y + box.h <= height, `${what}: the status is on screen (${box.y.toFixed(0)}..${(box.y + box.h).toFixed(0)})`);
    assert.equal(overlap(l.viewport, box), 0, `${what}: the status does not cover the view`);
  }
}

async function camera(page) {
  const s = await status(page);
  return { eye: s.eye.split(',').map(Number), target: s.target.split(',').map(Number), distance: Number(s.distance), key: `${s.eye}|${s.target}` };
}

/** Waits for the view to report a camera other than `before`. */
async function changed(page, before) {
  await page.waitForFunction((key) => { const d = document.getElementById('status').dataset; return `${d.eye}|${d.target}` !== key; }, before.key, { timeout: 5_000 });
  await page.waitForTimeout(100);
  return camera(page);
}

/** A touch gesture through the DevTools protocol: each step lists where every finger is. */
async function touch(cdp, steps) {
  await cdp.send('Input.dispatchTouchEvent', { type: 'touchStart', touchPoints: steps[0].map(([x, y], id) => ({ x, y, id })) });
  for (const points of steps.slice(1)) await cdp.send('Input.dispatchTouchEvent', { type: 'touchMove', touchPoints: points.map(([x, y], id) => ({ x, y, id })) });
  await cdp.send('Input.dispatchTouchEvent', { type: 'touchEnd', touchPoints: [] });
}

const lerp = (a, b, n) => Array.from({ length: n + 1 }, (_, i) => a + ((b - a) * i) / n);
const close = (a, b, tol) => a.every((v, i) => Math.abs(v - b[i]) <= tol);

test('phone: layout, touch gestures, camera feedback and the sample to a model; tablet layouts', { timeout: 300_000 }, async () => {
  const browser = await launch({ webgpu: false });
  try {
    const context = await browser.newContext({ viewport: PHONE, deviceScaleFactor: 3, isMobile: true, hasTouch: true });
    const page = await context.newPage();
    const errors = [];
    page.on('pageerror', (err) => errors.push(String(err)));
    page.on('console', (msg) => { if (msg.type() === 'error') errors.push(msg.text()); });
    // A phone with 1 GB: the plan downsizes, and says so in the log.
    await page.goto(`${URL}?nerf=off&deviceMemory=1`);
    await waitForStage(page, ['idle', 'error'], 60_000);
    assert.equal((await status(page)).stage, 'idle');
    assert.match(await page.textContent('#log'), /Fitting 1 GB of device memory \(a budget of 512 MiB for this tab\): .*1 photo decoded at a time/);

    let l = await layout(page);
    checkLayout(l, PHONE, 'phone');
    assert.ok(l.viewport.y < l.aside.y, 'the view comes before the controls');
    assert.ok(l.viewport.w === PHONE.width && l.viewport.h >= 0.4 * PHONE.height, `the view is wide and tall (${l.viewport.w} x ${l.viewport.h})`);
    assert.ok(l.controls.some((c) => c.name === 'camera-button'), 'the camera control is shown');
    saveScreenshot('phone-idle.png', await page.screenshot());

    // Gestures on the middle of the view.
    const cdp = await context.newCDPSession(page);
    const v = l.viewport;
    const [cx, cy] = [v.x + v.w / 2, v.y + v.h / 2];
    const home = await camera(page);
    assert.ok(home.distance > 0, 'the page exposes the camera');
    // One finger across: the eye turns round the target at the same distance.
    await touch(cdp, lerp(cx - 60, cx + 60, 6).map((x) => [[x, cy]]));
    const turned = await changed(page, home);
    assert.ok(close(turned.target, home.target, 1e-4) && Math.abs(turned.distance - home.distance) < 1e-3 * home.distance, `a one-finger drag rotates (${JSON.stringify(turned)})`);
    // Fingers spread to twice their distance: the view zooms in by two.
    await touch(cdp, lerp(40, 80, 6).map((d) => [[cx - d, cy], [cx + d, cy]]));
    const zoomed = await changed(page, turned);
    assert.ok(Math.abs(zoomed.distance / turned.distance - 0.5) < 0.02, `a pinch out halves the distance (${turned.distance} -> ${zoomed.distance})`);
    assert.ok(close(zoomed.target, turned.target, 1e-3 * home.distance), 'a pinch about its middle does not pan');
    // Two fingers down together: the target moves, the distance stays.
    await touch(cdp, lerp(0, 80, 6).map((dy) => [[cx - 50, cy - 40 + dy], [cx + 50, cy - 40 + dy]]));
    const panned = await changed(page, zoomed);
    assert.ok(!close(panned.target, zoomed.target, 1e-3 * home.distance) && Math.abs(panned.distance - zoomed.distance) < 1e-3 * home.distance, `a two-finger drag pans (${JSON.stringify(panned)})`);
    // A double tap: home again.
    await touch(cdp, [[[cx, cy]]]);
    await touch(cdp, [[[cx, cy]]]);
    const reset = await changed(page, panned);
    assert.ok(close(reset.eye, home.eye, 1e-3) && close(reset.target, home.target, 1e-3), `a double tap resets (${JSON.stringify(reset)} vs ${JSON.stringify(home)})`);
    assert.equal(await page.evaluate(() => window.scrollY), 0, 'the page did not scroll under the gestures');

    // Two shots with the camera control: a temple photo and one of something else.
    await page.setInputFiles('#camera-input', [{ name: 'IMG_0001.png', mimeType: 'image/png', buffer: readFileSync(dataset('temple-ring/templeR0001.png')) }]);
    await page.waitForFunction(() => document.getElementById('capture-feedback').dataset.images === '1', null, { timeout: 30_000 });
    assert.match(await page.textContent('#capture-feedback'), /1 photo in\. Keep going/);
    await page.setInputFiles('#camera-input', [{ name: 'IMG_0002.png', mimeType: 'image/png', buffer: readFileSync(dataset('affine-graf/img1.png')) }]);
    await waitForStage(page, ['ready'], 30_000);
    const feedback = await page.evaluate(() => ({ ...document.getElementById('capture-feedback').dataset }));
    assert.deepEqual([feedback.taken, feedback.images], ['2', '2']);

    // The sample joins them and runs to a model; the two photos that see other things are not placed.
    await page.click('#sample');
    await waitForStage(page, ['done', 'failed', 'error'], 240_000);
    const state = await status(page);
    assert.equal(state.stage, 'done', state.error);
    // The two shots and the sample's 32 views.
    assert.ok(Number(state.registered) >= 29, `${state.registered} of 34 placed`);
    const after = await page.evaluate(() => ({ ...document.getElementById('capture-feedback').dataset, text: document.getElementById('capture-feedback').textContent }));
    assert.equal(after.placed, state.registered);
    assert.match(after.text, new RegExp(`${state.registered} of 34 placed`));
    assert.match(after.text, /IMG_0002\.png: not placed: .+ Take one or two more photos between it and its neighbours/);
    l = await layout(page);
    checkLayout(l, PHONE, 'phone, done');
    saveScreenshot('phone-done.png', await page.screenshot());

    // The same page on a tablet, upright and on its side.
    for (const [size, name] of [[{ width: 820, height: 1180 }, 'tablet-portrait'], [{ width: 1180, height: 820 }, 'tablet-landscape']]) {
      await page.setViewportSize(size);
      await page.waitForTimeout(300);
      l = await layout(page);
      checkLayout(l, size, name);
      if (name === 'tablet-portrait') assert.ok(l.viewport.y < l.aside.y, 'upright, the view comes first');
      else assert.ok(l.aside.x + l.aside.w <= l.viewport.x + 1, 'on its side, the controls are beside the view');
      saveScreenshot(`${name}.png`, await page.screenshot());
    }
    assert.deepEqual(errors, [], 'no errors in the console');
  } finally {
    await browser.close();
  }
});
