//! The photos phones make: a JPEG with an iPhone's EXIF (made here: a
//! textured raster, tags written by exiftool) turned into a HEIC
//! (heif-enc), an AVIF (avifenc) and a WebP (cwebp -metadata exif) by the
//! Debian tools `cargo xtask setup` installs. Their pixels are decoded by
//! the tools' own decoders (as the browser would: heif-convert, avifdec)
//! or by the core (WebP), and the focal length from each container's EXIF
//! must be within 1 % of the JPEG path's, from the 35 mm equivalent, with
//! the make, model and orientation read.

use std::path::{Path, PathBuf};
use std::process::Command;

use instant3d::io::containers::exif_block;
use instant3d::io::exif::{parse_exif, FocalSource};
use instant3d::io::image::{decode, intake, intake_browser_decoded, IntakeImage, IntakeOptions};

const WIDTH: u32 = 1200;
const HEIGHT: u32 = 900;

fn tool(name: &str) -> PathBuf {
    for dir in ["/usr/bin", "/usr/local/bin", "/bin"] {
        let path = Path::new(dir).join(name);
        if path.is_file() {
            return path;
        }
    }
    panic!("{name} is not installed: run `cargo xtask setup` (Debian packages libheif-examples, libavif-bin, webp, libimage-exiftool-perl)");
}

