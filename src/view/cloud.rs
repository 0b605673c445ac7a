//! A coloured point cloud as the view draws it: f32 positions and RGBA8
//! colours in two parallel arrays (the layout the GPU vertex buffers take).

use glam::Vec3;

#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointCloud {
    pub positions: Vec<[f32; 3]>,
    pub colors: Vec<[u8; 4]>,
}

impl PointCloud {
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    pub fn push(&mut self, position: Vec3, color: [u8; 4]) {
        self.positions.push(position.to_array());
        self.colors.push(color);
    }

    pub fn extend(&mut self, other: &PointCloud) {
        self.positions.extend_from_slice(&other.positions);
        self.colors.extend_from_slice(&other.colors);
    }

    /// Axis-aligned bounds, or None for an empty cloud.
    pub fn bounds(&self) -> Option<(Vec3, Vec3)> {
        let first = Vec3::from_array(*self.positions.first()?);
        Some(self.positions.iter().fold((first, first), |(min, max), p| {
            let p = Vec3::from_array(*p);
            (min.min(p), max.max(p))
        }))
    }

    /// The per-point vertex data the GPU renderer uploads: xyz then packed RGBA.
    pub fn gpu_vertices(&self) -> Vec<[u32; 4]> {
        self.positions
            .iter()
            .zip(&self.colors)
            .map(|(p, c)| [p[0].to_bits(), p[1].to_bits(), p[2].to_bits(), u32::from_le_bytes(*c)])
            .collect()
    }
}
