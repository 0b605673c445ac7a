//! The one place the CPU path splits work across threads: natively
//! `std::thread::scope` over contiguous chunks, under wasm32 a plain loop on
//! the calling thread (the page may instead split work across Web Workers).
//! Chunks are contiguous and in order, so results do not depend on timing.

/// Threads to use for a requested count: 0 means all the machine has.
pub fn resolve_threads(requested: usize) -> usize {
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

/// Calls `f(first_index, chunk)` on `threads` contiguous chunks of `items`.
pub fn for_each_chunk<T: Send>(items: &mut [T], threads: usize, f: impl Fn(usize, &mut [T]) + Sync) {
    let threads = resolve_threads(threads).max(1);
    if items.is_empty() {
        return;
    }
    let chunk = items.len().div_ceil(threads);
    #[cfg(not(target_arch = "wasm32"))]
    if threads > 1 {
        std::thread::scope(|scope| {
            for (i, part) in items.chunks_mut(chunk).enumerate() {
                let f = &f;
                scope.spawn(move || f(i * chunk, part));
            }
        });
        return;
    }
    for (i, part) in items.chunks_mut(chunk).enumerate() {
        f(i * chunk, part);
    }
}

/// Like [`for_each_chunk`], with one mutable state per chunk (e.g. a
/// gradient buffer): `states.len()` chunks, chunk `i` gets `states[i]`.
pub fn for_each_chunk_with<T: Send, S: Send>(
    items: &mut [T],
    states: &mut [S],
    f: impl Fn(usize, &mut [T], &mut S) + Sync,
) {
    if items.is_empty() || states.is_empty() {
        return;
    }
    let chunk = items.len().div_ceil(states.len());
    #[cfg(not(target_arch = "wasm32"))]
    if states.len() > 1 {
        std::thread::scope(|scope| {
            for ((i, part), state) in items.chunks_mut(chunk).enumerate().zip(states.iter_mut()) {
                let f = &f;
                scope.spawn(move || f(i * chunk, part, state));
            }
        });
        return;
    }
    for ((i, part), state) in items.chunks_mut(chunk).enumerate().zip(states.iter_mut()) {
        f(i * chunk, part, state);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_item_is_visited_once_with_its_index() {
        let mut items: Vec<usize> = vec![0; 1001];
        for_each_chunk(&mut items, 3, |first, chunk| {
            for (k, v) in chunk.iter_mut().enumerate() {
                *v = first + k;
            }
        });
        assert!(items.iter().enumerate().all(|(i, v)| i == *v));
        let mut counts = vec![0usize; 4];
        for_each_chunk_with(&mut items, &mut counts, |_, chunk, count| *count += chunk.len());
        assert_eq!(counts.iter().sum::<usize>(), 1001);
    }
}
