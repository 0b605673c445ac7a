//! Work split over threads natively (std scoped threads, no pool crate);
//! in wasm everything runs on the calling thread, and the page spreads
//! images over Web Workers instead.

use std::sync::atomic::{AtomicUsize, Ordering};

/// 0: one thread per available core.
static THREADS: AtomicUsize = AtomicUsize::new(0);

/// Caps the threads feature extraction uses (0 = all cores), so benchmarks
/// can run with the same count as the tool they compare with.
pub fn set_threads(threads: usize) {
    THREADS.store(threads, Ordering::Relaxed);
}

/// Threads the next parallel call will use.
pub fn threads() -> usize {
    #[cfg(target_arch = "wasm32")]
    {
        1
    }
    #[cfg(not(target_arch = "wasm32"))]
    match THREADS.load(Ordering::Relaxed) {
        0 => std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
        n => n,
    }
}

/// `items.iter().map(f).collect()`, with contiguous chunks on separate
/// threads; the output order is the input order.
pub fn map_chunks<T: Sync, R: Send>(items: &[T], f: impl Fn(&T) -> R + Sync) -> Vec<R> {
    let threads = threads().min(items.len() / 16).max(1);
    if threads == 1 {
        return items.iter().map(f).collect();
    }
    #[cfg(target_arch = "wasm32")]
    unreachable!("wasm runs one thread");
    #[cfg(not(target_arch = "wasm32"))]
    {
        let chunk = items.len().div_ceil(threads);
        let f = &f;
        std::thread::scope(|scope| {
            let handles: Vec<_> =
                items.chunks(chunk).map(|part| scope.spawn(move || part.iter().map(f).collect::<Vec<R>>())).collect();
            handles.into_iter().flat_map(|h| h.join().expect("a feature worker thread panicked")).collect()
        })
    }
}

/// Calls `f(index, row_chunk)` on disjoint chunks of `rows` rows of
/// `width` values each, in parallel natively.
// In wasm32 the threaded part below is compiled out, leaving the early return last.
#[cfg_attr(target_arch = "wasm32", allow(clippy::needless_return))]
pub fn for_row_chunks(data: &mut [f32], width: usize, f: impl Fn(usize, &mut [f32]) + Sync) {
    let height = data.len() / width.max(1);
    let threads = threads().min(height / 8).max(1);
    if threads == 1 {
        f(0, data);
        return;
    }
    #[cfg(not(target_arch = "wasm32"))]
    {
        let rows_per = height.div_ceil(threads);
        let f = &f;
        std::thread::scope(|scope| {
            for (i, part) in data.chunks_mut(rows_per * width).enumerate() {
                scope.spawn(move || f(i * rows_per, part));
            }
        });
    }
}
