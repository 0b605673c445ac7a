//! How a video becomes photos: the policy the page applies while the
//! browser plays a dropped video, here so that the CLI and the unit tests
//! reach it too. Each decoded frame is scored for sharpness (variance of the
//! Laplacian on a small grey copy), the sharpest frame of every slot of
//! `1 / rate` seconds is kept, unless it is much blurrier than the frames
//! kept before it, and at most [`MAX_VIDEO_FRAMES`] are kept. Frames are
//! sampled at the working size ([`frame_size`]), share one camera (same
//! size, no EXIF), and a long video is matched in sequence ([`pair_window`]).

use crate::error::Error;
use crate::features::pairs::PairStrategy;
use crate::io::image::{working_size, DEFAULT_MAX_SIDE_PX};

/// Frames kept per second of video (fewer for a long video, see [`sample_rate`]).
pub const FRAMES_PER_SECOND: f64 = 2.0;
/// The most frames one video gives, spread over its length.
pub const MAX_VIDEO_FRAMES: usize = 150;
/// A slot's best frame scoring below this fraction of the median of the
/// slots before it is a blurred one (a shake, a refocus) and is skipped.
pub const BLURRY_FRACTION: f64 = 0.35;
/// Longest side of the grey copy a frame is scored on: enough to tell a
/// sharp frame from a blurred one, small enough to score every frame.
pub const PROBE_PX: u32 = 160;
/// More frames than this, all of one video, are matched in sequence (each
/// with the next [`VIDEO_WINDOW`]); up to it all pairs are matched, which is
/// cheap there and closes loops (a walk around an object ends where it began).
pub const SEQUENTIAL_ABOVE: usize = 40;
/// How many following frames each frame of a long video is matched with.
pub const VIDEO_WINDOW: usize = 12;

/// Sharpness of a frame: the variance of the 4-neighbour Laplacian of its
/// luma (0.299 R + 0.587 G + 0.114 B), over the interior pixels. A blurred
/// copy of a frame scores lower than the frame itself.
pub fn sharpness(rgba: &[u8], width: u32, height: u32) -> Result<f64, Error> {
    let (w, h) = (width as usize, height as usize);
    let expected = w.checked_mul(h).and_then(|n| n.checked_mul(4));
    if w < 3 || h < 3 || expected != Some(rgba.len()) {
        return Err(Error::InvalidInput {
            detail: format!(
                "a video frame to score needs at least 3 x 3 pixels of RGBA; got {} bytes for {width} x {height}",
                rgba.len()
            ),
        });
    }
    let grey: Vec<f64> =
        rgba.chunks_exact(4).map(|p| 0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64).collect();
    let (mut sum, mut sum2) = (0.0, 0.0);
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let i = y * w + x;
            let lap = grey[i - 1] + grey[i + 1] + grey[i - w] + grey[i + w] - 4.0 * grey[i];
            sum += lap;
            sum2 += lap * lap;
        }
    }
    let n = ((w - 2) * (h - 2)) as f64;
    Ok(sum2 / n - (sum / n).powi(2))
}

/// Frames kept per second for a video this long (0 or not finite when the
/// browser does not know): [`FRAMES_PER_SECOND`], fewer when that would
/// give more than [`MAX_VIDEO_FRAMES`].
pub fn sample_rate(duration_s: f64) -> f64 {
    if duration_s.is_finite() && duration_s > 0.0 {
        FRAMES_PER_SECOND.min(MAX_VIDEO_FRAMES as f64 / duration_s)
    } else {
        FRAMES_PER_SECOND
    }
}

/// The size a frame of a `width` x `height` video is sampled at: the
/// working size photos get ([`working_size`]) for this device's longest side
/// (0 when not known yet: [`DEFAULT_MAX_SIDE_PX`], a desktop's).
pub fn frame_size(width: u32, height: u32, max_side_px: u32) -> (u32, u32) {
    let max_side_px = if max_side_px == 0 { DEFAULT_MAX_SIDE_PX } else { max_side_px };
    working_size(width.max(1), height.max(1), max_side_px)
}

