//! `cargo xtask serve`: builds, runs the CLI on the built-in sample, then
//! serves the repository root on
//! 127.0.0.1 (WebGPU needs a secure context, and localhost is one). Every
//! response says `no-store`, so a rebuilt web/pkg is never served stale.

use std::io::{BufRead, BufReader, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Component, Path, PathBuf};

use crate::build;
use std::process::Command;

use crate::util::{root, run as run_cmd, Result};

const DEFAULT_PORT: u16 = 8080;

pub fn run(args: &[String]) -> Result {
    let mut port = DEFAULT_PORT;
    let mut no_build = false;
    let mut args = args.iter();
    while let Some(arg) = args.next() {
        match arg.as_str() {
            "--port" => {
                port =
                    args.next().and_then(|p| p.parse().ok()).ok_or("--port needs a number, for example --port 8080")?;
            }
            "--no-build" => no_build = true,
            other => return Err(format!("serve: unknown option `{other}` (options: --port N, --no-build)")),
        }
    }
    if !no_build {
        build::run()?;
        if let Err(err) = run_cli_on_sample() {
            println!("serve: the CLI's sample run failed: {err}");
        }
    }
    let listener = TcpListener::bind(("127.0.0.1", port))
        .map_err(|err| format!("cannot listen on 127.0.0.1:{port} ({err}); choose another with --port N"))?;
    println!(
        "serving {} at http://127.0.0.1:{}/  (Ctrl-C stops)",
        root().display(),
        listener.local_addr().map(|a| a.port()).unwrap_or(port)
    );
    serve_forever(listener, root());
    Ok(())
}

/// Shows the native CLI's main job on the sample the project makes itself:
/// writes the rendered demo scene to target/sample and runs the CLI on it.
fn run_cli_on_sample() -> Result {
    let root = root();
    run_cmd(Command::new("cargo").args(["build", "--release", "--bin", "instant3d"]).current_dir(&root))?;
    let cli = root.join("target/release/instant3d");
    let sample = root.join("target/sample");
    run_cmd(Command::new(&cli).arg("sample").arg(&sample))?;
    run_cmd(
        Command::new(&cli)
            .arg("reconstruct")
            .arg(sample.join("images"))
            .arg("--out")
            .arg(sample.join("reconstruction"))
            .arg("--single-camera"),
    )
}

/// Binds an ephemeral port and serves `dir` on a background thread; returns the base URL.
pub fn spawn(dir: PathBuf) -> Result<String> {
    let listener = TcpListener::bind(("127.0.0.1", 0)).map_err(|err| format!("cannot listen on 127.0.0.1: {err}"))?;
    let port = listener.local_addr().map_err(|err| err.to_string())?.port();
    std::thread::spawn(move || serve_forever(listener, dir));
    Ok(format!("http://127.0.0.1:{port}/"))
}

fn serve_forever(listener: TcpListener, dir: PathBuf) {
    for stream in listener.incoming().flatten() {
        let dir = dir.clone();
        std::thread::spawn(move || {
            let _ = handle(stream, &dir);
        });
    }
}

pub fn mime_type(path: &Path) -> &'static str {
    match path.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()).as_deref() {
        Some("html") => "text/html; charset=utf-8",
        Some("js") | Some("mjs") => "text/javascript; charset=utf-8",
        Some("wasm") => "application/wasm",
        Some("css") => "text/css; charset=utf-8",
        Some("json") => "application/json",
        Some("png") => "image/png",
        Some("jpg") | Some("jpeg") => "image/jpeg",
        Some("svg") => "image/svg+xml",
        Some("ico") => "image/x-icon",
        Some("txt") | Some("md") => "text/plain; charset=utf-8",
        Some("glb") => "model/gltf-binary",
        Some("gltf") => "model/gltf+json",
        _ => "application/octet-stream",
    }
}

/// Maps a request path onto a file under `dir`, refusing anything that
/// would climb out of it.
fn resolve(dir: &Path, url_path: &str) -> Option<PathBuf> {
    let path = url_path.split(['?', '#']).next().unwrap_or("/");
    let decoded = percent_decode(path)?;
    let mut out = dir.to_path_buf();
    for component in Path::new(decoded.trim_start_matches('/')).components() {
        match component {
            Component::Normal(part) => out.push(part),
            Component::CurDir => {}
            _ => return None,
        }
    }
    if out.is_dir() {
        out.push("index.html");
    }
    Some(out)
}

