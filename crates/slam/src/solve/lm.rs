//! Levenberg-Marquardt over a [`PoseProblem`], with an optional Gaussian prior on the pose
//! (see the tracking module's docs for the step rule and the trust region).

use super::normal_equations::{NormalEquations, UNKNOWNS, prior_cost};
use crate::{SlamError, TrackingConfig};
use motiongs_core::Se3;

/// A pose problem the Levenberg-Marquardt loop solves: its normal equations at a pose.
pub(crate) trait PoseProblem {
    /// The normal equations at `pose` (`T_cw`) and `exposure`; `None` when the problem cannot
    /// be linearised (a backend without pose Jacobians).
    fn linearise(&mut self, pose: Se3, exposure: [f32; 2]) -> Result<Option<NormalEquations>, SlamError>;
    /// The linearisation just made becomes the one the next candidate is judged against.
    fn accept(&mut self);
    /// The cost of a candidate under the weights of the accepted linearisation, as
    /// [`NormalEquations::cost_at_previous_weights`] of `linearise` would give it: the last
    /// candidate of a level needs no Jacobians.
    fn candidate_cost(&mut self, pose: Se3, exposure: [f32; 2]) -> Result<f64, SlamError> {
        Ok(self.linearise(pose, exposure)?.expect("the problem was linearised before").cost_at_previous_weights)
    }
}

/// A Gaussian prior on the pose around the motion model's prediction
/// (`tracking.motion_prior_*`): its stiffness is relative to the data's curvature, fixed at a
/// level's first linearisation so that every candidate of the level is judged by one cost.
#[derive(Debug, Clone, Copy)]
pub(crate) struct PosePrior {
    /// The prediction (`T_cw`).
    mean: Se3,
    /// Relative stiffness of the translation and the rotation blocks.
    relative: [f64; 2],
}

impl PosePrior {
    /// The prior the configuration asks for around `prediction`, or `None`.
    pub(crate) fn new(prediction: Option<Se3>, cfg: &TrackingConfig) -> Option<Self> {
        let relative = [cfg.motion_prior_translation, cfg.motion_prior_rotation];
        match prediction {
            Some(mean) if relative.iter().any(|&r| r > 0.0) => Some(Self { mean, relative }),
            _ => None,
        }
    }
}

/// A pose problem with a [`PosePrior`] added to its normal equations and costs.
struct WithPrior<P> {
    inner: P,
    prior: PosePrior,
    /// Fixed at the first linearisation (see [`PosePrior`]).
    stiffness: Option<[f64; 6]>,
}

impl<P> WithPrior<P> {
    fn new(inner: P, prior: PosePrior) -> Self {
        Self { inner, prior, stiffness: None }
    }

    /// The twist from the prior's mean to `pose`.
    fn xi(&self, pose: Se3) -> [f64; 6] {
        (pose * self.prior.mean.inverse()).log()
    }
}

impl<P: PoseProblem> PoseProblem for WithPrior<P> {
    fn linearise(&mut self, pose: Se3, exposure: [f32; 2]) -> Result<Option<NormalEquations>, SlamError> {
        let Some(mut ne) = self.inner.linearise(pose, exposure)? else { return Ok(None) };
        let [rt, rr] = self.prior.relative;
        let stiffness = *self.stiffness.get_or_insert_with(|| {
            let (t, r) = ((ne.h[0][0] + ne.h[1][1] + ne.h[2][2]) / 3.0, (ne.h[3][3] + ne.h[4][4] + ne.h[5][5]) / 3.0);
            [rt * t, rt * t, rt * t, rr * r, rr * r, rr * r]
        });
        ne.add_prior(&self.xi(pose), &stiffness);
        Ok(Some(ne))
    }

    fn accept(&mut self) {
        self.inner.accept();
    }