/// How many following photos each is matched with: [`VIDEO_WINDOW`] when
/// every one of the `images` is one of `video_frames` sampled from video and
/// there are more than [`SEQUENTIAL_ABOVE`], else 0 (the count decides).
pub fn pair_window(video_frames: usize, images: usize) -> usize {
    if video_frames > SEQUENTIAL_ABOVE && video_frames == images {
        VIDEO_WINDOW
    } else {
        0
    }
}

/// The pair strategy [`pair_window`] asks for, if it asks for one.
pub fn pair_strategy(video_frames: usize, images: usize) -> Option<PairStrategy> {
    match pair_window(video_frames, images) {
        0 => None,
        window => Some(PairStrategy::Sequential { window }),
    }
}

/// What became of a slot's best frame when its slot closed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// Kept: the frame at `time` becomes a photo.
    Kept { time: f64 },
    /// Skipped: much blurrier than the frames before it.
    Blurred { time: f64 },
}

/// What [`FrameSampler::offer`] says of one frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Offer {
    /// The verdict on the slot this frame closed, if it closed one.
    pub closed: Option<Verdict>,
    /// This frame is now its slot's best: keep its pixels until the slot closes.
    pub capture: bool,
}

/// Chooses the frames of one video as they play, in order of time.
#[derive(Debug, Clone)]
pub struct FrameSampler {
    rate: f64,
    slot: Option<i64>,
    best: Option<(f64, f64)>,
    /// Every closed slot's best score, kept or not.
    scores: Vec<f64>,
    kept: usize,
}

impl FrameSampler {
    /// For a video of this length in seconds (0 when unknown).
    pub fn new(duration_s: f64) -> Self {
        Self { rate: sample_rate(duration_s), slot: None, best: None, scores: Vec::new(), kept: 0 }
    }

    pub fn rate(&self) -> f64 {
        self.rate
    }

    pub fn kept(&self) -> usize {
        self.kept
    }

    /// True once [`MAX_VIDEO_FRAMES`] are kept: no more frames are needed.
    pub fn full(&self) -> bool {
        self.kept >= MAX_VIDEO_FRAMES
    }

    /// A frame at `time` seconds with sharpness `score` ([`sharpness`]).
    pub fn offer(&mut self, time: f64, score: f64) -> Offer {
        let time = if time.is_finite() { time.max(0.0) } else { 0.0 };
        let score = if score.is_finite() { score } else { 0.0 };
        let at = (time * self.rate).floor() as i64;
        let closed = if self.slot != Some(at) {
            self.slot = Some(at);
            self.close()
        } else {
            None
        };
        let capture = self.best.is_none_or(|(best, _)| score > best);
        if capture {
            self.best = Some((score, time));
        }
        Offer { closed, capture }
    }

    /// The video ended: the verdict on its last slot.
    pub fn finish(&mut self) -> Option<Verdict> {
        self.close()
    }

