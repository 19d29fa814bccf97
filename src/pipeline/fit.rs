//! One training job's computation from its spec, shared by the job workers and `ivnn
//! reproduce`, so that a study run in-process is the same computation as its job: the
//! preprocessing (averaging of repetitions), the start (physics closed form, restarts),
//! the optimizer run and the method record of a physics-guided model.

use std::ops::ControlFlow;

use super::experiments::{self, Averaged};
use super::spec::{InitSpec, JobSpec, Method};
use super::{PipelineError, TrainingData, best_restart, physics, train_from};
use crate::nn::{ModelError, Network};
use crate::train::{CriterionKind, LmReport, LmState, Progress};

/// What a training run asks of its caller: where to resume, and what to do after each
/// iteration (report progress, save checkpoints, stop).
pub trait Supervision {
    /// Called once with the network training starts from (after a physics start or the
    /// restarts' choice): a saved optimizer state to resume from, when one fits it.
    fn start(&mut self, start: &Network) -> Option<LmState>;
    /// Called after every iteration; `Break` stops the run.
    fn after_iteration(&mut self, p: &Progress, st: &LmState) -> ControlFlow<()>;
}

/// Supervision that never resumes and never stops a run (the in-process study).
pub struct Unsupervised;

impl Supervision for Unsupervised {
    fn start(&mut self, _: &Network) -> Option<LmState> {
        None
    }
    fn after_iteration(&mut self, _: &Progress, _: &LmState) -> ControlFlow<()> {
        ControlFlow::Continue(())
    }
}

/// A finished training run.
pub struct Fitted {
    /// The network training started from (the instruments of `reference_jacobian` and the
    /// metrics' `J_IV` are taken there).
    pub start: Network,
    /// The trained network.
    pub trained: Network,
    /// The optimizer's report.
    pub report: LmReport,
    /// The steps of a physics-guided run (`metrics.method`); None for a plain network.
    pub method: Option<Method>,
}

/// The initial network of a job: the seeded architecture (random and physics inits; the
/// physics part is added by [`fit`]), the given weights, or an earlier job's model, which
/// `earlier(job_id)` reads.
pub fn initial_network<E: From<ModelError>>(
    spec: &JobSpec,
    ts: f64,
    earlier: impl FnOnce(&str) -> Result<Network, E>,
) -> Result<Network, E> {
    match &spec.init {
        InitSpec::Random { seed, .. } | InitSpec::Physics { seed } => {
            let transform = spec.input_transform.as_deref();
            let mut net = Network::from_architecture(ts, spec.lags, transform, &spec.hidden)?;
            net.randomize(*seed);
            Ok(net)
        }
        InitSpec::Weights { model } => Ok(Network::from_document(model)?),
        InitSpec::Job { job_id } => earlier(job_id),
    }
}

/// The data a job trains on: the average of its repetitions when it asks for one (or is
/// `auto` on repetitions), else `raw` itself (see [`experiments::averaged_for`]).
pub fn prepare(spec: &JobSpec, raw: &TrainingData) -> Result<Option<Averaged>, PipelineError> {
    experiments::averaged_for(spec.criterion, spec.preprocess, raw)
}

/// Trains the job `spec` from `net` (its initial network, already resolved) on `raw`, or
/// on `averaged` (from [`prepare`]) when there is one.
pub fn fit(
    spec: &JobSpec,
    mut net: Network,
    raw: &TrainingData,
    averaged: Option<&Averaged>,
    supervision: &mut dyn Supervision,
) -> Result<Fitted, PipelineError> {
    let data = averaged.map_or(*raw, |a| a.data());
    let mut steps = Vec::new();
    if matches!(spec.init, InitSpec::Physics { .. }) {
        (net, steps) = physics::physics_start(&net, spec.physics.as_ref(), &data)?;
    }
    let mut regularization = spec.regularization;
    let mut repeated = None;
    match (spec.criterion, regularization, averaged) {
        (CriterionKind::Auto, None, Some(avg)) => {
            let (reg, pre) = experiments::auto_repeated(&net, raw, avg)?;
            repeated = Some((avg.count, pre[1].cost));
            regularization = Some(reg);
            steps.splice(0..0, pre);
        }
        (CriterionKind::Auto, None, None) => {
            if let Some((reg, step)) = physics::auto_single(&steps, &data, net.lags) {
                regularization = Some(reg);
                steps.push(step);
            }
        }
        _ => {}
    }
    let resume = supervision.start(&net);
    let (start, resume) = restarted(spec, net, resume, &data)?;
    let hook = |p: &Progress, st: &LmState| supervision.after_iteration(p, st);
    let physics_only = spec.physics.as_ref().is_some_and(|p| !p.network);
    let (trained, report) = if physics_only && start.physics.is_some() {
        // The closed-form physical model alone: nothing to optimize.
        (start.clone(), physics::closed_form_report(&start, &data)?)
    } else if start.physics.is_some() {
        let (kind, opts) = (spec.criterion, &spec.optimizer);
        physics::train_joint(&start, resume, kind, regularization, &data, opts, hook)?
    } else {
        let ins = spec.instruments.as_ref();
        train_from(
            &start,
            resume,
            spec.criterion,
            ins,
            &data,
            &spec.optimizer,
            hook,
        )?
    };
    let method = start.physics.is_some().then(|| {
        let has_r = data.r.is_some();
        if physics_only {
            return physics::physics_only_method(steps, has_r);
        }
        let mut method = physics::method(steps, spec.criterion, regularization, &report, has_r);
        if let (Some((p, sigma_d2)), Some(reg)) = (repeated, regularization) {
            method.limitations = experiments::repeated_limitations(reg, p, sigma_d2);
        }
        method
    });
    Ok(Fitted {
        start,
        trained,
        report,
        method,
    })
}

