//! Bundle adjustment: Levenberg-Marquardt over camera poses, 3D points and
//! (optionally) shared intrinsics, written for this crate so it runs in the
//! browser with no solver dependency. Jacobians are analytic: the camera
//! model gives d pixel / d point_cam and d pixel / d params, a pose moves by
//! a small so(3) increment on the left (`R <- exp(dw) R`, `t <- t + dt`).
//! Each step eliminates the points with the Schur complement and solves the
//! reduced camera system by a *dense* Cholesky factorisation, which is right
//! for up to a few hundred images; large problems want a sparse factorisation
//! or preconditioned CG on the same reduced system. A robust loss (Cauchy or
//! soft-L1, by iteratively reweighted residuals) keeps wrong matches from
//! dragging the solution. The gauge is fixed by the caller's config: some
//! poses held constant and one translation coordinate of another.

use std::collections::{BTreeMap, BTreeSet};

use nalgebra::{DMatrix, DVector, Matrix2x3, Matrix3, RowVector3, UnitQuaternion, Vector2, Vector3};

use crate::error::{Error, Result};
use crate::estimators::skew;
use crate::geometry::camera::ParamJacobian;
use crate::geometry::least_squares::Damping;
use crate::geometry::reconstruction::{CameraId, ImageId, Point3DId};
use crate::geometry::{Camera, Reconstruction, Rigid3};

/// An observation behind its camera costs as much as one this far off, in
/// pixels, so a step that pushes points behind cameras is never "cheaper".
const BEHIND_CAMERA_RESIDUAL_PX: f64 = 1.0e3;
/// Diagonal entries of the damped system never fall below this (a parameter
/// no residual touches would otherwise make the system singular).
const MIN_DIAGONAL: f64 = 1e-9;
/// Levenberg-Marquardt damping bounds (the policy is [`Damping`], shared with the dense refinements).
const MAX_LAMBDA: f64 = 1e16;
const MIN_LAMBDA: f64 = 1e-12;

/// Robust loss on the squared residual norm `s` (pixels^2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LossFunction {
    Trivial,
    /// `c^2 log(1 + s / c^2)`, `scale` = c in pixels.
    Cauchy {
        scale: f64,
    },
    /// `2 c^2 (sqrt(1 + s / c^2) - 1)`, `scale` = c in pixels.
    SoftL1 {
        scale: f64,
    },
}

impl LossFunction {
    /// rho(s) and rho'(s).
    pub fn evaluate(&self, s: f64) -> (f64, f64) {
        match *self {
            LossFunction::Trivial => (s, 1.0),
            LossFunction::Cauchy { scale } => {
                let c2 = scale * scale;
                let q = 1.0 + s / c2;
                (c2 * q.ln(), 1.0 / q)
            }
            LossFunction::SoftL1 { scale } => {
                let c2 = scale * scale;
                let q = (1.0 + s / c2).sqrt();
                (2.0 * c2 * (q - 1.0), 1.0 / q)
            }
        }
    }
}

/// Solver options; defaults follow COLMAP's BundleAdjustmentOptions where they exist.
#[derive(Debug, Clone, PartialEq)]
pub struct BundleAdjustmentOptions {
    pub loss: LossFunction,
    pub max_iterations: usize,
    /// Stop when the cost falls by less than this fraction in a step.
    pub function_tolerance: f64,
    /// Stop when the step is this small relative to the parameters.
    pub parameter_tolerance: f64,
    pub initial_lambda: f64,
    /// Refine the focal length of every camera used. Models with fx and fy
    /// refine one common scale of both: the aspect ratio is a property of the
    /// sensor, and a free one trades off against the cameras' tilt on a ring.
    pub refine_focal_length: bool,
    /// Refine the first distortion parameter (k1) of cameras that have one.
    pub refine_extra_params: bool,
    /// Refine the principal point (cx, cy) of every camera used, except those
    /// in [`BundleAdjustmentConfig::constant_principal_points`]. Only well
    /// constrained with many views spread over the image (the mapper decides).
    pub refine_principal_point: bool,
    /// Up to this many variable poses the reduced camera system is solved by
    /// dense Cholesky; above it by conjugate gradients with a block-Jacobi
    /// preconditioner over its nonzero blocks (O(nonzeros) per iteration
    /// rather than O(n^3), and a ring or a video has few nonzero blocks).
    pub dense_max_images: usize,
}

impl Default for BundleAdjustmentOptions {
    fn default() -> Self {
        Self {
            loss: LossFunction::Cauchy { scale: 1.0 },
            max_iterations: 100,
            function_tolerance: 1e-7,
            parameter_tolerance: 1e-10,
            initial_lambda: 1e-4,
            refine_focal_length: false,
            refine_extra_params: false,
            refine_principal_point: false,
            dense_max_images: DENSE_MAX_IMAGES,
        }
    }
}

/// Default of [`BundleAdjustmentOptions::dense_max_images`]: at 6 columns a
/// pose, dense Cholesky of 600 columns is ~0.1 s, and CG wins from there on.
pub const DENSE_MAX_IMAGES: usize = 100;

impl BundleAdjustmentOptions {
    pub fn check(&self) -> Result<()> {
        let scale_ok = match self.loss {
            LossFunction::Trivial => true,
            LossFunction::Cauchy { scale } | LossFunction::SoftL1 { scale } => scale > 0.0,
        };
        if !scale_ok
            || self.max_iterations == 0
            || !(self.function_tolerance >= 0.0)
            || !(self.parameter_tolerance >= 0.0)
            || !(self.initial_lambda > 0.0)
        {
            return Err(Error::InvalidInput {
                detail: "bundle adjustment options: need a positive loss scale, at least one iteration, tolerances >= 0 and initial_lambda > 0".into(),
            });
        }
        Ok(())
    }
}

/// What to adjust. Images in `variable_images` get a free pose (unless
/// listed in `constant_poses`); every other image that observes one of
/// their points contributes its residuals with its pose held constant.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BundleAdjustmentConfig {
    pub variable_images: BTreeSet<ImageId>,
    pub constant_poses: BTreeSet<ImageId>,
    /// `(image, axis)`: that translation coordinate is held constant (fixes the scale).
    pub constant_translation_coordinate: Option<(ImageId, usize)>,
    pub constant_points: BTreeSet<Point3DId>,
    /// Cameras whose principal point stays put even when
    /// [`BundleAdjustmentOptions::refine_principal_point`] is on.
    pub constant_principal_points: BTreeSet<CameraId>,
}

