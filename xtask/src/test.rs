//! `cargo xtask test`: every test the project has, mostly in the order a
//! failure is cheapest to find: the house rules (rustfmt, the layer check),
//! native tests and doctests (built through clippy-driver, so native clippy
//! with -D warnings is that build; GPU kernels on lavapipe; two test
//! binaries at a time), the page's release build, the browser suite on that
//! build with WebGPU (SwiftShader) and without it (CPU fallback), then the
//! page end to end in headless Chromium with clippy for wasm32 and rustdoc
//! (warnings as errors) beside it on the idle core, and the libFuzzer short
//! pass only when `INSTANT3D_FUZZ_SECONDS` asks. Output of each runner streams through;
//! the counts are summed into a last line `N passed, N failed`, and any
//! failure makes the exit code non-zero.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Instant;

use crate::util::{root, secs, Result};
use crate::{build, serve, setup};

#[derive(Default, Debug, Clone, Copy, PartialEq)]
pub struct Counts {
    pub passed: u64,
    pub failed: u64,
}

impl std::ops::AddAssign for Counts {
    fn add_assign(&mut self, other: Counts) {
        self.passed += other.passed;
        self.failed += other.failed;
    }
}

/// Reads the counts out of one line of cargo test / wasm-bindgen-test
/// (`test result: ok. 14 passed; 0 failed; ...`) or node's TAP reporter
/// (`# pass 3`, `# fail 0`).
pub fn parse_counts(line: &str) -> Option<Counts> {
    let line = line.trim();
    if let Some(rest) = line.strip_prefix("test result: ") {
        let number_before = |word: &str| -> u64 {
            rest.split(';')
                .find_map(|part| {
                    part.trim().trim_start_matches("ok.").trim_start_matches("FAILED.").trim().strip_suffix(word)
                })
                .and_then(|n| n.trim().parse().ok())
                .unwrap_or(0)
        };
        return Some(Counts { passed: number_before("passed"), failed: number_before("failed") });
    }
    if let Some(n) = line.strip_prefix("# pass ") {
        return Some(Counts { passed: n.trim().parse().ok()?, failed: 0 });
    }
    if let Some(n) = line.strip_prefix("# fail ") {
        return Some(Counts { passed: 0, failed: n.trim().parse().ok()? });
    }
    None
}

/// Runs one step, echoing its output, and returns what its runners counted.
/// A step that fails without reporting a failed test (it did not compile,
/// say) counts as one failure, so it cannot pass unnoticed.
fn step(name: &str, command: &mut Command, summary: &mut Vec<String>) -> Counts {
    run_step(name, command, summary, false)
}

/// Like [`step`] for a command that runs no tests of its own but must
/// succeed: its success counts as one passed check.
fn check(name: &str, command: &mut Command, summary: &mut Vec<String>) -> Counts {
    run_step(name, command, summary, true)
}

fn run_step(name: &str, command: &mut Command, summary: &mut Vec<String>, success_is_a_pass: bool) -> Counts {
    println!("\n==> {name}");
    let start = Instant::now();
    let mut counts = Counts::default();
    let status = command.stdout(Stdio::piped()).stderr(Stdio::inherit()).spawn().and_then(|mut child| {
        let stdout = child.stdout.take().expect("stdout is piped");
        for line in BufReader::new(stdout).lines().map_while(|l| l.ok()) {
            println!("{line}");
            if let Some(c) = parse_counts(&line) {
                counts += c;
            }
        }
        child.wait()
    });
    let ok = matches!(&status, Ok(s) if s.success());
    if ok && success_is_a_pass {
        counts.passed += 1;
    }
    if !ok && counts.failed == 0 {
        counts.failed = 1;
        match &status {
            Ok(s) => println!("==> {name}: exited with {s} without reporting a failed test; counted as one failure"),
            Err(err) => println!("==> {name}: could not start: {err}"),
        }
    }
    let line = format!("{name}: {} passed, {} failed ({})", counts.passed, counts.failed, secs(start));
    println!("==> {line}");
    summary.push(line);
    counts
}

