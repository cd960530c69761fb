//! A pose-graph solve over 500 keyframes (issue #45's cost target: under 50 ms): two laps of a
//! 2 m circle, odometry edges between consecutive keyframes that drift (a constant bias of
//! 4 mm and 0.1 deg a keyframe), and 20 loop edges from the second lap to the first, measured
//! exactly; Levenberg-Marquardt on faer's sparse Cholesky with the Cauchy kernel, to
//! convergence. Prints the iterations and the largest error before and after, and the same
//! solve without the kernel (the same answer: the remaining error is the biased odometry's).
//!
//! Run: `cargo bench -p motiongs-slam --bench pose_graph`.

use glam::DVec3;
use motiongs_core::{Se3, So3};
use motiongs_slam::loop_closure::pose_graph::{Edge, EdgeKind, NodeKind, PoseGraph, PoseGraphConfig, diagonal_information};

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