impl BundleAdjustmentConfig {
    /// Every image variable; the first pose fixed and the x (or the largest)
    /// translation coordinate of the second: the usual global gauge.
    pub fn global(recon: &Reconstruction, first: ImageId, second: ImageId) -> Self {
        let mut config = Self { variable_images: recon.images.keys().copied().collect(), ..Default::default() };
        config.constant_poses.insert(first);
        if let (Some(a), Some(b)) = (recon.images.get(&first), recon.images.get(&second)) {
            let baseline = b.cam_from_world.translation
                - b.cam_from_world.rotation * a.cam_from_world.rotation.inverse() * a.cam_from_world.translation;
            config.constant_translation_coordinate = Some((second, baseline.iamax()));
        }
        config
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct BundleAdjustmentReport {
    pub initial_cost: f64,
    pub final_cost: f64,
    pub iterations: usize,
    pub num_residuals: usize,
    pub num_variable_poses: usize,
    pub num_points: usize,
    /// Mean reprojection error over all observations in the problem, pixels (outliers included).
    pub initial_mean_reprojection_error: f64,
    pub final_mean_reprojection_error: f64,
    pub converged: bool,
}

/// An observation's residual and its Jacobians (see [`residual_with_jacobians`]).
pub type ResidualJacobians = (Vector2<f64>, nalgebra::Matrix2x6<f64>, Matrix2x3<f64>, ParamJacobian);

/// Residual (projected minus observed, pixels) of one observation and its
/// Jacobians w.r.t. the pose increment `[dw, dt]` (2x6), the world point
/// (2x3) and the camera parameters ([`ParamJacobian`]). `None` behind the camera.
pub fn residual_with_jacobians(
    camera: &Camera,
    cam_from_world: &Rigid3,
    point_world: &Vector3<f64>,
    observed: &Vector2<f64>,
) -> Option<ResidualJacobians> {
    residual_and_jacobians(camera, &PoseMatrix::of(cam_from_world), point_world, observed)
}

/// A pose as the projections use it: its rotation as a matrix, made once a
/// pass over the observations rather than once an observation.
#[derive(Clone, Copy)]
struct PoseMatrix {
    rotation: Matrix3<f64>,
    translation: Vector3<f64>,
}

impl PoseMatrix {
    fn of(pose: &Rigid3) -> Self {
        Self { rotation: pose.rotation.to_rotation_matrix().into_inner(), translation: pose.translation }
    }

    fn all(poses: &[Rigid3]) -> Vec<Self> {
        poses.iter().map(Self::of).collect()
    }
}

fn residual_and_jacobians(
    camera: &Camera,
    pose: &PoseMatrix,
    point_world: &Vector3<f64>,
    observed: &Vector2<f64>,
) -> Option<ResidualJacobians> {
    let rotated = pose.rotation * point_world;
    let point_cam = rotated + pose.translation;
    let (pixel, d_pixel_d_cam, d_pixel_d_params) = camera.img_from_cam_with_jacobians(&point_cam)?;
    // d point_cam / d dw = -[R X]x, d point_cam / d dt = I, d point_cam / d X = R.
    let d_cam_d_rotation = -skew(&rotated);
    let mut d_pose = nalgebra::Matrix2x6::zeros();
    d_pose.fixed_view_mut::<2, 3>(0, 0).copy_from(&(d_pixel_d_cam * d_cam_d_rotation));
    d_pose.fixed_view_mut::<2, 3>(0, 3).copy_from(&d_pixel_d_cam);
    Some((pixel - observed, d_pose, d_pixel_d_cam * pose.rotation, d_pixel_d_params))
}

/// Applies a pose increment `[dw, dt]` the way the Jacobians assume.
pub fn apply_pose_increment(cam_from_world: &Rigid3, delta: &[f64; 6]) -> Rigid3 {
    let dw = Vector3::new(delta[0], delta[1], delta[2]);
    Rigid3::new(
        UnitQuaternion::from_scaled_axis(dw) * cam_from_world.rotation,
        cam_from_world.translation + Vector3::new(delta[3], delta[4], delta[5]),
    )
}

/// COLMAP's parameter order: focal length(s), principal point, distortion.
fn num_focal_params(camera: &Camera) -> usize {
    if camera.model.param_names().first() == Some(&"f") {
        1
    } else {
        2
    }
}

/// A refined intrinsic: one parameter, or the relative scale of fx and fy together.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Intrinsic {
    Param(usize),
    FocalScale,
}

struct Observation {
    pose_slot: usize,
    point_slot: usize,
    camera_slot: usize,
    xy: Vector2<f64>,
}

/// The problem in flat arrays; `State` holds the values that change.
struct Problem {
    image_ids: Vec<ImageId>,
    point_ids: Vec<Point3DId>,
    camera_ids: Vec<CameraId>,
    /// Per pose slot, per increment component: its index in the reduced system.
    pose_columns: Vec<[Option<usize>; 6]>,
    /// Per camera slot: (which intrinsic, reduced-system index).
    camera_columns: Vec<Vec<(Intrinsic, usize)>>,
    point_variable: Vec<bool>,
    observations: Vec<Observation>,
    point_observations: Vec<Vec<usize>>,
    schur: SchurStructure,
    num_columns: usize,
}

/// Which reduced columns each point couples, fixed for the whole solve, so
/// the elimination need not find them again every iteration and damping try.
#[derive(Default)]
struct SchurStructure {
    /// Per point: the reduced columns its observations touch, ascending (its
    /// rows and columns of the Schur complement).
    point_columns: Vec<Vec<usize>>,
    /// Per observation, where each of its reduced columns (in the order
    /// [`linearise`] writes its W rows) sits in its point's `point_columns`:
    /// `column_slots[column_slot_start[a]..column_slot_start[a + 1]]`.
    column_slots: Vec<u32>,
    column_slot_start: Vec<usize>,
}

impl Problem {
    /// The reduced columns of observation `a`, in [`linearise`]'s order.
    fn observation_columns(&self, a: usize) -> impl Iterator<Item = usize> + '_ {
        let obs = &self.observations[a];
        self.pose_columns[obs.pose_slot]
            .iter()
            .flatten()
            .copied()
            .chain(self.camera_columns[obs.camera_slot].iter().map(|(_, col)| *col))
    }

    /// Where observation `a`'s W rows go among its point's columns.
    fn slots_of(&self, a: usize) -> &[u32] {
        &self.schur.column_slots[self.schur.column_slot_start[a]..self.schur.column_slot_start[a + 1]]
    }
}

#[derive(Clone)]
struct State {
    poses: Vec<Rigid3>,
    points: Vec<Vector3<f64>>,
    cameras: Vec<Camera>,
}