/// The libFuzzer short pass (`cargo xtask fuzz --seconds N`), opt-in: it runs
/// only when `INSTANT3D_FUZZ_SECONDS` is a positive number of seconds per
/// target. On a clean clone it costs about 14 minutes, measured on the 2-core
/// machine under load: installing cargo-fuzz 83 s, the cold nightly ASan
/// build of the fuzz crate 10 m 55 s (5 m 00 s when only the library
/// changed), then the 10 targets at 6 s each 82 s; CI must stay under 25
/// minutes in all. The stable replay of the same target bodies over the seed
/// corpora and their mutations (`tests/fuzz_replay.rs`) needs no extra build
/// and runs with the native tests above.
fn fuzz_step(summary: &mut Vec<String>) -> Counts {
    let seconds = std::env::var("INSTANT3D_FUZZ_SECONDS").ok().and_then(|s| s.trim().parse::<u64>().ok()).unwrap_or(0);
    if seconds == 0 {
        let line = "libFuzzer pass skipped: set INSTANT3D_FUZZ_SECONDS=N or run cargo xtask fuzz; the stable replay ran in the native tests";
        println!("\n==> {line}");
        summary.push(line.into());
        return Counts::default();
    }
    let xtask = std::env::current_exe().unwrap_or_else(|_| "cargo-xtask".into());
    step(
        "fuzz targets, libFuzzer short pass",
        Command::new(xtask).args(["fuzz", "--seconds", &seconds.to_string()]),
        summary,
    )
}

/// One native test runner: a test binary cargo built, or the doctests.
struct TestJob {
    label: String,
    command: Command,
}

/// The test binaries a `cargo test --no-run --message-format=json` build
/// made (artifacts of the test profile with an executable), each to run in
/// its package's folder as `cargo test` would.
fn test_executables(json_lines: &str) -> Vec<(String, std::path::PathBuf, std::path::PathBuf)> {
    let field = |line: &str, key: &str| -> Option<String> {
        let start = line.find(&format!("\"{key}\":\""))? + key.len() + 4;
        let end = start + line[start..].find('"')?;
        Some(line[start..end].to_string())
    };
    json_lines
        .lines()
        .filter(|line| line.contains("\"reason\":\"compiler-artifact\""))
        .filter(|line| {
            // The profile's own "test" flag, not the target's.
            line.find("\"profile\":{").and_then(|at| {
                let profile = &line[at..];
                Some(profile[..profile.find('}')?].contains("\"test\":true"))
            }) == Some(true)
        })
        .filter_map(|line| {
            let executable = std::path::PathBuf::from(field(line, "executable")?);
            let dir = std::path::PathBuf::from(field(line, "manifest_path")?).parent()?.to_path_buf();
            let target = line.find("\"target\":{").map(|at| &line[at..])?;
            let name = field(target, "name")?;
            // "kind":["lib"]: the first of the list.
            let kind = target
                .find("\"kind\":[\"")
                .and_then(|at| {
                    let rest = &target[at + 9..];
                    Some(rest[..rest.find('"')?].to_string())
                })
                .unwrap_or_default();
            // A library's unit tests, whatever its crate types (cdylib, rlib).
            let kind = if kind.ends_with("lib") { "lib".to_string() } else { kind };
            Some((format!("{kind} {name}"), executable, dir))
        })
        .collect()
}