    fn close(&mut self) -> Option<Verdict> {
        if self.full() {
            self.best = None;
            return None;
        }
        let (score, time) = self.best.take()?;
        let mut sorted = self.scores.clone();
        sorted.sort_by(f64::total_cmp);
        let median = if sorted.len() >= 3 { sorted[sorted.len() / 2] } else { 0.0 };
        self.scores.push(score);
        if score < BLURRY_FRACTION * median {
            Some(Verdict::Blurred { time })
        } else {
            self.kept += 1;
            Some(Verdict::Kept { time })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A checkerboard of 8 px squares with a little seeded noise, RGBA.
    fn checkers(width: u32, height: u32) -> Vec<u8> {
        let mut state = 0x9e37_79b9_u32;
        let mut out = Vec::with_capacity((width * height * 4) as usize);
        for y in 0..height {
            for x in 0..width {
                state ^= state << 13;
                state ^= state >> 17;
                state ^= state << 5;
                let v = if (x / 8 + y / 8) % 2 == 0 { 40 } else { 210 } + (state % 9) as i32 - 4;
                out.extend([v as u8, v as u8, v as u8, 255]);
            }
        }
        out
    }

    /// A box blur of radius `r`, as a lens out of focus or a shaken hand gives.
    fn blurred(rgba: &[u8], width: u32, height: u32, r: i64) -> Vec<u8> {
        let (w, h) = (width as i64, height as i64);
        let mut out = rgba.to_vec();
        for y in 0..h {
            for x in 0..w {
                let mut sum = [0u32; 3];
                let mut n = 0;
                for dy in -r..=r {
                    for dx in -r..=r {
                        let (sx, sy) = ((x + dx).clamp(0, w - 1), (y + dy).clamp(0, h - 1));
                        let i = ((sy * w + sx) * 4) as usize;
                        (0..3).for_each(|c| sum[c] += rgba[i + c] as u32);
                        n += 1;
                    }
                }
                let i = ((y * w + x) * 4) as usize;
                (0..3).for_each(|c| out[i + c] = (sum[c] / n) as u8);
            }
        }
        out
    }

    #[test]
    fn a_blurred_frame_scores_below_the_sharp_one_and_a_flat_one_scores_zero() {
        let sharp = checkers(160, 90);
        let soft = blurred(&sharp, 160, 90, 2);
        let softer = blurred(&sharp, 160, 90, 4);
        let s = sharpness(&sharp, 160, 90).unwrap();
        let b = sharpness(&soft, 160, 90).unwrap();
        let bb = sharpness(&softer, 160, 90).unwrap();
        assert!(s > 3.0 * b && b > bb && bb > 0.0, "sharp {s}, blurred {b}, more blurred {bb}");
        let flat = vec![128u8; 160 * 90 * 4];
        assert_eq!(sharpness(&flat, 160, 90).unwrap(), 0.0);
        // One white pixel in the middle of a black 5 x 3 frame: interior Laplacians 255, -1020, 255,
        // mean -170, mean square 390150, variance 361250.
        let mut dot = vec![0u8; 5 * 3 * 4];
        dot[(5 + 2) * 4..(5 + 2) * 4 + 3].copy_from_slice(&[255, 255, 255]);
        let score = sharpness(&dot, 5, 3).unwrap();
        assert!((score - 361_250.0).abs() < 1e-3, "{score}");
    }

    #[test]
    fn frames_of_the_wrong_size_are_refused_with_the_sizes() {
        let err = sharpness(&[0; 10], 4, 4).unwrap_err().to_string();
        assert!(err.contains("10 bytes for 4 x 4"), "{err}");
        assert!(sharpness(&[0; 2 * 2 * 4], 2, 2).is_err(), "too small to have an interior");
        assert!(sharpness(&[], u32::MAX, u32::MAX).is_err(), "no overflow on hostile sizes");
    }

    #[test]
    fn the_rate_keeps_long_videos_at_most_at_the_frame_limit() {
        assert_eq!(sample_rate(14.0), 2.0);
        assert_eq!(sample_rate(0.0), 2.0);
        assert_eq!(sample_rate(f64::NAN), 2.0);
        assert_eq!(sample_rate(300.0), 0.5);
        assert!((sample_rate(300.0) * 300.0 - MAX_VIDEO_FRAMES as f64).abs() < 1e-9);
    }

    #[test]
    fn frames_are_sampled_at_the_working_size() {
        assert_eq!(frame_size(3840, 2160, 1600), (1600, 900));
        assert_eq!(frame_size(1080, 1920, 1600), (900, 1600));
        assert_eq!(frame_size(640, 480, 1600), (640, 480), "never enlarged");
        assert_eq!(frame_size(1920, 1080, 1024), (1024, 576), "a small device's plan");
        assert_eq!(frame_size(0, 0, 1600), (1, 1));
        assert_eq!(frame_size(3840, 2160, 0), (1600, 900), "before the device plan: a desktop's size");
    }

    #[test]
    fn only_a_long_video_alone_is_matched_in_sequence() {
        assert_eq!(pair_window(41, 41), VIDEO_WINDOW);
        assert_eq!(pair_window(40, 40), 0, "up to 40 frames every pair is matched");
        assert_eq!(pair_window(60, 61), 0, "a photo besides the frames: the count decides");
        assert_eq!(pair_window(0, 100), 0);
        assert_eq!(pair_strategy(150, 150), Some(PairStrategy::Sequential { window: 12 }));
        assert_eq!(pair_strategy(10, 10), None);
    }

    /// Plays `frames` (time, score) through a sampler; the verdicts in order.
    fn play(duration: f64, frames: &[(f64, f64)]) -> Vec<Verdict> {
        let mut sampler = FrameSampler::new(duration);
        let mut verdicts: Vec<Verdict> = frames.iter().filter_map(|&(t, s)| sampler.offer(t, s).closed).collect();
        verdicts.extend(sampler.finish());
        verdicts
    }

    #[test]
    fn the_sharpest_frame_of_each_half_second_is_kept() {
        // 30 frames a second for 2 s; within each half second the sharpest is the one at +0.2 s.
        let frames: Vec<(f64, f64)> = (0..60)
            .map(|i| {
                let t = i as f64 / 30.0;
                let phase = t % 0.5;
                (t, if (phase - 0.2).abs() < 1e-6 { 100.0 } else { 50.0 + phase })
            })
            .collect();
        let verdicts = play(2.0, &frames);
        let times: Vec<f64> = verdicts
            .iter()
            .map(|v| match v {
                Verdict::Kept { time } => *time,
                Verdict::Blurred { time } => panic!("blurred at {time}"),
            })
            .collect();
        assert_eq!(times.len(), 4);
        for (k, t) in times.iter().enumerate() {
            assert!((t - (0.5 * k as f64 + 0.2)).abs() < 1e-6, "slot {k} kept {t}");
        }
    }

    #[test]
    fn a_slot_much_blurrier_than_the_ones_before_is_skipped() {
        // One frame a slot: four sharp, a shaken one, a sharp one again.
        let scores = [100.0, 110.0, 90.0, 105.0, 20.0, 95.0];
        let frames: Vec<(f64, f64)> = scores.iter().enumerate().map(|(i, &s)| (0.5 * i as f64 + 0.1, s)).collect();
        let verdicts = play(3.0, &frames);
        assert_eq!(verdicts.len(), 6);
        assert_eq!(verdicts[4], Verdict::Blurred { time: 2.1 });
        assert!(verdicts.iter().enumerate().all(|(i, v)| i == 4 || matches!(v, Verdict::Kept { .. })), "{verdicts:?}");
        // Too few slots before it to judge: the first three are always kept, however soft.
        let early = play(2.0, &[(0.1, 100.0), (0.6, 100.0), (1.1, 1.0)]);
        assert!(early.iter().all(|v| matches!(v, Verdict::Kept { .. })), "{early:?}");
    }

    #[test]
    fn no_more_than_the_limit_is_kept_and_the_offer_says_when_to_capture() {
        let mut sampler = FrameSampler::new(0.0);
        let first = sampler.offer(0.0, 5.0);
        assert_eq!(first, Offer { closed: None, capture: true });
        assert_eq!(sampler.offer(0.1, 4.0), Offer { closed: None, capture: false }, "softer than the slot's best");
        assert_eq!(sampler.offer(0.2, 6.0), Offer { closed: None, capture: true });
        assert_eq!(sampler.offer(0.5, 1.0), Offer { closed: Some(Verdict::Kept { time: 0.2 }), capture: true });
        let mut t = 1.0;
        while !sampler.full() {
            sampler.offer(t, 10.0);
            t += 0.5;
        }
        assert_eq!(sampler.kept(), MAX_VIDEO_FRAMES);
        assert_eq!(sampler.offer(t, 10.0).closed, None, "a full sampler keeps nothing more");
        assert_eq!(sampler.finish(), None);
    }
}
