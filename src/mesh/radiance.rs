//! The radiance field as a surface: the mesh of the density's level set
//! over the scene cube, coloured by what the field shows when looking at
//! each vertex along its normal, and a dense point cloud fused from the
//! expected ray-termination depth rendered at the training views.
//!
//! Density is only evaluated where the occupancy grid (dilated by one
//! cell) says the field may be non-empty; elsewhere it is taken as zero.
//! That is what makes a 256^3 grid over a trained field take seconds: on
//! lego a few percent of the cube is occupied.
//!
//! Fusion: every ray's point lands in a voxel about two ray spacings wide;
//! a voxel is consistent when at least `min_views` different views put a
//! point in it (a surface seen from two places is a surface; a floater
//! rarely is), and a point is kept when its voxel is consistent and has
//! `min_neighbours` consistent voxels around it (isolated specks go).

use std::collections::{HashMap, HashSet};

use nalgebra::{Vector2, Vector3};

use super::clean::{decimate, remove_small_components};
use super::marching::{extract_isosurface, GridOptions};
use super::Mesh;
use crate::error::{Error, Result};
use crate::io::ply::OrientedPoint;
use crate::nerf::field::{view_encoding, Field};
use crate::nerf::occupancy::OccupancyGrid;
use crate::nerf::render::{march_ray, MarchOptions, Ray, RayScratch};
use crate::nerf::scene::SceneBox;
use crate::nerf::trainer::TrainView;
use crate::parallel;

#[derive(Debug, Clone, PartialEq)]
pub struct FieldMeshOptions {
    /// Grid samples per axis over the scene cube.
    pub resolution: usize,
    /// Density (per unit-cube length, as the renderer integrates it) at the
    /// surface. instant-ngp's mesh export defaults to 2.5 in the same units;
    /// a field trained for minutes on a CPU is softer, so a higher level
    /// keeps haze out (chosen on lego-400 by silhouette IoU, see the notes).
    pub density_threshold: f32,
    /// Components with fewer faces than this fraction of the largest go.
    pub min_component_fraction: f64,
    /// Decimate to at most this many faces (`None`: keep every face).
    pub target_faces: Option<usize>,
    /// Colour rays start this far outside the surface along the normal (unit-cube units).
    pub colour_offset: f32,
    /// Whether to colour the vertices (off when only the shape matters, e.g. a threshold sweep).
    pub colours: bool,
    pub march: MarchOptions,
    /// Worker threads natively (0 = all cores).
    pub threads: usize,
    /// The part of the scene cube to mesh (unit-cube min and max corners):
    /// all of it by default, the innermost cascade for a scene with background.
    pub bounds: ([f32; 3], [f32; 3]),
}

impl Default for FieldMeshOptions {
    fn default() -> Self {
        Self {
            resolution: 256,
            density_threshold: 10.0,
            min_component_fraction: 0.01,
            target_faces: None,
            colour_offset: 0.02,
            colours: true,
            march: MarchOptions::default(),
            threads: 0,
            bounds: ([0.0; 3], [1.0; 3]),
        }
    }
}

/// The occupancy grid's cells dilated by one in every direction: the
/// density is evaluated only there.
fn dilated_occupancy(occupancy: &OccupancyGrid) -> Vec<bool> {
    let r = occupancy.resolution();
    let mut mask: Vec<bool> = (0..occupancy.num_cells()).map(|c| occupancy.is_occupied_cell(c)).collect();
    for stride in [1, r, r * r] {
        let src = mask.clone();
        for (c, m) in mask.iter_mut().enumerate() {
            let along = c / stride % r;
            *m = src[c] || (along > 0 && src[c - stride]) || (along + 1 < r && src[c + stride]);
        }
    }
    mask
}