/// The native tests on two lanes: cargo builds every test binary once
/// (`--no-run`), then the binaries and the doctests run two at a time, the
/// longest first, each one's output printed whole when it ends. One after
/// another, a binary's last long test (the library's CLI-against-page test,
/// nerf_api's training) left a core idle for most of a minute.
fn native_tests(root: &Path, xdg: &Path, summary: &mut Vec<String>) -> Counts {
    let name = "native tests (GPU kernels on lavapipe)";
    println!("\n==> {name}");
    let start = Instant::now();
    let with_env = |mut command: Command| -> Command {
        command.env("INSTANT3D_REQUIRE_GPU", "1").env("XDG_RUNTIME_DIR", xdg);
        command
    };
    // Clippy natively is this build: the workspace's crates go through
    // clippy-driver with -D warnings, as `cargo clippy --all-targets` runs
    // them (the same mechanism: a workspace wrapper and CLIPPY_ARGS), and
    // come out compiled. A separate `cargo clippy` checked every dependency
    // again for about 160 s; at the dev profile's opt-level 1, clippy's
    // MIR settings left the tests' run time the same (measured: nerf_api
    // 57 s against 62 s, sfm_end_to_end 40 s against 38 s).
    let with_clippy = |mut command: Command| -> Command {
        command.env("RUSTC_WORKSPACE_WRAPPER", "clippy-driver").env("CLIPPY_ARGS", CLIPPY_DENY_WARNINGS);
        command
    };
    let built = with_clippy(cargo(root))
        .args(["test", "--workspace", "--no-run", "--message-format=json-render-diagnostics"])
        .stderr(Stdio::inherit())
        .output();
    let built = match built {
        Ok(output) if output.status.success() => String::from_utf8_lossy(&output.stdout).into_owned(),
        Ok(output) => {
            println!("==> {name}: the test build (with clippy -D warnings) failed ({})", output.status);
            summary.push(format!("{name}: 0 passed, 1 failed (the build or clippy failed, {})", secs(start)));
            return Counts { passed: 0, failed: 1 };
        }
        Err(err) => {
            println!("==> {name}: cargo could not start: {err}");
            summary.push(format!("{name}: 0 passed, 1 failed (cargo could not start)"));
            return Counts { passed: 0, failed: 1 };
        }
    };
    let mut jobs: Vec<TestJob> = test_executables(&built)
        .into_iter()
        .map(|(label, executable, dir)| {
            let mut command = with_env(Command::new(executable));
            command.current_dir(dir);
            TestJob { label, command }
        })
        .collect();
    if jobs.is_empty() {
        println!("==> {name}: the build listed no test binaries");
        summary.push(format!("{name}: 0 passed, 1 failed (no test binaries)"));
        return Counts { passed: 0, failed: 1 };
    }
    println!("==> clippy, native (-D warnings, in the test build): passed ({})", secs(start));
    summary.push(format!("clippy, native (-D warnings, in the test build): 1 passed, 0 failed ({})", secs(start)));
    // The doctests link the library this build made: the same wrapper, or cargo builds it again.
    let mut doc = with_clippy(with_env(cargo(root)));
    doc.args(["test", "--doc", "--package", "instant3d"]);
    jobs.push(TestJob { label: "doctests instant3d".into(), command: doc });
    // The longest first (measured on 2 cores: the library's 98 s, nerf_api
    // 53 s, temple-ring 43 s, sfm_end_to_end 40 s, the doctests 27 s), so
    // the short ones fill the other lane around them.
    let rank = |label: &str| -> usize {
        ["lib instant3d", "nerf_api", "sfm_temple_ring", "sfm_end_to_end", "doctests"]
            .iter()
            .position(|name| label.contains(name))
            .unwrap_or(usize::MAX)
    };
    jobs.sort_by_key(|job| rank(&job.label));
    let lanes = std::thread::available_parallelism().map_or(1, |n| n.get()).clamp(1, 2);
    let queue = std::sync::Mutex::new(std::collections::VecDeque::from(jobs));
    let total = std::sync::Mutex::new(Counts::default());
    std::thread::scope(|scope| {
        for _ in 0..lanes {
            scope.spawn(|| loop {
                let Some(mut job) = queue.lock().unwrap_or_else(|e| e.into_inner()).pop_front() else { break };
                let started = Instant::now();
                let output = job.command.output();
                // One job's output at a time, whole.
                let mut total = total.lock().unwrap_or_else(|e| e.into_inner());
                println!("\n--> {} ({})", job.label, secs(started));
                let mut counts = Counts::default();
                let ok = match &output {
                    Ok(output) => {
                        for text in [&output.stdout, &output.stderr] {
                            for line in String::from_utf8_lossy(text).lines() {
                                println!("{line}");
                                if let Some(c) = parse_counts(line) {
                                    counts += c;
                                }
                            }
                        }
                        output.status.success()
                    }
                    Err(err) => {
                        println!("could not start: {err}");
                        false
                    }
                };
                if !ok && counts.failed == 0 {
                    println!("--> {}: failed without reporting a failed test; counted as one failure", job.label);
                    counts.failed = 1;
                }
                *total += counts;
            });
        }
    });
    let mut counts = *total.lock().unwrap_or_else(|e| e.into_inner());
    let line = format!("{name}: {} passed, {} failed ({})", counts.passed, counts.failed, secs(start));
    // The clippy check above.
    counts.passed += 1;
    println!("==> {line}");
    summary.push(line);
    counts
}

