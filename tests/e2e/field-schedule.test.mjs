// The compute worker's schedule beside training (web/field-schedule.js):
// the held-out score, the young field's previews and the full-size frame
// wait on their own cost, so training keeps most of the time. No browser:
// the module is pure.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import {
  REFINE_AFTER_S, SCORE_AT_MOST_MS, SCORE_EVERY_MS, goesHome, passGuessS, previewDueMs, refreshDueMs, scoreDueMs, tooYoungToRefine,
} from '../../web/field-schedule.js';

// Training's share of the time when each score of `scoreMs` waits `dueMs` of training.
const trainingShare = (scoreMs, dueMs) => dueMs / (dueMs + scoreMs);

test('a cheap score comes every 8 s, a costly one waits twenty times its cost, never over a minute', () => {
  assert.equal(scoreDueMs(0), SCORE_EVERY_MS);
  assert.equal(scoreDueMs(100), SCORE_EVERY_MS);
  assert.equal(scoreDueMs(1500), 30_000);
  // The sample's first scores took 4.7 s: the minute's cap holds the curve's points.
  assert.equal(scoreDueMs(4700), SCORE_AT_MOST_MS);
  assert.equal(scoreDueMs(1e9), SCORE_AT_MOST_MS);
});

test('training keeps over nine tenths of the time while the score costs up to 5 s', () => {
  // Scored every 8 s, a 4.7 s score left training 63 % (39 % went to the score in the page).
  assert.ok(trainingShare(4700, SCORE_EVERY_MS) < 0.65);
  for (const scoreMs of [50, 400, 1000, 2000, 3000, 4700, 5000]) {
    const share = trainingShare(scoreMs, scoreDueMs(scoreMs));
    assert.ok(share >= 0.92, `a ${scoreMs} ms score leaves training ${(share * 100).toFixed(1)} %`);
  }
});

test('the young field previews at most every 5 s, and a slow preview waits twenty times its cost', () => {
  assert.equal(previewDueMs(10), 5000);
  assert.equal(previewDueMs(600), 12_000);
  assert.ok(trainingShare(600, previewDueMs(600)) > 0.95);
});

test('the first full-size frame waits for eight times its guessed cost of training', () => {
  // A 160 x 127 preview in 200 ms; the canvas 940 x 746 over this worker and one pool worker.
  const guess = passGuessS(200, 160 * 127, 940 * 746, 2);
  assert.ok(Math.abs(guess - 3.45) < 0.01, `guessed ${guess} s`);
  assert.equal(tooYoungToRefine(10, 20, guess), true);
  assert.equal(tooYoungToRefine(25, 20, guess), true, 'under 8 x 3.45 s of training');
  assert.equal(tooYoungToRefine(28, 20, guess), false);
  // A cheap frame waits the 20 s floor, no more.
  assert.equal(tooYoungToRefine(21, 20, passGuessS(5, 160 * 127, 940 * 746, 2)), false);
  // More drawers, a cheaper frame; a zero-pixel preview or no drawer is no division by zero.
  assert.ok(passGuessS(200, 160 * 127, 940 * 746, 4) < guess);
  assert.ok(Number.isFinite(passGuessS(200, 0, 940 * 746, 0)));
});

test('a sharp frame is refreshed at most every 15 s, and a slow one waits eight times its pass', () => {
  assert.equal(refreshDueMs(500), 15_000);
  assert.equal(refreshDueMs(13_090), 104_720);
});

test("the view goes to the photo's viewpoint once the field has formed, unless the visitor moved it", () => {
  const home = [0, 0.5, 1.6, 0, 0, 0, 0.8];
  assert.equal(goesHome(home, false, 'nerf', REFINE_AFTER_S, REFINE_AFTER_S), true);
  assert.equal(goesHome(home, false, 'nerf', REFINE_AFTER_S - 1, REFINE_AFTER_S), false, 'young haze');
  assert.equal(goesHome(home, true, 'nerf', 100, REFINE_AFTER_S), false, 'the visitor moved the camera');
  assert.equal(goesHome(home, false, 'mesh', 100, REFINE_AFTER_S), false, 'another view is showing');
  assert.equal(goesHome(null, false, 'nerf', 100, REFINE_AFTER_S), false, 'no photo to go to');
  assert.equal(goesHome(home, false, 'nerf', undefined, REFINE_AFTER_S), false);
});