fn run(name: &str, args: &[&str]) {
    let out = Command::new(tool(name)).args(args).output().unwrap_or_else(|e| panic!("{name}: {e}"));
    assert!(
        out.status.success(),
        "{name} {args:?} failed: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A scratch folder of this test's own under target/.
fn scratch() -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("formats_phone_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A phone-style JPEG: texture enough for an encoder to keep, EXIF as an
/// iPhone 12's main camera writes it (4.2 mm, 26 mm equivalent, turned a
/// quarter: Orientation 6).
fn phone_jpeg(dir: &Path) -> PathBuf {
    let raster = image::RgbImage::from_fn(WIDTH, HEIGHT, |x, y| {
        let checker = ((x / 40 + y / 40) % 2) as u8 * 90;
        image::Rgb([(x * 255 / WIDTH) as u8 ^ checker, (y * 255 / HEIGHT) as u8, ((x * y) % 251) as u8])
    });
    let path = dir.join("phone.jpg");
    raster.save_with_format(&path, image::ImageFormat::Jpeg).unwrap();
    let p = path.to_str().unwrap();
    run(
        "exiftool",
        &[
            "-q",
            "-overwrite_original",
            "-n",
            "-Make=Apple",
            "-Model=iPhone 12",
            "-Orientation=6",
            "-FocalLength=4.2",
            "-FocalLengthIn35mmFormat=26",
            &format!("-ExifImageWidth={WIDTH}"),
            &format!("-ExifImageHeight={HEIGHT}"),
            p,
        ],
    );
    path
}

fn close(a: &IntakeImage, jpeg: &IntakeImage, what: &str) {
    assert_eq!(a.focal.source, FocalSource::Equivalent35mm, "{what}: the focal comes from the EXIF, not the prior");
    let rel = (a.focal.focal_px / jpeg.focal.focal_px - 1.0).abs();
    assert!(
        rel < 0.01,
        "{what}: focal {:.1} px against the JPEG's {:.1} px ({:.2} %)",
        a.focal.focal_px,
        jpeg.focal.focal_px,
        rel * 100.0
    );
    let exif = a.exif.as_ref().unwrap();
    assert_eq!((exif.make.as_deref(), exif.model.as_deref()), (Some("Apple"), Some("iPhone 12")), "{what}");
}

#[test]
fn heic_avif_and_webp_from_a_phone_jpeg_keep_its_focal_length() {
    let dir = scratch();
    let jpeg_path = phone_jpeg(&dir);
    let options = IntakeOptions::default();
    let jpeg = intake("phone.jpg", &std::fs::read(&jpeg_path).unwrap(), &options).unwrap();
    // The JPEG path itself: 26 mm over the 1500 px diagonal, upright after the quarter turn.
    assert_eq!(jpeg.focal.source, FocalSource::Equivalent35mm);
    assert!((jpeg.focal.focal_px - 26.0 * 1500.0 / 43.266_615).abs() < 0.5, "{}", jpeg.focal.focal_px);
    assert_eq!((jpeg.rgba.width, jpeg.rgba.height), (HEIGHT, WIDTH));
    let j = jpeg_path.to_str().unwrap();

    // HEIC, decoded by libheif as Safari would, EXIF from the container.
    let heic = dir.join("phone.heic");
    run("heif-enc", &["-q", "85", j, "-o", heic.to_str().unwrap()]);
    let heic_png = dir.join("heic.png");
    run("heif-convert", &[heic.to_str().unwrap(), heic_png.to_str().unwrap()]);
    let heic_bytes = std::fs::read(&heic).unwrap();
    let tags = parse_exif(&exif_block(&heic_bytes).expect("the HEIC's Exif item")).unwrap();
    assert_eq!(tags.orientation, Some(6));
    let pixels = decode("heic.png", &std::fs::read(&heic_png).unwrap()).unwrap();
    close(&intake_browser_decoded("phone.heic", pixels, &heic_bytes, &options).unwrap(), &jpeg, "HEIC");

    // AVIF, decoded by libavif as Chromium would.
    let avif = dir.join("phone.avif");
    run("avifenc", &["-s", "10", j, avif.to_str().unwrap()]);
    let avif_png = dir.join("avif.png");
    run("avifdec", &[avif.to_str().unwrap(), avif_png.to_str().unwrap()]);
    let avif_bytes = std::fs::read(&avif).unwrap();
    assert_eq!(parse_exif(&exif_block(&avif_bytes).expect("the AVIF's Exif item")).unwrap().orientation, Some(6));
    let pixels = decode("avif.png", &std::fs::read(&avif_png).unwrap()).unwrap();
    close(&intake_browser_decoded("phone.avif", pixels, &avif_bytes, &options).unwrap(), &jpeg, "AVIF");

    // WebP: the core decodes it (as the CLI does) and applies the orientation.
    let webp = dir.join("phone.webp");
    run("cwebp", &["-quiet", "-q", "85", "-metadata", "exif", j, "-o", webp.to_str().unwrap()]);
    let webp_bytes = std::fs::read(&webp).unwrap();
    assert_eq!(parse_exif(&exif_block(&webp_bytes).expect("the WebP's EXIF chunk")).unwrap().orientation, Some(6));
    let core = intake("phone.webp", &webp_bytes, &options).unwrap();
    close(&core, &jpeg, "WebP decoded by the core");
    assert_eq!((core.rgba.width, core.rgba.height), (HEIGHT, WIDTH), "the WebP's orientation is applied");
    // Its pixels are the JPEG's, turned the same way: far closer to them
    // than to the JPEG's turned half round (a lossy re-encode of a busy raster differs some).
    let mean_diff =
        |a: &[u8], b: &[u8]| a.iter().zip(b).map(|(a, b)| (*a as f64 - *b as f64).abs()).sum::<f64>() / a.len() as f64;
    let turned: Vec<u8> = jpeg.rgba.rgba.chunks(4).rev().flatten().copied().collect();
    let (same, wrong) = (mean_diff(&core.rgba.rgba, &jpeg.rgba.rgba), mean_diff(&core.rgba.rgba, &turned));
    assert!(
        same < 0.5 * wrong && same < 20.0,
        "mean WebP-JPEG difference {same:.1} levels, {wrong:.1} against the JPEG turned half round"
    );
    // And the browser-decoded route for WebP gives the same focal.
    let upright = decode("phone.webp", &webp_bytes).unwrap();
    close(
        &intake_browser_decoded("phone.webp", upright, &webp_bytes, &options).unwrap(),
        &jpeg,
        "WebP from the browser",
    );
    let _ = std::fs::remove_dir_all(&dir);
}