/// What `cargo clippy -- -D warnings` hands clippy-driver (each argument
/// followed by this separator).
const CLIPPY_DENY_WARNINGS: &str = "-D__CLIPPY_HACKERY__warnings__CLIPPY_HACKERY__";

fn cargo(root: &Path) -> Command {
    let mut command = Command::new("cargo");
    command.current_dir(root);
    command
}

/// The house rules the code keeps that cost nothing to check: formatting
/// and the layer check. Clippy natively runs in the native test build
/// ([`native_tests`]); clippy for wasm32 and the docs run beside the page's
/// end-to-end tests ([`Idle`]).
fn house_rules(root: &Path, summary: &mut Vec<String>) -> Counts {
    let mut total = Counts::default();
    total += check("cargo fmt --check", cargo(root).args(["fmt", "--all", "--", "--check"]), summary);
    total += check("layers (ARCHITECTURE.md)", cargo(root).args(["xtask", "layers"]), summary);
    total
}

/// The checks that need only a core's idle time: clippy with warnings as
/// errors for wasm32 (the page's build has code the native one does not
/// compile), then `cargo doc` without warnings (natively: the CLI's
/// modules are native only), one after the other at the lowest priority
/// (`nice -n 19`) beside the page's end-to-end tests. Everything else the
/// suite runs keeps both cores busy; the page tests leave about half a
/// core idle (measured in CI 10: 1.5 cores busy on average over their
/// 418 s), where these two took 168 s and 97 s of both cores on their own
/// before. They run in the shared target folder (nothing else builds
/// while the page tests run), and their output is printed whole when
/// [`Idle::finish`] collects it.
struct Idle {
    /// Each check's name, output and own time.
    thread: std::thread::JoinHandle<Vec<(&'static str, std::io::Result<std::process::Output>, String)>>,
}

impl Idle {
    fn start(root: &Path) -> Idle {
        let niced = Command::new("nice").args(["-n", "19", "true"]).status().is_ok_and(|s| s.success());
        let cargo_niced = |args: &[&str]| -> Command {
            let mut command = if niced {
                let mut c = Command::new("nice");
                c.args(["-n", "19", "cargo"]);
                c
            } else {
                Command::new("cargo")
            };
            command.current_dir(root).args(args);
            command
        };
        let clippy = cargo_niced(&[
            "clippy",
            "--package",
            "instant3d",
            "--lib",
            "--test",
            "web",
            "--target",
            "wasm32-unknown-unknown",
            "--",
            "-D",
            "warnings",
        ]);
        let mut doc = cargo_niced(&["doc", "--no-deps", "--package", "instant3d", "--lib"]);
        doc.env("RUSTDOCFLAGS", "-D warnings");
        let checks = vec![("clippy, wasm32 (-D warnings)", clippy), ("cargo doc (warnings as errors)", doc)];
        let thread = std::thread::spawn(move || {
            checks
                .into_iter()
                .map(|(name, mut command)| {
                    let started = Instant::now();
                    let output = command.output();
                    (name, output, secs(started))
                })
                .collect()
        });
        Idle { thread }
    }

