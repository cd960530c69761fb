//! The loop-closure stage mapping runs after each information keyframe (`[loop] enabled =
//! "on"`): place candidates from the keyframe's descriptor, verification of each, and on the
//! first verified one a pose-graph solve over every keyframe whose result moves the keyframes
//! and, through [`super::follow_corrections`], the map.

use super::pose_graph::{Edge, EdgeKind, NodeKind, PoseGraph, PoseGraphConfig, diagonal_information};
use super::verify::{Alignment, Verifier, live_pyramid, verification_settings};
use crate::mapping::Keyframe;
use crate::{LoopConfig, SlamError, TrackingConfig};
use motiongs_core::{Intrinsics, Se3};
use motiongs_features::place::{PlaceDescriptor, PlaceIndex, PlaceQuery};
use motiongs_features::{FeatureMap, FeatureNet, GradientFeatures};
use serde::Serialize;
use std::time::Instant;

/// What became of one candidate, in `metrics.json`'s `loop_closure.events`.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "outcome", rename_all = "kebab-case")]
pub enum LoopOutcome {
    /// Verified: a loop edge joined the pose graph.
    Verified {
        /// Fraction of the candidate's depth pixels on the new keyframe's depth.
        overlap: f32,
        /// Fraction of those that agree.
        inliers: f32,
        /// How far the solve moved the new keyframe's camera centre (m)...
        correction_translation_m: f64,
        /// ...and turned it (degrees).
        correction_rotation_deg: f64,
        /// The robust kernel's final weight of the edge in `(0, 1]` (near 0: the graph
        /// disagreed and down-weighted it).
        graph_weight: f64,
    },
    /// The alignment had too little of the candidate's depth to work with.
    NoAlignment,
    /// Too little of the candidate lands on the new keyframe's depth at the aligned pose.
    LittleOverlap {
        /// The fraction that does.
        overlap: f32,
    },
    /// The aligned images disagree.
    FewInliers {
        /// Fraction of the candidate's depth pixels on the new keyframe's depth.
        overlap: f32,
        /// Fraction of those that agree.
        inliers: f32,
    },
    /// The aligned pose is further from the tracked one than a loop may move it.
    LargeCorrection {
        /// Camera centre moved (m).
        translation_m: f64,
        /// Rotation (degrees).
        rotation_deg: f64,
    },
}

/// One candidate of one keyframe.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LoopEvent {
    /// The new keyframe's frame.
    pub frame: usize,
    /// The candidate keyframe's frame.
    pub candidate_frame: usize,
    /// Their descriptors' similarity.
    pub similarity: f32,
    /// What verification and the graph made of it.
    #[serde(flatten)]
    pub outcome: LoopOutcome,
}

impl std::fmt::Display for LoopEvent {
    /// One line: `keyframe 412 against 35 (similarity 0.82): verified, ...`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "keyframe {} against {} (similarity {:.2}): ", self.frame, self.candidate_frame, self.similarity)?;
        match self.outcome {
            LoopOutcome::Verified { overlap, inliers, correction_translation_m, correction_rotation_deg, graph_weight } => write!(
                f,
                "verified (overlap {overlap:.2}, inliers {inliers:.2}), the keyframe moved {:.2} cm and {correction_rotation_deg:.2} deg, graph weight {graph_weight:.2}",
                100.0 * correction_translation_m
            ),
            LoopOutcome::NoAlignment => write!(f, "rejected: no alignment (too little of the candidate's depth)"),
            LoopOutcome::LittleOverlap { overlap } => write!(f, "rejected: overlap {overlap:.2}"),
            LoopOutcome::FewInliers { overlap, inliers } => write!(f, "rejected: inliers {inliers:.2} (overlap {overlap:.2})"),
            LoopOutcome::LargeCorrection { translation_m, rotation_deg } => {
                write!(f, "rejected: it would move the keyframe {:.1} cm and {rotation_deg:.1} deg", 100.0 * translation_m)
            }
        }
    }
}

/// The stage's counters and events, in `metrics.json` (`loop_closure`).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct LoopStats {
    /// Whether the stage ran.
    pub enabled: bool,
    /// Keyframes that queried the place index.
    pub queries: usize,
    /// Candidates verified.
    pub candidates: usize,
    /// Of those, verified loops (each a pose-graph solve).
    pub verified: usize,
    /// Of those, rejected by verification.
    pub rejected: usize,
    /// Seconds spent: descriptors, verification, the graph and the map's correction.
    pub seconds: f64,
    /// Of those, in the pose-graph solves.
    pub graph_seconds: f64,
    /// Every candidate, in order.
    pub events: Vec<LoopEvent>,
}

