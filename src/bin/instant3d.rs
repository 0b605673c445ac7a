//! The native command-line front end: installs the logger and hands the
//! command line to [`instant3d::cli`], where every command is parsed and
//! printed. Exit status by error kind: see `instant3d --help`.

#[cfg(not(target_arch = "wasm32"))]
fn main() -> std::process::ExitCode {
    // wgpu reports shader and validation errors through `log`; warnings and
    // errors reach stderr by default, RUST_LOG=info (or debug) shows more.
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("warn")).init();
    instant3d::cli::main()
}

#[cfg(target_arch = "wasm32")]
fn main() {}