/// The density the grid samples: the field where the dilated occupancy
/// grid is set, zero elsewhere.
pub fn masked_density<'a>(field: &'a Field, occupancy: &'a OccupancyGrid) -> impl Fn([f32; 3]) -> f32 + Sync + 'a {
    let mask = dilated_occupancy(occupancy);
    move |pos: [f32; 3]| match occupancy.cell_of(pos) {
        Some(cell) if mask[cell] => field.density_at(pos),
        _ => 0.0,
    }
}

/// The cleaned, coloured mesh of the field's surface, in world coordinates.
pub fn mesh_from_field(
    field: &Field,
    occupancy: &OccupancyGrid,
    scene: &SceneBox,
    options: &FieldMeshOptions,
) -> Result<Mesh> {
    if !(options.density_threshold > 0.0
        && options.colour_offset > 0.0
        && (0.0..=1.0).contains(&options.min_component_fraction))
    {
        return Err(Error::InvalidInput { detail: format!("mesh options {options:?}: need a positive density threshold and colour offset, a component fraction in [0, 1]") });
    }
    options.march.check()?;
    let density = masked_density(field, occupancy);
    let grid = GridOptions {
        resolution: options.resolution,
        min: options.bounds.0,
        max: options.bounds.1,
        iso_level: options.density_threshold,
        threads: options.threads,
    };
    let mut mesh = extract_isosurface(&density, &grid)?;
    if mesh.triangles.is_empty() {
        return Err(Error::InvalidInput {
            detail: format!(
                "the field has no surface at density {}: train longer or lower the threshold",
                options.density_threshold
            ),
        });
    }
    remove_small_components(&mut mesh, options.min_component_fraction);
    if let Some(target) = options.target_faces {
        mesh = decimate(&mesh, target)?;
    }
    mesh.compute_normals();
    if options.colours {
        mesh.colours = vertex_colours(field, occupancy, &mesh, options);
    }
    let (centre, side) = (scene.centre, scene.side);
    mesh.map_positions(|u| [0, 1, 2].map(|k| (centre[k] + (u[k] as f64 - 0.5) * side) as f32));
    Ok(mesh)
}

/// Opacity under which a colour ray is taken to have missed the surface.
const MIN_COLOUR_OPACITY: f32 = 0.05;

/// What the field shows looking at each vertex against its normal, from
/// `colour_offset` outside; where that ray sees too little, the field's
/// colour at the vertex itself seen from outside.
fn vertex_colours(field: &Field, occupancy: &OccupancyGrid, mesh: &Mesh, options: &FieldMeshOptions) -> Vec<[u8; 3]> {
    let mut colours = vec![[0u8; 3]; mesh.positions.len()];
    parallel::with_threads(options.threads, || {
        parallel::for_each_chunk_mut(&mut colours, 256, |first, chunk| {
            let mut scratch = RayScratch::default();
            let mut record = vec![0.0; field.record_len()];
            for (k, out) in chunk.iter_mut().enumerate() {
                let (p, n) = (mesh.positions[first + k], mesh.normals[first + k]);
                let dir = n.map(|c| -c);
                let ray = Ray { origin: [0, 1, 2].map(|a| p[a] + n[a] * options.colour_offset), dir };
                let shown = march_ray(field, occupancy, &ray, &options.march, 0.5, [0.0; 3], &mut scratch);
                let opacity = 1.0 - shown.transmittance;
                let rgb = if opacity >= MIN_COLOUR_OPACITY && n != [0.0; 3] {
                    shown.rgb.map(|c| c / opacity)
                } else {
                    field.forward(p, &view_encoding(if n == [0.0; 3] { [0.0, 0.0, 1.0] } else { dir }), &mut record).1
                };
                *out = rgb.map(|c| (c.clamp(0.0, 1.0) * 255.0).round() as u8);
            }
        })
    });
    colours
}

