//! The weight file: a trained field in one self-describing little-endian
//! binary, for the page's download and share file. Layout, version 1:
//!
//! ```text
//! magic "I3DNERF\0" | u32 version
//! hash grid: u32 levels, u32 log2 table size, u32 base res., u32 finest res. | u64 field seed
//! occupancy: u32 resolution, u32 cascades, f32 threshold, f32 decay
//! march: f32 step, u32 max samples, f32 min transmittance, f32 cone angle, f32 max step
//! scene box: 3 x f64 centre, f64 side | u64 training steps done
//! u64 count + f32s: hash table | density MLP | colour MLP
//! u64 count + u64s: occupancy bits
//! u64 FNV-1a of every byte before it
//! ```
//!
//! Versions 2 ([`VERSION_CONTRACTED`]) and 3 ([`VERSION_NEAR`]) add the
//! contraction and the near distance after the march options.
//!
//! Parameters round-trip bit for bit. Of the occupancy grid only the bits
//! are kept (its f32 values would be 8 MB a cascade), which is all that
//! rendering needs; Adam's moments are not kept (training resumes with
//! fresh ones). The default field makes a 13.2 MB file.

use super::field::{Field, FieldOptions};
use super::hash_grid::HashGridOptions;
use super::occupancy::{OccupancyGrid, OccupancyOptions};
use super::render::MarchOptions;
use super::scene::SceneBox;
use crate::error::{Error, Result};

pub const MAGIC: &[u8; 8] = b"I3DNERF\0";
pub const VERSION: u32 = 1;
/// A field trained with scene contraction: version 1's fields and, after
/// the march options, the contraction's inner half side (f32). A field
/// without contraction is still written as version 1, byte for byte.
pub const VERSION_CONTRACTED: u32 = 2;
/// A field that marches from a near distance: version 1's fields and, after
/// the march options, f32 near distance, u32 1 with contraction (then its
/// inner half side, f32) or 0. A field with no near distance is still
/// written as version 1 or 2, byte for byte.
pub const VERSION_NEAR: u32 = 3;

/// Everything a weight file holds, ready to render.
#[derive(Debug, Clone)]
pub struct Model {
    pub field_options: FieldOptions,
    pub field: Field,
    pub occupancy: OccupancyGrid,
    pub march: MarchOptions,
    pub scene: SceneBox,
    /// Training steps taken before the file was written.
    pub steps: u64,
}

fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ *b as u64).wrapping_mul(0x0000_0100_0000_01b3))
}

/// Serialises a field with the options that shape it.
pub fn encode(
    field: &Field,
    field_options: &FieldOptions,
    occupancy: &OccupancyGrid,
    march: &MarchOptions,
    scene: &SceneBox,
    steps: u64,
) -> Vec<u8> {
    let mut out = Vec::with_capacity(128 + field.num_params() * 4 + occupancy.bits().len() * 8);
    out.extend_from_slice(MAGIC);
    let u32s = |out: &mut Vec<u8>, values: &[u32]| values.iter().for_each(|v| out.extend_from_slice(&v.to_le_bytes()));
    let f32s = |out: &mut Vec<u8>, values: &[f32]| values.iter().for_each(|v| out.extend_from_slice(&v.to_le_bytes()));
    let version = match (march.near > 0.0, march.contraction.is_some()) {
        (true, _) => VERSION_NEAR,
        (false, true) => VERSION_CONTRACTED,
        (false, false) => VERSION,
    };
    u32s(&mut out, &[version]);
    let grid = &field_options.grid;
    u32s(&mut out, &[grid.levels as u32, grid.log2_table_size, grid.base_resolution, grid.finest_resolution]);
    out.extend_from_slice(&field_options.seed.to_le_bytes());
    let occ = &occupancy.options;
    u32s(&mut out, &[occ.resolution as u32, occ.cascades as u32]);
    f32s(&mut out, &[occ.threshold, occ.decay, march.step]);
    u32s(&mut out, &[march.max_samples as u32]);
    f32s(&mut out, &[march.min_transmittance, march.cone_angle, march.max_step]);
    if version == VERSION_NEAR {
        f32s(&mut out, &[march.near]);
        u32s(&mut out, &[march.contraction.is_some() as u32]);
    }
    if let Some(contraction) = &march.contraction {
        f32s(&mut out, &[contraction.inner_half]);
    }
    for v in [scene.centre.x, scene.centre.y, scene.centre.z, scene.side] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&steps.to_le_bytes());
    for params in [&field.grid.table, &field.density.weights, &field.colour.weights] {
        out.extend_from_slice(&(params.len() as u64).to_le_bytes());
        f32s(&mut out, params);
    }
    out.extend_from_slice(&(occupancy.bits().len() as u64).to_le_bytes());
    occupancy.bits().iter().for_each(|w| out.extend_from_slice(&w.to_le_bytes()));
    let checksum = fnv1a(&out);
    out.extend_from_slice(&checksum.to_le_bytes());
    out
}