    fn candidate_cost(&mut self, pose: Se3, exposure: [f32; 2]) -> Result<f64, SlamError> {
        let stiffness = self.stiffness.expect("a candidate follows a linearisation");
        Ok(self.inner.candidate_cost(pose, exposure)? + prior_cost(&self.xi(pose), &stiffness))
    }
}

/// Levenberg-Marquardt on one level, with `prior` when there is one.
pub(crate) fn levenberg_marquardt_with<P: PoseProblem>(
    problem: P,
    prior: Option<PosePrior>,
    init: (Se3, [f32; 2]),
    cfg: &TrackingConfig,
    tolerance: f64,
    max_evaluations: usize,
) -> Result<Option<(Se3, [f32; 2], usize)>, SlamError> {
    match prior {
        Some(prior) => levenberg_marquardt(&mut WithPrior::new(problem, prior), init, cfg, tolerance, max_evaluations),
        None => levenberg_marquardt(&mut { problem }, init, cfg, tolerance, max_evaluations),
    }
}

/// Levenberg-Marquardt on one level (see the module docs): at most `max_evaluations`
/// linearisations, stopping when the twist step is below `tolerance`. Returns the pose, the
/// exposure and the evaluations made, or `None` when the problem cannot be linearised.
pub(crate) fn levenberg_marquardt<P: PoseProblem>(
    problem: &mut P,
    init: (Se3, [f32; 2]),
    cfg: &TrackingConfig,
    tolerance: f64,
    max_evaluations: usize,
) -> Result<Option<(Se3, [f32; 2], usize)>, SlamError> {
    let (mut pose, mut expo) = init;
    let unknowns = if cfg.exposure { UNKNOWNS } else { 6 };
    let Some(mut current) = problem.linearise(pose, expo)? else {
        return Ok(None);
    };
    problem.accept();
    let mut evaluations = 1;
    let mut lambda = cfg.damping;
    while evaluations < max_evaluations {
        let Some(mut step) = current.solve(unknowns, lambda) else { break };
        // Trust region: a step longer than the bounds is shortened (all unknowns alike).
        let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
        let shrink = (cfg.max_step_translation / norm(&step[0..3])).min(cfg.max_step_rotation / norm(&step[3..6])).min(1.0);
        if shrink < 1.0 {
            step.iter_mut().for_each(|x| *x *= shrink);
        }
        let tau: [f64; 6] = std::array::from_fn(|k| step[k]);
        let candidate = Se3::exp(tau) * pose;
        let candidate_expo = if cfg.exposure { [expo[0] + step[6] as f32, expo[1] + step[7] as f32] } else { expo };
        if !candidate.is_finite() {
            return Err(SlamError::TrackingDiverged(super::Divergence::GaussNewtonStep));
        }
        evaluations += 1;
        let step_norm = norm(&tau);
        if evaluations == max_evaluations {
            // The last candidate: only its cost decides, its Jacobians would go unused.
            let cost = problem.candidate_cost(candidate, candidate_expo)?;
            tracing::trace!(evaluation = evaluations, step_norm, lambda, cost = current.cost, candidate_cost = cost, "gauss-newton step (cost only)");
            if cost < current.cost {
                (pose, expo) = (candidate, candidate_expo);
            }
            break;
        }
        let next = problem.linearise(candidate, candidate_expo)?.expect("the problem was linearised a moment ago");
        tracing::trace!(evaluation = evaluations, step_norm, lambda, cost = current.cost, candidate_cost = next.cost_at_previous_weights, "gauss-newton step");
        if next.cost_at_previous_weights < current.cost {
            (pose, expo, current) = (candidate, candidate_expo, next);
            problem.accept();
            lambda = (lambda / 3.0).max(MIN_DAMPING);
            if step_norm < tolerance {
                break;
            }
        } else {
            lambda *= 10.0;
            if !(lambda < MAX_DAMPING) || step_norm < tolerance {
                break; // no descent left at this level
            }
        }
    }
    Ok(Some((pose, expo, evaluations)))
}