fn build_problem(
    recon: &Reconstruction,
    config: &BundleAdjustmentConfig,
    options: &BundleAdjustmentOptions,
) -> Result<(Problem, State)> {
    let mut point_set: BTreeSet<Point3DId> = BTreeSet::new();
    for image_id in &config.variable_images {
        let image = recon.images.get(image_id).ok_or_else(|| Error::InvalidInput {
            detail: format!("bundle adjustment: image {image_id} is not in the reconstruction"),
        })?;
        point_set.extend(image.keypoints.iter().filter_map(|k| k.point3d_id));
    }
    let point_ids: Vec<Point3DId> = point_set.into_iter().filter(|id| recon.points3d.contains_key(id)).collect();
    let mut image_slot: BTreeMap<ImageId, usize> = BTreeMap::new();
    let mut camera_slot: BTreeMap<CameraId, usize> = BTreeMap::new();
    let mut state = State { poses: Vec::new(), points: Vec::new(), cameras: Vec::new() };
    let mut image_ids = Vec::new();
    let mut camera_ids = Vec::new();
    let mut observations = Vec::new();
    let mut point_observations = vec![Vec::new(); point_ids.len()];
    for (p_slot, point_id) in point_ids.iter().enumerate() {
        let point = &recon.points3d[point_id];
        state.points.push(point.xyz);
        for el in &point.track {
            let Some(image) = recon.images.get(&el.image_id) else { continue };
            let Some(keypoint) = image.keypoints.get(el.point2d_idx as usize) else { continue };
            let Some(camera) = recon.cameras.get(&image.camera_id) else {
                return Err(Error::InvalidInput {
                    detail: format!(
                        "bundle adjustment: image {} names missing camera {}",
                        el.image_id, image.camera_id
                    ),
                });
            };
            let next_pose = image_slot.len();
            let pose_slot = *image_slot.entry(el.image_id).or_insert_with(|| {
                image_ids.push(el.image_id);
                state.poses.push(image.cam_from_world);
                next_pose
            });
            let next_camera = camera_slot.len();
            let cam_slot = *camera_slot.entry(image.camera_id).or_insert_with(|| {
                camera_ids.push(image.camera_id);
                state.cameras.push(camera.clone());
                next_camera
            });
            point_observations[p_slot].push(observations.len());
            observations.push(Observation { pose_slot, point_slot: p_slot, camera_slot: cam_slot, xy: keypoint.xy });
        }
    }
    let mut num_columns = 0;
    let mut pose_columns = Vec::with_capacity(image_ids.len());
    for image_id in &image_ids {
        let mut cols = [None; 6];
        if config.variable_images.contains(image_id) && !config.constant_poses.contains(image_id) {
            for (k, col) in cols.iter_mut().enumerate() {
                let fixed = config.constant_translation_coordinate == Some((*image_id, k.wrapping_sub(3))) && k >= 3;
                if !fixed {
                    *col = Some(num_columns);
                    num_columns += 1;
                }
            }
        }
        pose_columns.push(cols);
    }
    let mut camera_columns = Vec::with_capacity(camera_ids.len());
    for (cols_camera_slot, camera) in state.cameras.iter().enumerate() {
        let mut cols = Vec::new();
        if options.refine_focal_length {
            let which = if num_focal_params(camera) == 1 { Intrinsic::Param(0) } else { Intrinsic::FocalScale };
            cols.push((which, num_columns));
            num_columns += 1;
        }
        let first_pp = num_focal_params(camera);
        if options.refine_principal_point && !config.constant_principal_points.contains(&camera_ids[cols_camera_slot]) {
            for k in 0..2 {
                cols.push((Intrinsic::Param(first_pp + k), num_columns));
                num_columns += 1;
            }
        }
        let first_k = num_focal_params(camera) + 2;
        if options.refine_extra_params && first_k < camera.model.num_params() {
            cols.push((Intrinsic::Param(first_k), num_columns));
            num_columns += 1;
        }
        camera_columns.push(cols);
    }
    let point_variable = point_ids.iter().map(|id| !config.constant_points.contains(id)).collect();
    let mut problem = Problem {
        image_ids,
        point_ids,
        camera_ids,
        pose_columns,
        camera_columns,
        point_variable,
        observations,
        point_observations,
        schur: SchurStructure::default(),
        num_columns,
    };
    problem.schur = SchurStructure::of(&problem);
    Ok((problem, state))
}

impl SchurStructure {
    fn of(problem: &Problem) -> Self {
        let mut point_columns = Vec::with_capacity(problem.point_observations.len());
        for obs_list in &problem.point_observations {
            let mut cols: Vec<usize> = obs_list.iter().flat_map(|&a| problem.observation_columns(a)).collect();
            cols.sort_unstable();
            cols.dedup();
            point_columns.push(cols);
        }
        let mut column_slots = Vec::new();
        let mut column_slot_start = Vec::with_capacity(problem.observations.len() + 1);
        for (a, obs) in problem.observations.iter().enumerate() {
            column_slot_start.push(column_slots.len());
            let cols = &point_columns[obs.point_slot];
            // Every column of an observation is among its point's, by construction.
            column_slots.extend(problem.observation_columns(a).map(|c| cols.binary_search(&c).unwrap_or(0) as u32));
        }
        column_slot_start.push(column_slots.len());
        Self { point_columns, column_slots, column_slot_start }
    }
}

/// Total robust cost and the sum of reprojection errors (pixels).
fn evaluate_cost(problem: &Problem, state: &State, loss: &LossFunction) -> (f64, f64) {
    let mut cost = 0.0;
    let mut error_sum = 0.0;
    let poses = PoseMatrix::all(&state.poses);
    for obs in &problem.observations {
        let camera = &state.cameras[obs.camera_slot];
        let pose = &poses[obs.pose_slot];
        let point_cam = pose.rotation * state.points[obs.point_slot] + pose.translation;
        let s = match camera.img_from_cam(&point_cam) {
            Some(pixel) => (pixel - obs.xy).norm_squared(),
            None => BEHIND_CAMERA_RESIDUAL_PX * BEHIND_CAMERA_RESIDUAL_PX,
        };
        cost += 0.5 * loss.evaluate(s).0;
        error_sum += s.sqrt();
    }
    (cost, error_sum)
}

/// Runs of observations and of points bundle adjustment cuts its work in
/// (see [`bundle_adjust`]): fixed, so the sums do not depend on the threads.
const BA_CHUNKS: usize = 4;

/// One run of observations, linearised: its share of the camera block
/// H_cc (upper triangle) and gradient, each observation's W rows (its
/// reduced columns and J_c^T J_p) and its point blocks (J_p^T J_p, J_p^T r;
/// zero where the point is held or the observation is behind its camera).
struct LinearPart {
    h_cc: DMatrix<f64>,
    g_c: DVector<f64>,
    w_rows: Vec<(usize, RowVector3<f64>)>,
    w_spans: Vec<std::ops::Range<usize>>,
    point_blocks: Vec<(Matrix3<f64>, Vector3<f64>)>,
}