/// A verified revisit: keyframe `newer` seen from keyframe `older` (indices into the
/// mapper's keyframes).
#[derive(Debug, Clone, Copy)]
struct LoopEdge {
    older: usize,
    newer: usize,
    /// `older_world_from_camera^-1 newer_world_from_camera`, as verification measured it.
    measured: Se3,
}

/// The loop-closure stage's state: the place index, the verified loops (kept: each later
/// solve holds them all), and which keyframe grew which Gaussians.
pub(crate) struct LoopCloser {
    cfg: LoopConfig,
    tracking: TrackingConfig,
    net: GradientFeatures,
    features: FeatureMap,
    index: PlaceIndex,
    verifier: Verifier,
    loops: Vec<LoopEdge>,
    /// Per keyframe, the first lineage id of the Gaussians it grew: lineage ids only grow and
    /// derived Gaussians inherit theirs, so a Gaussian belongs to the last keyframe whose first
    /// id is at most its own.
    first_ids: Vec<u32>,
    stats: LoopStats,
    /// How many of `stats.events` [`LoopCloser::take_new_events`] has handed out.
    events_taken: usize,
}

impl LoopCloser {
    /// The stage with its settings and the tracker's (the verification aligns as tracking does).
    pub(crate) fn new(cfg: LoopConfig, tracking: TrackingConfig) -> Self {
        let stats = LoopStats { enabled: true, ..LoopStats::default() };
        Self { cfg, tracking, net: GradientFeatures::default(), features: FeatureMap::default(), index: PlaceIndex::new(), verifier: Verifier::default(), loops: Vec::new(), first_ids: Vec::new(), stats, events_taken: 0 }
    }

    /// Forgets the keyframes (the map was discarded); the counters go on.
    pub(crate) fn reset(&mut self) {
        self.index = PlaceIndex::new();
        self.loops.clear();
        self.first_ids.clear();
    }

    /// A keyframe joins: the Gaussians it grows get lineage ids from `first_id` on.
    pub(crate) fn keyframe_joins(&mut self, first_id: u32) {
        assert!(self.first_ids.last().is_none_or(|&f| f <= first_id), "lineage ids only grow");
        self.first_ids.push(first_id);
    }

    /// The keyframe (index) Gaussian lineage id `id` belongs to.
    pub(crate) fn anchor(&self, id: u32) -> usize {
        self.first_ids.partition_point(|&f| f <= id).saturating_sub(1)
    }

    /// The counters and events.
    pub(crate) fn stats(&self) -> &LoopStats {
        &self.stats
    }

    /// The events since the last call, in order (every event once; they stay in the stats).
    pub(crate) fn take_new_events(&mut self) -> Vec<LoopEvent> {
        let new = self.stats.events[self.events_taken..].to_vec();
        self.events_taken = self.stats.events.len();
        new
    }

    /// Joint-optimisation iterations after a correction.
    pub(crate) fn refine_iterations(&self) -> usize {
        self.cfg.refine_iterations
    }

    /// Adds seconds spent on the stage's behalf (the map's correction).
    pub(crate) fn add_seconds(&mut self, seconds: f64) {
        self.stats.seconds += seconds;
    }

