//! CPU twin of `shaders/point_splat.wgsl`: draws each point as a
//! screen-aligned square `point_px` wide, snapped to whole pixels, with a depth test, into an RGBA8
//! buffer. Used where there is no WebGPU, and as the reference in parity tests.

use glam::{Mat4, Vec4};

use super::PointCloud;

/// Where a point lands: pixel-space centre and depth in 0..1, or None when it
/// is behind the camera or outside the depth range. Shared by both renderers'
/// tests so they agree on the projection.
pub fn project_to_pixels(clip_from_world: &Mat4, p: [f32; 3], width: u32, height: u32) -> Option<(f32, f32, f32)> {
    let clip = *clip_from_world * Vec4::new(p[0], p[1], p[2], 1.0);
    if clip.w <= 0.0 {
        return None;
    }
    let ndc = clip.truncate() / clip.w;
    if !(ndc.z > 0.0 && ndc.z <= 1.0) {
        return None;
    }
    Some(((ndc.x + 1.0) * 0.5 * width as f32, (1.0 - ndc.y) * 0.5 * height as f32, ndc.z))
}

/// Renders `cloud` into a new `width` x `height` RGBA8 image.
pub fn render(
    cloud: &PointCloud,
    clip_from_world: &Mat4,
    width: u32,
    height: u32,
    point_px: f32,
    background: [u8; 4],
) -> Vec<u8> {
    let (w, h) = (width as usize, height as usize);
    let mut rgba: Vec<u8> = background.iter().copied().cycle().take(w * h * 4).collect();
    // Reversed depth (see OrbitCamera::clip_from_world): larger is nearer.
    let mut depth = vec![0.0f32; w * h];
    // Squares snap to whole pixels exactly as in the shader.
    let size = point_px.round().max(1.0);
    for (p, color) in cloud.positions.iter().zip(&cloud.colors) {
        let Some((cx, cy, z)) = project_to_pixels(clip_from_world, *p, width, height) else { continue };
        let (left, top) = ((cx - size * 0.5 + 0.5).floor(), (cy - size * 0.5 + 0.5).floor());
        let x0 = left.clamp(0.0, w as f32) as usize;
        let x1 = (left + size).clamp(0.0, w as f32) as usize;
        let y0 = top.clamp(0.0, h as f32) as usize;
        let y1 = (top + size).clamp(0.0, h as f32) as usize;
        for y in y0..y1 {
            for x in x0..x1 {
                let i = y * w + x;
                if z > depth[i] {
                    depth[i] = z;
                    rgba[i * 4..i * 4 + 4].copy_from_slice(color);
                }
            }
        }
    }
    rgba
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    #[test]
    fn nearer_point_wins_and_square_has_its_size() {
        let camera = crate::view::OrbitCamera::new(Vec3::ZERO, 3.0);
        let mut cloud = PointCloud::default();
        let toward_eye = (camera.eye() - camera.target).normalize();
        cloud.push(Vec3::ZERO, [255, 0, 0, 255]);
        cloud.push(toward_eye * 0.5, [0, 255, 0, 255]); // nearer, same pixel
        let m = camera.clip_from_world(1.0);
        let img = render(&cloud, &m, 64, 64, 4.0, [0, 0, 0, 255]);
        let green = img.chunks_exact(4).filter(|px| px == &[0, 255, 0, 255]).count();
        let red = img.chunks_exact(4).filter(|px| px == &[255, 0, 0, 255]).count();
        assert_eq!(green, 16, "a 4 px square is 16 pixels");
        assert_eq!(red, 0, "the far point is hidden");
    }

    #[test]
    fn points_behind_the_camera_are_not_drawn() {
        let camera = crate::view::OrbitCamera::new(Vec3::ZERO, 3.0);
        let behind = camera.eye() + (camera.eye() - camera.target);
        let mut cloud = PointCloud::default();
        cloud.push(behind, [255, 255, 255, 255]);
        let img = render(&cloud, &camera.clip_from_world(1.0), 32, 32, 3.0, [0, 0, 0, 255]);
        assert!(img.chunks_exact(4).all(|px| px == [0, 0, 0, 255]));
    }
}