fn linearise(
    problem: &Problem,
    state: &State,
    poses: &[PoseMatrix],
    loss: &LossFunction,
    run: std::ops::Range<usize>,
) -> LinearPart {
    let nc = problem.num_columns;
    let mut part = LinearPart {
        h_cc: DMatrix::zeros(nc, nc),
        g_c: DVector::zeros(nc),
        w_rows: Vec::with_capacity(run.len() * 8),
        w_spans: Vec::with_capacity(run.len()),
        point_blocks: Vec::with_capacity(run.len()),
    };
    let mut columns: Vec<(usize, Vector2<f64>)> = Vec::with_capacity(16);
    for obs in &problem.observations[run] {
        let camera = &state.cameras[obs.camera_slot];
        let pose = &poses[obs.pose_slot];
        let start = part.w_rows.len();
        let Some((residual, d_pose, d_point, d_params)) =
            residual_and_jacobians(camera, pose, &state.points[obs.point_slot], &obs.xy)
        else {
            part.w_spans.push(start..start);
            part.point_blocks.push((Matrix3::zeros(), Vector3::zeros()));
            continue;
        };
        let (_, weight) = loss.evaluate(residual.norm_squared());
        let sqrt_w = weight.sqrt();
        let r = residual * sqrt_w;
        let jp = d_point * sqrt_w;
        columns.clear();
        for (k, col) in problem.pose_columns[obs.pose_slot].iter().enumerate() {
            if let Some(col) = col {
                columns.push((*col, d_pose.column(k) * sqrt_w));
            }
        }
        for (which, col) in &problem.camera_columns[obs.camera_slot] {
            let derivative = match which {
                Intrinsic::Param(param) => d_params.column(*param).into_owned(),
                // d pixel / d s for fx(1+s), fy(1+s) at s = 0.
                Intrinsic::FocalScale => d_params.column(0) * camera.params[0] + d_params.column(1) * camera.params[1],
            };
            columns.push((*col, derivative * sqrt_w));
        }
        // The upper triangle only (row <= column); mirrored by the caller.
        for (i, (ci, ji)) in columns.iter().enumerate() {
            part.g_c[*ci] += ji.dot(&r);
            for (cj, jj) in &columns[i..] {
                part.h_cc[(*ci.min(cj), *ci.max(cj))] += ji.dot(jj);
            }
        }
        if problem.point_variable[obs.point_slot] {
            part.point_blocks.push((jp.transpose() * jp, jp.transpose() * r));
            part.w_rows.extend(columns.iter().map(|(c, j)| (*c, j.transpose() * jp)));
        } else {
            part.point_blocks.push((Matrix3::zeros(), Vector3::zeros()));
        }
        part.w_spans.push(start..part.w_rows.len());
    }
    part
}

/// One run of points eliminated (Schur complement): its share of
/// -W V^-1 W^T (upper triangle) and of W V^-1 g_p, and the points' damped
/// V^-1 (zero for a held point or one whose V is singular).
struct ReducedPart {
    schur: DMatrix<f64>,
    rhs: DVector<f64>,
    v_inv: Vec<Matrix3<f64>>,
}

/// What damping adds to a point block's diagonal entry `v_kk`: also the
/// predicted decrease's point share, so the two stay one formula.
fn point_damping(lambda: f64, v_kk: f64) -> f64 {
    lambda * v_kk.max(MIN_DIAGONAL) + MIN_DIAGONAL
}

fn eliminate_points<'w>(
    problem: &Problem,
    v_pp: &[Matrix3<f64>],
    g_p: &[Vector3<f64>],
    w_of: &(impl Fn(usize) -> &'w [(usize, RowVector3<f64>)] + Sync),
    lambda: f64,
    nc: usize,
    run: std::ops::Range<usize>,
) -> ReducedPart {
    let mut part = ReducedPart {
        schur: DMatrix::zeros(nc, nc),
        rhs: DVector::zeros(nc),
        v_inv: vec![Matrix3::zeros(); run.len()],
    };
    // The point's W rows (one per column of `point_columns`), and W V^-1.
    let mut point_w: Vec<RowVector3<f64>> = Vec::new();
    let mut w_vinv: Vec<RowVector3<f64>> = Vec::new();
    let entries = part.schur.as_mut_slice();
    for (local, p) in run.enumerate() {
        if !problem.point_variable[p] {
            continue;
        }
        let mut v = v_pp[p];
        for k in 0..3 {
            v[(k, k)] += point_damping(lambda, v[(k, k)]);
        }
        let Some(inv) = v.try_inverse() else { continue };
        part.v_inv[local] = inv;
        // W_p (the point's columns x 3), shared intrinsics columns merged; an
        // observation behind its camera has no rows and adds nothing.
        let columns = &problem.schur.point_columns[p];
        point_w.clear();
        point_w.resize(columns.len(), RowVector3::zeros());
        for &a in &problem.point_observations[p] {
            for ((_, wa), &slot) in w_of(a).iter().zip(problem.slots_of(a)) {
                point_w[slot as usize] += wa;
            }
        }
        // -W V^-1 W^T and W V^-1 g_p; a column of S at a time (column-major,
        // so the writes of one column stay close), its upper triangle only:
        // half the work.
        w_vinv.clear();
        w_vinv.extend(point_w.iter().map(|w| w * inv));
        for (ci, wv) in columns.iter().zip(&w_vinv) {
            part.rhs[*ci] += wv.dot(&g_p[p].transpose());
        }
        for (j, (cj, wj)) in columns.iter().zip(&point_w).enumerate() {
            let column = &mut entries[cj * nc..(cj + 1) * nc];
            for (ci, wv) in columns[..=j].iter().zip(&w_vinv) {
                column[*ci] -= wv.dot(wj);
            }
        }
    }
    part
}

/// Copies a square matrix's upper triangle (row <= column) onto its lower.
fn mirror_upper(m: &mut DMatrix<f64>) {
    let n = m.nrows();
    let entries = m.as_mut_slice();
    for column in 0..n {
        for row in column + 1..n {
            // (row, column) below the diagonal from (column, row) above it; column-major.
            entries[column * n + row] = entries[row * n + column];
        }
    }
}

/// The reduced system's columns grouped by what they belong to: each
/// variable pose's (contiguous) columns, then each camera's intrinsics.
/// The blocks are consecutive and cover every column once.
fn camera_blocks(problem: &Problem) -> Vec<std::ops::Range<usize>> {
    let mut blocks: Vec<std::ops::Range<usize>> = Vec::new();
    let groups = problem
        .pose_columns
        .iter()
        .map(|c| c.iter().flatten().copied().collect::<Vec<_>>())
        .chain(problem.camera_columns.iter().map(|c| c.iter().map(|(_, col)| *col).collect()));
    for cols in groups {
        if let (Some(&first), Some(&last)) = (cols.first(), cols.last()) {
            blocks.push(first..last + 1);
        }
    }
    blocks.sort_by_key(|b| b.start);
    blocks
}

/// Relative residual at which CG stops: LM only needs a good step, and a
/// tighter solve changes the accepted steps by less than their own noise.
const PCG_TOLERANCE: f64 = 1e-10;

