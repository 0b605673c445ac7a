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
        let photos: Vec<(usize, u64)> = self
            .images
            .iter()
            .map(|e| (e.features.len(), decode_peak_bytes(e.width, e.height, max_side, self.options.upsample_below_px)))
            .collect();
        estimate(&photos, device_memory_gib)
    }
}

/// The estimate for photos given as (features, decode peak bytes).
pub fn estimate(photos: &[(usize, u64)], device_memory_gib: f64) -> MemoryEstimate {
    // The training copy as a 4:3 photo at this device's size (see [`training_copy_px`]).
    let copy_px = training_copy_px(device_memory_gib) as u64;
    let kept = |features: usize| {
        (features * (DESCRIPTOR_LEN + 20 + 3 + 16)) as u64 + copy_px * (copy_px * 3 / 4) * 4 + 48 * 36 * 4
    };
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
    MemoryEstimate {
        photos_bytes,
        decode_peak_bytes: decode,
        radiance_bytes: RADIANCE_BYTES,
        total_bytes: total,
        warning,
        stop,
    }
}

/// What an iOS Safari tab may take: WebKit closes tabs near 1 to 1.5 GB
/// and tells the page nothing (no `navigator.deviceMemory`), so the plan
/// assumes the low end's middle.
pub const IOS_TAB_BYTES: u64 = 1280 << 20;
/// A phone photo as planned for: 12 MP (4032 x 3024).
pub const PHONE_PHOTO: (u32, u32) = (4032, 3024);
/// Working-copy sides tried, largest first. Not below 1024: smaller copies
/// are upsampled for SIFT (`upsample_below_px`), which costs four times more.
const WORKING_SIDES: [u32; 3] = [1600, 1280, 1024];
/// The field's hash table on a small device (2^15 entries a level on the page).
const SMALL_DEVICE_LOG2_TABLE: u32 = 14;
/// At or below this a tab counts as small for the field.
const SMALL_TAB_BYTES: u64 = 768 << 20;
/// The page lets the field's GPU state take at most this share of the tab.
const GPU_SHARE_OF_TAB: u64 = 8;

/// How the page fits a device: the tab's budget, the working-copy size,
/// how many workers decode at once, and the field's table.
#[derive(Debug, Clone, PartialEq)]
pub struct DevicePlan {
    /// What one tab may use; `None` when the device does not say (a desktop
    /// browser without `navigator.deviceMemory`): then only the wasm limits apply.
    pub tab_bytes: Option<u64>,
    pub max_side_px: u32,
    /// Workers that decode photos at the same time.
    pub decoders: usize,
    /// The largest hash table (log2 entries a level) and GPU state the field may take.
    pub max_log2_table: Option<u32>,
    pub gpu_state_bytes: Option<u64>,
    /// What was downsized and why, for the log; `None` when nothing was.
    pub note: Option<String>,
}

/// What one tab may use: half of `navigator.deviceMemory` (GiB; Chromium
/// reports 0.25 to 8), [`IOS_TAB_BYTES`] on iOS, `None` when unknown.
pub fn tab_budget_bytes(device_memory_gib: f64, ios: bool) -> Option<u64> {
    if ios {
        return Some(IOS_TAB_BYTES);
    }
    (device_memory_gib.is_finite() && device_memory_gib > 0.0)
        .then(|| ((device_memory_gib.min(64.0) * (1u64 << 30) as f64) as u64 / 2).min(WASM_LIMIT_BYTES))
}

/// The plan for a device with `device_memory_gib` (0 when unknown), on iOS
/// or not, where the page would decode with `workers` workers at once.
/// Decoding a 12 MP photo is the peak ([`decode_peak_bytes`], about 200 MB
/// at 1600 px); the decoders together get half the tab, so the plan keeps
/// 1600 px with fewer decoders, then takes smaller working copies.
pub fn device_plan(device_memory_gib: f64, ios: bool, workers: usize) -> DevicePlan {
    let workers = workers.max(1);
    let Some(tab) = tab_budget_bytes(device_memory_gib, ios) else {
        return DevicePlan {
            tab_bytes: None,
            max_side_px: WORKING_SIDES[0],
            decoders: workers,
            max_log2_table: None,
            gpu_state_bytes: None,
            note: None,
        };
    };
    let (w, h) = PHONE_PHOTO;
    // At 1024 px and up the working copy is not upsampled for SIFT.
    let fits = |side: u32, n: usize| n as u64 * decode_peak_bytes(w, h, side, side) <= tab / 2;
    let (side, decoders) = WORKING_SIDES
        .iter()
        .find_map(|&side| (1..=workers).rev().find(|&n| fits(side, n)).map(|n| (side, n)))
        .unwrap_or((WORKING_SIDES[WORKING_SIDES.len() - 1], 1));
    let small = tab <= SMALL_TAB_BYTES;
    let max_log2_table = small.then_some(SMALL_DEVICE_LOG2_TABLE);
    let mut changes = Vec::new();
    if side < WORKING_SIDES[0] {
        changes.push(format!("working copies of {side} px instead of {} px", WORKING_SIDES[0]));
    }
    if decoders < workers {
        changes.push(format!(
            "{decoders} photo{} decoded at a time instead of {workers}",
            if decoders == 1 { "" } else { "s" }
        ));
    }
    if let Some(log2) = max_log2_table {
        changes.push(format!("a radiance field of 2^{log2} table entries a level"));
    }
    let source = if ios {
        "an iOS tab, which Safari closes near 1 to 1.5 GB".to_string()
    } else {
        format!("{device_memory_gib} GB of device memory")
    };
    let note = (!changes.is_empty()).then(|| {
        format!("Fitting {source} (a budget of {:.0} MiB for this tab): {}.", tab as f64 / MIB, changes.join(", "))
    });
    DevicePlan {
        tab_bytes: Some(tab),
        max_side_px: side,
        decoders,
        max_log2_table,
        gpu_state_bytes: Some(tab / GPU_SHARE_OF_TAB),
        note,
    }
}

