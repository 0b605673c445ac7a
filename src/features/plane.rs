//! A single-channel f32 image with the few operations the scale space
//! needs: separable Gaussian blur, 2x down- and upsampling.

/// Normalised Gaussian taps for `sigma`, 4 sigma each side: shared by the
/// CPU blur and the GPU kernel so both use identical weights.
pub fn gaussian_kernel(sigma: f32) -> Vec<f32> {
    let radius = ((4.0 * sigma).ceil() as usize).max(1);
    let mut kernel: Vec<f32> = (0..=2 * radius)
        .map(|i| {
            let d = i as f32 - radius as f32;
            (-d * d / (2.0 * sigma * sigma)).exp()
        })
        .collect();
    let sum: f32 = kernel.iter().sum();
    kernel.iter_mut().for_each(|k| *k /= sum);
    kernel
}

#[derive(Debug, Clone, PartialEq)]
pub struct Plane {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl Plane {
    pub fn new(width: usize, height: usize) -> Self {
        Self { width, height, data: vec![0.0; width * height] }
    }

    pub fn from_pixels(width: usize, height: usize, data: Vec<f32>) -> Self {
        assert_eq!(data.len(), width * height, "plane data must be width * height");
        Self { width, height, data }
    }

    #[inline]
    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }

    /// Gaussian blur with standard deviation `sigma` (pixels), borders
    /// replicated. The kernel spans 4 sigma each side, as OpenCV's SIFT does.
    pub fn blurred(&self, sigma: f32) -> Plane {
        if sigma <= 0.0 {
            return self.clone();
        }
        let kernel = gaussian_kernel(sigma);
        let radius = kernel.len() / 2;
        let (w, h) = (self.width, self.height);
        // Rows, then columns; both passes sum the taps in the same order as
        // the GPU kernel, and run on row bands in parallel natively.
        let mut horizontal = Plane::new(w, h);
        crate::parallel::for_row_bands(&mut horizontal.data, w, |first_row, band| {
            let mut row = vec![0.0f32; w + 2 * radius];
            for (r, dst) in band.chunks_exact_mut(w).enumerate() {
                let y = first_row + r;
                let src = &self.data[y * w..(y + 1) * w];
                row[..radius].fill(src[0]);
                row[radius..radius + w].copy_from_slice(src);
                row[radius + w..].fill(src[w - 1]);
                // Tap by tap over the whole row (vectorises), which sums
                // each output's taps in the GPU kernel's order.
                for (i, k) in kernel.iter().enumerate() {
                    for (out, v) in dst.iter_mut().zip(&row[i..i + w]) {
                        *out += k * v;
                    }
                }
            }
        });
        // Vertical pass over whole rows, which keeps memory access linear.
        let mut out = Plane::new(w, h);
        crate::parallel::for_row_bands(&mut out.data, w, |first_row, band| {
            for (r, dst) in band.chunks_exact_mut(w).enumerate() {
                let y = first_row + r;
                for (i, k) in kernel.iter().enumerate() {
                    let sy = (y + i).saturating_sub(radius).min(h - 1);
                    let src = &horizontal.data[sy * w..(sy + 1) * w];
                    for (d, s) in dst.iter_mut().zip(src) {
                        *d += k * s;
                    }
                }
            }
        });
        out
    }

    /// `self - other`, pixel by pixel (a difference of Gaussians).
    pub fn minus(&self, other: &Plane) -> Plane {
        Plane::from_pixels(self.width, self.height, self.data.iter().zip(&other.data).map(|(a, b)| a - b).collect())
    }

    /// Every second pixel in each direction (the next octave's base).
    pub fn half(&self) -> Plane {
        let (w, h) = ((self.width / 2).max(1), (self.height / 2).max(1));
        let mut out = Plane::new(w, h);
        for y in 0..h {
            for x in 0..w {
                out.data[y * w + x] = self.at((2 * x).min(self.width - 1), (2 * y).min(self.height - 1));
            }
        }
        out
    }

    /// Bilinear 2x upsampling in OpenCV's convention (output pixel x samples
    /// input x / 2), so coordinates in the result are exactly twice the input's.
    pub fn doubled(&self) -> Plane {
        let (w, h) = (self.width * 2, self.height * 2);
        // Even outputs copy an input sample, odd ones average two (weights
        // 1/2 each): the bilinear weights at x / 2, without a floor per pixel.
        let last = self.width - 1;
        let widen = |src: &[f32], dst: &mut [f32]| {
            for (x, pair) in dst.chunks_exact_mut(2).enumerate() {
                pair[0] = src[x];
                pair[1] = src[x] * 0.5 + src[(x + 1).min(last)] * 0.5;
            }
        };
        let mut data = vec![0f32; w * h];
        let mut below = vec![0f32; w];
        for y in 0..self.height {
            let (even, rest) = data[2 * y * w..(2 * y + 2) * w].split_at_mut(w);
            widen(&self.data[y * self.width..(y + 1) * self.width], even);
            let y1 = (y + 1).min(self.height - 1);
            widen(&self.data[y1 * self.width..(y1 + 1) * self.width], &mut below);
            for ((odd, a), b) in rest.iter_mut().zip(even.iter()).zip(&below) {
                *odd = a * 0.5 + b * 0.5;
            }
        }
        Plane { width: w, height: h, data }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blur_keeps_the_mean_and_spreads_an_impulse_like_a_gaussian() {
        let mut impulse = Plane::new(41, 41);
        impulse.data[20 * 41 + 20] = 1.0;
        let sigma = 2.0;
        let blurred = impulse.blurred(sigma);
        let total: f32 = blurred.data.iter().sum();
        assert!((total - 1.0).abs() < 1e-4, "mass {total}");
        // Second moment along x equals sigma^2.
        let var: f32 = (0..41)
            .flat_map(|y| (0..41).map(move |x| (x, y)))
            .map(|(x, y)| blurred.at(x, y) * (x as f32 - 20.0).powi(2))
            .sum();
        assert!((var - sigma * sigma).abs() < 0.02, "variance {var}");
    }

    #[test]
    fn half_and_double_map_coordinates_by_two() {
        let plane = Plane::from_pixels(4, 2, (0..8).map(|v| v as f32).collect());
        assert_eq!(plane.half().data, vec![0.0, 2.0]);
        let up = plane.doubled();
        assert_eq!((up.width, up.height), (8, 4));
        assert_eq!(up.at(2, 0), plane.at(1, 0));
        assert!((up.at(1, 0) - 0.5).abs() < 1e-6);
    }
}
