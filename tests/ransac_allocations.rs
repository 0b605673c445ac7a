//! The consensus loop must not touch the heap: every buffer is allocated
//! before it starts. Checked with a counting allocator (per thread, so other
//! tests running in parallel do not disturb the count): the number of
//! allocations of a RANSAC run may not grow with its number of iterations.

use instant3d::estimators::essential::EssentialFivePoint;
use instant3d::estimators::fundamental::FundamentalEightPoint;
use instant3d::estimators::homography::HomographyFourPoint;
use instant3d::estimators::pnp::{PnpDlt, PointObservation};
use instant3d::estimators::{ransac, Correspondence, Estimator, RansacOptions, SplitMix64};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector2, Vector3};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct CountingAllocator;

thread_local! {
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn allocations_of<E: Estimator>(est: &E, samples: &[E::Sample], max_error: f64, iterations: usize) -> usize {
    // Fixed iteration count: min = max, so adaptive stopping cannot shorten it.
    let opts =
        RansacOptions { max_error, min_iterations: iterations, max_iterations: iterations, ..Default::default() };
    let before = ALLOCATIONS.with(|c| c.get());
    let report = ransac(est, samples, &opts).expect("a model");
    let after = ALLOCATIONS.with(|c| c.get());
    assert_eq!(report.iterations, iterations);
    after - before
}

/// 200 points seen by two cameras, a third of them mismatched.
fn scene() -> (Vec<Correspondence>, Vec<PointObservation>) {
    let mut rng = SplitMix64::new(99);
    let cam2_from_cam1 = Isometry3::from_parts(
        Translation3::new(1.0, 0.1, 0.05),
        UnitQuaternion::from_scaled_axis(Vector3::new(0.02, -0.15, 0.03)),
    );
    let mut corrs = Vec::new();
    let mut obs = Vec::new();
    for i in 0..200 {
        let x = Vector3::new(4.0 * rng.unit_f64() - 2.0, 3.0 * rng.unit_f64() - 1.5, 4.0 + 4.0 * rng.unit_f64());
        let c2 = cam2_from_cam1 * Point3::from(x);
        let mut x2 = Vector2::new(c2.x / c2.z, c2.y / c2.z);
        if i % 3 == 0 {
            x2 = Vector2::new(rng.unit_f64() - 0.5, rng.unit_f64() - 0.5);
        }
        corrs.push(Correspondence::new(Vector2::new(x.x / x.z, x.y / x.z), x2));
        obs.push(PointObservation { point_world: x, point_image: x2 });
    }
    (corrs, obs)
}

#[test]
fn ransac_allocations_do_not_grow_with_iterations() {
    let (corrs, obs) = scene();
    // Normalised units: 1e-3 ~ 1 px at f = 1000.
    let t = 1e-3;
    for (name, few, many) in [
        (
            "F",
            allocations_of(&FundamentalEightPoint, &corrs, t, 20),
            allocations_of(&FundamentalEightPoint, &corrs, t, 400),
        ),
        ("E", allocations_of(&EssentialFivePoint, &corrs, t, 20), allocations_of(&EssentialFivePoint, &corrs, t, 400)),
        (
            "H",
            allocations_of(&HomographyFourPoint, &corrs, t, 20),
            allocations_of(&HomographyFourPoint, &corrs, t, 400),
        ),
        ("PnP", allocations_of(&PnpDlt, &obs, t, 20), allocations_of(&PnpDlt, &obs, t, 400)),
    ] {
        println!("{name}: {few} allocations for 20 iterations, {many} for 400");
        assert_eq!(few, many, "{name}: the RANSAC loop allocates");
        // The buffers set up before the loop: indices, minimal sample,
        // LO inliers, the final mask. A handful, not one per iteration.
        assert!(many <= 8, "{name}: {many} allocations");
    }
}
