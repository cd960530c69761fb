//! The monocular initial phase's check: corners of the previous tracked frame, with the map's
//! rendered depth, followed into the new frame by Lucas-Kanade and compared with where the
//! tracked pose puts them.

use super::lk::{FORWARD_BACKWARD_PX, Pyramid, corners, lk_track};
use motiongs_core::GrayImage;
use glam::{DVec2, DVec3};
use motiongs_core::{Intrinsics, Se3};

/// Corner tracks from the previous tracked frame: the check of a young monocular map's poses.
/// Such a map can lose the camera (a cut, fast motion, a map that has not converged) without
/// its photometric loss standing out; the image motion of corners says where the camera went
/// independently of the map's appearance. After a tracked frame its corners get the map's
/// rendered depth ([`FrameTracks::anchor`]); the next frame follows them by Lucas-Kanade
/// (forward-backward checked, [`FrameTracks::follow`]), and [`FrameTracks::check`] compares
/// the 2D-3D correspondences with the pose tracking found.
///
/// (A pose guess from the same correspondences, Huber-weighted Gauss-Newton, as the start of
/// every monocular pose solve collapsed the room's scale: 38.5 cm against 2.98 cm, BENCHMARKS.md;
/// corners sit on depth edges, where the rendered depth blends two surfaces.)
pub(crate) struct FrameTracks {
    anchors: Option<Anchors>,
    /// The newest frame's pyramid, from `follow` to `anchor` (its level 0 is the frame).
    current: Option<Pyramid>,
    /// `(anchor, where it was followed to)` in the newest frame.
    followed: Vec<(usize, DVec2)>,
}

/// The previous tracked frame: its pyramid, its corners and their world points (where the
/// map's depth covers them).
struct Anchors {
    pyramid: Pyramid,
    corners: Vec<(DVec2, Option<DVec3>)>,
}

/// What [`FrameTracks::check`] measured for a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct CheckCounts {
    /// Corners of the previous tracked frame.
    pub corners: usize,
    /// Of them, followed into this frame.
    pub followed: usize,
    /// Of those, with a world point (the map covered them).
    pub compared: usize,
    /// Of those, projected by the tracked pose within [`CHECK_REPROJECTION_FRACTION`] of the
    /// image width of where they were followed to.
    pub consistent: usize,
}

/// A followed corner agrees with a pose when its projection lies within this fraction of the
/// image width (6.4 px at 320x240: a young map's depth is coarse, a lost pose is off by far
/// more).
const CHECK_REPROJECTION_FRACTION: f64 = 0.02;
/// The camera is lost when fewer than this fraction of the corners are followed...
const CHECK_MIN_FOLLOWED_FRACTION: f64 = 0.3;
/// ... or fewer than this fraction of the compared ones agree with the tracked pose.
const CHECK_MIN_CONSISTENT_FRACTION: f64 = 0.5;
/// Fewest compared corners for the consistency verdict.
const CHECK_MIN_COMPARED: usize = 20;

impl CheckCounts {
    /// Whether the counts say the camera is lost.
    pub fn lost(&self) -> bool {
        let followed_enough = self.followed as f64 >= CHECK_MIN_FOLLOWED_FRACTION * self.corners as f64;
        let consistent_enough = self.compared < CHECK_MIN_COMPARED || self.consistent as f64 >= CHECK_MIN_CONSISTENT_FRACTION * self.compared as f64;
        self.corners > 0 && !(followed_enough && consistent_enough)
    }
}

impl FrameTracks {
    pub fn new() -> Self {
        Self { anchors: None, current: None, followed: Vec::new() }
    }

    /// Follows the previous tracked frame's corners into the frame `gray`.
    pub fn follow(&mut self, gray: GrayImage) {
        let next = Pyramid::new(gray);
        self.followed.clear();
        if let Some(Anchors { pyramid: previous, corners }) = &self.anchors {
            for (a, &(p, _)) in corners.iter().enumerate() {
                let Some(q) = lk_track(previous, &next, p, p) else { continue };
                let Some(back) = lk_track(&next, previous, q, p) else { continue };
                if (back - p).length() <= FORWARD_BACKWARD_PX as f64 {
                    self.followed.push((a, q));
                }
            }
        }
        self.current = Some(next);
    }