fn percent_decode(text: &str) -> Option<String> {
    let bytes = text.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i] == b'%' {
            let hex = std::str::from_utf8(bytes.get(i + 1..i + 3)?).ok()?;
            out.push(u8::from_str_radix(hex, 16).ok()?);
            i += 3;
        } else {
            out.push(bytes[i]);
            i += 1;
        }
    }
    String::from_utf8(out).ok()
}

fn handle(stream: TcpStream, dir: &Path) -> std::io::Result<()> {
    let mut reader = BufReader::new(stream.try_clone()?);
    let mut request_line = String::new();
    reader.read_line(&mut request_line)?;
    // Drain the headers; nothing in them changes what we send.
    let mut header = String::new();
    while reader.read_line(&mut header)? > 2 {
        header.clear();
    }
    let mut parts = request_line.split_whitespace();
    let (method, url_path) = (parts.next().unwrap_or(""), parts.next().unwrap_or("/"));
    let mut stream = stream;
    if method != "GET" && method != "HEAD" {
        return respond(&mut stream, "405 Method Not Allowed", "text/plain", b"only GET and HEAD\n", method == "HEAD");
    }
    match resolve(dir, url_path).and_then(|path| std::fs::read(&path).ok().map(|body| (path, body))) {
        Some((path, body)) => respond(&mut stream, "200 OK", mime_type(&path), &body, method == "HEAD"),
        None => respond(
            &mut stream,
            "404 Not Found",
            "text/plain",
            format!("not found: {url_path}\n").as_bytes(),
            method == "HEAD",
        ),
    }
}

fn respond(
    stream: &mut TcpStream,
    status: &str,
    content_type: &str,
    body: &[u8],
    head_only: bool,
) -> std::io::Result<()> {
    let header = format!(
        "HTTP/1.1 {status}\r\nContent-Type: {content_type}\r\nContent-Length: {}\r\nCache-Control: no-store\r\nConnection: close\r\n\r\n",
        body.len()
    );
    stream.write_all(header.as_bytes())?;
    if !head_only {
        stream.write_all(body)?;
    }
    stream.flush()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wasm_and_js_get_the_types_browsers_require() {
        assert_eq!(mime_type(Path::new("web/pkg/instant3d_bg.wasm")), "application/wasm");
        assert!(mime_type(Path::new("web/main.js")).starts_with("text/javascript"));
        assert!(mime_type(Path::new("index.html")).starts_with("text/html"));
    }

    #[test]
    fn paths_cannot_climb_out_of_the_served_folder() {
        let dir = std::env::temp_dir();
        assert_eq!(resolve(&dir, "/../etc/passwd"), None);
        assert_eq!(resolve(&dir, "/a/%2e%2e/%2e%2e/etc/passwd"), None);
        assert_eq!(resolve(&dir, "/web/main.js?v=2"), Some(dir.join("web/main.js")));
        assert_eq!(resolve(&dir, "/my%20photo.jpg"), Some(dir.join("my photo.jpg")));
    }

    #[test]
    fn served_files_come_back_whole_and_uncached() {
        let dir = std::env::temp_dir().join(format!("xtask-serve-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("m.wasm"), b"\0asm\x01\0\0\0").unwrap();
        let base = spawn(dir.clone()).unwrap();
        let addr = base.trim_start_matches("http://").trim_end_matches('/');
        let mut stream = TcpStream::connect(addr).unwrap();
        stream.write_all(b"GET /m.wasm HTTP/1.1\r\nHost: x\r\n\r\n").unwrap();
        let mut response = Vec::new();
        std::io::Read::read_to_end(&mut stream, &mut response).unwrap();
        let text = String::from_utf8_lossy(&response);
        assert!(text.starts_with("HTTP/1.1 200 OK"), "{text}");
        assert!(text.contains("Content-Type: application/wasm"));
        assert!(text.contains("Cache-Control: no-store"));
        assert!(response.ends_with(b"\0asm\x01\0\0\0"));
        std::fs::remove_dir_all(dir).unwrap();
    }
}
