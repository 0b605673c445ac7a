//! `instant3d mesh SCENE --out OUT_DIR`: trains the NeRF on a
//! transforms.json scene (the `nerf` command saves no weights, so the
//! training happens here), then writes the surface (mesh.ply, mesh.obj,
//! mesh.glb), the dense cloud (points.ply, and points.glb with the
//! training cameras), shaded previews and silhouettes of the mesh at the
//! test views, and report.json: timings, counts and, where the test
//! images have alpha, the silhouette IoU per view and its mean. With
//! `--sweep T1,T2,..` the IoU is also reported for other density levels
//! (at the same resolution) so the level can be chosen on data.

use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::Args;

use crate::error::{Error, Result};
use crate::geometry::Camera;
use crate::io::gltf::{write_glb_mesh, write_glb_points, GltfCamera};
use crate::io::image::{decode, DecodedImage};
use crate::io::json::Json;
use crate::io::obj::write_obj;
use crate::io::ply::{write_ply_mesh, write_ply_oriented, OrientedPoint};
use crate::mesh::radiance::{dense_points, mesh_from_field, DensePointOptions, FieldMeshOptions};
use crate::mesh::raster::{alpha_mask, draw_box, iou, rasterize, shade, splat_points};
use crate::mesh::Mesh;
use crate::nerf::scene::SceneBox;
use crate::nerf::trainer::{TrainOptions, TrainView, Trainer};
use crate::sfm::alignment::{umeyama, Sim3};

/// Training time when neither `--seconds` nor `--steps` is given.
const DEFAULT_SECONDS: f64 = 120.0;
/// Faces the mesh is decimated to unless `--faces` says otherwise (0 keeps all):
/// plenty for a viewer and the page, and the vertex colouring stays seconds.
const DEFAULT_FACES: usize = 300_000;
/// Shaded previews written (the first test views).
const PREVIEWS: usize = 4;
const PREVIEW_BACKGROUND: [u8; 3] = [255, 255, 255];

fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    std::fs::write(path, bytes).map_err(|e| Error::io(path, e))
}