#[derive(Debug, Clone, PartialEq)]
pub struct DensePointOptions {
    /// Every this many pixels in x and y a ray is cast.
    pub pixel_stride: u32,
    /// Views used at most, spread evenly over the list.
    pub max_views: usize,
    /// Rays whose accumulated opacity is under this are background.
    pub min_opacity: f32,
    /// Consistency voxel side as a multiple of the spacing of neighbouring
    /// rays on the object (median over the views): 2 puts a few rays of
    /// every view in each voxel it sees.
    pub voxel_scale: f32,
    /// A voxel needs points from this many different views.
    pub min_views: usize,
    /// Consistent voxels among the 26 around a point's voxel it needs.
    pub min_neighbours: usize,
    pub march: MarchOptions,
    pub threads: usize,
}

impl Default for DensePointOptions {
    fn default() -> Self {
        Self {
            pixel_stride: 2,
            max_views: 16,
            min_opacity: 0.8,
            voxel_scale: 2.0,
            min_views: 2,
            min_neighbours: 4,
            march: MarchOptions::default(),
            threads: 0,
        }
    }
}

/// One ray's surface point in unit-cube coordinates.
#[derive(Debug, Clone, Copy)]
struct RayPoint {
    pos: [f32; 3],
    rgb: [f32; 3],
    normal: [f32; 3],
}

/// Step of the central differences for the density gradient (unit-cube
/// units): about one cell of the finest hash level at 2048.
const GRADIENT_STEP: f32 = 1.0 / 1024.0;

fn density_normal(field: &Field, p: [f32; 3], towards: [f32; 3]) -> [f32; 3] {
    let mut g = [0f32; 3];
    for k in 0..3 {
        let (mut a, mut b) = (p, p);
        a[k] += GRADIENT_STEP;
        b[k] -= GRADIENT_STEP;
        g[k] = -(field.density_at(a) - field.density_at(b));
    }
    let len = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
    if len <= 0.0 || !len.is_finite() {
        return towards;
    }
    let n = g.map(|c| c / len);
    // Face the camera that saw it.
    if n[0] * towards[0] + n[1] * towards[1] + n[2] * towards[2] < 0.0 {
        n.map(|c| -c)
    } else {
        n
    }
}

