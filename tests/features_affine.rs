//! SIFT quality on real ground truth: the Oxford affine sets (graffiti:
//! viewpoint change; boat: zoom and rotation), with homographies from
//! image 1 to images 2..6. For each pair we measure repeatability and the
//! number of correct matches within 3 px, print them, and bound the pairs
//! a SIFT of Lowe's quality must get.
#![cfg(not(target_arch = "wasm32"))]

use std::path::PathBuf;

use instant3d::features::evaluation::{parse_homography, score_pair, Homography};
use instant3d::features::{detect_and_describe, match_descriptors, MatchOptions, SiftFeatures, SiftOptions};

/// A match (or a repeated keypoint) is correct within this many pixels of
/// where the homography puts it (the protocol of Mikolajczyk et al.).
const TOLERANCE_PX: f64 = 3.0;

fn data_dir(set: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data").join(set);
    assert!(dir.is_dir(), "missing test data {}: these tests read ../shared/data beside the repository", dir.display());
    dir
}

/// Grey pixels in [0, 1] of a PNG or PGM, through the crate's own intake.
fn load_grey(path: &PathBuf) -> (usize, usize, Vec<f32>) {
    let bytes = std::fs::read(path).unwrap_or_else(|err| panic!("reading {}: {err}", path.display()));
    let decoded = instant3d::io::image::decode(&path.display().to_string(), &bytes).unwrap();
    let grey = instant3d::io::image::grey_from_rgba(&decoded);
    (grey.width as usize, grey.height as usize, grey.pixels)
}

fn load_homography(path: &PathBuf) -> Homography {
    let text = std::fs::read_to_string(path).unwrap_or_else(|err| panic!("reading {}: {err}", path.display()));
    parse_homography(&text).unwrap_or_else(|| panic!("{} is not a 3x3 homography", path.display()))
}

fn positions(features: &SiftFeatures) -> Vec<(f32, f32)> {
    features.keypoints.iter().map(|k| (k.x, k.y)).collect()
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
        let matches = match_descriptors(&first.descriptors, &other.descriptors, &MatchOptions::default());
        let s = score_pair(&positions(&first), &positions(&other), &matches, &h, (wk as u32, hk as u32), TOLERANCE_PX);
        println!(
            "{set} 1->{k}: {} / {} keypoints, repeatability {:.1} %, {} correct of {} matches ({:.1} %)",
            first.len(),
            other.len(),
            100.0 * s.repeatability,
            s.correct_matches,
            s.matches,
            100.0 * s.correct_matches as f64 / s.matches.max(1) as f64
        );
        correct.push(s.correct_matches);
    }
    correct
}

#[test]
fn graffiti_viewpoint_change() {
    let correct = run_set("affine-graf", "png", &[2, 3, 4]);
    // Pairs 1->2 and 1->3 (20 and 30 degrees of viewpoint change) are
    // routine for SIFT; 1->4 (40 degrees) is where it starts to fail.
    assert!(correct[0] >= 1300, "graffiti 1->2: {} correct matches", correct[0]);
    assert!(correct[1] >= 500, "graffiti 1->3: {} correct matches", correct[1]);
}

#[test]
fn boat_zoom_and_rotation() {
    let correct = run_set("affine-boat", "pgm", &[2, 3, 4]);
    assert!(correct[0] >= 1250, "boat 1->2: {} correct matches", correct[0]);
    assert!(correct[1] >= 950, "boat 1->3: {} correct matches", correct[1]);
}

