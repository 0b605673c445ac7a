//! Readers for the ground truth that ships with public benchmark data:
//! Middlebury multi-view `*_par.txt` (one line per image: name, K row-major,
//! R row-major, t, with `x ~ K [R | t] X`, pixel origin at the top-left) and
//! NeRF-synthetic `transforms_*.json` (camera-to-world in OpenGL axes and
//! `camera_angle_x`). Both come out as COLMAP-convention reconstructions so
//! an estimate can be scored against them directly.

use nalgebra::{Matrix3, Vector3};

use super::transforms_json::{read_transforms_json, reconstruction_from_transforms};
use crate::error::{Error, Result};
use crate::geometry::reconstruction::{CameraId, ImageId};
use crate::geometry::{Camera, Image, Reconstruction, Rigid3};

/// Middlebury K matrices have zero skew to the printed precision; larger
/// skew means the file is not what we think it is.
const MAX_SKEW_PX: f64 = 1e-6;

/// One view of a Middlebury `_par.txt`.
#[derive(Debug, Clone, PartialEq)]
pub struct MiddleburyView {
    pub name: String,
    pub calibration: Matrix3<f64>,
    /// The printed rotation, projected to the nearest rotation, and t.
    pub cam_from_world: Rigid3,
}

/// Parses a Middlebury `*_par.txt`. The first line is the view count.
pub fn read_middlebury_par(file_name: &str, text: &str) -> Result<Vec<MiddleburyView>> {
    let corrupt = |detail: String| Error::CorruptFile { file: file_name.to_string(), detail };
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    let (_, first) = lines.next().ok_or_else(|| corrupt("empty file".into()))?;
    let count: usize =
        first.trim().parse().map_err(|_| corrupt(format!("first line {first:?} should be the number of views")))?;
    let mut views = Vec::with_capacity(count.min(10_000));
    for (i, line) in lines {
        let tokens: Vec<&str> = line.split_whitespace().collect();
        if tokens.len() != 22 {
            return Err(corrupt(format!(
                "line {}: expected a name and 21 numbers (K, R, t), found {} fields",
                i + 1,
                tokens.len()
            )));
        }
        let numbers = tokens[1..]
            .iter()
            .map(|t| t.parse::<f64>().map_err(|_| corrupt(format!("line {}: {t:?} is not a number", i + 1))))
            .collect::<Result<Vec<f64>>>()?;
        let calibration = Matrix3::from_row_slice(&numbers[0..9]);
        if calibration[(0, 1)].abs() > MAX_SKEW_PX || calibration[(2, 2)] != 1.0 {
            return Err(corrupt(format!("line {}: K is not an upper-triangular calibration with K33 = 1", i + 1)));
        }
        let rotation = Matrix3::from_row_slice(&numbers[9..18]);
        let translation = Vector3::new(numbers[18], numbers[19], numbers[20]);
        views.push(MiddleburyView {
            name: tokens[0].to_string(),
            calibration,
            cam_from_world: Rigid3::from_matrix_translation(&rotation, translation),
        });
    }
    if views.len() != count {
        return Err(corrupt(format!("the header says {count} views but {} are listed", views.len())));
    }
    Ok(views)
}

/// A reconstruction (no points) from Middlebury views; views with the same K
/// share a PINHOLE camera of the given image size.
pub fn middlebury_reconstruction(views: &[MiddleburyView], width: u32, height: u32) -> Reconstruction {
    let mut recon = Reconstruction::new();
    let mut calibrations: Vec<Matrix3<f64>> = Vec::new();
    for (i, view) in views.iter().enumerate() {
        let index = calibrations.iter().position(|k| *k == view.calibration).unwrap_or_else(|| {
            calibrations.push(view.calibration);
            calibrations.len() - 1
        });
        let camera_id = index as CameraId + 1;
        let k = &view.calibration;
        recon
            .cameras
            .entry(camera_id)
            .or_insert_with(|| Camera::pinhole(k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)], width, height));
        recon.images.insert(
            i as ImageId + 1,
            Image { name: view.name.clone(), camera_id, cam_from_world: view.cam_from_world, keypoints: Vec::new() },
        );
    }
    recon
}

/// A NeRF-synthetic `transforms_*.json` as a reconstruction. Its frames say
/// no image size, so it is given (400 for `lego-400`, 800 for the originals).
/// Image names are the file paths with the leading `./` removed and `.png` added.
pub fn read_nerf_synthetic(file_name: &str, text: &str, image_side_px: u32) -> Result<Reconstruction> {
    let dataset = read_transforms_json(file_name, text, Some((image_side_px, image_side_px)))?;
    let mut recon = reconstruction_from_transforms(&dataset, "./");
    for image in recon.images.values_mut() {
        if !image.name.ends_with(".png") {
            image.name.push_str(".png");
        }
    }
    Ok(recon)
}

#[cfg(test)]
mod tests {
    use super::*;

    const PAR: &str = "2\n\
        a.png 1520.4 0 302.32 0 1525.9 246.87 0 0 1 1 0 0 0 1 0 0 0 1 0 0 1\n\
        b.png 1520.4 0 302.32 0 1525.9 246.87 0 0 1 0 -1 0 1 0 0 0 0 1 0.5 0 1\n";

    #[test]
    fn par_file_gives_k_r_t_and_a_shared_camera() {
        let views = read_middlebury_par("x_par.txt", PAR).unwrap();
        assert_eq!(views.len(), 2);
        assert_eq!(views[0].calibration[(0, 2)], 302.32);
        let recon = middlebury_reconstruction(&views, 640, 480);
        assert_eq!(recon.cameras.len(), 1);
        // x ~ K [R | t] X for the world origin in view b: t = (0.5, 0, 1).
        let b = &recon.images[&2];
        let pixel = recon.cameras[&1].img_from_cam(&b.cam_from_world.transform_point(&Vector3::zeros())).unwrap();
        assert!((pixel.x - (1520.4 * 0.5 + 302.32)).abs() < 1e-9 && (pixel.y - 246.87).abs() < 1e-9);
    }

    #[test]
    fn par_file_errors_name_the_line() {
        let err = read_middlebury_par("x_par.txt", &PAR.replace("0.5 0 1", "0.5 0")).unwrap_err();
        assert!(err.to_string().starts_with("x_par.txt:") && err.to_string().contains("line 3"), "{err}");
        let err = read_middlebury_par("x_par.txt", &PAR.replacen('2', "3", 1)).unwrap_err();
        assert!(err.to_string().contains("says 3 views"), "{err}");
    }
}