fn corrupt(detail: impl Into<String>) -> Error {
    Error::CorruptFile { file: "NeRF weight file".into(), detail: detail.into() }
}

/// Reads little-endian fields in order; running out is a corrupt file.
struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    fn take<const N: usize>(&mut self) -> Result<[u8; N]> {
        let end = self.at + N;
        let slice = self
            .bytes
            .get(self.at..end)
            .ok_or_else(|| corrupt(format!("ends at byte {} inside a field", self.bytes.len())))?;
        self.at = end;
        Ok(slice.try_into().expect("slice of length N"))
    }
    fn u32(&mut self) -> Result<u32> {
        self.take().map(u32::from_le_bytes)
    }
    fn u64(&mut self) -> Result<u64> {
        self.take().map(u64::from_le_bytes)
    }
    fn f32(&mut self) -> Result<f32> {
        self.take().map(f32::from_le_bytes)
    }
    fn f64(&mut self) -> Result<f64> {
        self.take().map(f64::from_le_bytes)
    }
    /// A u64 count, which must equal `expected`, then that many f32s into `into`.
    fn f32s(&mut self, what: &str, into: &mut [f32]) -> Result<()> {
        let n = self.u64()?;
        if n != into.len() as u64 {
            return Err(corrupt(format!("{what}: {n} values where its options make {}", into.len())));
        }
        for v in into.iter_mut() {
            *v = self.f32()?;
            if !v.is_finite() {
                return Err(corrupt(format!("{what}: a value at byte {} is {v}, not a finite number", self.at - 4)));
            }
        }
        Ok(())
    }
}

/// Parses a weight file written by [`encode`].
pub fn decode(bytes: &[u8]) -> Result<Model> {
    if bytes.len() < MAGIC.len() + 12 || &bytes[..MAGIC.len()] != MAGIC {
        return Err(corrupt("it does not start with I3DNERF: not an Instant3D NeRF weight file"));
    }
    let (body, tail) = bytes.split_at(bytes.len() - 8);
    if fnv1a(body) != u64::from_le_bytes(tail.try_into().expect("8 bytes")) {
        return Err(corrupt("its checksum does not match: the file is truncated or damaged; download it again"));
    }
    let mut r = Reader { bytes: body, at: MAGIC.len() };
    let version = r.u32()?;
    if !(VERSION..=VERSION_NEAR).contains(&version) {
        return Err(corrupt(format!("version {version}; this build reads versions {VERSION} to {VERSION_NEAR}")));
    }
    let grid = HashGridOptions {
        levels: r.u32()? as usize,
        log2_table_size: r.u32()?,
        base_resolution: r.u32()?,
        finest_resolution: r.u32()?,
    };
    let field_options = FieldOptions { grid, seed: r.u64()? };
    let occupancy_options = OccupancyOptions {
        resolution: r.u32()? as usize,
        cascades: r.u32()? as usize,
        threshold: r.f32()?,
        decay: r.f32()?,
        ..Default::default()
    };
    let mut march = MarchOptions {
        step: r.f32()?,
        max_samples: r.u32()? as usize,
        min_transmittance: r.f32()?,
        cone_angle: r.f32()?,
        max_step: r.f32()?,
        contraction: None,
        near: 0.0,
    };
    let mut contracted = version == VERSION_CONTRACTED;
    if version == VERSION_NEAR {
        march.near = r.f32()?;
        contracted = match r.u32()? {
            0 => false,
            1 => true,
            other => return Err(corrupt(format!("its contraction flag is {other}, not 0 or 1"))),
        };
    }
    if contracted {
        march.contraction = Some(super::render::Contraction { inner_half: r.f32()? });
    }
    let scene = SceneBox::new(nalgebra::Vector3::new(r.f64()?, r.f64()?, r.f64()?), r.f64()?)
        .map_err(|e| corrupt(e.to_string()))?;
    let steps = r.u64()?;
    field_options.check().map_err(|e| if e.kind() == "limit-exceeded" { e } else { corrupt(e.to_string()) })?;
    march.check().map_err(|e| if e.kind() == "limit-exceeded" { e } else { corrupt(e.to_string()) })?;
    occupancy_options.check().map_err(|e| if e.kind() == "limit-exceeded" { e } else { corrupt(e.to_string()) })?;
    // What the options make must be in the file before any of it is allocated:
    // a 37 KB file must not cost 4 GiB to find out that it is short.
    let left = (body.len() - r.at) as u64;
    let table_bytes = field_options.grid.table_params().saturating_mul(4);
    let cells = (occupancy_options.resolution as u64).pow(3).saturating_mul(occupancy_options.cascades as u64);
    let bits_bytes = cells.div_ceil(64).saturating_mul(8);
    if table_bytes.saturating_add(bits_bytes) > left {
        return Err(corrupt(format!("its options make a {table_bytes}-byte hash table and {bits_bytes} bytes of occupancy bits, but only {left} bytes follow")));
    }
    let mut field = Field::new(&field_options)?;
    r.f32s("hash table", &mut field.grid.table)?;
    r.f32s("density MLP", &mut field.density.weights)?;
    r.f32s("colour MLP", &mut field.colour.weights)?;
    let mut occupancy = OccupancyGrid::new(&occupancy_options).map_err(|e| corrupt(e.to_string()))?;
    let words = r.u64()?;
    if words != occupancy.bits().len() as u64 {
        return Err(corrupt(format!("occupancy: {words} words where its options make {}", occupancy.bits().len())));
    }
    let bits = (0..words).map(|_| r.u64()).collect::<Result<Vec<u64>>>()?;
    occupancy.set_bits(&bits)?;
    if r.at != body.len() {
        return Err(corrupt(format!("{} bytes after the occupancy bits", body.len() - r.at)));
    }
    Ok(Model { field_options, field, occupancy, march, scene, steps })
}

