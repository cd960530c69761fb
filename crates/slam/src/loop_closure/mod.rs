//! Loop closure (`[loop] enabled = "on"`, RGB-D): after each information keyframe mapping
//! runs the stage ([`stage`]): the keyframe's place descriptor (`motiongs_features::place`: the
//! weight-free features pooled, and a tiny colour image) proposes earlier keyframes at least
//! `loop.min_frame_gap` frames older; each is verified by aligning the new keyframe's RGB-D image
//! to the candidate's ([`verify`]) and counting the candidate's depth pixels that land on the
//! new keyframe's depth and agree; a verified loop joins a pose graph over every keyframe
//! ([`pose_graph`]: odometry edges at the keyframes' current relative poses, every verified
//! loop, a Cauchy kernel), and the solve moves the keyframes, every Gaussian with the keyframe
//! that grew it ([`follow_corrections`]), and the tracked frames with their keyframes (the
//! session). Each candidate's outcome is in `metrics.json` (`loop_closure.events`).
//!
//! Conventions: poses are `world_from_camera` in f64, metres; twists `(rho, theta)` with left
//! perturbations (`motiongs_core::lie`). A keyframe's correction is
//! `C_k = new_world_from_camera_k * old_world_from_camera_k^-1`; a Gaussian anchored to keyframe
//! `k` moves by `C_k`, so it keeps its place in that keyframe's camera frame.
//!
//! ```
//! use motiongs_slam::loop_closure::pose_graph::{Edge, EdgeKind, NodeKind, PoseGraph, PoseGraphConfig, diagonal_information};
//! use motiongs_core::Se3;
//! let mut graph = PoseGraph::new();
//! let a = graph.add_node(Se3::default(), NodeKind::Fixed);
//! let b = graph.add_node(Se3::exp([0.9, 0.0, 0.0, 0.0, 0.0, 0.0]), NodeKind::Free);
//! // Odometry says b is 1 m ahead of a.
//! let measured = Se3::exp([1.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
//! graph.add_edge(Edge { from: a, to: b, measured, information: diagonal_information(0.01, 0.01), kind: EdgeKind::Odometry })?;
//! graph.optimise(&PoseGraphConfig::default())?;
//! assert!((graph.poses()[b].translation.x - 1.0).abs() < 1e-9);
//! # Ok::<(), motiongs_slam::SlamError>(())
//! ```

pub mod pose_graph;
mod stage;
mod verify;

pub use stage::{LoopEvent, LoopOutcome, LoopStats};
pub(crate) use stage::LoopCloser;

use motiongs_core::{GaussianCloud, Se3};

/// Moves every Gaussian rigidly with the correction of its keyframe: Gaussian `g` belongs to
/// keyframe `anchors[g]`, whose pose went from `old[k]` to `new[k]` (both `world_from_camera`);
/// its mean becomes `C_k mean` and its rotation `R(C_k) rotation`, in closed form. Scales,
/// opacity and colour (view-independent in the map's frame) stay.
pub fn follow_corrections(cloud: &mut GaussianCloud, anchors: &[usize], old: &[Se3], new: &[Se3]) {
    assert_eq!(anchors.len(), cloud.len(), "one anchor per Gaussian");
    assert_eq!(old.len(), new.len(), "old and new poses of the same keyframes");
    let corrections: Vec<Se3> = old.iter().zip(new).map(|(o, n)| *n * o.inverse()).collect();
    let params = cloud.params_mut();
    for ((mean, rotation), &k) in params.means.iter_mut().zip(params.rotations.iter_mut()).zip(anchors) {
        assert!(k < corrections.len(), "anchor {k} names no keyframe");
        let c = &corrections[k];
        let m = c.act(glam::DVec3::new(mean[0] as f64, mean[1] as f64, mean[2] as f64));
        *mean = [m.x as f32, m.y as f32, m.z as f32];
        let [w, x, y, z] = rotation.map(|v| v as f64);
        let q = (c.rotation.quat() * glam::DQuat::from_xyzw(x, y, z, w)).normalize();
        *rotation = [q.w as f32, q.x as f32, q.y as f32, q.z as f32];
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{DQuat, DVec3};
    use motiongs_core::{Gaussian, MaskMode, So3};

    #[test]
    fn a_gaussian_keeps_its_place_in_its_keyframe() {
        let old = [Se3::exp([0.1, 0.2, -0.1, 0.05, -0.1, 0.2]), Se3::exp([1.0, 0.0, 0.3, 0.0, 0.3, -0.1])];
        let new = [old[0], Se3::exp([0.02, -0.03, 0.01, 0.01, 0.04, -0.02]) * old[1]];
        let mut cloud = GaussianCloud::new(0, MaskMode::Unmasked);
        let mut g = Gaussian::isotropic([0.5, -0.2, 2.0], 0.01, 0.5, [0.3, 0.4, 0.5]);
        let q = DQuat::from_axis_angle(DVec3::new(1.0, 2.0, 0.5).normalize(), 0.7);
        g.rotation = [q.w as f32, q.x as f32, q.y as f32, q.z as f32];
        for _ in 0..2 {
            cloud.push(&g).unwrap();
        }
        let before = cloud.clone();
        follow_corrections(&mut cloud, &[0, 1], &old, &new);
        // Keyframe 0 did not move: its Gaussian is bit-identical.
        assert_eq!(cloud.means()[0], before.means()[0]);
        assert_eq!(cloud.rotations()[0], before.rotations()[0]);
        // Keyframe 1's Gaussian is where it was in that camera's frame.
        let to_d = |m: [f32; 3]| DVec3::new(m[0] as f64, m[1] as f64, m[2] as f64);
        let in_camera_before = old[1].inverse().act(to_d(before.means()[1]));
        let in_camera_after = new[1].inverse().act(to_d(cloud.means()[1]));
        assert!((in_camera_before - in_camera_after).length() < 1e-6, "{in_camera_before} vs {in_camera_after}");
        assert!((to_d(cloud.means()[1]) - to_d(before.means()[1])).length() > 0.01, "it moved in the world");
        let quat = |r: [f32; 4]| So3::from_quat(DQuat::from_xyzw(r[1] as f64, r[2] as f64, r[3] as f64, r[0] as f64)).unwrap();
        let rel_before = old[1].rotation.inverse() * quat(before.rotations()[1]);
        let rel_after = new[1].rotation.inverse() * quat(cloud.rotations()[1]);
        assert!((rel_before.inverse() * rel_after).log().length() < 1e-6);
        // Scales, opacity and colour stay.
        assert_eq!(cloud.log_scales(), before.log_scales());
        assert_eq!(cloud.opacity_logits(), before.opacity_logits());
        assert_eq!(cloud.sh(), before.sh());
    }
}