    /// Looks for a loop from the newest of `keyframes` (camera `k`): returns every keyframe's
    /// corrected `world_from_camera` when one was verified, `None` otherwise.
    pub(crate) fn after_keyframe(&mut self, keyframes: &[Keyframe], k: Intrinsics) -> Result<Option<Vec<Se3>>, SlamError> {
        let start = Instant::now();
        let newer = keyframes.len() - 1;
        assert_eq!(self.first_ids.len(), keyframes.len(), "every keyframe joined the stage");
        let kf = &keyframes[newer];
        self.net.extract(&kf.rgb, &mut self.features)?;
        let descriptor = PlaceDescriptor::new(&self.features, &kf.rgb);
        let query = PlaceQuery { min_frame_gap: self.cfg.min_frame_gap, min_similarity: self.cfg.min_similarity, max_candidates: self.cfg.max_candidates };
        let candidates = self.index.candidates(&descriptor, kf.frame, &query);
        self.index.add(newer, kf.frame, descriptor);
        self.stats.queries += 1;
        let mut closed = None;
        let pyramid = (!candidates.is_empty()).then(|| live_pyramid(kf, k, &self.tracking));
        let settings = verification_settings(&self.tracking, &self.cfg, k.width);
        for c in candidates {
            self.stats.candidates += 1;
            let pyramid = pyramid.as_ref().expect("built when there are candidates");
            let aligned = self.verifier.align(kf, pyramid, &keyframes[c.keyframe], k, &settings, &self.cfg)?;
            let outcome = self.judge(aligned, kf.camera_from_world);
            let verified = matches!(outcome, LoopOutcome::Verified { .. });
            if verified {
                let aligned = aligned.expect("a verified candidate was aligned");
                let measured = keyframes[c.keyframe].camera_from_world * aligned.camera_from_world.inverse();
                self.loops.push(LoopEdge { older: c.keyframe, newer, measured });
                self.stats.verified += 1;
            } else {
                self.stats.rejected += 1;
            }
            tracing::info!(frame = kf.frame, candidate = c.frame, similarity = c.similarity, ?outcome, "loop candidate");
            self.stats.events.push(LoopEvent { frame: kf.frame, candidate_frame: c.frame, similarity: c.similarity, outcome });
            if verified {
                closed = Some(self.solve(keyframes)?);
                break;
            }
        }
        self.stats.seconds += start.elapsed().as_secs_f64();
        Ok(closed)
    }

    /// Verification's verdict on an alignment of the keyframe tracked at `tracked`.
    fn judge(&self, aligned: Option<Alignment>, tracked: Se3) -> LoopOutcome {
        let Some(a) = aligned else {
            return LoopOutcome::NoAlignment;
        };
        if !(a.overlap >= self.cfg.min_overlap) {
            return LoopOutcome::LittleOverlap { overlap: a.overlap };
        }
        if !(a.inliers >= self.cfg.min_inlier_fraction) {
            return LoopOutcome::FewInliers { overlap: a.overlap, inliers: a.inliers };
        }
        let (translation_m, rotation_deg) = pose_change(tracked, a.camera_from_world);
        if !(translation_m <= self.cfg.max_correction_translation && rotation_deg <= self.cfg.max_correction_rotation_deg) {
            return LoopOutcome::LargeCorrection { translation_m, rotation_deg };
        }
        LoopOutcome::Verified { overlap: a.overlap, inliers: a.inliers, correction_translation_m: 0.0, correction_rotation_deg: 0.0, graph_weight: 0.0 }
    }

    /// The pose graph over every keyframe (the first fixed): odometry edges between consecutive
    /// keyframes at their current relative poses, and every verified loop. Fills the newest
    /// event's correction and graph weight; returns the solved `world_from_camera` poses.
    fn solve(&mut self, keyframes: &[Keyframe]) -> Result<Vec<Se3>, SlamError> {
        let start = Instant::now();
        let world_from_camera: Vec<Se3> = keyframes.iter().map(|kf| kf.camera_from_world.inverse()).collect();
        let mut graph = PoseGraph::new();
        for (i, pose) in world_from_camera.iter().enumerate() {
            graph.add_node(*pose, if i == 0 { NodeKind::Fixed } else { NodeKind::Free });
        }
        let odometry = diagonal_information(self.cfg.odometry_sigma_translation, self.cfg.odometry_sigma_rotation);
        for (i, pair) in world_from_camera.windows(2).enumerate() {
            let measured = pair[0].inverse() * pair[1];
            graph.add_edge(Edge { from: i, to: i + 1, measured, information: odometry, kind: EdgeKind::Odometry })?;
        }
        let closure = diagonal_information(self.cfg.loop_sigma_translation, self.cfg.loop_sigma_rotation);
        for l in &self.loops {
            graph.add_edge(Edge { from: l.older, to: l.newer, measured: l.measured, information: closure, kind: EdgeKind::Loop })?;
        }
        let report = graph.optimise(&PoseGraphConfig::default())?;
        let solved = graph.poses().to_vec();
        let newest = keyframes.len() - 1;
        let (translation, rotation) = pose_change(keyframes[newest].camera_from_world, solved[newest].inverse());
        let weight = *report.weights.last().expect("the graph holds the new loop edge");
        tracing::info!(translation_m = translation, rotation_deg = rotation, weight, iterations = report.iterations, "loop closed");
        if let Some(LoopEvent { outcome: LoopOutcome::Verified { correction_translation_m, correction_rotation_deg, graph_weight, .. }, .. }) = self.stats.events.last_mut() {
            (*correction_translation_m, *correction_rotation_deg, *graph_weight) = (translation, rotation, weight);
        }
        self.stats.graph_seconds += start.elapsed().as_secs_f64();
        Ok(solved)
    }
}

