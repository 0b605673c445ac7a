//! SIFT quality on real ground truth: the Oxford affine sets (graffiti:
//! viewpoint change; boat: zoom and rotation), with homographies from
//! image 1 to images 2..6. For each pair we measure repeatability and the
//! number of correct matches within 3 px, print them, and bound the pairs
//! a SIFT of Lowe's quality must get.
#![cfg(not(target_arch = "wasm32"))]

use std::path::PathBuf;

use instant3d::features::{detect_and_describe, match_descriptors, MatchOptions, SiftFeatures, SiftOptions};

/// A match (or a repeated keypoint) is correct within this many pixels of
/// where the homography puts it (the protocol of Mikolajczyk et al.).
const TOLERANCE_PX: f64 = 3.0;

fn data_dir(set: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data").join(set);
    assert!(dir.is_dir(), "missing test data {}: these tests read ../shared/data beside the repository", dir.display());
    dir
}

/// Grey pixels in [0, 1] of a PNG or binary PGM.
fn load_grey(path: &PathBuf) -> (usize, usize, Vec<f32>) {
    let bytes = std::fs::read(path).unwrap_or_else(|err| panic!("reading {}: {err}", path.display()));
    if bytes.starts_with(b"P5") {
        // Header: P5, width, height, maxval, separated by whitespace and # comments.
        let mut fields = Vec::new();
        let mut i = 2;
        while fields.len() < 3 {
            while bytes[i].is_ascii_whitespace() {
                i += 1;
            }
            if bytes[i] == b'#' {
                while bytes[i] != b'\n' {
                    i += 1;
                }
                continue;
            }
            let start = i;
            while !bytes[i].is_ascii_whitespace() {
                i += 1;
            }
            fields.push(std::str::from_utf8(&bytes[start..i]).unwrap().parse::<usize>().unwrap());
        }
        let (w, h, max) = (fields[0], fields[1], fields[2] as f32);
        let pixels = bytes[i + 1..i + 1 + w * h].iter().map(|&v| v as f32 / max).collect();
        return (w, h, pixels);
    }
    let decoded = instant3d::io::image::decode(&path.display().to_string(), &bytes).unwrap();
    let grey = instant3d::gpu::grey::rgba_to_grey_cpu(&decoded.rgba);
    (decoded.width as usize, decoded.height as usize, grey)
}

fn load_homography(path: &PathBuf) -> [[f64; 3]; 3] {
    let text = std::fs::read_to_string(path).unwrap_or_else(|err| panic!("reading {}: {err}", path.display()));
    let v: Vec<f64> = text.split_whitespace().map(|t| t.parse().unwrap()).collect();
    [[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], v[8]]]
}

/// Maps a keypoint (pixel centres at +0.5) through H, which works on pixel indices.
fn map(h: &[[f64; 3]; 3], x: f32, y: f32) -> (f64, f64) {
    let (x, y) = (x as f64 - 0.5, y as f64 - 0.5);
    let w = h[2][0] * x + h[2][1] * y + h[2][2];
    ((h[0][0] * x + h[0][1] * y + h[0][2]) / w + 0.5, (h[1][0] * x + h[1][1] * y + h[1][2]) / w + 0.5)
}

struct PairScore {
    repeatability: f64,
    correct: usize,
    matches: usize,
}

fn score(a: &SiftFeatures, b: &SiftFeatures, h: &[[f64; 3]; 3], size_b: (usize, usize)) -> PairScore {
    let mut visible = 0;
    let mut repeated = 0;
    for ka in &a.keypoints {
        let (x, y) = map(h, ka.x, ka.y);
        if x < 0.0 || y < 0.0 || x >= size_b.0 as f64 || y >= size_b.1 as f64 {
            continue;
        }
        visible += 1;
        if b.keypoints.iter().any(|kb| (kb.x as f64 - x).hypot(kb.y as f64 - y) <= TOLERANCE_PX) {
            repeated += 1;
        }
    }
    let matches = match_descriptors(&a.descriptors, &b.descriptors, &MatchOptions::default());
    let correct = matches
        .iter()
        .filter(|(i, j)| {
            let (ka, kb) = (a.keypoints[*i as usize], b.keypoints[*j as usize]);
            let (x, y) = map(h, ka.x, ka.y);
            (kb.x as f64 - x).hypot(kb.y as f64 - y) <= TOLERANCE_PX
        })
        .count();
    PairScore { repeatability: repeated as f64 / visible.max(1) as f64, correct, matches: matches.len() }
}

/// Scores pairs 1->k of a set, printing a table; returns correct matches per pair.
fn run_set(set: &str, extension: &str, pairs: &[usize]) -> Vec<usize> {
    let dir = data_dir(set);
    // 4096 keeps the exhaustive matcher quick in the test profile; the
    // benchmark runs the full 8192.
    let options = SiftOptions { max_features: 4096, ..Default::default() };
    let (w1, h1, p1) = load_grey(&dir.join(format!("img1.{extension}")));
    let first = detect_and_describe(w1, h1, &p1, &options).unwrap();
    let mut correct = Vec::new();
    for &k in pairs {
        let (wk, hk, pk) = load_grey(&dir.join(format!("img{k}.{extension}")));
        let other = detect_and_describe(wk, hk, &pk, &options).unwrap();
        let h = load_homography(&dir.join(format!("H1to{k}p")));
        let s = score(&first, &other, &h, (wk, hk));
        println!(
            "{set} 1->{k}: {} / {} keypoints, repeatability {:.1} %, {} correct of {} matches ({:.1} %)",
            first.len(),
            other.len(),
            100.0 * s.repeatability,
            s.correct,
            s.matches,
            100.0 * s.correct as f64 / s.matches.max(1) as f64
        );
        correct.push(s.correct);
    }
    correct
}

#[test]
fn graffiti_viewpoint_change() {
    let correct = run_set("affine-graf", "png", &[2, 3, 4]);
    // Pairs 1->2 and 1->3 (20 and 30 degrees of viewpoint change) are
    // routine for SIFT; 1->4 (40 degrees) is where it starts to fail.
    assert!(correct[0] >= 1000, "graffiti 1->2: {} correct matches", correct[0]);
    assert!(correct[1] >= 400, "graffiti 1->3: {} correct matches", correct[1]);
}

#[test]
fn boat_zoom_and_rotation() {
    let correct = run_set("affine-boat", "pgm", &[2, 3, 4]);
    assert!(correct[0] >= 900, "boat 1->2: {} correct matches", correct[0]);
    assert!(correct[1] >= 700, "boat 1->3: {} correct matches", correct[1]);
}