/// Solves the (symmetric positive definite) reduced system `s x = b` by
/// preconditioned conjugate gradients: block-Jacobi preconditioner (the
/// inverse of each pose's or camera's diagonal block), products over the
/// nonzero blocks only. `None` when a diagonal block is not positive
/// definite or CG breaks down, so the caller damps more, as for Cholesky.
fn solve_pcg(s: &DMatrix<f64>, b: &DVector<f64>, blocks: &[std::ops::Range<usize>]) -> Option<DVector<f64>> {
    let n = b.len();
    let mut inverses = Vec::with_capacity(blocks.len());
    for block in blocks {
        let diagonal = s.view((block.start, block.start), (block.len(), block.len())).into_owned();
        inverses.push(diagonal.cholesky()?.inverse());
    }
    // For each block column, the block rows with a nonzero entry.
    let nonzero: Vec<Vec<usize>> = blocks
        .iter()
        .map(|bj| {
            (0..blocks.len())
                .filter(|&i| bj.clone().any(|c| s.column(c).rows_range(blocks[i].clone()).iter().any(|v| *v != 0.0)))
                .collect()
        })
        .collect();
    let multiply = |x: &DVector<f64>, out: &mut DVector<f64>| {
        out.fill(0.0);
        for (j, bj) in blocks.iter().enumerate() {
            for c in bj.clone() {
                let xc = x[c];
                if xc == 0.0 {
                    continue;
                }
                let column = s.column(c);
                for &i in &nonzero[j] {
                    for r in blocks[i].clone() {
                        out[r] += column[r] * xc;
                    }
                }
            }
        }
    };
    let precondition = |r: &DVector<f64>, z: &mut DVector<f64>| {
        for (block, inverse) in blocks.iter().zip(&inverses) {
            z.rows_range_mut(block.clone()).copy_from(&(inverse * r.rows_range(block.clone())));
        }
    };
    let b_norm = b.norm();
    let mut x = DVector::zeros(n);
    if b_norm == 0.0 {
        return Some(x);
    }
    let mut r = b.clone();
    let mut z = DVector::zeros(n);
    precondition(&r, &mut z);
    let mut p = z.clone();
    let mut rz = r.dot(&z);
    let mut sp = DVector::zeros(n);
    // CG ends in n steps in exact arithmetic; a few times that covers rounding.
    for _ in 0..4 * n.max(1) {
        multiply(&p, &mut sp);
        let curvature = p.dot(&sp);
        if !(curvature > 0.0) {
            return None;
        }
        let alpha = rz / curvature;
        x.axpy(alpha, &p, 1.0);
        r.axpy(-alpha, &sp, 1.0);
        if r.norm() <= PCG_TOLERANCE * b_norm {
            return Some(x);
        }
        precondition(&r, &mut z);
        let rz_next = r.dot(&z);
        p.axpy(1.0, &z, rz_next / rz);
        rz = rz_next;
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// Adjusts `recon` in place. Observations whose keypoints or cameras are
/// missing are skipped; an image named in the config but absent is an error.
pub fn bundle_adjust(
    recon: &mut Reconstruction,
    config: &BundleAdjustmentConfig,
    options: &BundleAdjustmentOptions,
) -> Result<BundleAdjustmentReport> {
    options.check()?;
    let (problem, mut state) = build_problem(recon, config, options)?;
    let num_obs = problem.observations.len().max(1) as f64;
    let (initial_cost, initial_error_sum) = evaluate_cost(&problem, &state, &options.loss);
    let mut cost = initial_cost;
    let mut damping = Damping::new(options.initial_lambda, MIN_LAMBDA, MAX_LAMBDA);
    let mut iterations = 0;
    let mut converged = false;
    let nc = problem.num_columns;
    let num_variable_poses = problem.pose_columns.iter().filter(|c| c.iter().any(|c| c.is_some())).count();
    let blocks = camera_blocks(&problem);
    // Observations and points are cut in BA_CHUNKS fixed runs, worked on in
    // parallel natively (in order on wasm32) and summed in run order, so a
    // model is the same however many threads make it.
    let obs_run = problem.observations.len().div_ceil(BA_CHUNKS).max(1);
    let point_run = problem.point_ids.len().div_ceil(BA_CHUNKS).max(1);
    while iterations < options.max_iterations {
        iterations += 1;
        // Linearise: reduced-camera blocks, point blocks and the couplings.
        let poses = PoseMatrix::all(&state.poses);
        let parts = crate::parallel::map_index(BA_CHUNKS, |k| {
            let from = (k * obs_run).min(problem.observations.len());
            let to = ((k + 1) * obs_run).min(problem.observations.len());
            linearise(&problem, &state, &poses, &options.loss, from..to)
        });
        let mut h_cc = DMatrix::<f64>::zeros(nc, nc);
        let mut g_c = DVector::<f64>::zeros(nc);
        for part in &parts {
            h_cc += &part.h_cc;
            g_c += &part.g_c;
        }
        mirror_upper(&mut h_cc);
        // An observation's W rows (its reduced columns and J_c^T J_p).
        let w_of = |a: usize| -> &[(usize, RowVector3<f64>)] {
            let part = &parts[a / obs_run];
            &part.w_rows[part.w_spans[a % obs_run].clone()]
        };
        // Each point's blocks, summed over its observations in their order.
        let mut v_pp = vec![Matrix3::<f64>::zeros(); problem.point_ids.len()];
        let mut g_p = vec![Vector3::<f64>::zeros(); problem.point_ids.len()];
        for (p, obs_list) in problem.point_observations.iter().enumerate() {
            for &a in obs_list {
                let (v, g) = &parts[a / obs_run].point_blocks[a % obs_run];
                v_pp[p] += v;
                g_p[p] += g;
            }
        }
        let gradient_norm = g_c.amax().max(g_p.iter().map(|g| g.amax()).fold(0.0, f64::max));
        if gradient_norm < 1e-12 {
            converged = true;
            break;
        }
        // Try steps with growing damping until the cost falls.
        let mut accepted = false;
        while !damping.exhausted() {
            let lambda = damping.lambda;
            let reduced = crate::parallel::map_index(BA_CHUNKS, |k| {
                let from = (k * point_run).min(problem.point_ids.len());
                let to = ((k + 1) * point_run).min(problem.point_ids.len());
                eliminate_points(&problem, &v_pp, &g_p, &w_of, lambda, nc, from..to)
            });
            let mut schur = h_cc.clone();
            let camera_damping: Vec<f64> = (0..nc).map(|i| lambda * h_cc[(i, i)].max(MIN_DIAGONAL)).collect();
            for (i, d) in camera_damping.iter().enumerate() {
                schur[(i, i)] += d;
            }
            let mut rhs = -g_c.clone();
            let mut v_inv = Vec::with_capacity(problem.point_ids.len());
            for part in reduced {
                schur += &part.schur;
                rhs += &part.rhs;
                v_inv.extend(part.v_inv);
            }
            mirror_upper(&mut schur);
            let delta_c = if nc == 0 {
                DVector::zeros(0)
            } else if num_variable_poses > options.dense_max_images {
                match solve_pcg(&schur, &rhs, &blocks) {
                    Some(x) => x,
                    None => {
                        damping.reject_growing();
                        continue;
                    }
                }
            } else {
                match schur.cholesky() {
                    Some(chol) => chol.solve(&rhs),
                    None => {
                        damping.reject_growing();
                        continue;
                    }
                }
            };
            // Back-substitute the points and apply.
            let mut trial = state.clone();
            let mut step_sq = delta_c.norm_squared();
            // The quadratic model's decrease: with (H + D) delta = -g it is
            // (delta^T D delta - g^T delta) / 2, the points' share added below.
            let mut predicted =
                0.5 * (0..nc).map(|i| camera_damping[i] * delta_c[i] * delta_c[i] - g_c[i] * delta_c[i]).sum::<f64>();
            for (p, obs_list) in problem.point_observations.iter().enumerate() {
                if !problem.point_variable[p] {
                    continue;
                }
                let mut b = -g_p[p];
                for &a in obs_list {
                    for (ca, wa) in w_of(a) {
                        b -= wa.transpose() * delta_c[*ca];
                    }
                }
                let dp = v_inv[p] * b;
                step_sq += dp.norm_squared();
                for k in 0..3 {
                    let d = point_damping(lambda, v_pp[p][(k, k)]);
                    predicted += 0.5 * (d * dp[k] * dp[k] - g_p[p][k] * dp[k]);
                }
                trial.points[p] += dp;
            }
            for (slot, cols) in problem.pose_columns.iter().enumerate() {
                if cols.iter().all(|c| c.is_none()) {
                    continue;
                }
                let mut delta = [0.0; 6];
                for (k, col) in cols.iter().enumerate() {
                    if let Some(col) = col {
                        delta[k] = delta_c[*col];
                    }
                }
                trial.poses[slot] = apply_pose_increment(&state.poses[slot], &delta);
            }
            for (slot, cols) in problem.camera_columns.iter().enumerate() {
                for (which, col) in cols {
                    match which {
                        Intrinsic::Param(param) => trial.cameras[slot].params[*param] += delta_c[*col],
                        Intrinsic::FocalScale => {
                            trial.cameras[slot].params[0] *= 1.0 + delta_c[*col];
                            trial.cameras[slot].params[1] *= 1.0 + delta_c[*col];
                        }
                    }
                }
            }
            let (trial_cost, _) = evaluate_cost(&problem, &trial, &options.loss);
            if trial_cost.is_finite() && trial_cost < cost && trial.cameras.iter().all(|c| c.check().is_ok()) {
                let relative_decrease = (cost - trial_cost) / cost.max(f64::MIN_POSITIVE);
                state = trial;
                damping.accept_by_gain((cost - trial_cost) / predicted);
                cost = trial_cost;
                accepted = true;
                let param_scale = state.points.iter().map(|p| p.norm_squared()).sum::<f64>()
                    + state.poses.iter().map(|p| p.translation.norm_squared()).sum::<f64>()
                    + 1.0;
                if relative_decrease < options.function_tolerance
                    || step_sq < options.parameter_tolerance * options.parameter_tolerance * param_scale
                {
                    converged = true;
                }
                break;
            }
            damping.reject_growing();
        }
        if !accepted {
            // No damping gives a decrease: a (local) minimum to rounding.
            converged = true;
            break;
        }
        if converged {
            break;
        }
    }
    let (_, final_error_sum) = evaluate_cost(&problem, &state, &options.loss);
    // Write back.
    for (slot, image_id) in problem.image_ids.iter().enumerate() {
        if let Some(image) = recon.images.get_mut(image_id) {
            image.cam_from_world = state.poses[slot];
        }
    }
    for (slot, point_id) in problem.point_ids.iter().enumerate() {
        if let Some(point) = recon.points3d.get_mut(point_id) {
            point.xyz = state.points[slot];
        }
    }
    for (slot, camera_id) in problem.camera_ids.iter().enumerate() {
        recon.cameras.insert(*camera_id, state.cameras[slot].clone());
    }
    Ok(BundleAdjustmentReport {
        initial_cost,
        final_cost: cost,
        iterations,
        num_residuals: 2 * problem.observations.len(),
        num_variable_poses,
        num_points: problem.point_ids.len(),
        initial_mean_reprojection_error: initial_error_sum / num_obs,
        final_mean_reprojection_error: final_error_sum / num_obs,
        converged,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::CameraModel;
    use crate::sfm::alignment::pose_errors;
    use crate::synthetic::scene::{synthetic_scene, CameraLayout, SyntheticSceneOptions};
    use crate::synthetic::Rng;

    /// Central differences with this step in every parameter.
    const FD_STEP: f64 = 1e-6;
    /// Central differences are accurate to O(h^2) plus rounding / h: about
    /// 1e-6 relative for pixel-sized values here.
    const FD_TOL: f64 = 1e-5;
    /// BA settles at 0.05 degrees max rotation error on this scene (0.5 px
    /// noise, 10 % outliers: the estimate's own noise floor, the same minimum
    /// as from the exact truth); 0.15 leaves margin, the start is degrees off.
    const MAX_ROTATION_ERROR_DEG: f64 = 0.15;
    /// The minimum reached from the perturbed start and from the truth agree
    /// to this relative cost (both are the same local minimum).
    const SAME_MINIMUM_REL_COST: f64 = 1e-6;
    /// Centre error relative to the ring's radius; the start is ~3 % off.
    const MAX_RELATIVE_CENTRE_ERROR: f64 = 0.005;
    /// Focal within 0.3 % of the truth (start 4 % off).
    const MAX_RELATIVE_FOCAL_ERROR: f64 = 0.003;
    /// k1 within 0.01 of the truth (start off by 0.08).
    const MAX_K1_ERROR: f64 = 0.01;

    fn relative(a: f64, b: f64) -> f64 {
        ((a - b) / b.abs().max(1.0)).abs()
    }

    #[test]
    fn residual_jacobian_matches_finite_differences() {
        let camera = Camera::new(CameraModel::SimpleRadial, 640, 480, vec![520.0, 318.0, 242.0, -0.12]).unwrap();
        let pose =
            Rigid3::new(UnitQuaternion::from_scaled_axis(Vector3::new(0.2, -0.3, 0.1)), Vector3::new(0.1, -0.2, 4.0));
        let point = Vector3::new(0.5, -0.4, 0.8);
        let observed = Vector2::new(300.0, 200.0);
        let (r0, d_pose, d_point, d_params) = residual_with_jacobians(&camera, &pose, &point, &observed).unwrap();
        let residual = |camera: &Camera, pose: &Rigid3, point: &Vector3<f64>| {
            residual_with_jacobians(camera, pose, point, &observed).unwrap().0
        };
        assert!((residual(&camera, &pose, &point) - r0).norm() < 1e-12);
        for k in 0..6 {
            let mut plus = [0.0; 6];
            plus[k] = FD_STEP;
            let mut minus = [0.0; 6];
            minus[k] = -FD_STEP;
            let fd = (residual(&camera, &apply_pose_increment(&pose, &plus), &point)
                - residual(&camera, &apply_pose_increment(&pose, &minus), &point))
                / (2.0 * FD_STEP);
            assert!(
                (fd - d_pose.column(k)).norm() < FD_TOL * fd.norm().max(1.0),
                "pose column {k}: {fd} vs {}",
                d_pose.column(k)
            );
        }
        for k in 0..3 {
            let mut step = Vector3::zeros();
            step[k] = FD_STEP;
            let fd = (residual(&camera, &pose, &(point + step)) - residual(&camera, &pose, &(point - step)))
                / (2.0 * FD_STEP);
            assert!((fd - d_point.column(k)).norm() < FD_TOL * fd.norm().max(1.0), "point column {k}");
        }
        for k in 0..camera.params.len() {
            let (mut plus, mut minus) = (camera.clone(), camera.clone());
            plus.params[k] += FD_STEP;
            minus.params[k] -= FD_STEP;
            let fd = (residual(&plus, &pose, &point) - residual(&minus, &pose, &point)) / (2.0 * FD_STEP);
            assert!((fd - d_params.column(k)).norm() < FD_TOL * fd.norm().max(1.0), "param column {k}");
        }
    }

    #[test]
    fn loss_derivatives_match_finite_differences() {
        for loss in [LossFunction::Trivial, LossFunction::Cauchy { scale: 2.0 }, LossFunction::SoftL1 { scale: 0.7 }] {
            for s in [0.01, 1.0, 30.0] {
                let fd = (loss.evaluate(s + FD_STEP).0 - loss.evaluate(s - FD_STEP).0) / (2.0 * FD_STEP);
                assert!((fd - loss.evaluate(s).1).abs() < FD_TOL, "{loss:?} at {s}");
            }
        }
    }

    /// A noisy scene with outliers whose poses, points and intrinsics we
    /// perturb; BA must bring them back close to the truth.
    fn perturbed_scene(camera: Camera) -> (Reconstruction, Reconstruction) {
        perturbed_scene_in(camera, CameraLayout::Ring { radius: 6.0, height: 2.0 })
    }

    fn perturbed_scene_in(camera: Camera, layout: CameraLayout) -> (Reconstruction, Reconstruction) {
        let scene = synthetic_scene(&SyntheticSceneOptions {
            seed: 11,
            num_points: 300,
            num_images: 10,
            layout,
            camera,
            // Wide enough in the image (up to ~0.5 in normalised units) that k1 is observable.
            point_half_extent: 2.0,
            pixel_noise_sigma: 0.5,
            outlier_fraction: 0.1,
        })
        .unwrap();
        let mut start = scene.observed.clone();
        let mut rng = Rng::new(5);
        for (id, image) in start.images.iter_mut() {
            if *id == 1 {
                continue;
            }
            let dw = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 1.0f64.to_radians();
            let dt = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 0.1;
            image.cam_from_world = Rigid3::new(
                UnitQuaternion::from_scaled_axis(dw) * image.cam_from_world.rotation,
                image.cam_from_world.translation + dt,
            );
        }
        for point in start.points3d.values_mut() {
            point.xyz += Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 0.05;
        }
        (scene.truth, start)
    }

    fn assert_recovered(truth: &Reconstruction, adjusted: &Reconstruction) -> (f64, f64) {
        let errors = pose_errors(adjusted, truth).unwrap();
        let rot = errors.max_rotation_error_deg();
        let centre = errors.max_relative_centre_error();
        assert!(rot < MAX_ROTATION_ERROR_DEG, "max rotation error {rot} deg");
        assert!(centre < MAX_RELATIVE_CENTRE_ERROR, "max centre error {centre} of the extent");
        (rot, centre)
    }

    #[test]
    fn recovers_poses_and_points_with_noise_and_outliers() {
        let (truth, mut recon) = perturbed_scene(Camera::simple_pinhole(500.0, 640, 480));
        let before = pose_errors(&recon, &truth).unwrap().max_rotation_error_deg();
        assert!(before > 4.0 * MAX_ROTATION_ERROR_DEG, "the start must be far off: {before}");
        let mut from_truth = recon.clone();
        for (id, image) in from_truth.images.iter_mut() {
            image.cam_from_world = truth.images[id].cam_from_world;
        }
        for (id, point) in from_truth.points3d.iter_mut() {
            point.xyz = truth.points3d[id].xyz;
        }
        let config = BundleAdjustmentConfig::global(&recon, 1, 2);
        let report = bundle_adjust(&mut recon, &config, &BundleAdjustmentOptions::default()).unwrap();
        assert!(report.final_cost < 0.5 * report.initial_cost, "{report:?}");
        assert_eq!(report.num_variable_poses, 9);
        let truth_report = bundle_adjust(&mut from_truth, &config, &BundleAdjustmentOptions::default()).unwrap();
        assert!(
            relative(report.final_cost, truth_report.final_cost) < SAME_MINIMUM_REL_COST,
            "{} vs {}",
            report.final_cost,
            truth_report.final_cost
        );
        let (rot, centre) = assert_recovered(&truth, &recon);
        // Inlier points end up within a few centimetres of the truth (the scene is 4 m across).
        let sim = pose_errors(&recon, &truth).unwrap().reference_from_estimate;
        let point_errors: Vec<f64> = recon
            .points3d
            .iter()
            .map(|(id, p)| (sim.transform_point(&p.xyz) - truth.points3d[id].xyz).norm())
            .collect();
        let median_point_error = crate::sfm::alignment::median(point_errors);
        assert!(median_point_error < 0.01, "median point error {median_point_error}");
        eprintln!("BA: {report:?}; max rotation error {rot:.4} deg, max centre error {centre:.5}, median point error {median_point_error:.5}");
    }

    #[test]
    fn refines_shared_focal_and_k1() {
        let truth_camera = Camera::new(CameraModel::SimpleRadial, 640, 480, vec![500.0, 320.0, 240.0, -0.05]).unwrap();
        let (truth, mut recon) = perturbed_scene(truth_camera.clone());
        if let Some(camera) = recon.cameras.get_mut(&1) {
            camera.params[0] *= 1.04;
            camera.params[3] = 0.03;
        }
        let options =
            BundleAdjustmentOptions { refine_focal_length: true, refine_extra_params: true, ..Default::default() };
        let config = BundleAdjustmentConfig::global(&recon, 1, 2);
        let report = bundle_adjust(&mut recon, &config, &options).unwrap();
        assert_recovered(&truth, &recon);
        let camera = &recon.cameras[&1];
        let focal_error = relative(camera.params[0], truth_camera.params[0]);
        let k1_error = (camera.params[3] - truth_camera.params[3]).abs();
        assert!(focal_error < MAX_RELATIVE_FOCAL_ERROR, "focal {}", camera.params[0]);
        assert!(k1_error < MAX_K1_ERROR, "k1 {}", camera.params[3]);
        // The principal point is not refined.
        assert_eq!(camera.params[1], truth_camera.params[1]);
        eprintln!(
            "BA intrinsics: focal {:.3} (true 500), k1 {:.4} (true -0.05), {} iterations",
            camera.params[0], camera.params[3], report.iterations
        );
    }

    /// A principal point 18 px off the image centre (as temple-ring's): BA
    /// started at the centre finds it when asked to, and leaves it when told
    /// to hold it. The error of 1 px is ~0.1 degrees at f = 500. Cameras at
    /// random elevations: on a ring at one height (and no photo turned about
    /// its axis) cy trades off against a common tilt, and BA stopped 6 px off.
    #[test]
    fn refines_the_principal_point_unless_held() {
        let truth_camera = Camera::new(CameraModel::SimpleRadial, 640, 480, vec![500.0, 302.0, 247.0, -0.05]).unwrap();
        let (truth, start) =
            perturbed_scene_in(truth_camera.clone(), CameraLayout::Random { min_radius: 5.0, max_radius: 7.0 });
        let mut recon = start.clone();
        recon.cameras.get_mut(&1).unwrap().params[1..3].copy_from_slice(&[320.0, 240.0]);
        let held = recon.clone();
        let options = BundleAdjustmentOptions {
            refine_focal_length: true,
            refine_extra_params: true,
            refine_principal_point: true,
            ..Default::default()
        };
        let config = BundleAdjustmentConfig::global(&recon, 1, 2);
        let report = bundle_adjust(&mut recon, &config, &options).unwrap();
        eprintln!(
            "principal point BA: {report:?}, camera {:?}, rotation {:?}",
            recon.cameras[&1].params,
            pose_errors(&recon, &truth).unwrap().max_rotation_error_deg()
        );
        assert_recovered(&truth, &recon);
        let camera = &recon.cameras[&1];
        let pp_error = (camera.principal_point() - truth_camera.principal_point()).norm();
        assert!(pp_error < 1.0, "principal point {} vs (302, 247)", camera.principal_point());
        let mut held = held;
        let mut config = config;
        config.constant_principal_points.insert(1);
        bundle_adjust(&mut held, &config, &options).unwrap();
        assert_eq!(held.cameras[&1].principal_point(), nalgebra::Vector2::new(320.0, 240.0));
        let held_rot = pose_errors(&held, &truth).unwrap().max_rotation_error_deg();
        let rot = pose_errors(&recon, &truth).unwrap().max_rotation_error_deg();
        eprintln!("principal point refined to {} ({pp_error:.3} px off), max rotation error {rot:.4} deg; held at the centre {held_rot:.4} deg", camera.principal_point());
        assert!(held_rot > 2.0 * rot, "holding a wrong principal point must cost accuracy: {held_rot} vs {rot}");
    }

    #[test]
    fn conjugate_gradients_reach_the_dense_minimum() {
        let (truth, start) = perturbed_scene(
            Camera::new(CameraModel::SimpleRadial, 640, 480, vec![500.0, 320.0, 240.0, -0.05]).unwrap(),
        );
        let config = BundleAdjustmentConfig::global(&start, 1, 2);
        let dense_options =
            BundleAdjustmentOptions { refine_focal_length: true, refine_extra_params: true, ..Default::default() };
        let pcg_options = BundleAdjustmentOptions { dense_max_images: 0, ..dense_options.clone() };
        let (mut dense, mut pcg) = (start.clone(), start.clone());
        let dense_report = bundle_adjust(&mut dense, &config, &dense_options).unwrap();
        let pcg_report = bundle_adjust(&mut pcg, &config, &pcg_options).unwrap();
        assert!(
            relative(pcg_report.final_cost, dense_report.final_cost) < SAME_MINIMUM_REL_COST,
            "{pcg_report:?} vs {dense_report:?}"
        );
        assert_recovered(&truth, &pcg);
        // The same poses and intrinsics to well below their noise floor.
        for (id, image) in &pcg.images {
            let other = &dense.images[id].cam_from_world;
            assert!(image.cam_from_world.rotation.angle_to(&other.rotation).to_degrees() < 1e-4, "image {id}");
            assert!((image.cam_from_world.translation - other.translation).norm() < 1e-5, "image {id}");
        }
        assert!((pcg.cameras[&1].params[0] - dense.cameras[&1].params[0]).abs() < 1e-3);
    }

    #[test]
    fn conjugate_gradients_bring_sixty_cameras_back_to_the_truth() {
        let scene = synthetic_scene(&SyntheticSceneOptions {
            seed: 23,
            num_points: 150,
            num_images: 60,
            layout: CameraLayout::Ring { radius: 6.0, height: 2.0 },
            camera: Camera::simple_pinhole(500.0, 640, 480),
            point_half_extent: 1.5,
            pixel_noise_sigma: 0.5,
            outlier_fraction: 0.05,
        })
        .unwrap();
        let mut recon = scene.observed.clone();
        let mut rng = Rng::new(9);
        for (id, image) in recon.images.iter_mut() {
            if *id == 1 {
                continue;
            }
            let dw = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 1.0f64.to_radians();
            let dt = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 0.1;
            image.cam_from_world = Rigid3::new(
                UnitQuaternion::from_scaled_axis(dw) * image.cam_from_world.rotation,
                image.cam_from_world.translation + dt,
            );
        }
        for point in recon.points3d.values_mut() {
            point.xyz += Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 0.05;
        }
        let before = pose_errors(&recon, &scene.truth).unwrap().max_rotation_error_deg();
        assert!(before > 4.0 * MAX_ROTATION_ERROR_DEG, "the start must be far off: {before}");
        let config = BundleAdjustmentConfig::global(&recon, 1, 2);
        let options = BundleAdjustmentOptions { dense_max_images: 30, ..Default::default() };
        let mut dense = recon.clone();
        let report = bundle_adjust(&mut recon, &config, &options).unwrap();
        let dense_report = bundle_adjust(&mut dense, &config, &BundleAdjustmentOptions::default()).unwrap();
        assert!(
            relative(report.final_cost, dense_report.final_cost) < SAME_MINIMUM_REL_COST,
            "{report:?} vs {dense_report:?}"
        );
        assert_eq!(report.num_variable_poses, 59);
        assert!(report.converged, "{report:?}");
        let (rot, centre) = assert_recovered(&scene.truth, &recon);
        eprintln!("PCG BA, 60 cameras: {report:?}; max rotation error {rot:.4} deg, max centre error {centre:.5}");
    }

    #[test]
    fn gauge_and_constant_points_stay_put() {
        let (_, mut recon) = perturbed_scene(Camera::simple_pinhole(500.0, 640, 480));
        let first = recon.images[&1].cam_from_world;
        let config = BundleAdjustmentConfig::global(&recon, 1, 2);
        let (second, axis) = config.constant_translation_coordinate.unwrap();
        let fixed_coordinate = recon.images[&second].cam_from_world.translation[axis];
        let mut config = config;
        config.constant_points.insert(1);
        let point1 = recon.points3d[&1].xyz;
        bundle_adjust(&mut recon, &config, &BundleAdjustmentOptions { max_iterations: 5, ..Default::default() })
            .unwrap();
        assert_eq!(recon.images[&1].cam_from_world, first);
        assert_eq!(recon.images[&second].cam_from_world.translation[axis], fixed_coordinate);
        assert_eq!(recon.points3d[&1].xyz, point1);
    }

    #[test]
    fn rejects_bad_options_and_unknown_images() {
        let (_, mut recon) = perturbed_scene(Camera::simple_pinhole(500.0, 640, 480));
        let bad = BundleAdjustmentOptions { loss: LossFunction::Cauchy { scale: 0.0 }, ..Default::default() };
        let global = BundleAdjustmentConfig::global(&recon, 1, 2);
        assert!(bundle_adjust(&mut recon, &global, &bad).is_err());
        let config = BundleAdjustmentConfig { variable_images: [99].into_iter().collect(), ..Default::default() };
        assert!(bundle_adjust(&mut recon, &config, &BundleAdjustmentOptions::default()).is_err());
    }
}
