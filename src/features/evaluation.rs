//! Scoring features against a known homography, as in Mikolajczyk et al.
//! (IJCV 2005): repeatability of keypoint positions and the number of
//! matches that land within a pixel tolerance of where the homography puts
//! them. Used by the tests on the Oxford sets and by `cargo xtask bench features`.

/// 3x3 homography mapping pixel indices of image A to image B (`x_b ~ H x_a`),
/// the convention of the Oxford files.
pub type Homography = [[f64; 3]; 3];

/// Maps a keypoint position (pixel centres at +0.5) through `h`.
pub fn map_point(h: &Homography, x: f32, y: f32) -> (f64, f64) {
    let (x, y) = (x as f64 - 0.5, y as f64 - 0.5);
    let w = h[2][0] * x + h[2][1] * y + h[2][2];
    ((h[0][0] * x + h[0][1] * y + h[0][2]) / w + 0.5, (h[1][0] * x + h[1][1] * y + h[1][2]) / w + 0.5)
}

/// Reads an Oxford homography file: nine numbers, row by row.
pub fn parse_homography(text: &str) -> Option<Homography> {
    let v: Vec<f64> = text.split_whitespace().map(|t| t.parse().ok()).collect::<Option<_>>()?;
    (v.len() == 9).then(|| [[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], v[8]]])
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairScore {
    /// Of A's keypoints that map inside B, the fraction with a B keypoint within the tolerance.
    pub repeatability: f64,
    pub correct_matches: usize,
    pub matches: usize,
}

/// Scores matches between keypoint positions `a` and `b` (image B is `size_b`).
pub fn score_pair(
    a: &[(f32, f32)],
    b: &[(f32, f32)],
    matches: &[(u32, u32)],
    h: &Homography,
    size_b: (u32, u32),
    tolerance_px: f64,
) -> PairScore {
    let inside = |(x, y): (f64, f64)| x >= 0.0 && y >= 0.0 && x < size_b.0 as f64 && y < size_b.1 as f64;
    let near = |(x, y): (f64, f64), (bx, by): (f32, f32)| (bx as f64 - x).hypot(by as f64 - y) <= tolerance_px;
    let (mut visible, mut repeated) = (0usize, 0usize);
    for &(x, y) in a {
        let mapped = map_point(h, x, y);
        if inside(mapped) {
            visible += 1;
            if b.iter().any(|&kb| near(mapped, kb)) {
                repeated += 1;
            }
        }
    }
    let correct_matches =
        matches.iter().filter(|(i, j)| near(map_point(h, a[*i as usize].0, a[*i as usize].1), b[*j as usize])).count();
    PairScore { repeatability: repeated as f64 / visible.max(1) as f64, correct_matches, matches: matches.len() }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_shift_homography_scores_shifted_points_as_correct() {
        let h = parse_homography("1 0 10\n0 1 -5\n0 0 1").unwrap();
        assert_eq!(map_point(&h, 0.5, 5.5), (10.5, 0.5));
        let a = [(0.5, 5.5), (20.0, 20.0)];
        let b = [(10.6, 0.4), (100.0, 100.0)];
        let score = score_pair(&a, &b, &[(0, 0), (1, 1)], &h, (200, 200), 3.0);
        assert_eq!((score.correct_matches, score.matches), (1, 2));
        assert!((score.repeatability - 0.5).abs() < 1e-12);
        assert!(parse_homography("1 2 3").is_none());
    }
}
