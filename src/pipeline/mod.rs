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
/// prepares the data (the validation split and the input delay's alignment, then the
/// average), builds the initial network (`earlier` is the model of the earlier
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
    let fraction = spec.validation.map(|v| v.fraction);
    let aligned = data::Prepared::of(raw, spec.delay, fraction);
    let raw = &aligned.train(raw);
    let averaged = data::averaged_for(spec.criterion, spec.preprocess, raw)?;
    let prepared = averaged.as_ref().map_or(*raw, data::Averaged::data);
    let net = initial_network(spec, ts, earlier)?;
    let mut fitted = if is_guided(&spec.init, &net) {
        guided::fit(spec, net, raw, averaged.as_ref(), &prepared, supervision)?
    } else {
        plain::fit(spec, net, &prepared, supervision)?
    };
    fitted.trained.delay = spec.delay;
    Ok(Fitted {
        averaged,
        prepared: aligned,
        ..fitted
    })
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

    /// A log of the default loop (sigma = 0.005) with an input delay of two samples made by
    /// hand: the logged u(k) is the force that acts on the plant at k + 2 (u_log(k) =
    /// u(k + 2)). A physics-only IV job (b(r) instruments) with `delay: 2` pairs u_log(k)
    /// with y up to k + 2 and finds the 5 kg mass within 1 %; with delay 0 the pairing is
    /// off by two samples: the mass is worse and the residual several times larger.
    /// Measured: delay 0 5.0478 kg (rms 0.0502 N), delay 2 5.00001 kg (rms 0.0071 N).
    fn delayed_log() -> (Vec<f64>, Vec<f64>, Vec<f64>, f64) {
        let mut sim = SimulationSpec::default();
        sim.disturbance.sigma = 0.005;
        sim.seed = 3;
        let sig = sim.run(None).unwrap();
        let n = sig.u.len() - 2;
        let u_log = sig.u[2..].to_vec();
        (u_log, sig.y[..n].to_vec(), sig.r[..n].to_vec(), sim.ts)
    }

    fn physics_iv_job(delay: usize) -> JobSpec {
        let mut spec = StudySpec::default().phi0_job("d");
        spec.init = InitSpec::Physics { seed: 1 };
        spec.physics = Estimator::PhysicsIv.physics();
        spec.delay = delay;
        spec
    }

    #[test]
    fn the_delay_recovers_the_mass_of_a_delayed_log() {
        let (u, y, r, ts) = delayed_log();
        let data = TrainingData::single(&u, &y, Some(&r));
        let mass = |delay| {
            let fitted = fit(&physics_iv_job(delay), ts, None, &data, &mut Unsupervised).unwrap();
            assert_eq!(fitted.trained.delay, delay);
            let metrics = fitted.metrics(&physics_iv_job(delay), &data, &Judges::default(), 0.0);
            let m = fitted.trained.physics.as_ref().unwrap().weights[0];
            (m, metrics.unwrap().train_residual_rms)
        };
        let ((m0, rms0), (m2, rms2)) = (mass(0), mass(2));
        eprintln!(
            "mass: delay 0 {m0:.4} kg (rms {rms0:.4} N), delay 2 {m2:.5} kg (rms {rms2:.4} N)"
        );
        assert!((m2 - 5.0).abs() < 1e-3 * 5.0, "{m2}");
        assert!((m0 - 5.0).abs() > 5e-3 * 5.0, "{m0}");
        assert!(rms2 < 0.5 * rms0, "{rms2} vs {rms0}");
    }

    /// `validation: {fraction: 0.2}` with delay 2: the job trains on the first 80 % and
    /// reports as `validation_residual_rms` the rms of u(k) - F(y up to k + 2) over the
    /// last 20 %, here recomputed by hand from the trained model's `evaluate` on the
    /// held-out y alone (its first `lags` aligned samples have no delay line and are left
    /// out); the training residual is over the training part only.
    #[test]
    fn validation_residual_rms_is_the_rms_over_the_held_out_part() {
        let (u, y, r, ts) = delayed_log();
        let data = TrainingData::single(&u, &y, Some(&r));
        let mut spec = physics_iv_job(2);
        spec.validation = Some(spec::ValidationSpec { fraction: 0.2 });
        let fitted = fit(&spec, ts, None, &data, &mut Unsupervised).unwrap();
        let metrics = fitted
            .metrics(&spec, &data, &Judges::default(), 0.0)
            .unwrap();
        let n = u.len();
        let held = (0.2 * n as f64).round() as usize;
        let cut = n - held;
        let net = &fitted.trained;
        let (p, d) = (net.lags, 2);
        let f = net.evaluate(&y[cut..]);
        let e: Vec<f64> = (p..held - d).map(|j| u[cut + j] - f[j + d]).collect();
        let want = (e.iter().map(|v| v * v).sum::<f64>() / e.len() as f64).sqrt();
        let got = metrics.validation_residual_rms.unwrap();
        eprintln!(
            "validation rms {got:.6} N (by hand {want:.6}), train {:.6} N",
            metrics.train_residual_rms
        );
        assert!((got - want).abs() <= 1e-12 * want, "{got} vs {want}");
        let train = fitted.data(&data);
        assert_eq!(train.u.len(), cut - d);
        assert_eq!(train.u, &u[..cut - d]);
        assert_eq!(train.y, &y[d..cut]);
        let t = crate::train::metrics::residuals(net, train.u, train.y);
        let train_rms = (t.iter().map(|v| v * v).sum::<f64>() / t.len() as f64).sqrt();
        assert!((metrics.train_residual_rms - train_rms).abs() <= 1e-12 * train_rms);
        // Without the option nothing is held out.
        let plain = fit(&physics_iv_job(2), ts, None, &data, &mut Unsupervised).unwrap();
        let m = plain.metrics(&physics_iv_job(2), &data, &Judges::default(), 0.0);
        assert_eq!(m.unwrap().validation_residual_rms, None);
    }
}