/// Train the NeRF, then write its surface, a dense cloud and the silhouette IoU.
#[derive(Args, Debug, Clone, PartialEq)]
pub struct MeshArgs {
    /// A transforms.json, a folder holding one, or a Middlebury `*_par.txt`.
    #[arg(required_unless_present = "analytic")]
    pub scene: Option<PathBuf>,
    /// The folder for the meshes, clouds, previews and report.json.
    #[arg(long, value_name = "OUT_DIR")]
    pub out: PathBuf,
    /// Training time (120 s when neither this nor --steps is given).
    #[arg(long, value_name = "S", value_parser = super::non_negative, conflicts_with = "steps")]
    pub seconds: Option<f64>,
    /// Training steps instead of a time.
    #[arg(long, value_name = "N")]
    pub steps: Option<usize>,
    /// Cells of the iso-surface grid along the scene cube's side.
    #[arg(long, value_name = "R")]
    pub resolution: Option<usize>,
    /// Density level of the surface.
    #[arg(long, value_name = "T", value_parser = super::non_negative)]
    pub threshold: Option<f64>,
    /// Faces the mesh is decimated to (0: all; 300000 when absent).
    #[arg(long, value_name = "N")]
    pub faces: Option<usize>,
    /// A box the dense cloud is compared with: x0,y0,z0,x1,y1,z1.
    #[arg(long, value_name = "x0,y0,z0,x1,y1,z1", value_parser = six_numbers, allow_hyphen_values = true)]
    pub reference_box: Option<[f32; 6]>,
    /// Ground-truth cameras (Middlebury `*_par.txt`) to align the dense cloud to first.
    #[arg(long, value_name = "PAR_FILE")]
    pub align_middlebury: Option<PathBuf>,
    /// A fixed training background, 0-255 per channel (0,0,0 for a black backdrop).
    #[arg(long, value_name = "R,G,B", value_parser = rgb)]
    pub background: Option<[f32; 3]>,
    /// Write no mesh (the dense cloud only).
    #[arg(long)]
    pub no_mesh: bool,
    /// Also report the IoU at these density levels, comma-separated.
    #[arg(long, value_name = "T1,T2,..", value_delimiter = ',', value_parser = super::non_negative)]
    pub sweep: Vec<f64>,
    /// Images are downscaled to at most this side.
    #[arg(long, value_name = "PX", default_value_t = 800, value_parser = clap::value_parser!(u32).range(8..))]
    pub max_side: u32,
    /// Test views used (all when absent).
    #[arg(long, value_name = "K")]
    pub test_views: Option<usize>,
    /// Write no dense cloud.
    #[arg(long)]
    pub no_points: bool,
    /// Mesh an analytic field instead of training one (a check of the mesher).
    #[arg(long)]
    pub analytic: bool,
    /// CPU threads; 0 = all cores.
    #[arg(long, value_name = "T", default_value_t = 0)]
    pub threads: usize,
    /// Seed of the training.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

fn numbers(text: &str) -> std::result::Result<Vec<f32>, String> {
    text.split(',')
        .map(|s| s.trim().parse::<f32>().ok().filter(|v| v.is_finite()).ok_or_else(|| format!("{s:?} is not a number")))
        .collect()
}

fn six_numbers(text: &str) -> std::result::Result<[f32; 6], String> {
    numbers(text)?.try_into().map_err(|_| "needs six numbers: x0,y0,z0,x1,y1,z1".to_string())
}

fn rgb(text: &str) -> std::result::Result<[f32; 3], String> {
    let v: [f32; 3] = numbers(text)?
        .try_into()
        .map_err(|_| "needs three numbers 0-255: R,G,B (0,0,0 for a black backdrop)".to_string())?;
    if v.iter().any(|c| !(0.0..=255.0).contains(c)) {
        return Err("needs three numbers 0-255: R,G,B (0,0,0 for a black backdrop)".into());
    }
    Ok(v.map(|c| c / 255.0))
}

/// What the command works with, from its arguments.
#[derive(Debug)]
struct Settings {
    scene: PathBuf,
    out: PathBuf,
    seconds: Option<f64>,
    steps: Option<usize>,
    mesh: FieldMeshOptions,
    sweep: Vec<f32>,
    max_side: u32,
    test_views: Option<usize>,
    points: bool,
    analytic: bool,
    reference_box: Option<[f32; 6]>,
    /// Ground-truth cameras (Middlebury `*_par.txt`): the dense cloud is
    /// moved into their frame by the similarity that takes the training
    /// cameras' centres onto theirs (matched by file name) before it is
    /// compared with `reference_box`.
    align_middlebury: Option<PathBuf>,
    mesh_wanted: bool,
    /// A fixed training background (0-255 per channel) for photos against a known backdrop.
    background: Option<[f32; 3]>,
    threshold_given: bool,
    threads: usize,
    seed: u64,
}

fn settings(cli: &MeshArgs) -> Settings {
    let mut mesh = FieldMeshOptions::default();
    if let Some(r) = cli.resolution {
        mesh.resolution = r;
    }
    if let Some(t) = cli.threshold {
        mesh.density_threshold = t as f32;
    }
    mesh.threads = cli.threads;
    mesh.target_faces = Some(cli.faces.unwrap_or(DEFAULT_FACES)).filter(|f| *f > 0);
    Settings {
        scene: cli.scene.clone().unwrap_or_default(),
        out: cli.out.clone(),
        seconds: cli.seconds,
        steps: cli.steps,
        mesh,
        sweep: cli.sweep.iter().map(|v| *v as f32).collect(),
        max_side: cli.max_side,
        test_views: cli.test_views,
        points: !cli.no_points,
        analytic: cli.analytic,
        reference_box: cli.reference_box,
        align_middlebury: cli.align_middlebury.clone(),
        mesh_wanted: !cli.no_mesh,
        background: cli.background,
        threshold_given: cli.threshold.is_some(),
        threads: cli.threads,
        seed: cli.seed,
    }
}

/// The frames of a transforms file whose images exist, as the nerf command
/// loads them; the skipped-frames line is printed.
fn load_transforms_views(json_path: &Path, max_side: u32) -> Result<(Vec<TrainView>, Vec<String>, String)> {
    let mut log = Vec::new();
    let loaded = super::nerf::load_views(json_path, max_side, &mut log);
    log.iter().for_each(|line| println!("{line}"));
    loaded
}

/// The views of a Middlebury `*_par.txt` (images beside it), with their names.
fn load_middlebury(par_path: &Path) -> Result<(Vec<TrainView>, Vec<String>)> {
    let text = std::fs::read_to_string(par_path).map_err(|e| Error::io(par_path, e))?;
    let base = par_path.parent().unwrap_or(Path::new("."));
    let (mut views, mut names) = (Vec::new(), Vec::new());
    for view in crate::io::ground_truth::read_middlebury_par(&par_path.display().to_string(), &text)? {
        let path = base.join(&view.name);
        let bytes = std::fs::read(&path).map_err(|e| Error::io(&path, e))?;
        let image = decode(&path.display().to_string(), &bytes)?;
        let k = view.calibration;
        let camera = Camera::pinhole(k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)], image.width, image.height);
        names.push(view.name.clone());
        views.push(TrainView { camera, cam_from_world: view.cam_from_world, image });
    }
    Ok((views, names))
}