/// Levenberg-Marquardt damping stays within these.
const MIN_DAMPING: f64 = 1e-9;
const MAX_DAMPING: f64 = 1e8;

#[cfg(test)]
mod tests {
    use super::*;

    /// A quadratic problem `0.5 |xi(pose) - target|^2` (unit Hessian) with a prior of relative
    /// stiffness 1 around `mean`: the optimum is the midpoint of target and mean (to second
    /// order in the twists), and a candidate's cost includes the prior's. A prior with the wrong
    /// sign, dropped from the step or from the candidates' cost, or on the wrong side of the
    /// twist, fails it.
    #[test]
    fn the_motion_prior_pulls_the_optimum_halfway_to_the_prediction() {
        struct Quadratic {
            base: Se3,
            target: [f64; 6],
        }
        impl PoseProblem for Quadratic {
            fn linearise(&mut self, pose: Se3, _: [f32; 2]) -> Result<Option<NormalEquations>, SlamError> {
                let xi = (pose * self.base.inverse()).log();
                let mut ne = NormalEquations::ZERO;
                for k in 0..6 {
                    let r = xi[k] - self.target[k];
                    ne.h[k][k] = 1.0;
                    ne.g[k] = r;
                    ne.cost += 0.5 * r * r;
                }
                Ok(Some(ne.with_fixed_weights()))
            }
            fn accept(&mut self) {}
        }
        let base = Se3::exp([0.3, -0.2, 0.1, 0.2, 0.1, -0.3]);
        let target = [2e-3, -1e-3, 3e-3, -2e-3, 1e-3, 1.5e-3];
        let mean_twist = [-1e-3, 2e-3, 1e-3, 1e-3, -2e-3, 0.5e-3];
        let cfg = TrackingConfig { exposure: false, motion_prior_translation: 1.0, motion_prior_rotation: 1.0, ..TrackingConfig::default() };
        let prior = PosePrior::new(Some(Se3::exp(mean_twist) * base), &cfg).expect("the configuration asks for a prior");
        let midpoint: [f64; 6] = std::array::from_fn(|k| 0.5 * (target[k] + mean_twist[k]));
        let at_target = Se3::exp(target) * base;
        let solve = |prior, init, evaluations| levenberg_marquardt_with(Quadratic { base, target }, prior, (init, [0.0; 2]), &cfg, 1e-12, evaluations).unwrap().unwrap().0;
        let mut failures = Vec::new();
        // The last case is a single step (judged by `candidate_cost`): from the data's optimum
        // one Gauss-Newton step of the problem with its prior lands on the midpoint.
        for (what, prior, init, evaluations, want) in [
            ("without the prior", None, base, 30, target),
            ("with the prior", Some(prior), base, 30, midpoint),
            ("with the prior, one step from the data's optimum", Some(prior), at_target, 2, midpoint),
        ] {
            let got = (solve(prior, init, evaluations) * base.inverse()).log();
            for k in 0..6 {
                if !((got[k] - want[k]).abs() < 2e-6) {
                    failures.push(format!("{what}: twist[{k}] = {:.3e}, want {:.3e}", got[k], want[k]));
                }
            }
        }
        // A candidate's cost is the one a linearisation there reports (the prior's included).
        let mut problem = WithPrior::new(Quadratic { base, target }, prior);
        problem.linearise(base, [0.0; 2]).unwrap();
        let candidate = problem.candidate_cost(at_target, [0.0; 2]).unwrap();
        let linearised = problem.linearise(at_target, [0.0; 2]).unwrap().unwrap().cost_at_previous_weights;
        if !((candidate - linearised).abs() <= 1e-15 && candidate > 0.0) {
            failures.push(format!("candidate cost {candidate:e} against the linearisation's {linearised:e}"));
        }
        assert!(failures.is_empty(), "{failures:#?}");
        assert!(PosePrior::new(Some(base), &TrackingConfig::default()).is_none(), "the default has no prior");
    }
}
