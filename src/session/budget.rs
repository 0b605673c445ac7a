//! How much memory a session will need, said before a tab runs out: what
//! the photos taken in so far hold (features, colours, the training copy),
//! what decoding the largest of them takes at its peak in a worker, and the
//! radiance field. Compared with what the tab can have: a wasm32 instance
//! addresses at most 4 GiB, and phones kill tabs far sooner (about 1 GiB of
//! WebGPU buffers, a few hundred MB of page memory on small ones).

use super::{Session, RADIANCE_PX};
use crate::features::sift::DESCRIPTOR_LEN;

const MIB: f64 = (1u64 << 20) as f64;
/// What one wasm instance can address.
pub const WASM_LIMIT_BYTES: u64 = 4 << 30;
/// Above this the page warns: phones and small laptops may close the tab.
pub const WARN_BYTES: u64 = 1 << 30;
/// Above this the page stops taking photos: the worker would hit the wasm limit.
pub const STOP_BYTES: u64 = 3 << 30;
/// The radiance field on the CPU path (parameters, Adam, a gradient buffer,
/// occupancy: see `TrainOptions::browser`; 15.9 MB with one cascade, and
/// the page's 3 cascades add 2.1 MB).
const RADIANCE_BYTES: u64 = 18 << 20;

/// The estimate and what the page should do about it.
#[derive(Debug, Clone, PartialEq)]
pub struct MemoryEstimate {
    /// What the photos taken in hold, together.
    pub photos_bytes: u64,
    /// The largest photo's decode in a worker (RGBA at full size, the
    /// working copy, its grey plane and scale space).
    pub decode_peak_bytes: u64,
    pub radiance_bytes: u64,
    /// The reconstructing worker's peak: photos, matching and the field.
    pub total_bytes: u64,
    /// None when all is well; else a message for the page.
    pub warning: Option<String>,
    /// Whether to stop taking photos.
    pub stop: bool,
}

/// Bytes a photo's decode takes at its peak: `width` x `height` as decoded,
/// the working copy at most `max_side` on its longest side.
pub fn decode_peak_bytes(width: u32, height: u32, max_side: u32, upsample_below: u32) -> u64 {
    let full = width as u64 * height as u64 * 4;
    let scale = (max_side as f64 / width.max(height).max(1) as f64).min(1.0);
    let working = ((width as f64 * scale).round() * (height as f64 * scale).round()) as u64;
    let upsampled = if width.max(height) as f64 * scale < upsample_below as f64 { 4 } else { 1 };
    // RGBA + grey of the working copy; 6 Gaussian and 5 DoG levels of the
    // first octave as f32 (the later octaves add a third), gradients of one level.
    full + working * 8 + working * upsampled * 4 * (11 + 2) * 4 / 3
}

impl Session {
    /// The estimate for the photos taken in so far on a device with
    /// `device_memory_gib` (`navigator.deviceMemory`; 0 when the browser does not say).
    pub fn memory_estimate(&self, device_memory_gib: f64) -> MemoryEstimate {
        let max_side = self.options.intake.max_side_px;
        let photos: Vec<(usize, u64)> = self.images.iter().map(|e| (e.features.len(), decode_peak_bytes(e.width, e.height, max_side, self.options.upsample_below_px))).collect();
        estimate(&photos, device_memory_gib)
    }
}

/// The estimate for photos given as (features, decode peak bytes).
pub fn estimate(photos: &[(usize, u64)], device_memory_gib: f64) -> MemoryEstimate {
    let kept = |features: usize| (features * (DESCRIPTOR_LEN + 20 + 3 + 16)) as u64 + (RADIANCE_PX * RADIANCE_PX * 3 / 4 * 4) as u64 + 48 * 36 * 4;
    let photos_bytes: u64 = photos.iter().map(|&(features, _)| kept(features)).sum();
    let decode = photos.iter().map(|&(_, peak)| peak).max().unwrap_or(0);
    // Matching holds two images' distance rows at a time and the verified
    // pairs' inliers; tracks and the model are a fraction of the features.
    let total = photos_bytes * 3 / 2 + RADIANCE_BYTES;
    let device = (device_memory_gib * (1u64 << 30) as f64) as u64;
    let count = photos.len();
    let (warning, stop) = if total > STOP_BYTES {
        (Some(format!("{count} photos need about {:.0} MiB in one tab, near the 4 GiB a page can address: no more photos are taken in; use fewer, or photos from a shorter walk", total as f64 / MIB)), true)
    } else if total > WARN_BYTES || (device > 0 && total > device / 2) {
        (Some(format!("{count} photos need about {:.0} MiB: a phone or a small laptop may close the tab; fewer photos are safer", total as f64 / MIB)), false)
    } else {
        (None, false)
    };
    MemoryEstimate { photos_bytes, decode_peak_bytes: decode, radiance_bytes: RADIANCE_BYTES, total_bytes: total, warning, stop }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_50_megapixel_decode_is_counted_at_full_size_and_a_working_copy_is_bounded() {
        // 8660 x 5773 RGBA is 200 MB before the 1600 px working copy exists.
        let peak = decode_peak_bytes(8660, 5773, 1600, 1024);
        assert!(peak > 200_000_000 && peak < 400_000_000, "{peak}");
        // A 640 px photo is upsampled for SIFT, so its scale space is 4x its pixels.
        assert!(decode_peak_bytes(640, 480, 1600, 1024) > 640 * 480 * 4 * 4 * 11);
    }

    #[test]
    fn the_estimate_grows_with_the_photos_and_warns_then_stops() {
        let scene = crate::synthetic::render::render_textured_scene(&crate::synthetic::render::RenderOptions { width: 160, height: 120, num_views: 2, ..Default::default() }).unwrap();
        let mut session = Session::new();
        assert_eq!(session.memory_estimate(0.0).warning, None);
        for view in &scene.views {
            session.add_decoded(&view.name, view.image.clone());
        }
        let two = session.memory_estimate(8.0);
        assert!(two.photos_bytes > 2 * 77_000 && two.warning.is_none() && !two.stop, "{two:?}");
        assert_eq!(two.decode_peak_bytes, decode_peak_bytes(160, 120, 1600, 1024));
        // A long walk at 12k features a photo: 200 photos are fine on a
        // desktop, not on a 1 GiB phone; 400 warn everywhere; 1200 stop.
        let walk = |n: usize| vec![(12_000usize, 50u64 << 20); n];
        assert_eq!(estimate(&walk(200), 8.0).warning, None);
        assert!(estimate(&walk(200), 1.0).warning.is_some());
        let many = estimate(&walk(400), 0.0);
        assert!(many.warning.as_deref().is_some_and(|w| w.contains("may close the tab")) && !many.stop, "{many:?}");
        let too_many = estimate(&walk(1200), 0.0);
        assert!(too_many.stop && too_many.warning.as_deref().is_some_and(|w| w.contains("4 GiB")), "{too_many:?}");
    }
}
