//! The one place work is split across threads. Natively the calls below
//! run on rayon's work-stealing pool: the pool a caller installed with
//! [`with_threads`] or a [`Pool`] (the CLI's `--threads N`), else rayon's
//! global one (every core). Nested calls (SIFT's rows inside a per-photo
//! map) share that one pool instead of each starting threads of its own.
//! Under wasm32 the same calls run in order on the calling thread (no
//! rayon there; the page spreads work over Web Workers instead).
//!
//! Results come back in input order, and where work is cut into chunks
//! whose results are combined (per-chunk gradient sums), the cut is given
//! by the caller and never depends on the thread count: a seed gives one
//! result however many threads run it.

#[cfg(not(target_arch = "wasm32"))]
use rayon::prelude::*;

/// Threads for a requested count: 0 means every core. Always 1 on wasm32.
pub fn resolve(requested: usize) -> usize {
    #[cfg(not(target_arch = "wasm32"))]
    {
        if requested == 0 {
            return std::thread::available_parallelism().map_or(1, |n| n.get());
        }
        requested
    }
    #[cfg(target_arch = "wasm32")]
    {
        let _ = requested;
        1
    }
}

/// Threads the parallel calls made here use now: the size of the pool this
/// code runs in (rayon's global pool outside any), 1 on wasm32.
pub fn threads() -> usize {
    #[cfg(not(target_arch = "wasm32"))]
    {
        rayon::current_num_threads()
    }
    #[cfg(target_arch = "wasm32")]
    {
        1
    }
}

/// A pool of a chosen size that work can be run inside, built once and
/// kept (the NeRF trainer holds one for all its steps). `Pool::new(0)`, or
/// a size the current pool already has, holds no threads of its own and
/// runs work in whatever pool the caller is in.
#[derive(Clone, Default)]
pub struct Pool {
    #[cfg(not(target_arch = "wasm32"))]
    pool: Option<std::sync::Arc<rayon::ThreadPool>>,
}

impl std::fmt::Debug for Pool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        #[cfg(not(target_arch = "wasm32"))]
        let own = self.pool.as_ref().map(|p| p.current_num_threads());
        #[cfg(target_arch = "wasm32")]
        let own: Option<usize> = None;
        f.debug_struct("Pool").field("threads", &own).finish()
    }
}

impl Pool {
    /// A pool of `threads` threads (0: the caller's pool). If the system
    /// refuses the threads, work runs in the caller's pool instead, which
    /// changes the speed but never a result.
    pub fn new(threads: usize) -> Self {
        #[cfg(not(target_arch = "wasm32"))]
        {
            if threads == 0 || threads == rayon::current_num_threads() {
                return Self { pool: None };
            }
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .thread_name(|i| format!("instant3d-{i}"))
                .build()
                .map_err(|err| log::warn!("no pool of {threads} threads ({err}); using the current one"))
                .ok();
            Self { pool: pool.map(std::sync::Arc::new) }
        }
        #[cfg(target_arch = "wasm32")]
        {
            let _ = threads;
            Self {}
        }
    }

    /// Runs `work` with every parallel call inside it on this pool.
    pub fn install<R: Send>(&self, work: impl FnOnce() -> R + Send) -> R {
        #[cfg(not(target_arch = "wasm32"))]
        if let Some(pool) = &self.pool {
            return pool.install(work);
        }
        work()
    }
}

/// Runs `work` with every parallel call inside it on `threads` threads
/// (0: the current pool, natively all cores unless a caller chose fewer).
/// This is what `--threads N` does; nothing global changes.
pub fn with_threads<R: Send>(threads: usize, work: impl FnOnce() -> R + Send) -> R {
    Pool::new(threads).install(work)
}

/// `items.iter().map(f).collect()`, the items spread over the pool; the
/// output order is the input order.
pub fn map<T: Sync, R: Send>(items: &[T], f: impl Fn(&T) -> R + Sync + Send) -> Vec<R> {
    #[cfg(not(target_arch = "wasm32"))]
    {
        items.par_iter().map(f).collect()
    }
    #[cfg(target_arch = "wasm32")]
    {
        items.iter().map(f).collect()
    }
}

/// `(0..count).map(f).collect()`, spread over the pool, in index order.
pub fn map_index<R: Send>(count: usize, f: impl Fn(usize) -> R + Sync + Send) -> Vec<R> {
    #[cfg(not(target_arch = "wasm32"))]
    {
        (0..count).into_par_iter().map(f).collect()
    }
    #[cfg(target_arch = "wasm32")]
    {
        (0..count).map(f).collect()
    }
}

/// [`map_index`] on `threads` threads (0: the current pool) that reports
/// progress: `done(finished)` is called on the calling thread as items
/// finish. The items run in waves of one per thread (so the callback need
/// not be `Send`, and at most `threads` items are under way at once: a
/// thread waiting on nested work may steal another item of its wave, never
/// one beyond it, which bounds the photos decoded at once); a thread done
/// early helps the others' nested work. Results are in index order and do
/// not depend on the waves or the threads.
pub fn map_index_observed<R: Send>(
    threads: usize,
    count: usize,
    f: impl Fn(usize) -> R + Sync + Send,
    done: &mut dyn FnMut(usize),
) -> Vec<R> {
    let pool = Pool::new(threads);
    let wave = pool.install(self::threads).max(1);
    let mut out = Vec::with_capacity(count);
    let mut start = 0;
    while start < count {
        let end = (start + wave).min(count);
        let part = pool.install(|| map_index(end - start, |k| f(start + k)));
        out.extend(part);
        for finished in start + 1..=end {
            done(finished);
        }
        start = end;
    }
    out
}

