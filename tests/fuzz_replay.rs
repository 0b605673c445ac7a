//! The stable, no-libFuzzer short pass of the fuzz targets (issue 20): every
//! seed in `fuzz/corpus/<target>/` and deterministic mutations of it (a seeded
//! generator: bit flips, bytes set to 0x00/0xFF/random, truncations, chunk
//! duplications and splices, length-field bumps) go through the same target
//! bodies libFuzzer runs (`fuzz/src/targets.rs`, included by path), each
//! under `catch_unwind`. A panic fails the test with the target, the seed and
//! the mutation, and the input is written to `target/fuzz-replay-failures/`.
//! An allocation request over 1 GiB is refused (the process aborts naming the
//! input, written there first): no reader may ask for that much.

#[path = "../fuzz/src/targets.rs"]
#[allow(dead_code)]
mod targets;

use std::alloc::{GlobalAlloc, Layout, System};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// The largest single allocation any reader may request.
const ALLOCATION_LIMIT: usize = 1 << 30;
/// Mutations per target at most, and the time a target's mutations may take.
const MUTATIONS_PER_TARGET: usize = 50_000;
const TIME_PER_TARGET: Duration = Duration::from_millis(2000);
/// Mutations each target must at least have run (under a loaded machine).
const MIN_MUTATIONS_PER_TARGET: usize = 100;

type Target = fn(&[u8]);

const TARGETS: [(&str, Target); 10] = [
    ("share", targets::share),
    ("weights", targets::weights),
    ("colmap_binary", targets::colmap_binary),
    ("colmap_text", targets::colmap_text),
    ("ply", targets::ply),
    ("transforms", targets::transforms),
    ("json", targets::json),
    ("exif", targets::exif),
    ("glb", targets::glb),
    ("image", targets::image),
];

/// Refuses requests over [`ALLOCATION_LIMIT`] (after saving the input in
/// flight, so that the abort that follows can be reproduced).
struct Capped;

static IN_FLIGHT: Mutex<Option<(String, Vec<u8>)>> = Mutex::new(None);
static REPORTING: AtomicBool = AtomicBool::new(false);

fn report_oversized(size: usize) {
    if REPORTING.swap(true, Ordering::SeqCst) {
        return;
    }
    if let Ok(guard) = IN_FLIGHT.try_lock() {
        if let Some((what, input)) = guard.as_ref() {
            let path = save_failure(what, input);
            eprintln!("fuzz replay: {what} asked for one allocation of {size} bytes (over 1 GiB); input in {path:?}");
        }
    }
    REPORTING.store(false, Ordering::SeqCst);
}

unsafe impl GlobalAlloc for Capped {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if layout.size() > ALLOCATION_LIMIT {
            report_oversized(layout.size());
            return std::ptr::null_mut();
        }
        System.alloc(layout)
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if layout.size() > ALLOCATION_LIMIT {
            report_oversized(layout.size());
            return std::ptr::null_mut();
        }
        System.alloc_zeroed(layout)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if new_size > ALLOCATION_LIMIT {
            report_oversized(new_size);
            return std::ptr::null_mut();
        }
        System.realloc(ptr, layout, new_size)
    }
}

#[global_allocator]
static ALLOCATOR: Capped = Capped;

/// splitmix64: small, seeded, the same everywhere.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    /// A number in `0..n` (`n > 0`).
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

/// Applies one to four random edits to `data`, and says which.
fn mutate(rng: &mut Rng, seed: &[u8], other: &[u8], data: &mut Vec<u8>) -> String {
    data.clear();
    data.extend_from_slice(seed);
    let mut steps = Vec::new();
    for _ in 0..1 + rng.below(4) {
        if data.is_empty() {
            data.extend_from_slice(&other[..other.len().min(64)]);
            steps.push("refill".to_string());
            continue;
        }
        let at = rng.below(data.len());
        match rng.below(9) {
            0 => {
                let bit = rng.below(8);
                data[at] ^= 1 << bit;
                steps.push(format!("flip bit {bit} at {at}"));
            }
            1 => {
                data[at] = 0x00;
                steps.push(format!("0x00 at {at}"));
            }
            2 => {
                data[at] = 0xff;
                steps.push(format!("0xFF at {at}"));
            }
            3 => {
                let byte = rng.next() as u8;
                data[at] = byte;
                steps.push(format!("{byte:#04x} at {at}"));
            }
            4 => {
                data.truncate(at);
                steps.push(format!("truncate to {at}"));
            }
            5 => {
                let len = 1 + rng.below((data.len() - at).min(256));
                let chunk = data[at..at + len].to_vec();
                let to = rng.below(data.len() + 1);
                data.splice(to..to, chunk);
                steps.push(format!("duplicate {len} bytes from {at} to {to}"));
            }
            6 => {
                // A splice from another seed of the same target (or this one).
                let from = rng.below(other.len().max(1));
                let len = rng.below((other.len() - from.min(other.len())).min(256) + 1);
                let end = (at + len).min(data.len());
                data.splice(at..end, other[from.min(other.len())..from.min(other.len()) + len].iter().copied());
                steps.push(format!("splice {len} bytes of another seed from {from} over {at}..{end}"));
            }
            7 => {
                let len = 1 + rng.below((data.len() - at).min(4096));
                data.drain(at..at + len);
                steps.push(format!("remove {len} bytes at {at}"));
            }
            _ => {
                // A length field (u16, u32 or u64, little- or big-endian) bumped.
                let width = [2, 4, 8][rng.below(3)];
                if at + width > data.len() {
                    data[at] = data[at].wrapping_add(1);
                    steps.push(format!("increment byte at {at}"));
                    continue;
                }
                let big = rng.below(2) == 1;
                let mut bytes = [0u8; 8];
                bytes[..width].copy_from_slice(&data[at..at + width]);
                if big {
                    bytes[..width].reverse();
                }
                let value = u64::from_le_bytes(bytes);
                let mask = if width == 8 { u64::MAX } else { (1u64 << (8 * width)) - 1 };
                let new = match rng.below(6) {
                    0 => value.wrapping_add(1),
                    1 => value.wrapping_sub(1),
                    2 => value.wrapping_add(1 + rng.below(4096) as u64),
                    3 => mask,
                    4 => mask >> 1,
                    _ => value.wrapping_mul(2 + rng.below(1000) as u64),
                } & mask;
                let mut out = new.to_le_bytes();
                if big {
                    out[..width].reverse();
                }
                data[at..at + width].copy_from_slice(&out[..width]);
                let order = if big { "BE" } else { "LE" };
                steps.push(format!("u{} {order} at {at}: {value} -> {new}", 8 * width));
            }
        }
    }
    steps.join(", ")
}