/// instant-ngp's box for dataset files; SfM points or cameras for a reconstruct folder.
fn scene_box(json_path: &Path, text: &str, views: &[TrainView]) -> Result<SceneBox> {
    let root = Json::parse(text).ok();
    if root.as_ref().is_some_and(|r| r.get("aabb_scale").is_some() || r.get("fl_x").is_none()) {
        return SceneBox::from_transforms_json(&json_path.display().to_string(), text);
    }
    let points = super::nerf::sfm_points_beside(json_path);
    let poses: Vec<_> = views.iter().map(|v| v.cam_from_world).collect();
    SceneBox::from_cameras_and_points(&poses, &points)
}

/// Mean silhouette IoU of `mesh` over the views that have alpha (`None` if none has).
fn silhouette_iou(mesh: &Mesh, views: &[TrainView]) -> Result<(Option<f64>, Vec<f64>)> {
    let mut scores = Vec::new();
    for view in views {
        let truth = alpha_mask(&view.image);
        if truth.iter().all(|m| *m) {
            continue;
        }
        let raster = rasterize(mesh, &view.camera, &view.cam_from_world)?;
        scores.push(iou(&raster.coverage(), &truth)?);
    }
    let mean = (!scores.is_empty()).then(|| scores.iter().sum::<f64>() / scores.len() as f64);
    Ok((mean, scores))
}

/// Faces the analytic benchmark decimates to.
const ANALYTIC_TARGET_FACES: usize = 100_000;

/// `--analytic`: times the grid stages alone on a known surface (a torus
/// linked with a sphere, rippled), without a NeRF: extraction at the
/// chosen resolution, component removal, decimation. Writes analytic.glb.
fn run_analytic(args: &Settings) -> Result<String> {
    let density = |p: [f32; 3]| {
        let (x, y, z) = (p[0] - 0.5, p[1] - 0.5, p[2] - 0.5);
        let ring = (x * x + y * y).sqrt() - 0.3;
        let torus = 0.08 - (ring * ring + z * z).sqrt();
        let ball = 0.15 - (x * x + (y - 0.3) * (y - 0.3) + z * z).sqrt();
        torus.max(ball) + 0.004 * (p[0] * 61.0).sin() * (p[1] * 53.0).sin() * (p[2] * 47.0).sin()
    };
    let grid =
        crate::mesh::GridOptions { resolution: args.mesh.resolution, threads: args.threads, ..Default::default() };
    let start = Instant::now();
    let mut mesh = crate::mesh::extract_isosurface(&density, &grid)?;
    let extract_seconds = start.elapsed().as_secs_f64();
    let faces = mesh.num_triangles();
    let start = Instant::now();
    crate::mesh::remove_small_components(&mut mesh, args.mesh.min_component_fraction);
    let clean_seconds = start.elapsed().as_secs_f64();
    let start = Instant::now();
    let mut small = crate::mesh::decimate(&mesh, args.mesh.target_faces.unwrap_or(ANALYTIC_TARGET_FACES))?;
    let decimate_seconds = start.elapsed().as_secs_f64();
    small.compute_normals();
    std::fs::create_dir_all(&args.out).map_err(|e| Error::io(&args.out, e))?;
    write(&args.out.join("analytic.glb"), &write_glb_mesh(&small)?)?;
    let threads = crate::parallel::resolve(args.threads);
    Ok(format!(
        "analytic surface at {r}^3 on {threads} threads: extraction {extract_seconds:.2} s ({faces} faces, {v} vertices), components {clean_seconds:.2} s, decimation to {} faces {decimate_seconds:.2} s",
        small.num_triangles(),
        r = args.mesh.resolution,
        v = mesh.num_vertices()
    ))
}