    /// The followed corners with world points: `(point_in_world, pixel)`.
    fn correspondences(&self) -> impl Iterator<Item = (DVec3, DVec2)> + '_ {
        let corners = self.anchors.as_ref().map_or(&[][..], |a| a.corners.as_slice());
        self.followed.iter().filter_map(move |&(a, q)| corners[a].1.map(|x| (x, q)))
    }

    /// How the followed corners agree with the newest frame's pose `camera_from_world`.
    pub fn check(&self, camera_from_world: Se3, intrinsics: &Intrinsics) -> CheckCounts {
        let corners = self.anchors.as_ref().map_or(0, |a| a.corners.len());
        let threshold = CHECK_REPROJECTION_FRACTION * intrinsics.width as f64;
        let mut c = CheckCounts { corners, followed: self.followed.len(), compared: 0, consistent: 0 };
        for (x, q) in self.correspondences() {
            c.compared += 1;
            let p = camera_from_world.act(x);
            if p.z > 0.0 && (intrinsics.project(p) - q).length() <= threshold {
                c.consistent += 1;
            }
        }
        c
    }

    /// Makes the frame last given to [`FrameTracks::follow`] (tracked at `camera_from_world`)
    /// the one the next frame follows: its corners, with world points where `depth_at(u, v)`
    /// gives the map's depth.
    pub fn anchor(&mut self, camera_from_world: Se3, intrinsics: &Intrinsics, depth_at: impl Fn(usize, usize) -> Option<f64>) {
        let pyramid = self.current.take().expect("anchor follows follow");
        let world_from_camera = camera_from_world.inverse();
        let corners = corners(&pyramid.levels[0])
            .into_iter()
            .map(|p| (p, depth_at(p.x as usize, p.y as usize).map(|z| world_from_camera.act(intrinsics.unproject(p.x, p.y, z)))))
            .collect();
        self.anchors = Some(Anchors { pyramid, corners });
        self.followed.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use motiongs_core::SplitMix64;

    /// Corner tracks of a known motion: world points, where the true pose `camera_from_world`
    /// puts them (with a fifth of them moved far off as outliers).
    fn followed_scene(camera_from_world: Se3, k: &Intrinsics) -> FrameTracks {
        let mut rng = SplitMix64::new(3);
        let mut corners = Vec::new();
        let mut followed = Vec::new();
        for a in 0..200 {
            let mut u = || rng.uniform() as f64;
            let x = DVec3::new(u() * 2.0 - 1.0, u() * 1.5 - 0.75, 1.5 + u() * 2.0);
            let mut q = k.project(camera_from_world.act(x));
            if a % 5 == 0 {
                q += DVec2::new(25.0, -18.0);
            }
            corners.push((DVec2::ZERO, Some(x)));
            followed.push((a, q));
        }
        let pyramid = Pyramid::new(GrayImage::from_vec(64, 64, vec![0.0; 64 * 64]).expect("sized"));
        FrameTracks { anchors: Some(Anchors { pyramid, corners }), current: None, followed }
    }

    #[test]
    fn the_tracking_check_accepts_the_true_pose_and_rejects_a_wrong_one() {
        let k = Intrinsics { width: 320, height: 240, fx: 260.0, fy: 260.0, cx: 160.0, cy: 120.0 };
        let truth = Se3::exp([0.04, -0.02, 0.03, 0.01, -0.02, 0.015]);
        let tracks = followed_scene(truth, &k);
        let at_truth = tracks.check(truth, &k);
        assert_eq!((at_truth.corners, at_truth.followed, at_truth.compared, at_truth.consistent), (200, 200, 200, 160), "{at_truth:?}");
        assert!(!at_truth.lost());
        // A lost camera: 15 cm and 3 degrees away (a few centimetres stay within the tolerance
        // a young map's depth needs).
        let off = tracks.check(Se3::exp([0.15, 0.0, 0.0, 0.0, 0.05, 0.0]) * truth, &k);
        assert!(off.lost(), "the wrong pose contradicts the tracks: {off:?}");
    }

    #[test]
    fn the_tracking_check_judges_followed_and_consistent_fractions() {
        let counts = |followed, compared, consistent| CheckCounts { corners: 200, followed, compared, consistent };
        assert!(!counts(150, 140, 120).lost());
        assert!(counts(50, 50, 50).lost(), "too few corners followed (a cut)");
        assert!(counts(150, 140, 60).lost(), "the image motion contradicts the poses");
        assert!(!counts(150, 10, 0).lost(), "too few corners with map depth to judge the poses");
        assert!(!CheckCounts { corners: 0, followed: 0, compared: 0, consistent: 0 }.lost(), "nothing to judge");
    }
}