/// A random init with restarts, not resumed from a checkpoint: the best seed's network and
/// its short run's state (`pipeline::best_restart`); otherwise `net` and `resume` as given.
fn restarted(
    spec: &JobSpec,
    net: Network,
    resume: Option<LmState>,
    data: &TrainingData,
) -> Result<(Network, Option<LmState>), PipelineError> {
    if let (None, InitSpec::Random { seed, restarts }) = (&resume, &spec.init)
        && *restarts > 1
    {
        let ins = spec.instruments.as_ref();
        let (kind, opts) = (spec.criterion, &spec.optimizer);
        if let Some((best, st)) = best_restart(&net, *seed, *restarts, kind, ins, data, opts)? {
            return Ok((best, Some(st)));
        }
    }
    Ok((net, resume))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::simulation::SimulationSpec;
    use crate::study::{Estimator, StudySpec};

    /// A physics-only job (`model.physics.network: false`, the studies' `physics_ls` and
    /// `physics_iv`) is the closed-form physical model and nothing else: no LM iteration,
    /// the feedforward equal to `m d2y + c dy + f tanh(dy / eps)` computed by hand from the
    /// recorded eps and theta, theta by the closed form asked for, and IV without r
    /// refused.
    #[test]
    fn a_physics_only_job_is_the_closed_form_model() {
        let mut sim = SimulationSpec::default();
        sim.disturbance.sigma = 0.005;
        sim.seed = 3;
        let sig = sim.run(None).unwrap();
        let ts = sim.ts;
        let data = TrainingData::single(&sig.u, &sig.y, Some(&sig.r));
        let mut thetas = Vec::new();
        for (est, criterion) in [(Estimator::PhysicsLs, "ls"), (Estimator::PhysicsIv, "iv")] {
            let mut spec = StudySpec::default().phi0_job("d");
            spec.init = InitSpec::Physics { seed: 1 };
            spec.physics = est.physics();
            let net = initial_network::<PipelineError>(&spec, ts, |_| unreachable!()).unwrap();
            let fitted = fit(&spec, net, &data, None, &mut Unsupervised).unwrap();
            assert_eq!(fitted.report.iterations, 0);
            let method = fitted.method.unwrap();
            let closed = method
                .steps
                .iter()
                .find(|s| s.step == "physics_closed_form")
                .unwrap();
            assert_eq!(closed.criterion, criterion);
            let names: Vec<&str> = method.steps.iter().map(|s| s.step.as_str()).collect();
            assert_eq!(names, ["eps_scan", "physics_closed_form"]);
            let trained = &fitted.trained;
            let ph = trained.physics.as_ref().unwrap();
            let (eps, theta) = (ph.eps.unwrap(), ph.weights.clone());
            let f = trained.evaluate(&sig.y);
            let y = &sig.y;
            for k in 2..y.len() {
                let dx = (y[k] - y[k - 1]) / ts;
                let d2x = (y[k] - 2.0 * y[k - 1] + y[k - 2]) / (ts * ts);
                let want = theta[0] * d2x + theta[1] * dx + theta[2] * (dx / eps).tanh();
                assert!(
                    (f[k] - want).abs() <= 1e-9 * (1.0 + want.abs()),
                    "{est:?} k={k}: {} vs {want}",
                    f[k]
                );
            }
            thetas.push(theta);
        }
        // Both closed forms see the 5 kg mass; their instruments differ, so theta does.
        for t in &thetas {
            assert!((t[0] - 5.0).abs() < 0.01 * 5.0, "{t:?}");
        }
        assert_ne!(thetas[0], thetas[1]);
        let mut spec = StudySpec::default().phi0_job("d");
        spec.init = InitSpec::Physics { seed: 1 };
        spec.physics = Estimator::PhysicsIv.physics();
        let net = initial_network::<PipelineError>(&spec, ts, |_| unreachable!()).unwrap();
        let no_r = TrainingData::single(&sig.u, &sig.y, None);
        let err = fit(&spec, net, &no_r, None, &mut Unsupervised).err();
        assert_eq!(err, Some(PipelineError::NoReference));
    }
}
