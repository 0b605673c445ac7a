//! Rendering novel views at any size, and the two scores NeRF papers report:
//! PSNR over RGB in [0, 1], and SSIM (Wang et al. 2004) with the usual 11x11
//! Gaussian window of sigma 1.5, K1 = 0.01, K2 = 0.03, over the window
//! positions that fit inside the image ("valid", as TensorFlow's
//! `tf.image.ssim`), averaged over the three channels.

use nalgebra::Vector2;

use super::field::Field;
use super::occupancy::OccupancyGrid;
use super::render::{march_ray, MarchOptions, RayScratch};
use super::scene::SceneBox;
use crate::error::{Error, Result};
use crate::geometry::{Camera, Rigid3};
use crate::io::image::DecodedImage;
use crate::parallel;

const SSIM_WINDOW: usize = 11;
const SSIM_SIGMA: f64 = 1.5;
const SSIM_K1: f64 = 0.01;
const SSIM_K2: f64 = 0.03;
/// PSNR is capped here for identical images (an infinite score helps no table).
pub const PSNR_CAP_DB: f64 = 100.0;

/// An RGB f32 image, row-major, interleaved, values in [0, 1].
#[derive(Debug, Clone, PartialEq)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<f32>,
}

impl RgbImage {
    /// An RGBA8 image composited over `background` (alpha as coverage).
    pub fn from_rgba_over(image: &DecodedImage, background: [f32; 3]) -> Self {
        let rgb = image
            .rgba
            .chunks_exact(4)
            .flat_map(|px| {
                let alpha = px[3] as f32 / 255.0;
                [0, 1, 2].map(|k| px[k] as f32 / 255.0 * alpha + background[k] * (1.0 - alpha))
            })
            .collect();
        Self { width: image.width, height: image.height, rgb }
    }

    /// Opaque RGBA8, rounded.
    pub fn to_rgba8(&self) -> DecodedImage {
        let rgba = self
            .rgb
            .chunks_exact(3)
            .flat_map(|px| [px[0], px[1], px[2], 1.0].map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8))
            .collect();
        DecodedImage { width: self.width, height: self.height, rgba }
    }
}

/// Renders the view of `camera` at `cam_from_world`, at `width` x `height`
/// (the camera is scaled to that size), over `background`.
#[allow(clippy::too_many_arguments)]
pub fn render_view(
    field: &Field,
    occupancy: &OccupancyGrid,
    scene: &SceneBox,
    camera: &Camera,
    cam_from_world: &Rigid3,
    width: u32,
    height: u32,
    background: [f32; 3],
    march: &MarchOptions,
    threads: usize,
) -> Result<RgbImage> {
    if width == 0 || height == 0 {
        return Err(Error::InvalidInput { detail: format!("cannot render a {width}x{height} view") });
    }
    let camera = camera.scaled(width as f64 / camera.width as f64, width, height);
    let mut rows: Vec<Vec<f32>> = vec![Vec::new(); height as usize];
    // Bands of 4 rows over a pool of `threads` (0: the caller's pool).
    parallel::with_threads(threads, || {
        parallel::for_each_chunk_mut(&mut rows, 4, |first, chunk| {
            let mut scratch = RayScratch::default();
            for (k, row) in chunk.iter_mut().enumerate() {
                let y = (first + k) as f64 + 0.5;
                row.reserve(width as usize * 3);
                for x in 0..width {
                    let ray = scene.ray_through_pixel(&camera, cam_from_world, Vector2::new(x as f64 + 0.5, y));
                    let out = march_ray(field, occupancy, &ray, march, 0.5, background, &mut scratch);
                    row.extend_from_slice(&out.rgb);
                }
            }
        })
    });
    Ok(RgbImage { width, height, rgb: rows.concat() })
}

fn same_size(a: &RgbImage, b: &RgbImage) -> Result<()> {
    if a.width != b.width || a.height != b.height || a.rgb.len() != b.rgb.len() || a.rgb.is_empty() {
        return Err(Error::InvalidInput {
            detail: format!(
                "comparing a {}x{} image with a {}x{} one; render at the test image's size",
                a.width, a.height, b.width, b.height
            ),
        });
    }
    Ok(())
}

/// Peak signal-to-noise ratio in dB of `a` against `b` (peak 1).
pub fn psnr(a: &RgbImage, b: &RgbImage) -> Result<f64> {
    same_size(a, b)?;
    let mse = a.rgb.iter().zip(&b.rgb).map(|(x, y)| ((x - y) as f64).powi(2)).sum::<f64>() / a.rgb.len() as f64;
    Ok(if mse <= 0.0 { PSNR_CAP_DB } else { (-10.0 * mse.log10()).min(PSNR_CAP_DB) })
}

