//! The training pipeline, shared by the job workers and the in-process study (`ivnn
//! reproduce`), so that a study run in-process is the same computation as its job; and the
//! specification of a training job it runs from ([`spec`]).
//!
//! [`fit`] is its one dispatcher. A job's spec goes down once, each step in its own file,
//! none calling back up or sideways:
//!
//! 1. prepare ([`data`]): the average of the repetitions when the job asks for one (or is
//!    `auto` on repetitions), else the raw data;
//! 2. choose the model (here): the job's initial network, then a plain network to
//!    [`plain`], a physics-guided one ([`is_guided`]) to [`guided`];
//! 3. the criterion: [`criterion`] for a plain network (LS, IV and its instruments; the
//!    restarts' short runs and cross-experiment IV's rounds in [`plain`]), the joint
//!    objective and `auto`'s penalties for a physics-guided one ([`guided`]);
//! 4. LM (`crate::train`), under the caller's [`Supervision`] (progress, checkpoints,
//!    cancellation);
//! 5. metrics ([`judging`], [`Fitted::metrics`]), once the caller has seen the run end.
//!
//! The caller reads what the pipeline cannot: the datasets, and the model of an earlier
//! job that a `job` init names (`jobs::result`), before it calls [`fit`].

pub mod criterion;
pub mod data;
pub mod guided;
pub mod judging;
pub mod plain;
pub mod spec;
pub mod supervision;

pub use data::{Fitted, PipelineError, TrainingData};
pub use judging::Judges;
pub use supervision::{Supervision, Unsupervised};

use crate::nn::Network;
use spec::{InitSpec, JobSpec};

/// Trains the job `spec` on `raw` (its datasets' signals, sampled every `ts` seconds):
/// prepares the data, builds the initial network (`earlier` is the model of the earlier
/// job a `job` init names, read by the caller), and trains it as a plain or as a
/// physics-guided model under `supervision`. The metrics follow with
/// [`Fitted::metrics`].
pub fn fit(
    spec: &JobSpec,
    ts: f64,
    earlier: Option<&Network>,
    raw: &TrainingData,
    supervision: &mut dyn Supervision,
) -> Result<Fitted, PipelineError> {
    let averaged = data::averaged_for(spec.criterion, spec.preprocess, raw)?;
    let prepared = averaged.as_ref().map_or(*raw, data::Averaged::data);
    let net = initial_network(spec, ts, earlier)?;
    let fitted = if is_guided(&spec.init, &net) {
        guided::fit(spec, net, raw, averaged.as_ref(), &prepared, supervision)?
    } else {
        plain::fit(spec, net, &prepared, supervision)?
    };
    Ok(Fitted { averaged, ..fitted })
}

/// Whether a job trains a physics-guided model: a physics init, or a start model with a
/// physical part; the one statement of the rule, which the request's validation
/// (`domain::jobs`) applies too.
pub fn is_guided(init: &InitSpec, net: &Network) -> bool {
    matches!(init, InitSpec::Physics { .. }) || net.physics.is_some()
}

/// The initial network of a job: the seeded architecture (random and physics inits; the
/// physics part is added by [`guided::fit`]), the given weights, or `earlier`, the model of
/// the earlier job a `job` init names.
pub fn initial_network(
    spec: &JobSpec,
    ts: f64,
    earlier: Option<&Network>,
) -> Result<Network, PipelineError> {
    let model = PipelineError::Model;
    match &spec.init {
        InitSpec::Random { seed, .. } | InitSpec::Physics { seed } => {
            let transform = spec.input_transform.as_deref();
            let mut net = Network::from_architecture(ts, spec.lags, transform, &spec.hidden)
                .map_err(model)?;
            net.randomize(*seed);
            Ok(net)
        }
        InitSpec::Weights { model: doc } => Network::from_document(doc).map_err(model),
        InitSpec::Job { job_id } => earlier
            .cloned()
            .ok_or_else(|| PipelineError::NoEarlierModel(job_id.clone())),
    }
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
            let fitted = fit(&spec, ts, None, &data, &mut Unsupervised).unwrap();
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
        let no_r = TrainingData::single(&sig.u, &sig.y, None);
        let err = fit(&spec, ts, None, &no_r, &mut Unsupervised).err();
        assert_eq!(err, Some(PipelineError::NoReference));
    }
}