/// The sweep (levels scored on training views), the mesh at the chosen
/// level, its exports, previews and test-view silhouette IoU; returns the summary line.
fn write_mesh(
    args: &Settings,
    trainer: &Trainer,
    test_views: &[TrainView],
    test_names: &[String],
    report: &mut Vec<(&'static str, Json)>,
) -> Result<String> {
    // The sweep scores levels on training views (every tenth), never on the
    // test views the final IoU is reported on; the best level is used unless
    // --threshold was given.
    let mut sweep_lines = Vec::new();
    let mut sweep_json = Vec::new();
    let mut best: Option<(f64, f32)> = None;
    let sweep_views: Vec<TrainView> = trainer.views().iter().step_by(10).cloned().collect();
    for &level in &args.sweep {
        let options = FieldMeshOptions { density_threshold: level, colours: false, ..args.mesh.clone() };
        match mesh_from_field(&trainer.field, &trainer.occupancy, &trainer.scene, &options) {
            Ok(mesh) => {
                let (mean, _) = silhouette_iou(&mesh, &sweep_views)?;
                let line = format!(
                    "threshold {level}: {} faces, training-view silhouette IoU {}",
                    mesh.num_triangles(),
                    mean.map_or("n/a".to_string(), |v| format!("{v:.4}"))
                );
                eprintln!("{line}");
                sweep_lines.push(line);
                sweep_json.push(Json::object([
                    ("threshold", Json::from(level as f64)),
                    ("faces", Json::from(mesh.num_triangles() as f64)),
                    ("train_iou", mean.map_or(Json::Null, Json::from)),
                ]));
                if let Some(m) = mean {
                    if best.is_none_or(|(b, _)| m > b) {
                        best = Some((m, level));
                    }
                }
            }
            Err(e) => eprintln!("threshold {level}: {e}"),
        }
    }
    if !sweep_json.is_empty() {
        report.push(("sweep", Json::Array(sweep_json)));
    }
    let mut mesh_options = args.mesh.clone();
    if let (Some((_, level)), false) = (best, args.threshold_given) {
        mesh_options.density_threshold = level;
        report.push(("chosen_threshold", Json::from(level as f64)));
    }

    let start = Instant::now();
    let mesh = mesh_from_field(&trainer.field, &trainer.occupancy, &trainer.scene, &mesh_options)?;
    let mesh_seconds = start.elapsed().as_secs_f64();
    write(&args.out.join("mesh.ply"), &write_ply_mesh(&mesh))?;
    write(&args.out.join("mesh.obj"), write_obj(&mesh).as_bytes())?;
    write(&args.out.join("mesh.glb"), &write_glb_mesh(&mesh)?)?;
    let (mean_iou, scores) = silhouette_iou(&mesh, test_views)?;
    let previews = args.out.join("previews");
    std::fs::create_dir_all(&previews).map_err(|e| Error::io(&previews, e))?;
    for (view, name) in test_views.iter().zip(test_names).take(PREVIEWS) {
        let raster = rasterize(&mesh, &view.camera, &view.cam_from_world)?;
        let shaded = shade(&mesh, &raster, &view.camera, &view.cam_from_world, PREVIEW_BACKGROUND);
        write(&previews.join(format!("{name}_shaded.png")), &crate::synthetic::render::encode_png(&shaded)?)?;
        // Silhouette against truth: white both, red mesh only, blue truth only.
        let (got, truth) = (raster.coverage(), alpha_mask(&view.image));
        let rgba = got.iter().zip(&truth).flat_map(|(g, t)| match (g, t) {
            (true, true) => [255, 255, 255, 255],
            (true, false) => [255, 0, 0, 255],
            (false, true) => [0, 0, 255, 255],
            _ => [0, 0, 0, 255],
        });
        let overlay = DecodedImage { width: raster.width, height: raster.height, rgba: rgba.collect() };
        write(&previews.join(format!("{name}_silhouette.png")), &crate::synthetic::render::encode_png(&overlay)?)?;
    }
    report.extend([
        ("mesh_seconds", Json::from(mesh_seconds)),
        ("mesh_vertices", Json::from(mesh.num_vertices() as f64)),
        ("mesh_faces", Json::from(mesh.num_triangles() as f64)),
        ("silhouette_iou", mean_iou.map_or(Json::Null, Json::from)),
        ("silhouette_iou_per_view", Json::Array(scores.iter().map(|s| Json::from(*s)).collect())),
    ]);
    let mut summary = sweep_lines.join("\n");
    if !summary.is_empty() {
        summary.push('\n');
    }
    summary.push_str(&format!(
        "{} steps; mesh {} vertices, {} faces at {}^3 (density {}) in {mesh_seconds:.1} s; silhouette IoU {} over {} test views",
        trainer.steps_done(),
        mesh.num_vertices(),
        mesh.num_triangles(),
        mesh_options.resolution,
        mesh_options.density_threshold,
        mean_iou.map_or("n/a".to_string(), |v| format!("{v:.4}")),
        scores.len()
    ));
    Ok(summary)
}

/// How the training cameras were moved onto ground-truth ones.
struct Alignment {
    reference_from_nerf: Sim3,
    matched: usize,
    /// Root-mean-square centre distance after alignment over the largest
    /// distance of a reference centre from their mean.
    relative_rms: f64,
    /// The first matched ground-truth camera (to look at the cloud through).
    camera: Camera,
    cam_from_reference: crate::geometry::Rigid3,
}

/// The similarity taking the training cameras' centres onto the Middlebury
/// ones of the same file name (Umeyama, as `eval-sfm` aligns).
fn align_to_middlebury(par_path: &Path, views: &[TrainView], names: &[String]) -> Result<Alignment> {
    let text = std::fs::read_to_string(par_path).map_err(|e| Error::io(par_path, e))?;
    let reference = crate::io::ground_truth::read_middlebury_par(&par_path.display().to_string(), &text)?;
    let stem = |name: &str| Path::new(name).file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or_default();
    let (mut src, mut tgt, mut first) = (Vec::new(), Vec::new(), None);
    for truth in &reference {
        if let Some(i) = names.iter().position(|n| stem(n) == stem(&truth.name)) {
            src.push(views[i].cam_from_world.origin_of_target_in_source());
            tgt.push(truth.cam_from_world.origin_of_target_in_source());
            if first.is_none() {
                let k = truth.calibration;
                first = Some((
                    Camera::pinhole(
                        k[(0, 0)],
                        k[(1, 1)],
                        k[(0, 2)],
                        k[(1, 2)],
                        views[i].camera.width,
                        views[i].camera.height,
                    ),
                    truth.cam_from_world,
                ));
            }
        }
    }
    let reference_from_nerf = umeyama(&src, &tgt).ok_or_else(|| {
        Error::InvalidInput { detail: format!("{}: only {} of its cameras share a file name with a training image (need 3 not in a line) to align the cloud to", par_path.display(), src.len()) }
    })?;
    let mean = tgt.iter().sum::<nalgebra::Vector3<f64>>() / tgt.len() as f64;
    let extent = tgt.iter().map(|t| (t - mean).norm()).fold(0.0, f64::max).max(f64::MIN_POSITIVE);
    let rms =
        (src.iter().zip(&tgt).map(|(s, t)| (reference_from_nerf.transform_point(s) - t).norm_squared()).sum::<f64>()
            / src.len() as f64)
            .sqrt();
    let (camera, cam_from_reference) = first.expect("umeyama succeeded, so some camera matched");
    Ok(Alignment { reference_from_nerf, matched: src.len(), relative_rms: rms / extent, camera, cam_from_reference })
}

/// Quantiles of each axis of the cloud.
fn axis_quantiles(points: &[OrientedPoint], low: f64, high: f64) -> [[f32; 2]; 3] {
    [0, 1, 2].map(|k| {
        let mut values: Vec<f32> = points.iter().map(|p| p.xyz[k]).collect();
        values.sort_by(f32::total_cmp);
        let at =
            |q: f64| values.get(((values.len().max(1) - 1) as f64 * q).round() as usize).copied().unwrap_or(f32::NAN);
        [at(low), at(high)]
    })
}

/// Dense cloud: points.ply and points.glb (the NeRF's frame), with
/// `--align-middlebury` points_aligned.ply in the ground truth's frame, the
/// box comparison with `--reference-box`, and points_view.png (the cloud
/// through a camera, the box drawn over it). Returns the summary's part.
fn write_dense_cloud(
    args: &Settings,
    trainer: &Trainer,
    names: &[String],
    report: &mut Vec<(&'static str, Json)>,
) -> Result<String> {
    let start = Instant::now();
    let points = dense_points(
        &trainer.field,
        &trainer.occupancy,
        &trainer.scene,
        trainer.views(),
        &DensePointOptions { threads: args.threads, ..Default::default() },
    )?;
    let points_seconds = start.elapsed().as_secs_f64();
    write(&args.out.join("points.ply"), &write_ply_oriented(&points))?;
    let cameras: Vec<GltfCamera> = trainer
        .views()
        .iter()
        .enumerate()
        .map(|(i, v)| GltfCamera {
            name: format!("camera_{i}"),
            camera: v.camera.clone(),
            cam_from_world: v.cam_from_world,
        })
        .collect();
    write(&args.out.join("points.glb"), &write_glb_points(&points, &cameras)?)?;
    let mut summary = format!("; dense cloud {} points in {points_seconds:.1} s", points.len());
    report.extend([("points", Json::from(points.len() as f64)), ("points_seconds", Json::from(points_seconds))]);
    let first = &trainer.views()[0];
    let (cloud, camera, cam_from_world) = match &args.align_middlebury {
        Some(par) => {
            let alignment = align_to_middlebury(par, trainer.views(), names)?;
            let sim = &alignment.reference_from_nerf;
            let moved: Vec<OrientedPoint> = points
                .iter()
                .map(|p| {
                    let xyz =
                        sim.transform_point(&nalgebra::Vector3::new(p.xyz[0] as f64, p.xyz[1] as f64, p.xyz[2] as f64));
                    let normal = sim.rotation
                        * nalgebra::Vector3::new(p.normal[0] as f64, p.normal[1] as f64, p.normal[2] as f64);
                    OrientedPoint {
                        xyz: [xyz.x as f32, xyz.y as f32, xyz.z as f32],
                        normal: [normal.x as f32, normal.y as f32, normal.z as f32],
                        rgb: p.rgb,
                    }
                })
                .collect();
            write(&args.out.join("points_aligned.ply"), &write_ply_oriented(&moved))?;
            report.extend([
                ("aligned_cameras", Json::from(alignment.matched as f64)),
                ("alignment_scale", Json::from(sim.scale)),
                ("alignment_relative_rms", Json::from(alignment.relative_rms)),
            ]);
            summary.push_str(&format!(
                "; aligned to {} by {} camera centres (scale {:.5}, rms {:.2}% of the ring)",
                par.display(),
                alignment.matched,
                sim.scale,
                alignment.relative_rms * 100.0
            ));
            (moved, alignment.camera, alignment.cam_from_reference)
        }
        None => (points, first.camera.clone(), first.cam_from_world),
    };
    let (lo, hi) = cloud.iter().fold(([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]), |(lo, hi), p| {
        ([0, 1, 2].map(|k| lo[k].min(p.xyz[k])), [0, 1, 2].map(|k| hi[k].max(p.xyz[k])))
    });
    report.extend([
        ("points_min", Json::Array(lo.iter().map(|v| Json::from(*v as f64)).collect())),
        ("points_max", Json::Array(hi.iter().map(|v| Json::from(*v as f64)).collect())),
    ]);
    summary.push_str(&format!("; bounds {lo:?} to {hi:?}"));
    let (mut picture, seen) = splat_points(&cloud, &camera, &cam_from_world, 1, [0, 0, 0]);
    if let Some(b) = args.reference_box {
        // Share of the cloud inside the published box, and inside it grown by 10% of its size.
        let inside = |margin: f32| {
            let grow = [0, 1, 2].map(|k| margin * (b[3 + k] - b[k]));
            cloud
                .iter()
                .filter(|p| (0..3).all(|k| p.xyz[k] >= b[k] - grow[k] && p.xyz[k] <= b[3 + k] + grow[k]))
                .count() as f64
                / cloud.len().max(1) as f64
        };
        let (strict, loose) = (inside(0.0), inside(0.1));
        let q = axis_quantiles(&cloud, 0.01, 0.99);
        // Each axis' 1-99% extent over the box's side, and how far its ends lie outside the box (in box sides).
        let ratio = [0, 1, 2].map(|k| (q[k][1] - q[k][0]) / (b[3 + k] - b[k]));
        let overhang =
            [0, 1, 2].map(|k| [(b[k] - q[k][0]) / (b[3 + k] - b[k]), (q[k][1] - b[3 + k]) / (b[3 + k] - b[k])]);
        report.push(("inside_reference_box", Json::from(strict)));
        report.push(("inside_reference_box_plus_10_percent", Json::from(loose)));
        report.push((
            "points_1_99_percent_bounds",
            Json::Array(
                q.iter().map(|q| Json::Array(vec![Json::from(q[0] as f64), Json::from(q[1] as f64)])).collect(),
            ),
        ));
        report.push(("extent_over_box_per_axis", Json::Array(ratio.iter().map(|r| Json::from(*r as f64)).collect())));
        summary.push_str(&format!(
            "; {:.1}% inside the reference box ({:.1}% within 10% of it); 1-99% bounds per axis {q:?}, extent / box side {ratio:.2?}, ends outside the box (box sides, low/high) {overhang:.2?}",
            strict * 100.0,
            loose * 100.0
        ));
        draw_box(
            &mut picture,
            &camera,
            &cam_from_world,
            [b[0], b[1], b[2]].map(f64::from),
            [b[3], b[4], b[5]].map(f64::from),
            [0, 255, 0],
        );
    }
    write(&args.out.join("points_view.png"), &crate::synthetic::render::encode_png(&picture)?)?;
    summary.push_str(&format!("; points_view.png shows {seen} points"));
    Ok(summary)
}

/// Runs the command; returns the summary it also writes to report.json.
pub fn run(args: &MeshArgs) -> Result<String> {
    let args = settings(args);
    if args.analytic {
        return run_analytic(&args);
    }
    let json_path = if args.scene.is_dir() { args.scene.join("transforms.json") } else { args.scene.clone() };
    let json_path = if json_path.is_file() { json_path } else { json_path.with_file_name("transforms_train.json") };
    let middlebury = args.scene.to_string_lossy().ends_with("_par.txt");
    let (train_views, train_names, scene) = if middlebury {
        let (views, names) = load_middlebury(&args.scene)?;
        let poses: Vec<_> = views.iter().map(|v| v.cam_from_world).collect();
        let scene = SceneBox::from_cameras_and_points(&poses, &[])?;
        (views, names, scene)
    } else {
        let (views, names, text) = load_transforms_views(&json_path, args.max_side)?;
        let scene = scene_box(&json_path, &text, &views)?;
        (views, names, scene)
    };
    let test_path = json_path.with_file_name("transforms_test.json");
    let (mut test_views, mut test_names) = if !middlebury && test_path.is_file() && test_path != json_path {
        load_transforms_views(&test_path, args.max_side).map(|(v, n, _)| (v, n))?
    } else {
        (Vec::new(), Vec::new())
    };
    if let Some(k) = args.test_views {
        test_views.truncate(k);
        test_names.truncate(k);
    }
    std::fs::create_dir_all(&args.out).map_err(|e| Error::io(&args.out, e))?;
    // A sample budget a step: before the occupancy grid prunes, 2048 rays
    // through the whole cube cost a CPU seconds a step (temple-ring: ~10 s).
    let options = TrainOptions {
        threads: args.threads,
        seed: args.seed,
        samples_per_batch: crate::nerf::trainer::OBJECT_SAMPLES_PER_BATCH,
        background: args.background,
        ..Default::default()
    };
    let mut trainer = Trainer::new(&options, scene, train_views)?;
    eprintln!(
        "training on {} views ({} test views), scene cube side {:.3}",
        trainer.views().len(),
        test_views.len(),
        scene.side
    );
    let seconds_limit = args.seconds.unwrap_or(if args.steps.is_some() { f64::INFINITY } else { DEFAULT_SECONDS });
    let steps_limit = args.steps.unwrap_or(usize::MAX);
    let start = Instant::now();
    while trainer.steps_done() < steps_limit && start.elapsed().as_secs_f64() < seconds_limit {
        let report = trainer.step();
        if report.step % 100 == 0 {
            eprintln!(
                "step {:5}  loss {:.5}  {} rays x {:.1} samples  occupied {:.3}  {:.0} s",
                report.step,
                report.loss,
                report.rays,
                report.samples as f64 / report.rays.max(1) as f64,
                trainer.occupancy.occupied_fraction(),
                start.elapsed().as_secs_f64()
            );
        }
    }
    let train_seconds = start.elapsed().as_secs_f64();

    let mut report = vec![
        ("train_steps", Json::from(trainer.steps_done() as f64)),
        ("train_seconds", Json::from(train_seconds)),
        ("resolution", Json::from(args.mesh.resolution as f64)),
        ("density_threshold", Json::from(args.mesh.density_threshold as f64)),
    ];
    let mut summary = String::new();
    if args.mesh_wanted {
        // A field with no surface at the level is reported, not fatal: the dense cloud below is still written.
        match write_mesh(&args, &trainer, &test_views, &test_names, &mut report) {
            Ok(line) => summary.push_str(&line),
            Err(e) => {
                eprintln!("no mesh: {e}");
                report.push(("mesh_error", Json::from(e.to_string())));
                summary.push_str(&format!("{} steps in {train_seconds:.1} s; no mesh: {e}", trainer.steps_done()));
            }
        }
    } else {
        summary.push_str(&format!("{} steps in {train_seconds:.1} s; no mesh asked for", trainer.steps_done()));
    }
    if args.points {
        summary.push_str(&write_dense_cloud(&args, &trainer, &train_names, &mut report)?);
    }
    write(&args.out.join("report.json"), Json::object(report).to_pretty_string().as_bytes())?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::{parse, Command};

    fn parsed(list: &[&str]) -> std::result::Result<Settings, clap::Error> {
        match parse(["instant3d", "mesh"].iter().chain(list))?.command {
            Command::Mesh(args) => Ok(settings(&args)),
            other => panic!("parsed as {other:?}"),
        }
    }

    #[test]
    fn arguments_parse_and_mistakes_say_what_is_wrong() {
        let args = parsed(&["s", "--out", "o", "--resolution", "128", "--faces", "5000", "--sweep", "2.5,10"]).unwrap();
        assert_eq!(
            (args.mesh.resolution, args.mesh.target_faces, args.sweep.clone()),
            (128, Some(5000), vec![2.5, 10.0])
        );
        assert_eq!((args.background, args.mesh_wanted, args.align_middlebury.is_some()), (None, true, false));
        assert_eq!(parsed(&["s", "--out", "o", "--faces", "0"]).unwrap().mesh.target_faces, None);
        assert_eq!(parsed(&["s", "--out", "o"]).unwrap().mesh.target_faces, Some(DEFAULT_FACES));
        let args =
            parsed(&["s", "--out", "o", "--background", "0,0,255", "--no-mesh", "--align-middlebury", "p_par.txt"])
                .unwrap();
        assert_eq!(
            (args.background, args.mesh_wanted, args.align_middlebury),
            (Some([0.0, 0.0, 1.0]), false, Some(PathBuf::from("p_par.txt")))
        );
        assert!(parsed(&["s", "--out", "o", "--background", "0,0"]).unwrap_err().to_string().contains("R,G,B"));
        assert!(parsed(&["s"]).unwrap_err().to_string().contains("--out"));
        assert!(parsed(&["--out", "o", "--analytic"]).is_ok(), "--analytic needs no scene");
        assert!(parsed(&["--out", "o"]).is_err(), "a scene or --analytic");
        assert!(parsed(&["s", "--out", "o", "--steps", "1", "--seconds", "1"])
            .unwrap_err()
            .to_string()
            .contains("cannot be used with"));
        let none = parse(["instant3d", "mesh", "/nonexistent/scene", "--out", "/tmp/mesh-cli-none"]).unwrap();
        assert!(crate::cli::run(&none.command).is_err());
    }
}
