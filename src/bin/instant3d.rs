//! The native command-line front end over the same library as the page.
//! Batch work and benchmarks run here; every message comes from the
//! library's typed errors, and a bad file never stops the others.

#[cfg(not(target_arch = "wasm32"))]
fn main() -> std::process::ExitCode {
    cli::main()
}

#[cfg(target_arch = "wasm32")]
fn main() {}

#[cfg(not(target_arch = "wasm32"))]
mod cli {
    use std::path::{Path, PathBuf};
    use std::process::ExitCode;

    use instant3d::gpu::GpuContext;
    use instant3d::session::{Event, Session};

    const USAGE: &str = "\
usage: instant3d <command> [arguments]

  inspect PATH...   decode photos (files or folders) and report each one's size,
                    or why it cannot be used
  gpu               report the GPU adapter (or that the CPU fallback will be used)
";

    pub fn main() -> ExitCode {
        let args: Vec<String> = std::env::args().skip(1).collect();
        match args.first().map(String::as_str) {
            Some("inspect") if args.len() > 1 => inspect(&args[1..]),
            Some("gpu") => gpu(),
            Some("--help") | Some("-h") | Some("help") => {
                print!("{USAGE}");
                ExitCode::SUCCESS
            }
            _ => {
                eprint!("{USAGE}");
                ExitCode::from(2)
            }
        }
    }

    /// Files under `paths`, folders expanded one level deep in name order.
    fn files_in(paths: &[String]) -> Vec<PathBuf> {
        let mut files = Vec::new();
        for path in paths.iter().map(Path::new) {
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

    fn inspect(paths: &[String]) -> ExitCode {
        let mut session = Session::new();
        for path in files_in(paths) {
            let name = path.display().to_string();
            match std::fs::read(&path) {
                Ok(bytes) => match session.add_image(&name, &bytes) {
                    Event::ImageDecoded { width, height, .. } => println!("{name}: {width} x {height}"),
                    Event::ImageRejected { message, .. } => eprintln!("skipped {message}"),
                },
                Err(err) => eprintln!("skipped {name}: cannot read it ({err})"),
            }
        }
        println!("{} usable, {} skipped", session.images().len(), session.rejected().len());
        if session.images().is_empty() {
            ExitCode::FAILURE
        } else {
            ExitCode::SUCCESS
        }
    }

    fn gpu() -> ExitCode {
        match pollster::block_on(GpuContext::request()) {
            Ok(gpu) => {
                println!("GPU: {}", gpu.report);
                ExitCode::SUCCESS
            }
            Err(err) => {
                println!("{err}");
                ExitCode::SUCCESS
            }
        }
    }
}