impl Model {
    /// Renders a view (see [`super::eval::render_view`]); `threads` 0 = all cores, one in wasm.
    #[allow(clippy::too_many_arguments)]
    pub fn render(
        &self,
        camera: &crate::geometry::Camera,
        cam_from_world: &crate::geometry::Rigid3,
        width: u32,
        height: u32,
        background: [f32; 3],
        threads: usize,
    ) -> Result<super::eval::RgbImage> {
        super::eval::render_view(
            &self.field,
            &self.occupancy,
            &self.scene,
            camera,
            cam_from_world,
            width,
            height,
            background,
            &self.march,
            threads,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nerf::render::Contraction;

    /// A tiny field's weight file with `march`.
    fn tiny(march: &MarchOptions) -> Vec<u8> {
        let field_options = FieldOptions {
            grid: HashGridOptions { levels: 2, log2_table_size: 8, base_resolution: 2, finest_resolution: 4 },
            seed: 7,
        };
        let field = Field::new(&field_options).unwrap();
        let occupancy = OccupancyGrid::new(&OccupancyOptions { resolution: 8, ..Default::default() }).unwrap();
        let scene = SceneBox::new(nalgebra::Vector3::zeros(), 4.0).unwrap();
        encode(&field, &field_options, &occupancy, march, &scene, 3)
    }

    /// Where the near distance starts: after the magic (8), the version (4),
    /// the grid and its seed (24), the occupancy options (16) and the march's
    /// five words (20).
    const NEAR_AT: usize = 8 + 4 + 24 + 16 + 20;

    fn with_checksum(mut bytes: Vec<u8>) -> Vec<u8> {
        let body = bytes.len() - 8;
        let sum = fnv1a(&bytes[..body]);
        bytes[body..].copy_from_slice(&sum.to_le_bytes());
        bytes
    }

    #[test]
    fn the_near_distance_round_trips_and_a_field_without_one_keeps_its_version() {
        let plain = MarchOptions { step: 0.05, ..Default::default() };
        let contracted = MarchOptions { contraction: Some(Contraction { inner_half: 0.125 }), ..plain.clone() };
        for (march, version) in [
            (plain.clone(), VERSION),
            (contracted.clone(), VERSION_CONTRACTED),
            (MarchOptions { near: 0.04, ..plain.clone() }, VERSION_NEAR),
            (MarchOptions { near: 0.04, ..contracted.clone() }, VERSION_NEAR),
        ] {
            let bytes = tiny(&march);
            assert_eq!(bytes[8..12], version.to_le_bytes(), "{march:?}");
            assert_eq!(decode(&bytes).unwrap().march, march);
        }
        // The near distance and the contraction flag are read as hostile bytes.
        let near = tiny(&MarchOptions { near: 0.04, ..plain });
        assert_eq!(near[NEAR_AT..NEAR_AT + 4], 0.04f32.to_le_bytes());
        for (value, said) in [(f32::NAN.to_bits(), "near distance"), (3f32.to_bits(), "near distance")] {
            let mut bad = near.clone();
            bad[NEAR_AT..NEAR_AT + 4].copy_from_slice(&value.to_le_bytes());
            let err = decode(&with_checksum(bad)).unwrap_err().to_string();
            assert!(err.contains(said), "{err}");
        }
        let mut bad = near.clone();
        bad[NEAR_AT + 4..NEAR_AT + 8].copy_from_slice(&2u32.to_le_bytes());
        let err = decode(&with_checksum(bad)).unwrap_err().to_string();
        assert!(err.contains("contraction flag is 2"), "{err}");
        let mut future = near;
        future[8..12].copy_from_slice(&4u32.to_le_bytes());
        let err = decode(&with_checksum(future)).unwrap_err().to_string();
        assert!(err.contains("version 4"), "{err}");
    }
}
