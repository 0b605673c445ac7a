//! Tracks: the sets of keypoints, one per image at most, that show the same
//! scene point, found by union-find over the verified matches of all pairs.
//! A chain of matches can link two keypoints of one image (a repeated
//! texture, one wrong match); such a track has no single 3D point, so
//! links that would create one are refused. Pairs with more verified
//! matches are linked first, so a refused link is the weakest evidence and
//! the conflicting track is split there.

use std::collections::BTreeMap;

use crate::geometry::reconstruction::ImageId;
use crate::geometry::TrackElement;

/// The verified (inlier) matches of one image pair: keypoint indices.
#[derive(Debug, Clone, PartialEq)]
pub struct ImagePairMatches {
    pub image_id1: ImageId,
    pub image_id2: ImageId,
    pub matches: Vec<(u32, u32)>,
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrackReport {
    pub num_tracks: usize,
    /// Links refused because they would put two keypoints of one image in a track.
    pub num_conflicting_links: usize,
    /// Tracks dropped for being shorter than the minimum length.
    pub num_short_tracks: usize,
}

/// All tracks and, for every keypoint in one, which track holds it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Tracks {
    /// Each track sorted by image id; no image appears twice.
    pub tracks: Vec<Vec<TrackElement>>,
    pub track_of: BTreeMap<(ImageId, u32), usize>,
}

impl Tracks {
    pub fn track_of(&self, image_id: ImageId, point2d_idx: u32) -> Option<usize> {
        self.track_of.get(&(image_id, point2d_idx)).copied()
    }
}

struct UnionFind {
    parent: Vec<usize>,
    /// For each root: the images its set holds, sorted.
    images: Vec<Vec<ImageId>>,
}

impl UnionFind {
    fn find(&mut self, mut x: usize) -> usize {
        while self.parent[x] != x {
            self.parent[x] = self.parent[self.parent[x]];
            x = self.parent[x];
        }
        x
    }

    /// Joins the sets of `a` and `b` unless they share an image. `None` when
    /// already joined, `Some(false)` when refused.
    fn union(&mut self, a: usize, b: usize) -> Option<bool> {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra == rb {
            return None;
        }
        let (big, small) = if self.images[ra].len() >= self.images[rb].len() { (ra, rb) } else { (rb, ra) };
        if self.images[small].iter().any(|id| self.images[big].binary_search(id).is_ok()) {
            return Some(false);
        }
        let moved = std::mem::take(&mut self.images[small]);
        for id in moved {
            if let Err(pos) = self.images[big].binary_search(&id) {
                self.images[big].insert(pos, id);
            }
        }
        self.parent[small] = big;
        Some(true)
    }
}

