//! How much memory a session will need, said before a tab runs out: what
//! the photos taken in so far hold (features, colours, the training copy),
//! what decoding the largest of them takes at its peak in a worker, and the
//! radiance field. Compared with what the tab can have: a wasm32 instance
//! addresses at most 4 GiB, and phones kill tabs far sooner (about 1 GiB of
//! WebGPU buffers, a few hundred MB of page memory on small ones).

use super::Session;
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
    // The training copy as a 4:3 photo at this device's size (see [`training_copy_px`]).
    let copy_px = training_copy_px(device_memory_gib) as u64;
    let kept = |features: usize| (features * (DESCRIPTOR_LEN + 20 + 3 + 16)) as u64 + copy_px * (copy_px * 3 / 4) * 4 + 48 * 36 * 4;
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

/// The longest side of the training copy each photo keeps, by what the
/// device says of its memory (`navigator.deviceMemory`, which browsers cap
/// at 8; 0 when it does not say, as on a desktop Firefox or Safari): the
/// photo's working resolution up to [`super::RADIANCE_PX`] where there is
/// room (1024 x 768 RGBA is 3 MiB a photo), less on small devices. The copy
/// is made when the photo comes in, before the count of photos is known;
/// [`training_px`] steps it down again when the whole set would not fit.
pub fn training_copy_px(device_memory_gib: f64) -> u32 {
    match device_memory_gib {
        g if g.is_nan() || g <= 0.0 || g >= 8.0 => super::RADIANCE_PX,
        g if g >= 4.0 => 800,
        g if g >= 2.0 => 512,
        _ => 320,
    }
}

/// What the training copies of all the photos may hold together on a
/// device with `device_memory_gib` (0: unknown, taken as a desktop).
pub fn training_budget_bytes(device_memory_gib: f64) -> u64 {
    if device_memory_gib > 0.0 && device_memory_gib < 8.0 {
        ((device_memory_gib * (1u64 << 30) as f64) as u64 / 8).max(32 << 20)
    } else {
        768 << 20
    }
}

/// Longest sides the training copies step down through.
const TRAINING_STEPS_PX: [u32; 8] = [1600, 1024, 800, 640, 512, 400, 320, 160];

/// The longest side to train at: the photos' own (`sizes`, as kept) when
/// they fit `budget_bytes` as RGBA together, else the largest step of
/// [`TRAINING_STEPS_PX`] at which they do (never below 160 px); with
/// whether it stepped down.
pub fn training_px(sizes: &[(u32, u32)], budget_bytes: u64) -> (u32, bool) {
    let bytes_at = |px: u32| -> u64 {
        sizes
            .iter()
            .map(|&(w, h)| {
                let scale = (px as f64 / w.max(h).max(1) as f64).min(1.0);
                ((w as f64 * scale).round() * (h as f64 * scale).round()) as u64 * 4
            })
            .sum()
    };
    let own = sizes.iter().map(|&(w, h)| w.max(h)).max().unwrap_or(0);
    if bytes_at(own) <= budget_bytes {
        return (own, false);
    }
    let px = TRAINING_STEPS_PX.iter().copied().filter(|&px| px < own).find(|&px| bytes_at(px) <= budget_bytes).unwrap_or(160);
    (px, true)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_training_copy_is_the_working_resolution_on_a_desktop_and_smaller_on_small_devices() {
        // A desktop (or a browser that does not say) keeps 1024 px, at least 800 as the issue asks.
        assert_eq!(training_copy_px(0.0), 1024);
        assert_eq!(training_copy_px(8.0), 1024);
        assert!(training_copy_px(4.0) >= 800);
        assert!(training_copy_px(2.0) < 800 && training_copy_px(0.5) < training_copy_px(2.0));
        assert_eq!(training_copy_px(f64::NAN), 1024);
        // 50 photos at 1024 x 768 (150 MiB) fit a desktop's budget as they are.
        let fifty = vec![(1024, 768); 50];
        assert_eq!(training_px(&fifty, training_budget_bytes(0.0)), (1024, false));
        // 400 of them (1.2 GiB) do not: the largest step that fits 768 MiB is 800 px (400 x 800 x 600 x 4 = 732 MiB).
        let many = vec![(1024, 768); 400];
        assert_eq!(training_px(&many, training_budget_bytes(0.0)), (800, true));
        // A 2 GiB phone has 256 MiB for them: 50 such photos fit, 400 step down to 400 px (183 MiB; 512 px would be 300 MiB).
        assert_eq!(training_px(&fifty, training_budget_bytes(2.0)), (1024, false));
        assert_eq!(training_px(&many, training_budget_bytes(2.0)), (400, true));
        // Photos smaller than every step keep their size; nothing goes below 160 px.
        assert_eq!(training_px(&[(640, 480); 16], training_budget_bytes(0.0)), (640, false));
        assert_eq!(training_px(&vec![(1024, 768); 100_000], 1 << 20), (160, true));
        assert_eq!(training_px(&[], 0), (0, false));
    }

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
        // A long walk at 12k features a photo (and a 1024 px training copy
        // on a desktop, 3 MiB): 100 photos are fine on a desktop, 200 not on
        // a 1 GiB phone (320 px copies there); 400 warn everywhere; 1200 stop.
        let walk = |n: usize| vec![(12_000usize, 50u64 << 20); n];
        assert_eq!(estimate(&walk(100), 8.0).warning, None);
        assert!(estimate(&walk(200), 1.0).warning.is_some());
        let many = estimate(&walk(400), 0.0);
        assert!(many.warning.as_deref().is_some_and(|w| w.contains("may close the tab")) && !many.stop, "{many:?}");
        let too_many = estimate(&walk(1200), 0.0);
        assert!(too_many.stop && too_many.warning.as_deref().is_some_and(|w| w.contains("4 GiB")), "{too_many:?}");
    }
}
