//! The native command line, the top layer beside `web`: every argument is
//! parsed (clap) and every line printed here, and each command calls the
//! library below. Batch work and benchmarks run here; every message comes
//! from the library's typed errors, and a bad file never stops the others.
//! The exit status says which kind of error ended a run ([`exit_code`]).

pub mod eval_sfm;
pub mod features;
pub mod mesh;
pub mod nerf;
pub mod nerf_compare;
pub mod reconstruct;
pub mod sample;

use std::ffi::OsString;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

use crate::error::{Error, Result};
use crate::gpu::GpuContext;
use crate::session::{Event, Session};

/// What the exit status means (also in `instant3d --help`).
pub const EXIT_CODES: &str = "\
Exit status: 0 done; 2 bad arguments or input (a usage mistake, too few usable photos,
nothing could be placed); 3 a file or folder could not be read or written; 4 a file asks
for more than a limit allows; 5 a format that is not supported; 6 a damaged file;
7 no GPU where one is needed; 8 the GPU reported an error.";

/// 3D reconstruction from photos: Structure-from-Motion, a hash-grid NeRF and
/// its meshes, on the same library as the page.
#[derive(Parser, Debug)]
#[command(name = "instant3d", version, after_help = EXIT_CODES)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Decode photos (files or folders) and report each one's size and
    /// features, or why it cannot be used.
    Inspect {
        /// Photos, or folders of photos (read one level deep, in name order).
        #[arg(required = true)]
        paths: Vec<PathBuf>,
    },
    /// Report the GPU adapter (or that the CPU fallback will be used).
    Gpu,
    /// Structure-from-Motion on a folder of photos: writes OUT_DIR/sparse
    /// (COLMAP text + binary), points.ply, transforms.json and report.json.
    Reconstruct(reconstruct::ReconstructArgs),
    /// Train the hash-grid NeRF on a transforms.json scene, render its test
    /// views to OUT_DIR/test and write OUT_DIR/metrics.json (PSNR, SSIM).
    Nerf(nerf::NerfArgs),
    /// The CPU and the GPU NeRF trainer on one scene for the same time,
    /// scored on the same test views (bench nerf --gpu).
    NerfCompare(nerf_compare::CompareArgs),
    /// Train the NeRF, then write its surface (mesh.ply/.obj/.glb), a dense
    /// cloud (points.ply, points.glb with cameras) and the silhouette IoU.
    Mesh(mesh::MeshArgs),
    /// Write the built-in demo sample (OUT_DIR/images with their true cameras
    /// in OUT_DIR/sparse/0 and OUT_DIR/transforms.json), or with --views a
    /// ring of N views rendered straight to disk (bench sfm-scale).
    Sample(sample::SampleArgs),
    /// SIFT-match two photos; the JSON holds both sizes, the keypoints in
    /// pixels of the original images (top-left pixel centre at (0, 0)) and
    /// the matches.
    Match(features::MatchArgs),
    /// Time SIFT on every photo of a folder (cargo xtask bench features).
    Extract(features::ExtractArgs),
    /// Score a COLMAP model against a reference (bench sfm).
    EvalSfm(eval_sfm::EvalSfmArgs),
    /// Score SIFT on an Oxford affine set (DIR/img1..6, DIR/H1to2p..H1to6p):
    /// repeatability and correct matches within 3 px for pairs 1->k.
    EvalFeatures(features::EvalFeaturesArgs),
}

/// Parses a command line (the program name first).
pub fn parse<I, T>(argv: I) -> std::result::Result<Cli, clap::Error>
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    Cli::try_parse_from(argv)
}

/// Parses and runs a command line (the program name first); a parse
/// error becomes [`Error::InvalidInput`] with clap's words. For tests and
/// tools that call the CLI in process.
pub fn run_from<I, T>(argv: I) -> Result<String>
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    let cli = parse(argv).map_err(|e| Error::InvalidInput { detail: e.render().to_string() })?;
    run(&cli.command)
}