/// A dense cloud (world coordinates) from expected-termination depth at
/// the views: every ray's point is kept when its voxel was seen by
/// `min_views` views and enough voxels around it were too.
pub fn dense_points(
    field: &Field,
    occupancy: &OccupancyGrid,
    scene: &SceneBox,
    views: &[TrainView],
    options: &DensePointOptions,
) -> Result<Vec<OrientedPoint>> {
    if views.is_empty()
        || options.pixel_stride == 0
        || options.max_views == 0
        || !(options.voxel_scale > 0.0)
        || options.min_views == 0
    {
        return Err(Error::InvalidInput {
            detail: format!(
                "dense points need views, a pixel stride, a voxel scale and a view count of at least one ({options:?})"
            ),
        });
    }
    options.march.check()?;
    let used: Vec<&TrainView> = (0..options.max_views.min(views.len()))
        .map(|v| &views[v * views.len() / options.max_views.min(views.len())])
        .collect();
    // Ray spacing on the object: distance to the cube's centre over the focal length, times the stride.
    let mut spacing: Vec<f64> = used
        .iter()
        .map(|view| {
            let origin = scene.unit_from_world(&view.cam_from_world.origin_of_target_in_source());
            let distance = origin.iter().map(|c| (*c as f64 - 0.5).powi(2)).sum::<f64>().sqrt();
            distance / view.camera.focal_px().max(1e-9) * options.pixel_stride as f64
        })
        .collect();
    spacing.sort_by(f64::total_cmp);
    let voxel = (spacing[spacing.len() / 2] * options.voxel_scale as f64) as f32;
    let mut points: Vec<(RayPoint, [i32; 3])> = Vec::new();
    // voxel -> (distinct views, last view that put a point there)
    let mut voxels: HashMap<[i32; 3], (u32, usize)> = HashMap::new();
    let pool = parallel::Pool::new(options.threads);
    for (v, view) in used.iter().enumerate() {
        let (w, h) = (view.camera.width, view.camera.height);
        let rows: Vec<u32> = (0..h).step_by(options.pixel_stride as usize).collect();
        let mut per_row: Vec<Vec<RayPoint>> = vec![Vec::new(); rows.len()];
        pool.install(|| {
            parallel::for_each_chunk_mut(&mut per_row, 1, |first, chunk| {
                let mut scratch = RayScratch::default();
                for (k, out) in chunk.iter_mut().enumerate() {
                    let y = rows[first + k] as f64 + 0.5;
                    for x in (0..w).step_by(options.pixel_stride as usize) {
                        let ray = scene.ray_through_pixel(
                            &view.camera,
                            &view.cam_from_world,
                            Vector2::new(x as f64 + 0.5, y),
                        );
                        if let Some(point) = termination_point(field, occupancy, &ray, options, &mut scratch) {
                            out.push(point);
                        }
                    }
                }
            })
        });
        for point in per_row.into_iter().flatten() {
            let key = point.pos.map(|c| (c / voxel).floor() as i32);
            let entry = voxels.entry(key).or_insert((0, usize::MAX));
            if entry.1 != v {
                entry.0 += 1;
                entry.1 = v;
            }
            points.push((point, key));
        }
    }
    let consistent: HashSet<[i32; 3]> =
        voxels.iter().filter(|(_, e)| e.0 as usize >= options.min_views).map(|(k, _)| *k).collect();
    let supported = |key: &[i32; 3]| {
        let mut neighbours = 0;
        for dz in -1..=1 {
            for dy in -1..=1 {
                for dx in -1..=1 {
                    neighbours += ((dx, dy, dz) != (0, 0, 0)
                        && consistent.contains(&[key[0] + dx, key[1] + dy, key[2] + dz]))
                        as usize;
                }
            }
        }
        neighbours >= options.min_neighbours
    };
    let kept_voxels: HashSet<[i32; 3]> = consistent.iter().filter(|k| supported(k)).copied().collect();
    Ok(points
        .into_iter()
        .filter(|(_, key)| kept_voxels.contains(key))
        .map(|(point, _)| {
            let u = point.pos;
            let world = scene.centre
                + (Vector3::new(u[0] as f64, u[1] as f64, u[2] as f64) - Vector3::repeat(0.5)) * scene.side;
            OrientedPoint {
                xyz: [world.x as f32, world.y as f32, world.z as f32],
                normal: point.normal,
                rgb: point.rgb.map(|c| (c.clamp(0.0, 1.0) * 255.0).round() as u8),
            }
        })
        .collect())
}

/// The expected termination point of a ray, its colour and the density's normal there.
fn termination_point(
    field: &Field,
    occupancy: &OccupancyGrid,
    ray: &Ray,
    options: &DensePointOptions,
    scratch: &mut RayScratch,
) -> Option<RayPoint> {
    let shown = march_ray(field, occupancy, ray, &options.march, 0.5, [0.0; 3], scratch);
    let opacity = 1.0 - shown.transmittance;
    if opacity < options.min_opacity {
        return None;
    }
    let (mut transmittance, mut depth) = (1.0f32, 0.0f32);
    for i in 0..scratch.num_samples() {
        let alpha = 1.0 - (-scratch.sigmas[i] * scratch.dts[i]).exp();
        let p = scratch.positions[i];
        let t = (0..3).map(|k| (p[k] - ray.origin[k]) * ray.dir[k]).sum::<f32>();
        depth += transmittance * alpha * t;
        transmittance *= 1.0 - alpha;
    }
    depth /= opacity;
    let pos = [0, 1, 2].map(|k| ray.origin[k] + depth * ray.dir[k]);
    let normal = density_normal(field, pos, ray.dir.map(|c| -c));
    Some(RayPoint { pos, rgb: shown.rgb.map(|c| c / opacity), normal })
}