/// Calls `f(first_index, chunk)` on the chunks of `chunk_len` items of
/// `items` (the last may be shorter), spread over the pool.
pub fn for_each_chunk_mut<T: Send>(items: &mut [T], chunk_len: usize, f: impl Fn(usize, &mut [T]) + Sync + Send) {
    let chunk_len = chunk_len.max(1);
    #[cfg(not(target_arch = "wasm32"))]
    items.par_chunks_mut(chunk_len).enumerate().for_each(|(i, chunk)| f(i * chunk_len, chunk));
    #[cfg(target_arch = "wasm32")]
    items.chunks_mut(chunk_len).enumerate().for_each(|(i, chunk)| f(i * chunk_len, chunk));
}

/// Rows an image band of [`for_row_bands`] holds: enough work per task to
/// pay for stealing it, small enough that a 1000-row plane feeds 16 cores.
pub const ROWS_PER_BAND: usize = 16;

/// Calls `f(first_row, band)` on bands of [`ROWS_PER_BAND`] rows of
/// `width` values each (an image, row-major), spread over the pool.
pub fn for_row_bands<T: Send>(data: &mut [T], width: usize, f: impl Fn(usize, &mut [T]) + Sync + Send) {
    let width = width.max(1);
    for_each_chunk_mut(data, ROWS_PER_BAND * width, |first, band| f(first / width, band));
}

/// Calls `f(first_index, chunk, state)` with one mutable state per chunk
/// (a gradient buffer): `items` cut into `states.len()` contiguous chunks
/// of `ceil(len / states.len())` items, chunk `i` with `states[i]`. States
/// past the last chunk (fewer items than states) are not called. The cut
/// is the caller's, so summing the states in order gives one result for
/// any thread count.
pub fn for_each_chunk_with<T: Send, S: Send>(
    items: &mut [T],
    states: &mut [S],
    f: impl Fn(usize, &mut [T], &mut S) + Sync + Send,
) {
    if items.is_empty() || states.is_empty() {
        return;
    }
    let chunk = items.len().div_ceil(states.len());
    #[cfg(not(target_arch = "wasm32"))]
    items
        .par_chunks_mut(chunk)
        .zip(states.par_iter_mut())
        .enumerate()
        .for_each(|(i, (part, state))| f(i * chunk, part, state));
    #[cfg(target_arch = "wasm32")]
    items.chunks_mut(chunk).zip(states.iter_mut()).enumerate().for_each(|(i, (part, state))| f(i * chunk, part, state));
}

/// Runs `a` and `b`, in parallel natively, and returns both results.
pub fn join<A: Send, B: Send>(a: impl FnOnce() -> A + Send, b: impl FnOnce() -> B + Send) -> (A, B) {
    #[cfg(not(target_arch = "wasm32"))]
    {
        rayon::join(a, b)
    }
    #[cfg(target_arch = "wasm32")]
    {
        (a(), b())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_item_is_visited_once_with_its_index_on_any_thread_count() {
        for threads in [1, 2, 3] {
            with_threads(threads, || {
                let mut items: Vec<usize> = vec![0; 1001];
                for_each_chunk_mut(&mut items, 64, |first, chunk| {
                    for (k, v) in chunk.iter_mut().enumerate() {
                        *v = first + k;
                    }
                });
                assert!(items.iter().enumerate().all(|(i, v)| i == *v));
                let mut counts = vec![0usize; 4];
                for_each_chunk_with(&mut items, &mut counts, |_, chunk, count| *count += chunk.len());
                assert_eq!(counts, vec![251, 251, 251, 248]);
                assert_eq!(map(&items, |v| v * 2), (0..1001).map(|v| v * 2).collect::<Vec<_>>());
            });
        }
    }

    #[test]
    fn with_threads_sets_the_pool_size_and_nests_without_new_threads() {
        #[cfg(not(target_arch = "wasm32"))]
        {
            assert_eq!(with_threads(3, threads), 3);
            // Inside a pool of 2, parallel calls (and calls nested in them) see the same 2.
            let seen = with_threads(2, || map_index(8, |_| map_index(4, |_| threads())));
            assert!(seen.iter().flatten().all(|&t| t == 2), "{seen:?}");
        }
        assert_eq!(resolve(5), if cfg!(target_arch = "wasm32") { 1 } else { 5 });
        assert!(resolve(0) >= 1);
    }

    #[test]
    fn observed_map_reports_every_item_in_order() {
        let mut reports = Vec::new();
        let values = map_index_observed(2, 37, |i| i * i, &mut |done| reports.push(done));
        assert_eq!(values, (0..37).map(|i| i * i).collect::<Vec<_>>());
        assert_eq!(reports, (1..=37).collect::<Vec<_>>());
    }
}