#[test]
fn retrieval_keeps_graffiti_and_boat_apart() {
    use instant3d::features::pairs::{select_pairs, PairStrategy, RetrievalOptions};
    let options = SiftOptions { max_features: 1000, upsample_first_octave: false, ..Default::default() };
    let mut descriptors = Vec::new();
    for (set, extension) in [("affine-graf", "png"), ("affine-boat", "pgm")] {
        let dir = data_dir(set);
        for k in 1..=6 {
            let (w, h, pixels) = load_grey(&dir.join(format!("img{k}.{extension}")));
            descriptors.push(detect_and_describe(w, h, &pixels, &options).unwrap().descriptors);
        }
    }
    let views: Vec<&[u8]> = descriptors.iter().map(|d| d.as_slice()).collect();
    // Three neighbours each: with four, graffiti 6 (60 degrees of viewpoint
    // change) ranked boat 6 among its own set (seen once).
    let pairs = select_pairs(&PairStrategy::Retrieval { neighbours: 3 }, &views, &RetrievalOptions::default());
    let crossing: Vec<_> = pairs.iter().filter(|(a, b)| (a / 6) != (b / 6)).collect();
    println!("retrieval: {} pairs, {} across the two scenes", pairs.len(), crossing.len());
    assert!(crossing.is_empty(), "shortlisted pairs across scenes: {crossing:?}");
    assert!(pairs.len() >= 12 * 3 / 2, "{} pairs", pairs.len());
}

/// `instant3d match` writes keypoints in pixels of the original images:
/// score its JSON with the Oxford homography applied straight to those
/// numbers, at full size and with the intake downscaling to half size
/// (where a forgotten rescale would put every match 2x off).
#[test]
fn match_command_output_scores_against_the_graffiti_homography() {
    use instant3d::io::json::Json;
    let dir = data_dir("affine-graf");
    let h = load_homography(&dir.join("H1to2p"));
    let out_dir = std::env::temp_dir().join(format!("instant3d-match-{}", std::process::id()));
    std::fs::create_dir_all(&out_dir).unwrap();
    for (max_side, min_correct) in [("1600", 600usize), ("400", 400)] {
        let out = out_dir.join(format!("graf-{max_side}.json"));
        let args: Vec<String> = ["instant3d".to_string(), "match".to_string()]
            .into_iter()
            .chain([dir.join("img1.png").display().to_string(), dir.join("img2.png").display().to_string()])
            .chain(
                ["--json", out.to_str().unwrap(), "--max-image-size", max_side, "--max-features", "1500"]
                    .map(String::from),
            )
            .collect();
        let summary = instant3d::cli::run_from(args).unwrap();
        let json = Json::parse(&std::fs::read_to_string(&out).unwrap()).unwrap();
        let number = |v: &Json| v.as_f64().expect("a number");
        for side in ["image_a", "image_b"] {
            let size = json.get(side).unwrap();
            assert_eq!(
                (number(size.get("width").unwrap()), number(size.get("height").unwrap())),
                (800.0, 640.0),
                "{side} at {max_side}"
            );
        }
        let points = |key: &str| -> Vec<(f64, f64)> {
            json.get(key)
                .unwrap()
                .as_array()
                .unwrap()
                .iter()
                .map(|p| (number(&p.as_array().unwrap()[0]), number(&p.as_array().unwrap()[1])))
                .collect()
        };
        let (a, b) = (points("keypoints_a"), points("keypoints_b"));
        let matches: Vec<(usize, usize)> = json
            .get("matches")
            .unwrap()
            .as_array()
            .unwrap()
            .iter()
            .map(|m| (number(&m.as_array().unwrap()[0]) as usize, number(&m.as_array().unwrap()[1]) as usize))
            .collect();
        let correct = matches
            .iter()
            .filter(|&&(i, j)| {
                let (x, y) = a[i];
                let w = h[2][0] * x + h[2][1] * y + h[2][2];
                let (u, v) = ((h[0][0] * x + h[0][1] * y + h[0][2]) / w, (h[1][0] * x + h[1][1] * y + h[1][2]) / w);
                (u - b[j].0).hypot(v - b[j].1) <= TOLERANCE_PX
            })
            .count();
        println!(
            "match --max-image-size {max_side}: {summary}; {correct} of {} matches within {TOLERANCE_PX} px",
            matches.len()
        );
        assert!(
            correct >= min_correct && correct as f64 >= 0.8 * matches.len() as f64,
            "{correct} of {} correct at {max_side}",
            matches.len()
        );
    }
    let _ = std::fs::remove_dir_all(&out_dir);
}