/// How far a camera moved between two `camera_from_world` poses: its centre (m) and its
/// orientation (degrees).
fn pose_change(before: Se3, after: Se3) -> (f64, f64) {
    let translation = (after.inverse().translation - before.inverse().translation).length();
    let rotation = (after.rotation * before.rotation.inverse()).log().length().to_degrees();
    (translation, rotation)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mapping::Mapper;
    use crate::{Mode, SlamConfig};
    use motiongs_core::{CameraPath, Dataset, LOOP_LAP_SECONDS, SyntheticConfig, View};
    use motiongs_raster_cpu::CpuRasterizer;

    /// The synthetic loop at twice the speed (a lap in 150 frames), 160x120.
    fn fast_loop(frames: usize) -> (SyntheticConfig, motiongs_core::InMemoryDataset) {
        let cfg = SyntheticConfig { width: 160, height: 120, frames, path: CameraPath::Loop, speed: 2.0, ..Default::default() };
        let seq = cfg.generate().unwrap();
        (cfg, seq)
    }

    fn keyframe(seq: &motiongs_core::InMemoryDataset, i: usize, world_from_camera: Se3) -> Keyframe {
        let f = seq.frame(i).unwrap();
        Keyframe { frame: i, timestamp: f.timestamp, camera_from_world: world_from_camera.inverse(), rgb: f.rgb.clone(), depth: f.depth.clone(), exposure: [0.0; 2], stereo_partner: None, estimated_depth: None }
    }

    #[test]
    fn lineage_ids_name_the_keyframe_that_grew_them() {
        let mut stage = LoopCloser::new(LoopConfig::default(), SlamConfig::synthetic().tracking);
        for first in [0, 100, 100, 250] {
            stage.keyframe_joins(first);
        }
        let anchors: Vec<usize> = [0, 99, 100, 249, 250, 9999].iter().map(|&id| stage.anchor(id)).collect();
        // Keyframe 1 grew nothing (its first id is keyframe 2's): ids 100.. are keyframe 2's.
        assert_eq!(anchors, [0, 0, 2, 2, 3, 3]);
    }

    /// Verification on true revisits and on other places, from the true pose plus an error a
    /// lap of drift gives: the revisit is verified and brought back towards the truth (to 0.22x
    /// and 0.31x of the error at this size, 2026-12-25: the frame-to-frame alignment converges,
    /// more iterations change nothing; hence the bound); the views a quarter and half a lap on
    /// are not verified.
    #[test]
    fn verification_accepts_a_revisit_and_rejects_other_places() {
        let (cfg, seq) = fast_loop(200);
        let lap = (LOOP_LAP_SECONDS * cfg.fps / cfg.speed).round() as usize;
        let k = seq.camera();
        let slam = SlamConfig::synthetic();
        let loop_cfg = LoopConfig::default();
        let stage = LoopCloser::new(loop_cfg.clone(), slam.tracking.clone());
        let mut verifier = Verifier::default();
        let drift = Se3::exp([0.02, -0.015, 0.01, 0.004, -0.006, 0.01]);
        let mut failures = Vec::new();
        for (older, newer, revisit) in [(10, 10 + lap, true), (30, 30 + lap, true), (10, 10 + lap / 4, false), (10, 10 + lap / 2, false)] {
            let truth = cfg.pose(newer);
            let live = keyframe(&seq, newer, drift * truth);
            let candidate = keyframe(&seq, older, cfg.pose(older));
            let settings = verification_settings(&slam.tracking, &loop_cfg, k.width);
            let aligned = verifier.align(&live, &live_pyramid(&live, k, &slam.tracking), &candidate, k, &settings, &loop_cfg).unwrap();
            let outcome = stage.judge(aligned, live.camera_from_world);
            let verified = matches!(outcome, LoopOutcome::Verified { .. });
            if verified != revisit {
                failures.push(format!("{older} -> {newer}: {outcome:?}"));
            }
            if revisit && let Some(a) = aligned {
                let (before, _) = pose_change(truth.inverse(), live.camera_from_world);
                let (after, _) = pose_change(truth.inverse(), a.camera_from_world);
                if !(after < 0.4 * before) {
                    failures.push(format!("{older} -> {newer}: {after} m from the truth after, {before} m before"));
                }
            }
        }
        assert!(failures.is_empty(), "{failures:#?}");
    }

    /// A map built on keyframes whose poses drift as odometry's do (each keyframe's pose is
    /// the newest keyframe's current one times the true relative motion times a small error)
    /// over 1.2 laps: the stage finds the revisit, and the newest keyframe ends at least 3x
    /// closer to the truth than the same chain without the stage (the map's part is
    /// `follow_corrections`' test). Mapping's pose rates are 0, so only the loop moves poses.
    #[test]
    fn a_drifted_loop_is_closed() {
        let (cfg, seq) = fast_loop(185);
        let k = seq.camera();
        let mut slam = SlamConfig::synthetic();
        slam.mapping.iterations = 5;
        slam.mapping.color_refine_every = 0;
        let loop_cfg = LoopConfig { enabled: crate::LoopStage::On, min_frame_gap: 100, refine_iterations: 0, ..LoopConfig::default() };
        let view = View::new(Se3::IDENTITY, k);
        let mut mapper = Mapper::new(CpuRasterizer::new(), slam.mapping.clone(), Mode::Rgbd, k, view, (0.0, 0.0), 0);
        mapper.enable_loop_closure(loop_cfg, slam.tracking.clone());
        let frames: Vec<usize> = (0..185).step_by(8).collect();
        let step_error = Se3::exp([0.0015, -0.001, 0.0008, 0.0, 0.0005, 0.0006]);
        let (mut open_loop, mut corrections) = (cfg.pose(0), 0);
        for (n, &i) in frames.iter().enumerate() {
            let world_from_camera = if n == 0 {
                cfg.pose(0)
            } else {
                let motion = cfg.pose(frames[n - 1]).inverse() * cfg.pose(i) * step_error;
                open_loop = open_loop * motion;
                mapper.keyframes.last().unwrap().camera_from_world.inverse() * motion
            };
            let members: Vec<usize> = frames[n.saturating_sub(2)..=n].to_vec();
            mapper.add_keyframe(keyframe(&seq, i, world_from_camera), &members).unwrap();
            corrections += mapper.take_corrections().len();
        }
        let stats = mapper.loop_stats();
        assert!(stats.verified >= 1, "{:#?}", stats.events);
        assert_eq!(corrections, stats.verified, "one correction of every keyframe per closure");
        let truth = cfg.pose(*frames.last().unwrap()).inverse();
        let (without, _) = pose_change(truth, open_loop.inverse());
        let (with, _) = pose_change(truth, mapper.keyframes.last().unwrap().camera_from_world);
        assert!(with < without / 3.0, "the newest keyframe {with} m from the truth, {without} m without the stage; {:#?}", stats.events);
    }

    /// The one-line text of an event names both keyframes and the outcome with its figures in
    /// the stated units (what the Rerun recording and logs show).
    #[test]
    fn an_event_reads_as_one_line_with_its_figures() {
        let verified = LoopOutcome::Verified { overlap: 0.61, inliers: 0.83, correction_translation_m: 0.012, correction_rotation_deg: 0.3, graph_weight: 0.98 };
        let text = LoopEvent { frame: 412, candidate_frame: 35, similarity: 0.82, outcome: verified }.to_string();
        assert_eq!(text, "keyframe 412 against 35 (similarity 0.82): verified (overlap 0.61, inliers 0.83), the keyframe moved 1.20 cm and 0.30 deg, graph weight 0.98");
        let large = LoopEvent { frame: 9, candidate_frame: 1, similarity: 0.7, outcome: LoopOutcome::LargeCorrection { translation_m: 0.25, rotation_deg: 12.0 } };
        assert_eq!(large.to_string(), "keyframe 9 against 1 (similarity 0.70): rejected: it would move the keyframe 25.0 cm and 12.0 deg");
        let few = LoopEvent { frame: 9, candidate_frame: 1, similarity: 0.7, outcome: LoopOutcome::FewInliers { overlap: 0.5, inliers: 0.4 } };
        assert!(few.to_string().ends_with("rejected: inliers 0.40 (overlap 0.50)"), "{few}");
        assert!(!text.contains('\n'), "one line");
    }
}