impl Session {
    /// Takes the plan's working-copy size for the photos that come in from now on.
    pub fn fit_device(&mut self, plan: &DevicePlan) {
        self.options.intake.max_side_px = plan.max_side_px;
    }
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
/// `TRAINING_STEPS_PX` at which they do (never below 160 px); with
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
    let px = TRAINING_STEPS_PX
        .iter()
        .copied()
        .filter(|&px| px < own)
        .find(|&px| bytes_at(px) <= budget_bytes)
        .unwrap_or(160);
    (px, true)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phones_get_a_plan_and_desktops_keep_theirs() {
        // A desktop browser that does not say: nothing changes.
        let desktop = device_plan(0.0, false, 3);
        assert_eq!((desktop.max_side_px, desktop.decoders, desktop.note.as_deref()), (1600, 3, None));
        // 8 GB: 4 GiB for the tab, every worker decodes at 1600 px.
        assert_eq!(device_plan(8.0, false, 3).note, None);
        // iOS: 1280 MiB, 640 for decoding: three 12 MP decodes at 1600 px (about 200 MB each) fit, four do not.
        let ios = device_plan(0.0, true, 4);
        assert_eq!((ios.tab_bytes, ios.max_side_px, ios.decoders), (Some(IOS_TAB_BYTES), 1600, 3), "{ios:?}");
        assert!(
            ios.note.as_deref().is_some_and(|n| n.contains("iOS") && n.contains("3 photos decoded at a time")),
            "{ios:?}"
        );
        assert_eq!(ios.max_log2_table, None);
        // A 1 GB Android phone: 512 MiB for the tab, one decoder, a smaller table.
        let small = device_plan(1.0, false, 3);
        assert_eq!((small.max_side_px, small.decoders, small.max_log2_table), (1600, 1, Some(14)), "{small:?}");
        // 0.5 GB: the working copies shrink until one decode fits 128 MiB.
        let tiny = device_plan(0.5, false, 3);
        assert!(tiny.max_side_px < 1600 && tiny.decoders == 1, "{tiny:?}");
        assert!(decode_peak_bytes(4032, 3024, tiny.max_side_px, tiny.max_side_px) <= tiny.tab_bytes.unwrap() / 2);
        assert!(
            tiny.note.as_deref().is_some_and(|n| n.contains(&format!("working copies of {} px", tiny.max_side_px))),
            "{tiny:?}"
        );
        // Whatever the plan, the decoders' peak fits half the tab (or it is the smallest plan).
        for gib in [0.25, 0.5, 1.0, 2.0, 4.0, 8.0] {
            let plan = device_plan(gib, false, 4);
            let peak = plan.decoders as u64 * decode_peak_bytes(4032, 3024, plan.max_side_px, plan.max_side_px);
            assert!(
                peak <= plan.tab_bytes.unwrap() / 2 || (plan.max_side_px, plan.decoders) == (1024, 1),
                "{gib} GB: {plan:?}"
            );
        }
    }

    #[test]
    fn sixty_twelve_megapixel_photos_fit_an_ios_tab() {
        // The reconstructing worker holds 60 photos' features (8192 a photo
        // at most, the SIFT budget) and the field; the decoders' peak comes on top.
        let plan = device_plan(0.0, true, 4);
        let photo = decode_peak_bytes(4032, 3024, plan.max_side_px, 1024);
        let e = estimate(&[(8192, photo); 60], 0.0);
        let peak = e.total_bytes + plan.decoders as u64 * photo;
        assert!(peak < IOS_TAB_BYTES, "{} MiB of {} MiB", peak >> 20, IOS_TAB_BYTES >> 20);
        assert!(e.warning.is_none(), "{e:?}");
    }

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
        let scene = crate::synthetic::render::render_textured_scene(&crate::synthetic::render::RenderOptions {
            width: 160,
            height: 120,
            num_views: 2,
            ..Default::default()
        })
        .unwrap();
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