/// PSNR of `render` against `truth` on the right half of the picture after
/// a per-channel gain and offset fitted (least squares) on the left half:
/// NeRF-W's protocol for a photo whose exposure the field cannot know (a
/// held-out one, when training learns each photo's appearance), so that a
/// field scored this way is not paid for guessing the exposure.
pub fn psnr_colour_fitted(render: &RgbImage, truth: &RgbImage) -> Result<f64> {
    same_size(render, truth)?;
    let (w, h) = (render.width as usize, render.height as usize);
    let half = w / 2;
    if half == 0 || h == 0 {
        return Err(Error::InvalidInput { detail: format!("a {w}x{h} picture has no halves to fit and score") });
    }
    let mut squared = 0.0f64;
    let mut count = 0usize;
    for c in 0..3 {
        let at = |img: &RgbImage, x: usize, y: usize| img.rgb[(y * w + x) * 3 + c] as f64;
        let (mut sx, mut sy, mut sxx, mut sxy, mut n) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for y in 0..h {
            for x in 0..half {
                let (a, b) = (at(render, x, y), at(truth, x, y));
                sx += a;
                sy += b;
                sxx += a * a;
                sxy += a * b;
                n += 1.0;
            }
        }
        let variance = sxx - sx * sx / n;
        let gain = if variance > 1e-12 { (sxy - sx * sy / n) / variance } else { 1.0 };
        let offset = (sy - gain * sx) / n;
        for y in 0..h {
            for x in half..w {
                let fitted = gain * at(render, x, y) + offset;
                squared += (fitted - at(truth, x, y)).powi(2);
                count += 1;
            }
        }
    }
    let mse = squared / count.max(1) as f64;
    Ok(if mse <= 0.0 { PSNR_CAP_DB } else { (-10.0 * mse.log10()).min(PSNR_CAP_DB) })
}

fn gaussian_window() -> [f64; SSIM_WINDOW] {
    let mut w = [0.0; SSIM_WINDOW];
    let half = (SSIM_WINDOW / 2) as f64;
    for (i, v) in w.iter_mut().enumerate() {
        *v = (-((i as f64 - half).powi(2)) / (2.0 * SSIM_SIGMA * SSIM_SIGMA)).exp();
    }
    let sum: f64 = w.iter().sum();
    w.map(|v| v / sum)
}

/// Separable "valid" filtering of one channel plane.
fn filter_valid(plane: &[f64], width: usize, height: usize, window: &[f64; SSIM_WINDOW]) -> Vec<f64> {
    let (ow, oh) = (width - SSIM_WINDOW + 1, height - SSIM_WINDOW + 1);
    let mut horizontal = vec![0.0; ow * height];
    for y in 0..height {
        for x in 0..ow {
            horizontal[y * ow + x] = (0..SSIM_WINDOW).map(|k| window[k] * plane[y * width + x + k]).sum();
        }
    }
    let mut out = vec![0.0; ow * oh];
    for y in 0..oh {
        for x in 0..ow {
            out[y * ow + x] = (0..SSIM_WINDOW).map(|k| window[k] * horizontal[(y + k) * ow + x]).sum();
        }
    }
    out
}