fn failures_dir() -> PathBuf {
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target"));
    target.join("fuzz-replay-failures")
}

/// Writes a failing input where it can be replayed from; returns its path.
fn save_failure(what: &str, input: &[u8]) -> PathBuf {
    let dir = failures_dir();
    let _ = std::fs::create_dir_all(&dir);
    // FNV-1a of the input names it, so reruns do not pile up copies.
    let hash = input.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ *b as u64).wrapping_mul(0x100_0000_01b3));
    let target = what.split(':').next().unwrap_or("input");
    let path = dir.join(format!("{target}-{hash:016x}.bin"));
    let _ = std::fs::write(&path, input);
    path
}

/// Runs one input; on a panic returns the message.
fn run_one(target: Target, what: &str, input: &[u8]) -> Option<String> {
    if let Ok(mut guard) = IN_FLIGHT.lock() {
        *guard = Some((what.to_string(), input.to_vec()));
    }
    let result = catch_unwind(AssertUnwindSafe(|| target(input)));
    result.err().map(|payload| {
        payload
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "a panic without a message".into())
    })
}

fn seeds(target: &str) -> Vec<(String, Vec<u8>)> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fuzz/corpus").join(target);
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap_or_else(|err| panic!("reading {}: {err}", dir.display()))
        .map(|entry| entry.expect("corpus entry").path())
        .filter(|path| path.is_file())
        .collect();
    files.sort();
    files
        .into_iter()
        .map(|path| {
            let name = path.file_name().unwrap().to_string_lossy().into_owned();
            (name, std::fs::read(&path).expect("reading a seed"))
        })
        .collect()
}

#[test]
fn every_fuzz_target_survives_its_seeds_and_their_mutations() {
    let mut failures = Vec::new();
    let mut report = Vec::new();
    for (index, (name, target)) in TARGETS.iter().enumerate() {
        let seeds = seeds(name);
        assert!(!seeds.is_empty(), "fuzz/corpus/{name}/ holds no seed");
        let mut failed = |what: String, input: &[u8], message: String| {
            let path = save_failure(&what, input);
            failures.push(format!("{what}: panicked: {message} (input in {})", path.display()));
        };
        for (file, bytes) in &seeds {
            let what = format!("{name}: seed {file} unchanged");
            if let Some(message) = run_one(*target, &what, bytes) {
                failed(what, bytes, message);
            }
        }
        let rng_seed = 0x1_3d00 + index as u64;
        let mut rng = Rng(rng_seed);
        let mut input = Vec::new();
        let started = Instant::now();
        let mut mutations = 0;
        while mutations < MUTATIONS_PER_TARGET && started.elapsed() < TIME_PER_TARGET {
            let (file, seed) = &seeds[rng.below(seeds.len())];
            let (_, other) = &seeds[rng.below(seeds.len())];
            let steps = mutate(&mut rng, seed, other, &mut input);
            let what = format!("{name}: seed {file}, mutation {mutations} (generator seed {rng_seed:#x}): {steps}");
            mutations += 1;
            if let Some(message) = run_one(*target, &what, &input) {
                failed(what, &input, message);
            }
        }
        report.push(format!(
            "{name}: {} seeds + {mutations} mutations in {:.1} s",
            seeds.len(),
            started.elapsed().as_secs_f64()
        ));
        assert!(
            mutations >= MIN_MUTATIONS_PER_TARGET,
            "{name}: only {mutations} mutations ran in {TIME_PER_TARGET:?} (at least {MIN_MUTATIONS_PER_TARGET} expected)"
        );
    }
    println!("fuzz replay:\n  {}", report.join("\n  "));
    assert!(failures.is_empty(), "{} input(s) panicked:\n{}", failures.len(), failures.join("\n"));
}

#[test]
fn a_panicking_target_is_caught_and_reported() {
    let panicking: Target = |data| assert!(data.is_empty(), "the input was not empty");
    assert_eq!(run_one(panicking, "check: not empty", b"x").as_deref(), Some("the input was not empty"));
    assert_eq!(run_one(panicking, "check: empty", b""), None);
}