    fn finish(self, summary: &mut Vec<String>) -> Counts {
        let mut total = Counts::default();
        let results = self.thread.join().unwrap_or_default();
        if results.is_empty() {
            println!("\n==> clippy for wasm32 and cargo doc: their thread failed");
            summary.push("clippy, wasm32 and cargo doc: 0 passed, 1 failed (their thread failed)".into());
            total.failed += 1;
        }
        for (name, output, took) in results {
            println!("\n==> {name}");
            let ok = match output {
                Ok(output) => {
                    print!("{}{}", String::from_utf8_lossy(&output.stdout), String::from_utf8_lossy(&output.stderr));
                    output.status.success()
                }
                Err(err) => {
                    println!("==> {name}: could not start: {err}");
                    false
                }
            };
            let counts = if ok { Counts { passed: 1, failed: 0 } } else { Counts { passed: 0, failed: 1 } };
            let line =
                format!("{name}: {} passed, {} failed ({took}, beside the page tests)", counts.passed, counts.failed);
            println!("==> {line}");
            summary.push(line);
            total += counts;
        }
        total
    }
}

pub fn run(args: &[String]) -> Result {
    let native_only = match args {
        [] => false,
        [only] if only == "--native" => true,
        [other, ..] => return Err(format!("test: unknown option `{other}` (it takes only --native)")),
    };
    let start = Instant::now();
    setup::ensure()?;
    let root = root();
    let xdg = std::env::temp_dir().join("instant3d-xdg");
    let _ = std::fs::create_dir_all(&xdg);
    let mut total = Counts::default();
    let mut summary = Vec::new();
    if native_only {
        total += native_tests(&root, &xdg, &mut summary);
        println!("\n==> summary ({})", secs(start));
        println!("{} passed, {} failed", total.passed, total.failed);
        return if total.failed > 0 { Err("native tests failed".into()) } else { Ok(()) };
    }

    total += house_rules(&root, &mut summary);
    total += native_tests(&root, &xdg, &mut summary);
    // The page's release build comes first: the browser suite below runs in
    // the same profile, so it reuses the page's compiled crates (only
    // tests/web.rs is compiled on top) and tests the code the page ships.
    // wasm-opt (one core, about 50 s) runs beside the browser suites, which
    // do not load web/pkg; the page tests wait for it.
    println!("\n==> release build of the page");
    let page_start = Instant::now();
    let optimising = match build::build_unoptimised() {
        Ok(wasm) => Some(std::thread::spawn(move || build::optimise(&wasm, page_start))),
        Err(err) => {
            println!("==> release build of the page failed: {err}");
            None
        }
    };

    let webdriver_dir = root.join("target/xtask");
    let _ = std::fs::create_dir_all(&webdriver_dir);
    // One build of tests/web.rs serves both runs: the browser's user agent
    // tells the suite what to expect (see tests/web.rs).
    for (mode, flags) in [("required", r#""--no-sandbox", "--enable-unsafe-webgpu""#), ("absent", r#""--no-sandbox""#)]
    {
        let config = webdriver_dir.join(format!("webdriver-webgpu-{mode}.json"));
        let agent = format!("--user-agent=Mozilla/5.0 (X11; Linux x86_64) Instant3DExpectWebGPU/{mode}");
        let _ = std::fs::write(&config, format!(r#"{{"goog:chromeOptions": {{"args": [{flags}, "{agent}"]}}}}"#));
        let label = if mode == "required" {
            "browser tests with WebGPU (SwiftShader)"
        } else {
            "browser tests without WebGPU (CPU fallback)"
        };
        total += step(
            label,
            cargo(&root)
                .args([
                    "test",
                    "--release",
                    "--package",
                    "instant3d",
                    "--target",
                    "wasm32-unknown-unknown",
                    "--test",
                    "web",
                ])
                .env("WASM_BINDGEN_TEST_WEBDRIVER_JSON", &config)
                .env("WASM_BINDGEN_TEST_TIMEOUT", "180")
                .env("CHROMEDRIVER", "/usr/bin/chromedriver"),
            &mut summary,
        );
    }

    let page_built = match optimising.map(|thread| thread.join()) {
        Some(Ok(Ok(()))) => true,
        failed => {
            if let Some(Ok(Err(err))) = failed {
                println!("==> wasm-opt over the page failed: {err}");
            }
            summary.push("release build of the page: 0 passed, 1 failed".into());
            total.failed += 1;
            false
        }
    };
    // No cargo runs from here on but these (the page tests build nothing).
    let idle = Idle::start(&root);
    if page_built {
        let url = serve::spawn(root.clone())?;
        let mut tests: Vec<_> = std::fs::read_dir(root.join("tests/e2e"))
            .map_err(|err| format!("reading tests/e2e: {err}"))?
            .filter_map(|entry| entry.ok().map(|e| e.path()))
            .filter(|path| path.to_string_lossy().ends_with(".test.mjs"))
            .collect();
        tests.sort();
        total += step(
            "page end to end (headless Chromium)",
            Command::new("node")
                .arg("--test")
                .arg("--test-reporter=tap")
                .args(&tests)
                .current_dir(&root)
                .env("INSTANT3D_URL", &url),
            &mut summary,
        );
    } else {
        summary.push("page end to end: not run, the release build failed: 0 passed, 1 failed".into());
        total.failed += 1;
    }
    total += idle.finish(&mut summary);

    total += fuzz_step(&mut summary);

    println!("\n==> summary ({})", secs(start));
    for line in &summary {
        println!("    {line}");
    }
    println!("{} passed, {} failed", total.passed, total.failed);
    if total.failed > 0 {
        std::process::exit(1);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_cargo_wasm_and_node_counts() {
        assert_eq!(
            parse_counts(
                "test result: ok. 14 passed; 0 failed; 0 ignored; 0 measured; 0 filtered out; finished in 0.01s"
            ),
            Some(Counts { passed: 14, failed: 0 })
        );
        assert_eq!(
            parse_counts("test result: FAILED. 3 passed; 1 failed; 0 ignored; 0 filtered out; finished in 0.34s"),
            Some(Counts { passed: 3, failed: 1 })
        );
        assert_eq!(parse_counts("# pass 2"), Some(Counts { passed: 2, failed: 0 }));
        assert_eq!(parse_counts("# fail 1"), Some(Counts { passed: 0, failed: 1 }));
        assert_eq!(parse_counts("test foo ... ok"), None);
    }

    #[test]
    fn test_binaries_are_read_from_cargo_json_and_other_artifacts_are_not() {
        let lines = [
            r#"{"reason":"compiler-artifact","manifest_path":"/r/Cargo.toml","target":{"kind":["cdylib","rlib"],"name":"instant3d","test":true},"profile":{"opt_level":"1","test":true},"executable":"/r/target/debug/deps/instant3d-1"}"#,
            r#"{"reason":"compiler-artifact","manifest_path":"/r/Cargo.toml","target":{"kind":["bin"],"name":"instant3d","test":true},"profile":{"opt_level":"1","test":false},"executable":"/r/target/debug/instant3d"}"#,
            r#"{"reason":"compiler-artifact","manifest_path":"/r/xtask/Cargo.toml","target":{"kind":["test"],"name":"nerf_api","test":true},"profile":{"test":true},"executable":"/r/target/debug/deps/nerf_api-2"}"#,
            r#"{"reason":"compiler-artifact","manifest_path":"/r/Cargo.toml","target":{"kind":["lib"],"name":"glam","test":true},"profile":{"test":false},"executable":null}"#,
            r#"{"reason":"build-finished","success":true}"#,
        ]
        .join("\n");
        let found = test_executables(&lines);
        assert_eq!(
            found,
            vec![
                ("lib instant3d".to_string(), "/r/target/debug/deps/instant3d-1".into(), "/r".into()),
                ("test nerf_api".to_string(), "/r/target/debug/deps/nerf_api-2".into(), "/r/xtask".into()),
            ]
        );
    }
}
