// When the compute worker spends time beside training: the held-out score,
// the young field's previews and the full-size (tiled) frame of a camera at
// rest. Each waits until training has had many times its last cost. Scored
// every 8 s, the sample's first minute spent 39 % of its time on the score
// (4.7 s each on a fresh, hazy field); with these waits, 89 % went to
// training. Pure functions of the costs, so tests/e2e/field-schedule.test.mjs
// checks them without a browser.

export const SCORE_EVERY_MS = 8000;
export const REFRESH_EVERY_MS = 5000;
// Seconds of training before a resting frame is refined to full size.
export const REFINE_AFTER_S = 20;
export const SCORE_EVERY_COST = 20;
export const PREVIEW_EVERY_COST = 20;
export const REFINE_EVERY_COST = 8;
// The held-out score is never older than this, so the curve and the
// plateau test (two minutes) have their points.
export const SCORE_AT_MOST_MS = 60_000;

/** Milliseconds of training between held-out scores, from the last score's cost. */
export function scoreDueMs(scoreMs) {
  return Math.min(SCORE_AT_MOST_MS, Math.max(SCORE_EVERY_MS, SCORE_EVERY_COST * scoreMs));
}

/** Milliseconds between the young field's previews, from the last preview's cost. */
export function previewDueMs(previewMs) {
  return Math.max(REFRESH_EVERY_MS, PREVIEW_EVERY_COST * previewMs);
}

/**
 * Seconds a full-size frame of `pixels` would take, guessed from the last
 * preview's cost per pixel, shared by `drawers` (this worker and the pool's
 * tile workers).
 */
export function passGuessS(previewMs, previewPixels, pixels, drawers) {
  return (previewMs * (pixels / Math.max(1, previewPixels))) / 1000 / Math.max(1, drawers);
}

/**
 * Whether the field is too young for a full-size frame: it has trained
 * less than `refineAfterS`, or less than REFINE_EVERY_COST times the
 * frame's guessed cost (so the first frame costs at most an eighth of the
 * training so far).
 */
export function tooYoungToRefine(trainedSeconds, refineAfterS, guessS) {
  return trainedSeconds < Math.max(refineAfterS, REFINE_EVERY_COST * guessS);
}

/** Milliseconds before a sharp frame is drawn again while training goes on, from the last pass's cost. */
export function refreshDueMs(passMs) {
  return Math.max(3 * REFRESH_EVERY_MS, REFINE_EVERY_COST * passMs);
}

/**
 * Whether the orbit view moves to the field's home (a photo's viewpoint,
 * `home` from radiance-started) now: there is one, the visitor has not
 * moved the camera since the field started, the NeRF view is showing, and
 * the field has trained `refineAfterS` seconds (young haze seen from inside
 * the scene's box is slow to draw and shows nothing).
 */
export function goesHome(home, movedByHand, mode, trainedSeconds, refineAfterS) {
  return Boolean(home) && !movedByHand && mode === 'nerf' && trainedSeconds >= refineAfterS;
}