/// Runs one command: what it prints on the way goes to stdout or stderr as
/// it happens; the closing summary is returned.
pub fn run(command: &Command) -> Result<String> {
    match command {
        Command::Inspect { paths } => inspect(paths),
        Command::Gpu => Ok(gpu()),
        Command::Reconstruct(args) => reconstruct::run(args),
        Command::Nerf(args) => nerf::run(args),
        Command::NerfCompare(args) => nerf_compare::run(args),
        Command::Mesh(args) => mesh::run(args),
        Command::Sample(args) => sample::run(args),
        Command::Match(args) => features::run_match(args),
        Command::Extract(args) => features::extract(args),
        Command::EvalSfm(args) => eval_sfm::run(args),
        Command::EvalFeatures(args) => features::eval_features(args),
    }
}

/// The exit status for an error, by its variant (see [`EXIT_CODES`]).
pub fn exit_code(err: &Error) -> u8 {
    match err {
        Error::InvalidInput { .. } => 2,
        Error::Io { .. } => 3,
        Error::LimitExceeded { .. } => 4,
        Error::UnsupportedFormat { .. } => 5,
        Error::CorruptFile { .. } => 6,
        Error::GpuUnavailable { .. } => 7,
        Error::Gpu { .. } => 8,
    }
}

/// The binary's `main`: parses `std::env::args_os()` (arguments that are
/// not UTF-8 are an error where a text is expected, never a panic), runs the
/// command, prints its summary or its error, and says how it ended.
pub fn main() -> ExitCode {
    let cli = match Cli::try_parse_from(std::env::args_os()) {
        Ok(cli) => cli,
        Err(err) => {
            // --help and --version print to stdout and exit 0; mistakes print usage to stderr and exit 2.
            let _ = err.print();
            return ExitCode::from(err.exit_code().clamp(0, 255) as u8);
        }
    };
    match run(&cli.command) {
        Ok(summary) => {
            if summary.ends_with('\n') {
                print!("{summary}");
            } else if !summary.is_empty() {
                println!("{summary}");
            }
            ExitCode::SUCCESS
        }
        Err(err) => {
            eprintln!("{err}");
            ExitCode::from(exit_code(&err))
        }
    }
}

/// Files under `paths`, folders expanded one level deep in name order.
fn files_in(paths: &[PathBuf]) -> Vec<PathBuf> {
    let mut files = Vec::new();
    for path in paths {
        if path.is_dir() {
            let mut entries: Vec<PathBuf> = std::fs::read_dir(path)
                .map(|dir| dir.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.is_file()).collect())
                .unwrap_or_default();
            entries.sort();
            files.extend(entries);
        } else {
            files.push(path.to_path_buf());
        }
    }
    files
}

fn inspect(paths: &[PathBuf]) -> Result<String> {
    let mut session = Session::new();
    for path in files_in(paths) {
        let name = path.display().to_string();
        match std::fs::read(&path) {
            Ok(bytes) => match session.add_image(&name, &bytes) {
                Event::ImageDecoded { width, height, features, .. } => {
                    println!("{name}: {width} x {height}, {features} features")
                }
                Event::ImageRejected { message, .. } => eprintln!("skipped {message}"),
                // A photo's intake reports only the two above; the others are the pipeline's.
                other => eprintln!("{name}: {}", other.to_json().to_compact_string()),
            },
            Err(err) => eprintln!("skipped {name}: cannot read it ({err})"),
        }
    }
    let summary = format!("{} usable, {} skipped", session.images().len(), session.rejected().len());
    if session.images().is_empty() {
        return Err(Error::InvalidInput { detail: format!("{summary}: none of these is a photo the library can use") });
    }
    Ok(summary)
}

fn gpu() -> String {
    match pollster::block_on(GpuContext::request()) {
        Ok(gpu) => format!("GPU: {}", gpu.report),
        // No GPU is an answer here, not a failure: the CPU fallback runs.
        Err(err) => err.to_string(),
    }
}

