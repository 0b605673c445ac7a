// Shared by the page tests: launching Debian's Chromium through
// playwright-core, finding the shared datasets, and reading screenshots.

import { existsSync, mkdirSync, writeFileSync } from 'node:fs';
import { dirname, join, resolve } from 'node:path';
import { fileURLToPath } from 'node:url';
import { inflateSync } from 'node:zlib';
import { chromium } from '../../web/node_modules/playwright-core/index.mjs';

export const ROOT = resolve(dirname(fileURLToPath(import.meta.url)), '../..');
export const DATA = resolve(ROOT, '../shared/data');
export const SCREENSHOTS = join(ROOT, 'target/e2e-screenshots');
export const URL = process.env.INSTANT3D_URL;

if (!URL) throw new Error('INSTANT3D_URL is not set: run the page tests with `cargo xtask test`, which serves the page first');

/** A path in ../shared/data; a missing dataset fails the test, naming the path. */
export function dataset(relative) {
  const path = join(DATA, relative);
  if (!existsSync(path)) throw new Error(`missing test data ${path}: the page tests read ../shared/data beside the repository`);
  return path;
}

export async function launch({ webgpu }) {
  const args = [
    '--no-sandbox',
    '--disable-background-networking',
    '--disable-component-update',
    '--disable-sync',
    '--no-first-run',
  ];
  // --enable-unsafe-webgpu alone gives a SwiftShader adapter that computes
  // and renders, but its canvas never reaches the screenshot; compositing
  // through ANGLE on SwiftShader's Vulkan shows it (checked on Chromium 156).
  if (webgpu) args.push('--enable-unsafe-webgpu', '--enable-features=Vulkan', '--use-angle=vulkan', '--use-vulkan=swiftshader', '--enable-unsafe-swiftshader');
  return chromium.launch({ executablePath: '/usr/bin/chromium', headless: true, args });
}

/** Opens the page and waits for the engine to be ready; collects console errors. */
export async function openPage(browser, query = '') {
  const page = await browser.newPage({ viewport: { width: 1280, height: 800 } });
  const errors = [];
  page.on('pageerror', (err) => errors.push(String(err)));
  page.on('console', (msg) => { if (msg.type() === 'error') errors.push(msg.text()); });
  await page.goto(URL + query);
  await page.waitForFunction(() => ['idle', 'error'].includes(document.getElementById('status').dataset.stage), null, { timeout: 60_000 });
  return { page, errors };
}

export async function status(page) {
  return page.evaluate(() => ({ ...document.getElementById('status').dataset }));
}

export function saveScreenshot(name, png) {
  mkdirSync(SCREENSHOTS, { recursive: true });
  const path = join(SCREENSHOTS, name);
  writeFileSync(path, png);
  return path;
}

/** Decodes an 8-bit, non-interlaced RGB or RGBA PNG (what Chromium writes) to RGBA. */
export function decodePng(buffer) {
  let offset = 8;
  let width = 0, height = 0, colorType = 0;
  const idat = [];
  while (offset < buffer.length) {
    const length = buffer.readUInt32BE(offset);
    const type = buffer.toString('latin1', offset + 4, offset + 8);
    const body = buffer.subarray(offset + 8, offset + 8 + length);
    if (type === 'IHDR') {
      width = body.readUInt32BE(0);
      height = body.readUInt32BE(4);
      if (body[8] !== 8 || body[12] !== 0) throw new Error('only 8-bit non-interlaced PNGs are supported');
      colorType = body[9];
    } else if (type === 'IDAT') idat.push(body);
    offset += 12 + length;
  }
  const channels = colorType === 6 ? 4 : colorType === 2 ? 3 : 0;
  if (!channels) throw new Error(`PNG colour type ${colorType} is not RGB or RGBA`);
  const raw = inflateSync(Buffer.concat(idat));
  const stride = width * channels;
  const pixels = Buffer.alloc(width * height * 4);
  let prev = Buffer.alloc(stride);
  for (let y = 0; y < height; y++) {
    const filter = raw[y * (stride + 1)];
    const line = Buffer.from(raw.subarray(y * (stride + 1) + 1, (y + 1) * (stride + 1)));
    for (let i = 0; i < stride; i++) {
      const a = i >= channels ? line[i - channels] : 0, b = prev[i], c = i >= channels ? prev[i - channels] : 0;
      let add = 0;
      if (filter === 1) add = a;
      else if (filter === 2) add = b;
      else if (filter === 3) add = (a + b) >> 1;
      else if (filter === 4) {
        const p = a + b - c, pa = Math.abs(p - a), pb = Math.abs(p - b), pc = Math.abs(p - c);
        add = pa <= pb && pa <= pc ? a : pb <= pc ? b : c;
      }
      line[i] = (line[i] + add) & 255;
    }
    for (let x = 0; x < width; x++) {
      for (let ch = 0; ch < 4; ch++) pixels[(y * width + x) * 4 + ch] = ch < channels ? line[x * channels + ch] : 255;
    }
    prev = line;
  }
  return { width, height, pixels };
}

/** How much of an image is not its most common colour, and how many colours it has. */
export function imageStats({ width, height, pixels }) {
  const counts = new Map();
  for (let i = 0; i < width * height; i++) {
    const key = pixels.readUInt32LE(i * 4);
    counts.set(key, (counts.get(key) || 0) + 1);
  }
  const background = Math.max(...counts.values());
  return { nonBackground: 1 - background / (width * height), colours: counts.size };
}

/** Fraction of pixels that differ between two decoded screenshots of the same size. */
export function pixelDifference(a, b) {
  if (a.width !== b.width || a.height !== b.height) return 1;
  let differ = 0;
  for (let i = 0; i < a.width * a.height; i++) {
    if (a.pixels.readUInt32LE(i * 4) !== b.pixels.readUInt32LE(i * 4)) differ++;
  }
  return differ / (a.width * a.height);
}

/** Drops files onto an element the way a browser does after a real drag. */
export async function dropFiles(page, selector, files) {
  const payload = files.map(({ name, mimeType, buffer }) => ({ name, mimeType, data: buffer.toString('base64') }));
  await page.evaluate(({ selector, payload }) => {
    const transfer = new DataTransfer();
    for (const { name, mimeType, data } of payload) {
      const bytes = Uint8Array.from(atob(data), (c) => c.charCodeAt(0));
      transfer.items.add(new File([bytes], name, { type: mimeType }));
    }
    const target = document.querySelector(selector);
    target.dispatchEvent(new DragEvent('dragover', { dataTransfer: transfer, bubbles: true, cancelable: true }));
    target.dispatchEvent(new DragEvent('drop', { dataTransfer: transfer, bubbles: true, cancelable: true }));
  }, { selector, payload });
}

/**
 * Drags the view sideways for about 2 s, as a visitor turning the model
 * does, and returns the frames a second the page drew meanwhile (its
 * status's frame counter) with the status after the drag.
 */
export async function dragFrameRate(page) {
  const box = await page.locator('#view').boundingBox();
  const framesBefore = Number((await status(page)).frames || 0);
  const started = Date.now();
  await page.mouse.move(box.x + box.width / 2, box.y + box.height / 2);
  await page.mouse.down();
  for (let k = 0; k < 100; k++) {
    await page.mouse.move(box.x + box.width / 2 + 2 * k, box.y + box.height / 2, { steps: 1 });
    await page.waitForTimeout(16);
  }
  await page.mouse.up();
  const seconds = (Date.now() - started) / 1000;
  const moved = await status(page);
  return { fps: (Number(moved.frames || 0) - framesBefore) / seconds, seconds, moved };
}