/// Mean structural similarity of `a` and `b` (1 for identical images).
pub fn ssim(a: &RgbImage, b: &RgbImage) -> Result<f64> {
    same_size(a, b)?;
    let (w, h) = (a.width as usize, a.height as usize);
    if w < SSIM_WINDOW || h < SSIM_WINDOW {
        return Err(Error::InvalidInput {
            detail: format!("SSIM needs images of at least {SSIM_WINDOW}x{SSIM_WINDOW} pixels, got {w}x{h}"),
        });
    }
    let window = gaussian_window();
    let (c1, c2) = ((SSIM_K1).powi(2), (SSIM_K2).powi(2));
    let mut total = 0.0;
    for channel in 0..3 {
        let x: Vec<f64> = a.rgb.iter().skip(channel).step_by(3).map(|v| *v as f64).collect();
        let y: Vec<f64> = b.rgb.iter().skip(channel).step_by(3).map(|v| *v as f64).collect();
        let xx: Vec<f64> = x.iter().map(|v| v * v).collect();
        let yy: Vec<f64> = y.iter().map(|v| v * v).collect();
        let xy: Vec<f64> = x.iter().zip(&y).map(|(p, q)| p * q).collect();
        let [mx, my, sxx, syy, sxy] = [&x, &y, &xx, &yy, &xy].map(|p| filter_valid(p, w, h, &window));
        let mut sum = 0.0;
        for i in 0..mx.len() {
            let (mux, muy) = (mx[i], my[i]);
            let (vx, vy, cov) = (sxx[i] - mux * mux, syy[i] - muy * muy, sxy[i] - mux * muy);
            sum += ((2.0 * mux * muy + c1) * (2.0 * cov + c2)) / ((mux * mux + muy * muy + c1) * (vx + vy + c2));
        }
        total += sum / mx.len() as f64;
    }
    Ok(total / 3.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::rng::Rng;

    fn noise_image(seed: u64, w: u32, h: u32) -> RgbImage {
        let mut rng = Rng::new(seed);
        RgbImage { width: w, height: h, rgb: (0..w * h * 3).map(|_| rng.next_f64() as f32).collect() }
    }

    #[test]
    fn psnr_of_a_known_error() {
        let a = RgbImage { width: 2, height: 1, rgb: vec![0.5; 6] };
        let b = RgbImage { width: 2, height: 1, rgb: vec![0.6; 6] };
        // MSE 0.01 -> 20 dB.
        assert!((psnr(&a, &b).unwrap() - 20.0).abs() < 1e-4);
        assert_eq!(psnr(&a, &a).unwrap(), PSNR_CAP_DB);
        assert!(psnr(&a, &RgbImage { width: 1, height: 1, rgb: vec![0.0; 3] }).is_err());
    }

    #[test]
    fn ssim_is_one_for_equal_images_and_drops_with_structure_loss() {
        let a = noise_image(1, 32, 24);
        assert!((ssim(&a, &a).unwrap() - 1.0).abs() < 1e-12);
        // A constant shift keeps structure: luminance term only, SSIM stays high.
        let shifted = RgbImage { rgb: a.rgb.iter().map(|v| v * 0.9 + 0.05).collect(), ..a.clone() };
        let s_shift = ssim(&a, &shifted).unwrap();
        // Independent noise has no structure in common: SSIM near 0.
        let s_noise = ssim(&a, &noise_image(2, 32, 24)).unwrap();
        assert!(s_shift > 0.95 && s_noise.abs() < 0.1, "shift {s_shift}, noise {s_noise}");
        assert!(ssim(&noise_image(1, 8, 8), &noise_image(2, 8, 8)).is_err());
    }

    #[test]
    fn rgba_composites_over_the_background() {
        let image = DecodedImage { width: 1, height: 1, rgba: vec![255, 0, 0, 51] };
        let rgb = RgbImage::from_rgba_over(&image, [1.0, 1.0, 1.0]).rgb;
        // alpha 0.2: 0.2 * red + 0.8 * white.
        assert!((rgb[0] - 1.0).abs() < 1e-6 && (rgb[1] - 0.8).abs() < 1e-6);
    }

    #[test]
    fn a_colour_fitted_score_forgives_exposure_and_nothing_else() {
        let mut rng = crate::synthetic::rng::Rng::new(3);
        let (w, h) = (20u32, 10u32);
        let truth =
            RgbImage { width: w, height: h, rgb: (0..w * h * 3).map(|_| rng.uniform(0.1, 0.9) as f32).collect() };
        // A render of another exposure: gain and offset per channel.
        let exposed = RgbImage {
            width: w,
            height: h,
            rgb: truth
                .rgb
                .iter()
                .enumerate()
                .map(|(i, v)| [0.8, 1.1, 0.9][i % 3] * v + [0.05, -0.02, 0.0][i % 3])
                .collect(),
        };
        assert!(psnr(&exposed, &truth).unwrap() < 30.0);
        assert!(psnr_colour_fitted(&exposed, &truth).unwrap() > 60.0);
        // Noise in the right half stays: the fit cannot see it.
        let mut noisy = truth.clone();
        for y in 0..h as usize {
            for x in (w as usize / 2)..w as usize {
                for c in 0..3 {
                    noisy.rgb[(y * w as usize + x) * 3 + c] += rng.uniform(-0.1, 0.1) as f32;
                }
            }
        }
        let fitted = psnr_colour_fitted(&noisy, &truth).unwrap();
        assert!(fitted < 30.0 && fitted > 20.0, "{fitted}");
        assert!(psnr_colour_fitted(
            &RgbImage { width: 1, height: 1, rgb: vec![0.0; 3] },
            &RgbImage { width: 1, height: 1, rgb: vec![0.0; 3] }
        )
        .is_err());
    }
}
