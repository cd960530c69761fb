//! A pose-graph solve over 500 keyframes (issue #45's cost target: under 50 ms): two laps of a
//! 2 m circle, odometry edges between consecutive keyframes that drift (a constant bias of
//! 4 mm and 0.1 deg a keyframe), and 20 loop edges from the second lap to the first, measured
//! exactly; Levenberg-Marquardt on faer's sparse Cholesky with the Cauchy kernel, to
//! convergence. Prints the iterations and the largest error before and after, and the same
//! solve without the kernel (the same answer: the remaining error is the biased odometry's).
//! The Sim(3) case (monocular) is the same graph whose odometry also drifts in scale (0.1% a
//! keyframe, 1.65x over the two laps), its loop edges measuring the scale between the maps.
//!
//! Run: `cargo bench -p motiongs-slam --bench pose_graph`.

use glam::DVec3;
use motiongs_core::{Se3, Sim3, So3};
use motiongs_slam::loop_closure::pose_graph::{
    Edge, EdgeKind, NodeKind, PoseGraph, PoseGraphConfig, Sim3Edge, Sim3PoseGraph, diagonal_information, diagonal_information_sim3,
};

fn main() {
    divan::main();
}

const KEYFRAMES: usize = 500;
const PER_LAP: usize = KEYFRAMES / 2;

fn truth() -> Vec<Se3> {
    (0..KEYFRAMES)
        .map(|k| {
            let a = std::f64::consts::TAU * k as f64 / PER_LAP as f64;
            Se3::new(So3::exp(DVec3::new(0.0, 0.0, a)), DVec3::new(2.0 * a.cos(), 2.0 * a.sin(), 0.05 * (5.0 * a).sin()))
        })
        .collect()
}

fn graph(truth: &[Se3]) -> PoseGraph {
    let bias = Se3::exp([0.004, 0.0, 0.001, 0.0, 0.0, 0.1f64.to_radians()]);
    let mut est = vec![truth[0]];
    for w in truth.windows(2) {
        est.push(*est.last().expect("one pose") * (w[0].inverse() * w[1]) * bias);
    }
    let mut g = PoseGraph::new();
    for (k, p) in est.iter().enumerate() {
        g.add_node(*p, if k == 0 { NodeKind::Fixed } else { NodeKind::Free });
    }
    let info = diagonal_information(0.01, 0.005);
    for k in 1..KEYFRAMES {
        let measured = est[k - 1].inverse() * est[k];
        g.add_edge(Edge { from: k - 1, to: k, measured, information: info, kind: EdgeKind::Odometry }).expect("valid edge");
    }
    for j in (0..PER_LAP).step_by(PER_LAP / 20) {
        let i = j + PER_LAP;
        g.add_edge(Edge { from: i, to: j, measured: truth[i].inverse() * truth[j], information: info, kind: EdgeKind::Loop }).expect("valid edge");
    }
    g
}

fn max_error(a: &[Se3], b: &[Se3]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x.translation - y.translation).length()).fold(0.0, f64::max)
}

#[divan::bench(sample_count = 10)]
fn solve_500_keyframes(bencher: divan::Bencher) {
    let truth = truth();
    let g = graph(&truth);
    let cfg = PoseGraphConfig::default();
    let mut solved = g.clone();
    let report = solved.optimise(&cfg).expect("the graph solves");
    eprintln!(
        "{} keyframes, {} edges: {} iterations, cost {:.3e} -> {:.3e}, largest error {:.3} -> {:.4} m",
        KEYFRAMES,
        g.edges().len(),
        report.iterations,
        report.initial_cost,
        report.final_cost,
        max_error(g.poses(), &truth),
        max_error(solved.poses(), &truth)
    );
    let mut plain = g.clone();
    let plain_report = plain.optimise(&PoseGraphConfig { robust_chi2: 1e12, ..cfg }).expect("the graph solves");
    eprintln!("without the kernel: {} iterations, largest error {:.4} m", plain_report.iterations, max_error(plain.poses(), &truth));
    bencher.with_inputs(|| g.clone()).bench_local_values(|mut g| g.optimise(&cfg).expect("the graph solves"));
}

/// The Sim(3) nodes: the SE(3) graph's drifted poses with each step's translation grown by
/// 0.1% a keyframe (the map's scale creeping), scale 1; the loop edges carry the first lap's
/// pose in the second lap keyframe's scale and the scale between the two maps.
fn sim3_graph(truth: &[Se3]) -> (Sim3PoseGraph, Vec<f64>) {
    const SIGMA: f64 = 0.001;
    let bias = Se3::exp([0.004, 0.0, 0.001, 0.0, 0.0, 0.1f64.to_radians()]);
    let mut est = vec![Sim3::from(truth[0])];
    let mut map_scale = vec![1.0];
    for w in truth.windows(2) {
        let scale = map_scale.last().expect("one scale") * SIGMA.exp();
        let step = (w[0].inverse() * w[1]) * bias;
        est.push(*est.last().expect("one pose") * Sim3::new(step.rotation, step.translation * scale, 1.0));
        map_scale.push(scale);
    }
    let mut g = Sim3PoseGraph::new();
    for (k, p) in est.iter().enumerate() {
        g.add_node(*p, if k == 0 { NodeKind::Fixed } else { NodeKind::Free });
    }
    let info = diagonal_information_sim3(0.01, 0.005, 0.001);
    for k in 1..KEYFRAMES {
        let measured = est[k - 1].inverse() * est[k];
        g.add_edge(Sim3Edge { from: k - 1, to: k, measured, information: info, kind: EdgeKind::Odometry }).expect("valid edge");
    }
    for j in (0..PER_LAP).step_by(PER_LAP / 20) {
        let i = j + PER_LAP;
        let t = truth[i].inverse() * truth[j];
        let measured = Sim3::new(t.rotation, t.translation * map_scale[i], map_scale[i] / map_scale[j]);
        g.add_edge(Sim3Edge { from: i, to: j, measured, information: info, kind: EdgeKind::Loop }).expect("valid edge");
    }
    (g, map_scale)
}

fn max_error_sim3(a: &[Sim3], b: &[Se3]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x.translation - y.translation).length()).fold(0.0, f64::max)
}

#[divan::bench(sample_count = 10)]
fn solve_500_keyframes_sim3(bencher: divan::Bencher) {
    let truth = truth();
    let (g, map_scale) = sim3_graph(&truth);
    let cfg = PoseGraphConfig::sim3();
    let mut solved = g.clone();
    let report = solved.optimise(&cfg).expect("the graph solves");
    // A corrected node's scale is the inverse of its map's: their product is 1 when the drift is gone.
    let scale_error = solved.poses().iter().zip(&map_scale).map(|(p, s)| (p.scale * s).ln().abs()).fold(0.0, f64::max);
    eprintln!(
        "Sim(3): {} keyframes, {} edges: {} iterations, cost {:.3e} -> {:.3e}, largest error {:.3} -> {:.4} m, largest log-scale error {:.4} -> {:.4}",
        KEYFRAMES,
        g.edges().len(),
        report.iterations,
        report.initial_cost,
        report.final_cost,
        max_error_sim3(g.poses(), &truth),
        max_error_sim3(solved.poses(), &truth),
        map_scale.iter().map(|s| s.ln().abs()).fold(0.0, f64::max),
        scale_error
    );
    bencher.with_inputs(|| g.clone()).bench_local_values(|mut g| g.optimise(&cfg).expect("the graph solves"));
}