/// Builds tracks from verified pair matches; tracks with fewer than
/// `min_track_length` elements are dropped. Deterministic: the order of
/// the result depends only on the input.
pub fn build_tracks(pairs: &[ImagePairMatches], min_track_length: usize) -> (Tracks, TrackReport) {
    let mut node_of: BTreeMap<(ImageId, u32), usize> = BTreeMap::new();
    let mut nodes: Vec<(ImageId, u32)> = Vec::new();
    let mut node = |key: (ImageId, u32), nodes: &mut Vec<(ImageId, u32)>| {
        *node_of.entry(key).or_insert_with(|| {
            nodes.push(key);
            nodes.len() - 1
        })
    };
    let mut edges = Vec::new();
    let mut order: Vec<usize> = (0..pairs.len()).collect();
    // Strongest pairs first; ties by input order.
    order.sort_by_key(|&i| std::cmp::Reverse(pairs[i].matches.len()));
    for &i in &order {
        let pair = &pairs[i];
        if pair.image_id1 == pair.image_id2 {
            continue;
        }
        for &(a, b) in &pair.matches {
            let na = node((pair.image_id1, a), &mut nodes);
            let nb = node((pair.image_id2, b), &mut nodes);
            edges.push((na, nb));
        }
    }
    let mut uf =
        UnionFind { parent: (0..nodes.len()).collect(), images: nodes.iter().map(|(id, _)| vec![*id]).collect() };
    let mut report = TrackReport::default();
    for (a, b) in edges {
        if uf.union(a, b) == Some(false) {
            report.num_conflicting_links += 1;
        }
    }
    let mut by_root: BTreeMap<usize, Vec<TrackElement>> = BTreeMap::new();
    for (i, (image_id, point2d_idx)) in nodes.iter().enumerate() {
        let root = uf.find(i);
        by_root.entry(root).or_default().push(TrackElement { image_id: *image_id, point2d_idx: *point2d_idx });
    }
    let mut tracks = Tracks::default();
    let mut grouped: Vec<Vec<TrackElement>> = by_root.into_values().collect();
    for track in grouped.iter_mut() {
        track.sort_by_key(|el| (el.image_id, el.point2d_idx));
    }
    // Order tracks by their first element so the result does not depend on node numbering.
    grouped.sort_by_key(|t| t.first().map(|el| (el.image_id, el.point2d_idx)));
    for track in grouped {
        if track.len() < min_track_length.max(2) {
            report.num_short_tracks += 1;
            continue;
        }
        let index = tracks.tracks.len();
        for el in &track {
            tracks.track_of.insert((el.image_id, el.point2d_idx), index);
        }
        tracks.tracks.push(track);
    }
    report.num_tracks = tracks.tracks.len();
    (tracks, report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::scene::{synthetic_scene, SyntheticSceneOptions};

    fn pair(a: ImageId, b: ImageId, matches: &[(u32, u32)]) -> ImagePairMatches {
        ImagePairMatches { image_id1: a, image_id2: b, matches: matches.to_vec() }
    }

    #[test]
    fn chains_of_matches_become_one_track() {
        let pairs = [pair(1, 2, &[(0, 5), (1, 6)]), pair(2, 3, &[(5, 9)]), pair(1, 3, &[(0, 9)])];
        let (tracks, report) = build_tracks(&pairs, 2);
        assert_eq!(report.num_conflicting_links, 0);
        assert_eq!(tracks.tracks.len(), 2);
        let t = tracks.track_of(1, 0).unwrap();
        assert_eq!(tracks.tracks[t].len(), 3);
        assert_eq!(tracks.track_of(3, 9), Some(t));
        assert_eq!(tracks.tracks[tracks.track_of(1, 1).unwrap()].len(), 2);
    }

    #[test]
    fn a_track_never_holds_two_keypoints_of_one_image() {
        // 1:0 - 2:0 - 3:0 - 1:7 would put keypoints 0 and 7 of image 1 in one
        // track; the weakest link (the pair with fewest matches) is refused.
        let pairs = [pair(1, 2, &[(0, 0), (1, 1), (2, 2)]), pair(2, 3, &[(0, 0), (1, 1)]), pair(3, 1, &[(0, 7)])];
        let (tracks, report) = build_tracks(&pairs, 2);
        assert_eq!(report.num_conflicting_links, 1);
        for track in &tracks.tracks {
            let mut images: Vec<ImageId> = track.iter().map(|el| el.image_id).collect();
            images.dedup();
            assert_eq!(images.len(), track.len(), "{track:?}");
        }
        assert_eq!(tracks.tracks[tracks.track_of(1, 0).unwrap()].len(), 3);
        assert_eq!(tracks.track_of(1, 7), None, "1:7 is alone after the split and shorter than 2");
        assert_eq!(report.num_short_tracks, 1);
    }

    #[test]
    fn synthetic_tracks_recover_the_true_tracks_despite_wrong_matches() {
        let scene = synthetic_scene(&SyntheticSceneOptions { num_images: 6, ..Default::default() }).unwrap();
        // All true matches between every pair, plus a few wrong links.
        let truth = &scene.truth;
        let mut pairs = Vec::new();
        let ids: Vec<ImageId> = truth.images.keys().copied().collect();
        for (i, &a) in ids.iter().enumerate() {
            for &b in &ids[i + 1..] {
                let mut matches = Vec::new();
                for point in truth.points3d.values() {
                    let ea = point.track.iter().find(|el| el.image_id == a);
                    let eb = point.track.iter().find(|el| el.image_id == b);
                    if let (Some(ea), Some(eb)) = (ea, eb) {
                        matches.push((ea.point2d_idx, eb.point2d_idx));
                    }
                }
                // One wrong match per pair: keypoint 0 of a to keypoint 1 of b.
                matches.push((0, 1));
                pairs.push(pair(a, b, &matches));
            }
        }
        let (tracks, report) = build_tracks(&pairs, 2);
        assert!(report.num_conflicting_links > 0);
        let mut exact = 0;
        for point in truth.points3d.values() {
            let mut expected = point.track.clone();
            expected.sort_by_key(|el| el.image_id);
            if let Some(t) = tracks.track_of(expected[0].image_id, expected[0].point2d_idx) {
                exact += usize::from(tracks.tracks[t] == expected);
            }
        }
        // Wrong links touch only keypoints 0 and 1 of each image (a handful of tracks).
        assert!(exact + 2 * ids.len() >= truth.points3d.len(), "{exact} of {} tracks exact", truth.points3d.len());
        for track in &tracks.tracks {
            let mut images: Vec<ImageId> = track.iter().map(|el| el.image_id).collect();
            images.dedup();
            assert_eq!(images.len(), track.len());
        }
    }
}