/// A non-negative finite number of seconds (or any such value).
fn non_negative(text: &str) -> std::result::Result<f64, String> {
    text.parse::<f64>().ok().filter(|x| x.is_finite() && *x >= 0.0).ok_or_else(|| "takes a number, 0 or more".into())
}

/// A share: a number from 0 to 1.
fn unit_share(text: &str) -> std::result::Result<f32, String> {
    text.parse::<f32>().ok().filter(|x| (0.0..=1.0).contains(x)).ok_or_else(|| "takes a share from 0 to 1".into())
}

/// A positive finite number.
fn positive(text: &str) -> std::result::Result<f64, String> {
    text.parse::<f64>().ok().filter(|x| x.is_finite() && *x > 0.0).ok_or_else(|| "takes a number above 0".into())
}

/// A whole number, 1 or more.
fn at_least_one() -> clap::builder::RangedU64ValueParser<usize> {
    clap::builder::RangedU64ValueParser::<usize>::new().range(1..)
}

/// `WxH` in whole pixels.
fn size(text: &str) -> std::result::Result<(u32, u32), String> {
    text.split_once('x')
        .and_then(|(w, h)| Some((w.parse().ok()?, h.parse().ok()?)))
        .ok_or_else(|| "takes WxH in whole pixels, e.g. 640x480".into())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::error::ErrorKind;

    /// Each command: a misspelt flag is refused, a fraction where a whole
    /// number belongs is refused, and --help is not an error (exit 0).
    #[test]
    fn every_command_refuses_unknown_flags_and_fractions_and_has_help() {
        let cases: &[(&[&str], &str)] = &[
            (&["inspect", "a.png"], "--bogus"),
            (&["gpu"], "--bogus"),
            (&["reconstruct", "photos", "--out", "o"], "--threads=1.5"),
            (&["nerf", "scene", "--out", "o"], "--steps=1.5"),
            (&["nerf-compare", "scene"], "--threads=1.5"),
            (&["mesh", "scene", "--out", "o"], "--resolution=1.5"),
            (&["sample", "o"], "--views=1.5"),
            (&["match", "a.png", "b.png", "--json", "o.json"], "--max-features=1.5"),
            (&["extract", "photos"], "--threads=1.5"),
            (&["eval-sfm", "model", "--transforms", "t.json"], "--size=1.5x2"),
            (&["eval-features", "dir"], "--max-features=1.5"),
        ];
        for (good, bad_value) in cases {
            let argv = |extra: &[&'static str]| -> Vec<&'static str> {
                let mut v = vec!["instant3d"];
                v.extend_from_slice(good);
                v.extend_from_slice(extra);
                v
            };
            parse(argv(&[])).unwrap_or_else(|e| panic!("{good:?}: {e}"));
            let misspelt = parse(argv(&["--seeed", "3"])).unwrap_err();
            assert_eq!((misspelt.kind(), misspelt.exit_code()), (ErrorKind::UnknownArgument, 2), "{good:?}");
            if *bad_value != "--bogus" {
                let fraction = parse(argv(&[bad_value])).unwrap_err();
                assert_eq!((fraction.kind(), fraction.exit_code()), (ErrorKind::ValueValidation, 2), "{good:?}");
            }
            let help = parse(["instant3d", good[0], "--help"]).unwrap_err();
            assert_eq!((help.kind(), help.exit_code()), (ErrorKind::DisplayHelp, 0), "{good:?}");
        }
        let top = parse(["instant3d", "--help"]).unwrap_err();
        assert!(top.to_string().contains("Exit status"), "{top}");
        assert_eq!(parse(["instant3d", "reconstrct"]).unwrap_err().kind(), ErrorKind::InvalidSubcommand);
    }

    /// The command lines `cargo xtask` (bench, serve) runs, as it builds
    /// them: each still parses.
    #[test]
    fn the_command_lines_xtask_runs_still_parse() {
        let lines: &[&[&str]] = &[
            &["nerf", "lego", "--out", "o", "--seconds", "60", "--eval-at", "10,30", "--threads", "2"],
            &[
                "reconstruct",
                "i",
                "--out",
                "o",
                "--single-camera",
                "--threads",
                "2",
                "--max-image-size",
                "1600",
                "--max-features",
                "8192",
            ],
            &["reconstruct", "i", "--threads", "2", "--out", "o"],
            &["eval-sfm", "m", "--middlebury", "templeR_par.txt", "--size", "640x480"],
            &["eval-sfm", "m", "--transforms", "t.json", "--size", "1600x1200"],
            &["sample", "ring", "--views", "50", "--size", "1600x1200", "--supersampling", "1", "--threads", "2"],
            &["sample", "s"],
            &["mesh", "--analytic", "--resolution", "256", "--out", "o"],
            &["mesh", "lego", "--seconds", "60", "--resolution", "256", "--out", "o"],
            &[
                "mesh",
                "r",
                "--seconds",
                "60",
                "--threads",
                "2",
                "--align-middlebury",
                "p.txt",
                "--reference-box",
                "-0.023121,-0.038009,-0.091940,0.078626,0.121636,-0.017395",
                "--background",
                "0,0,0",
                "--out",
                "o",
            ],
            &["eval-features", "graf", "--peer", "peer"],
            &["extract", "i", "--threads", "2", "--max-image-size", "1600"],
            &["extract", "i", "--gpu", "--max-image-size", "1600"],
            &[
                "nerf-compare",
                "lego",
                "--seconds",
                "20",
                "--max-side",
                "100",
                "--test-views",
                "4",
                "--rays",
                "256",
                "--threads",
                "2",
            ],
        ];
        for line in lines {
            parse(std::iter::once("instant3d").chain(line.iter().copied())).unwrap_or_else(|e| panic!("{line:?}: {e}"));
        }
        // `mesh` without a scene needs --analytic.
        assert!(parse(["instant3d", "mesh", "--out", "o"]).is_err());
    }

    #[test]
    fn arguments_that_are_not_utf8_are_an_error_where_text_is_needed_and_paths_where_not() {
        use std::os::unix::ffi::OsStringExt;
        let bad = OsString::from_vec(b"se\xffquential:3".to_vec());
        let argv: Vec<OsString> = ["instant3d", "reconstruct", "photos", "--out", "o", "--pairs"]
            .iter()
            .map(OsString::from)
            .chain([bad])
            .collect();
        assert_eq!(parse(argv).unwrap_err().kind(), ErrorKind::InvalidUtf8);
        // A folder whose name is not UTF-8 is still a folder.
        let folder = OsString::from_vec(b"ph\xffotos".to_vec());
        let argv: Vec<OsString> = ["instant3d", "reconstruct"]
            .iter()
            .map(OsString::from)
            .chain([folder, "--out".into(), "o".into()])
            .collect();
        assert!(parse(argv).is_ok());
    }

    #[test]
    fn exit_codes_follow_the_error_variant() {
        let codes = [
            Error::InvalidInput { detail: String::new() },
            Error::Io { path: String::new(), detail: String::new() },
            Error::LimitExceeded { file: String::new(), limit: "", value: 0, max: 0 },
            Error::UnsupportedFormat { file: String::new(), format: String::new(), hint: String::new() },
            Error::CorruptFile { file: String::new(), detail: String::new() },
            Error::GpuUnavailable { detail: String::new() },
            Error::Gpu { detail: String::new() },
        ]
        .iter()
        .map(exit_code)
        .collect::<Vec<_>>();
        assert_eq!(codes, [2, 3, 4, 5, 6, 7, 8]);
        // The words of EXIT_CODES say the same.
        for code in 2..=8 {
            assert!(EXIT_CODES.contains(&format!(" {code} ")) || EXIT_CODES.contains(&format!("\n{code} ")), "{code}");
        }
        let err = run_from(["instant3d", "inspect", "/nonexistent/instant3d-x.png"]).unwrap_err();
        assert_eq!(exit_code(&err), 2, "{err}");
    }
}
