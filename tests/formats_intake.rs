//! Image intake on real files from ../shared/data: a phone JPEG (portrait,
//! no EXIF), an 8-bit RGB PNG, an RGBA PNG and a PGM with a comment line,
//! with a broken file among them that is reported by name while the others
//! go on. A missing dataset fails the test, naming the path.

use std::path::PathBuf;

use instant3d::io::exif::FocalSource;
use instant3d::io::image::{intake, IntakeOptions};

fn data_file(relative: &str) -> (String, Vec<u8>) {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data").join(relative);
    let bytes = std::fs::read(&path).unwrap_or_else(|e| {
        panic!(
            "test data missing: {} ({e}); the real datasets live in ../shared/data beside the project",
            path.display()
        )
    });
    (relative.to_string(), bytes)
}

#[test]
fn real_photos_come_in_at_working_size_and_a_broken_one_is_named() {
    let mut files = vec![
        data_file("fox/images/0001.jpg"),
        data_file("temple-ring/templeR0001.png"),
        data_file("lego-400/train/r_0.png"),
        data_file("affine-boat/img1.pgm"),
    ];
    let (_, fox) = &files[0];
    files.insert(1, ("fox-cut.jpg".to_string(), fox[..fox.len() / 3].to_vec()));
    let options = IntakeOptions::default();
    let results: Vec<_> = files.iter().map(|(name, bytes)| intake(name, bytes, &options)).collect();

    let err = results[1].as_ref().unwrap_err();
    assert_eq!(err.kind(), "corrupt-file");
    assert!(err.to_string().starts_with("fox-cut.jpg:"), "{err}");

    let fox = results[0].as_ref().unwrap();
    assert_eq!((fox.original_width, fox.original_height), (1080, 1920));
    assert_eq!((fox.rgba.width, fox.rgba.height), (900, 1600));
    assert_eq!(fox.focal.source, FocalSource::Prior, "the fox JPEGs carry no EXIF");
    assert!((fox.focal.focal_px - 1.2 * 1600.0).abs() < 1e-9);
    assert_eq!(fox.grey.pixels.len(), 900 * 1600);

    let temple = results[2].as_ref().unwrap();
    assert_eq!((temple.rgba.width, temple.rgba.height, temple.scale), (640, 480, 1.0));
    let lego = results[3].as_ref().unwrap();
    assert_eq!((lego.rgba.width, lego.rgba.height), (400, 400));
    assert_eq!(lego.rgba.rgba[3], 0, "lego's corner is transparent and stays so");
    let boat = results[4].as_ref().unwrap();
    assert_eq!((boat.rgba.width, boat.rgba.height), (850, 680));
    let px = &boat.rgba.rgba[4 * 1000..4 * 1000 + 3];
    assert!(px[0] == px[1] && px[1] == px[2], "grey PGM decodes to equal channels");
    for image in [fox, temple, lego, boat] {
        assert!(image.grey.pixels.iter().all(|v| (0.0..=1.0).contains(v)));
    }
}
