//! The training of a physics-guided model (docs/estimators.md, section 5): the start (eps
//! by scan, theta in closed form, the network small around it), `auto`'s choice of the
//! penalties (from the physics residual of one experiment, or from the spread of averaged
//! repetitions), the joint LM (LS + orthogonal-projection penalty + ridge, or the ridge
//! continuation) and the record of the steps taken.

use std::ops::ControlFlow;

use super::data::{
    Averaged, Fitted, PipelineError, TrainingData, lm_start, noise_variance, trains_physics_guided,
};
use super::spec::{ClosedForm, InitSpec, JobSpec, Method, MethodStep, PhysicsSpec, Regularization};
use super::supervision::Supervision;
use crate::nn::{BasisFn, Network, Physics};
use crate::train::joint::{Joint, eps_candidates, fit_theta, physics_sse};
use crate::train::{
    CriterionKind, LeastSquares, LmOptions, LmReport, LmState, Progress, Termination, lm,
};

/// Basis of `auto` and of a physics init without one: mass, viscous and smoothed Coulomb
/// friction (docs/estimators.md, section 2: `x` and `one` add nothing on the default plant).
pub const DEFAULT_BASIS: [BasisFn; 3] = [BasisFn::D2x, BasisFn::Dx, BasisFn::SignDx];

/// Scale of the network's output layer at a physics start: NN ~ 0, the physics carries
/// the fit at first.
pub const OUTPUT_SCALE: f64 = 0.01;

/// LM iterations of `auto`'s joint step (capped by `optimizer.max_iterations`); 300-600
/// were measured to suffice (docs/estimators.md, section 5).
pub const AUTO_ITERATIONS: usize = 400;

/// `auto`'s penalties: lambda = 1, mu = 1e-4 (docs/estimators.md, section 3).
pub const AUTO_REGULARIZATION: Regularization = Regularization {
    orthogonal: 1.0,
    ridge: 1e-4,
};

/// Trains the physics-guided job `spec` from `net` (its initial network; the physics start
/// is made here for a physics init) on `data`, which is `averaged` when there is an average
/// of the `raw` repetitions: `auto`'s penalties, then LM (none for the physical model
/// alone), resumed from the saved state `supervision` gives, and the method record.
pub fn fit(
    spec: &JobSpec,
    mut net: Network,
    raw: &TrainingData,
    averaged: Option<&Averaged>,
    data: &TrainingData,
    supervision: &mut dyn Supervision,
) -> Result<Fitted, PipelineError> {
    let mut steps = Vec::new();
    if matches!(spec.init, InitSpec::Physics { .. }) {
        (net, steps) = physics_start(&net, spec.physics.as_ref(), data)?;
    }
    let mut regularization = spec.regularization;
    let mut repeated = None;
    match (spec.criterion, regularization, averaged) {
        (CriterionKind::Auto, None, Some(avg)) => {
            let (reg, pre) = auto_repeated(&net, raw, avg)?;
            repeated = Some((avg.count, pre[1].cost));
            regularization = Some(reg);
            steps.splice(0..0, pre);
        }
        (CriterionKind::Auto, None, None) => {
            if let Some((reg, step)) = auto_single(&steps, data, net.lags) {
                regularization = Some(reg);
                steps.push(step);
            }
        }
        _ => {}
    }
    let resume = supervision.start(&net);
    let start = net;
    let hook = |p: &Progress, st: &LmState| supervision.after_iteration(p, st);
    let physics_only = spec.physics.as_ref().is_some_and(|p| !p.network);
    let (trained, report) = if physics_only && start.physics.is_some() {
        // The closed-form physical model alone: nothing to optimize.
        (start.clone(), closed_form_report(&start, data)?)
    } else {
        let (kind, opts) = (spec.criterion, &spec.optimizer);
        train_joint(&start, resume, kind, regularization, data, opts, hook)?
    };
    let has_r = data.r.is_some();
    let method = if physics_only {
        physics_only_method(steps, has_r)
    } else {
        let mut method = method(steps, spec.criterion, regularization, &report, has_r);
        if let (Some((p, sigma_d2)), Some(reg)) = (repeated, regularization) {
            method.limitations = repeated_limitations(reg, p, sigma_d2);
        }
        method
    };
    Ok(Fitted {
        start,
        trained,
        report,
        method: Some(method),
        averaged: None,
        prepared: Default::default(),
    })
}

/// kappa of `mu = kappa sigma_d^2 / P`, 1/N^2 x N^2 per parameter^2: measured so that the
/// default plant at sigma = 0.005 gives mu = 1e-4 at P = 1 and 1e-5 near P = 8
/// (docs/estimators.md, section 3).
pub const KAPPA: f64 = 4.0;

/// The smallest ridge `auto` uses: the unregularized physics-guided fit tracks 20x worse
/// (docs/estimators.md, section 5: keep mu >= 1e-6).
pub const MIN_RIDGE: f64 = 1e-6;

/// The ridge for P averaged repetitions with per-sample noise variance `sigma_d2` (N^2).
pub fn ridge_for(sigma_d2: f64, p: usize) -> f64 {
    (KAPPA * sigma_d2 / p.max(1) as f64).max(MIN_RIDGE)
}

/// `auto` on one experiment (or on experiments that do not repeat one reference): the
/// ridge from the per-sample variance `s^2 = SSE / rows` of the closed-form physics fit in
/// `steps`, `mu = max(kappa s^2, AUTO_REGULARIZATION.ridge)`. `s^2` holds the disturbance
/// and the model error the network is to learn, so it bounds sigma_d^2 from above; with
/// the fixed mu = 1e-4, sigma = 0.01 N let the network fit the noise (tracking 0.09 m
/// against 3.7e-4 m with mu = 3e-4, docs/estimators.md section 8). None without a
/// closed-form step (a start from a given physics-guided model keeps auto's defaults).
pub fn auto_single(
    steps: &[MethodStep],
    data: &TrainingData,
    lags: usize,
) -> Option<(Regularization, MethodStep)> {
    let sse = steps
        .iter()
        .rev()
        .find(|s| s.step == "physics_closed_form")?
        .cost;
    let rows: usize = data
        .ranges()
        .iter()
        .map(|r| r.len().saturating_sub(lags))
        .sum();
    if !sse.is_finite() || rows == 0 {
        return None;
    }
    let s2 = sse / rows as f64;
    let reg = Regularization {
        orthogonal: AUTO_REGULARIZATION.orthogonal,
        ridge: ridge_for(s2, 1).max(AUTO_REGULARIZATION.ridge),
    };
    let step = MethodStep {
        step: "noise_variance".into(),
        criterion: "physics_residual".into(),
        iterations: 0,
        cost: s2,
    };
    Some((reg, step))
}

/// `auto` on P averaged repetitions: the penalties (orthogonal as for one experiment, the
/// ridge `mu = kappa sigma_d^2 / P` from the noise variance of the raw experiments around
/// the physics start `start`) and the steps that chose them.
pub fn auto_repeated(
    start: &Network,
    raw: &TrainingData,
    averaged: &Averaged,
) -> Result<(Regularization, Vec<MethodStep>), PipelineError> {
    let sigma_d2 = noise_variance(start, raw).map_err(PipelineError::Experiments)?;
    let ridge = ridge_for(sigma_d2, averaged.count);
    let steps = vec![
        MethodStep {
            step: "average".into(),
            criterion: "mean".into(),
            iterations: averaged.count,
            cost: 0.0,
        },
        MethodStep {
            step: "noise_variance".into(),
            criterion: "repetition_spread".into(),
            iterations: averaged.count,
            cost: sigma_d2,
        },
    ];
    let reg = Regularization {
        orthogonal: AUTO_REGULARIZATION.orthogonal,
        ridge,
    };
    Ok((reg, steps))
}

/// What `auto` on P averaged repetitions could not correct, in words.
pub fn repeated_limitations(reg: Regularization, p: usize, sigma_d2: f64) -> Vec<String> {
    vec![
        format!(
            "{p} repetitions of one reference were averaged: the noise variance falls by {p}, \
             so the errors-in-variables bias of LS falls with it but does not vanish"
        ),
        format!(
            "noise variance sigma_d^2 = {sigma_d2:.3e} N^2 estimated from the spread of the \
             repetitions around the physics fit; ridge mu = max({KAPPA} sigma_d^2 / {p}, \
             {MIN_RIDGE:e}) = {:.3e} toward the physics start (orthogonal penalty lambda = {})",
            reg.ridge, reg.orthogonal
        ),
    ]
}

/// The penalties of a physics-guided job: the request's, else auto's defaults for `auto`,
/// else none (plain LS on the physics-guided model).
pub fn regularization(kind: CriterionKind, given: Option<Regularization>) -> Regularization {
    given.unwrap_or(match kind {
        CriterionKind::Auto => AUTO_REGULARIZATION,
        _ => Regularization {
            orthogonal: 0.0,
            ridge: 0.0,
        },
    })
}

/// The physics start from a randomized network `net`: eps by the scan when the basis has
/// `sign_dx` and none is given, theta in closed form (as `closed_form` says; by default IV
/// with instruments b(r) when the data have r, LS otherwise), the network's output layer
/// scaled by [`OUTPUT_SCALE`] (by 0 when the spec has no network).
/// Returns the network with its physical part and the steps taken.
pub fn physics_start(
    net: &Network,
    spec: Option<&PhysicsSpec>,
    data: &TrainingData,
) -> Result<(Network, Vec<MethodStep>), PipelineError> {
    let basis = spec.map_or_else(|| DEFAULT_BASIS.to_vec(), |s| s.basis.clone());
    let given_eps = spec.and_then(|s| s.eps);
    let (ts, lags) = (net.ts, net.lags);
    let ranges = data.ranges();
    let mut steps = Vec::new();
    let eps = match (basis.contains(&BasisFn::SignDx), given_eps) {
        (true, None) => {
            let mut best: Option<(f64, f64)> = None;
            let candidates = eps_candidates(data.y, ts, &ranges);
            for &eps in &candidates {
                let mut ph = Physics::new(basis.clone(), Some(eps), lags)?;
                ph.weights = fit_theta(&ph, ts, lags, data.u, data.y, data.y, &ranges);
                let sse = physics_sse(&ph, ts, lags, data.u, data.y, &ranges);
                if sse.is_finite() && best.is_none_or(|(_, b)| sse < b) {
                    best = Some((eps, sse));
                }
            }
            let (eps, sse) = best.unwrap_or((candidates[0], f64::NAN));
            steps.push(MethodStep {
                step: "eps_scan".into(),
                criterion: "ls".into(),
                iterations: candidates.len(),
                cost: sse,
            });
            Some(eps)
        }
        (_, e) => e,
    };
    let mut physics = Physics::new(basis, eps, lags)?;
    let closed_form = spec.and_then(|s| s.closed_form);
    let (z, criterion) = match (closed_form, data.r) {
        (Some(ClosedForm::Iv), None) => return Err(PipelineError::NoReference),
        (Some(ClosedForm::Ls), _) | (None, None) => (data.y, "ls"),
        (_, Some(r)) => (r, "iv"),
    };
    physics.weights = fit_theta(&physics, ts, lags, data.u, data.y, z, &ranges);
    steps.push(MethodStep {
        step: "physics_closed_form".into(),
        criterion: criterion.into(),
        iterations: 0,
        cost: physics_sse(&physics, ts, lags, data.u, data.y, &ranges),
    });
    // Without a network the output layer is zero: F = theta^T b exactly.
    let scale = if spec.is_none_or(|s| s.network) {
        OUTPUT_SCALE
    } else {
        0.0
    };
    let mut start = net.clone();
    if let Some(last) = start.layers.last().copied() {
        for w in &mut start.params[last.offset..last.offset + last.n_params()] {
            *w *= scale;
        }
    }
    start.physics = Some(physics);
    Ok((start, steps))
}

/// LM on the joint objective of a physics-guided `net` (LS data rows, `lambda` orthogonal
/// penalty, `mu` ridge toward the start), resuming from a saved state when given.
pub fn train_joint(
    net: &Network,
    resume: Option<LmState>,
    kind: CriterionKind,
    given: Option<Regularization>,
    data: &TrainingData,
    opts: &LmOptions,
    hook: impl FnMut(&Progress, &LmState) -> ControlFlow<()>,
) -> Result<(Network, LmReport), PipelineError> {
    if !trains_physics_guided(kind) {
        return Err(PipelineError::PhysicsIv);
    }
    let mut phi0 = net.params.clone();
    if let Some(ph) = &net.physics {
        phi0.extend_from_slice(&ph.weights);
    }
    let rep = if kind == CriterionKind::Ls && given.is_none() {
        continuation(net, resume, phi0, data, opts, hook)?
    } else {
        let reg = regularization(kind, given);
        let ridge = (reg.ridge > 0.0).then(|| (reg.ridge, phi0.clone()));
        let obj = joint(net, data, reg.orthogonal, ridge)?;
        let mut opts = *opts;
        if kind == CriterionKind::Auto {
            opts.max_iterations = opts.max_iterations.min(AUTO_ITERATIONS);
        }
        lm::run(&obj, lm_start(&obj, resume, phi0), &opts.check()?, hook)
    };
    let mut trained = net.clone();
    let pn = trained.n_params();
    trained.params = rep.params[..pn].to_vec();
    if let Some(ph) = trained.physics.as_mut() {
        ph.weights = rep.params[pn..].to_vec();
    }
    Ok((trained, rep))
}

/// The report of a physics-guided model that is not trained (`model.physics.network:
/// false`): its parameters, no iteration, and its LS cost on `data` (N^2) as the first and
/// the last cost. One cost pass: no Jacobian, no LM.
pub fn closed_form_report(net: &Network, data: &TrainingData) -> Result<LmReport, PipelineError> {
    let mut params = net.params.clone();
    if let Some(ph) = &net.physics {
        params.extend_from_slice(&ph.weights);
    }
    let cost = joint(net, data, 0.0, None)?.cost(&params);
    Ok(LmReport {
        params,
        iterations: 0,
        termination: Termination::MaxIterations,
        cost_initial: cost,
        cost_final: cost,
        cost_history: Vec::new(),
        evaluations: 0,
    })
}

/// The ridge schedule of an LS job from a physics start without a `regularization`:
/// mu (N^2 per unit parameter^2) of each stage, each stage pulled toward where the last one
/// ended, with the orthogonal penalty [`CONTINUATION_ORTHOGONAL`]. A strong pull first keeps
/// the network near the physics while it finds its shape, the last stage is plain LS +
/// penalty (docs/estimators.md, section 4: 3.6e-5 m / 8.6e-6 N on the noiseless loop).
pub const CONTINUATION: [f64; 4] = [1e-6, 1e-8, 0.0, 0.0];

/// (The two last stages have the same objective; the second restarts the damping and the
/// scaling `D`, which measured 1.1e-4 m -> 3.6e-5 m, where one stage as long reached 2.4e-4.)
///
/// lambda of the continuation's stages, dimensionless.
pub const CONTINUATION_ORTHOGONAL: f64 = 1.0;

/// `max_iterations` of an LS job from a physics start when the request gives no
/// `optimizer`: 1500 per stage of [`CONTINUATION`] (about 55 CPU s at N = 5435).
pub const CONTINUATION_ITERATIONS: usize = 6000;

/// The joint objective of a physics-guided `net` on `data`.
fn joint<'a>(
    net: &'a Network,
    data: &TrainingData<'a>,
    lambda: f64,
    ridge: Option<(f64, Vec<f64>)>,
) -> Result<Joint<'a>, PipelineError> {
    Joint::with_experiments(net, data.u, data.y, lambda, ridge, data.ranges()).ok_or(
        PipelineError::Physics(crate::nn::ModelError::new(
            "/physics",
            "the model has no physical part",
        )),
    )
}

/// LM through the stages of [`CONTINUATION`]: stage k ends at iteration
/// `max_iterations * (k + 1) / stages` (or earlier by a tolerance) and the next starts
/// from its parameters, with a fresh damping. One optimizer state runs through, carrying
/// its stage, so a checkpoint resumes in the right stage with the right anchor.
fn continuation(
    net: &Network,
    resume: Option<LmState>,
    phi0: Vec<f64>,
    data: &TrainingData,
    opts: &LmOptions,
    mut hook: impl FnMut(&Progress, &LmState) -> ControlFlow<()>,
) -> Result<LmReport, PipelineError> {
    let (stages, total) = (CONTINUATION.len(), opts.max_iterations);
    let first = resume.as_ref().map_or(0, |st| st.stage.min(stages - 1));
    let mut state = resume;
    for (k, &mu) in CONTINUATION.iter().enumerate().skip(first) {
        let anchor = match &state {
            Some(st) if !st.stage_start.is_empty() => st.stage_start.clone(),
            _ => phi0.clone(),
        };
        let obj = joint(
            net,
            data,
            CONTINUATION_ORTHOGONAL,
            (mu > 0.0).then_some((mu, anchor)),
        )?;
        let stage_opts = LmOptions {
            max_iterations: total * (k + 1) / stages,
            ..*opts
        };
        let (mut seen, mut cancelled) = (state.clone(), false);
        let start = lm_start(&obj, state.take(), phi0.clone());
        let rep = lm::run(&obj, start, &stage_opts.check()?, |p, st| {
            let flow = hook(
                &Progress {
                    max_iterations: total,
                    ..*p
                },
                st,
            );
            cancelled |= flow.is_break();
            seen = Some(st.clone());
            flow
        });
        let Some(mut st) = seen.filter(|_| !cancelled && k + 1 < stages) else {
            return Ok(rep);
        };
        let next = CONTINUATION[k + 1];
        let ridge = (next > 0.0).then(|| (next, st.params.clone()));
        let cost = joint(net, data, CONTINUATION_ORTHOGONAL, ridge)?.cost(&st.params);
        st.next_stage(cost);
        state = Some(st);
    }
    unreachable!("the last stage returns")
}

/// The joint step as a [`MethodStep`].
pub fn joint_step(reg: Regularization, rep: &LmReport) -> MethodStep {
    let mut criterion = String::from("ls");
    if reg.orthogonal > 0.0 {
        criterion.push_str("+orthogonal");
    }
    if reg.ridge > 0.0 {
        criterion.push_str("+ridge");
    }
    MethodStep {
        step: "joint_lm".into(),
        criterion,
        iterations: rep.iterations,
        cost: rep.cost_final,
    }
}

/// What one experiment cannot correct, in words (docs/estimators.md, sections 1 and 5).
pub fn limitations(reg: Regularization, has_r: bool) -> Vec<String> {
    let mut v = vec![
        "one experiment: the noise in y enters the regressors (errors in variables), so the \
         LS data term is biased and the bias cannot be averaged away without repeated \
         experiments"
            .to_string(),
        format!(
            "the network's variance is limited instead by the physics prior and the ridge \
             mu = {} toward the physics start (orthogonal penalty lambda = {})",
            reg.ridge, reg.orthogonal
        ),
    ];
    if !has_r {
        v.push(
            "no reference r: theta is the LS estimate, not the closed-loop-consistent IV one"
                .to_string(),
        );
    }
    v
}

/// The record of a physics-only job (`model.physics.network: false`): the start's steps,
/// no optimizer step, and what the closed-form model alone leaves uncorrected.
pub fn physics_only_method(steps: Vec<MethodStep>, has_r: bool) -> Method {
    let ls = steps
        .iter()
        .rev()
        .find(|s| s.step == "physics_closed_form")
        .is_some_and(|s| s.criterion == "ls");
    let mut limitations = vec![
        "no network is trained (model.physics.network false): the feedforward is the          closed-form physical model theta^T b alone, and what the basis cannot express          stays in the tracking error"
            .to_string(),
    ];
    if ls {
        limitations.push(
            if has_r {
                "theta is the LS estimate: the noise in y enters b(y) (errors in variables);                  closed_form iv (instruments b(r)) is consistent in closed loop"
            } else {
                "no reference r: theta is the LS estimate, not the closed-loop-consistent IV one"
            }
            .to_string(),
        );
    }
    Method { steps, limitations }
}

/// The record of a physics-guided job: the start's steps, the joint step, the limits.
pub fn method(
    mut steps: Vec<MethodStep>,
    kind: CriterionKind,
    given: Option<Regularization>,
    rep: &LmReport,
    has_r: bool,
) -> Method {
    let reg = regularization(kind, given);
    let mut step = joint_step(reg, rep);
    if kind == CriterionKind::Ls && given.is_none() {
        step.step = "continuation_lm".into();
        step.criterion = format!("ls+orthogonal+ridge {CONTINUATION:?}");
    }
    steps.push(step);
    Method {
        steps,
        limitations: limitations(reg, has_r),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::simulation::SimulationSpec;
    use crate::domain::simulations::repetition_seed;
    use crate::nn::InputTransform;

    #[test]
    fn auto_on_one_experiment_scales_its_ridge_with_the_physics_residual() {
        let (u, y) = (vec![0.0; 102], vec![0.0; 102]);
        let data = TrainingData::single(&u, &y, None);
        let closed = |cost: f64| MethodStep {
            step: "physics_closed_form".into(),
            criterion: "iv".into(),
            iterations: 0,
            cost,
        };
        // 100 rows (102 samples, 2 lags): s^2 = 0.05 / 100 = 5e-4, mu = 4 s^2 = 2e-3.
        let (reg, step) = auto_single(&[closed(0.05)], &data, 2).unwrap();
        assert!((step.cost - 5e-4).abs() < 1e-18 && step.step == "noise_variance");
        assert!((reg.ridge - 2e-3).abs() < 1e-15, "{reg:?}");
        assert_eq!(reg.orthogonal, AUTO_REGULARIZATION.orthogonal);
        // A small residual keeps auto's default ridge as the floor.
        let (reg, _) = auto_single(&[closed(1e-4)], &data, 2).unwrap();
        assert_eq!(reg.ridge, AUTO_REGULARIZATION.ridge);
        // Without a closed-form step (a start from a given model) nothing is chosen.
        assert!(auto_single(&[], &data, 2).is_none());
        assert!(auto_single(&[closed(f64::NAN)], &data, 2).is_none());
    }

    /// On noiseless data of the default plant (`m d2y + friction(dy) = u + d`, m = 5 kg)
    /// the closed-form theta recovers the mass, with IV (b(r)) and with LS instruments.
    #[test]
    fn closed_form_theta_recovers_the_mass() {
        let mut sim = SimulationSpec::default();
        sim.disturbance.sigma = 0.0;
        let sig = sim.run(None).unwrap();
        let mut net = Network::new(sim.ts, 2, &InputTransform::Derivative, &[4]).unwrap();
        net.randomize(1);
        for r in [Some(sig.r.as_slice()), None] {
            let data = TrainingData::single(&sig.u, &sig.y, r);
            let (start, steps) = physics_start(&net, None, &data).unwrap();
            let theta = &start.physics.as_ref().unwrap().weights;
            assert!((theta[0] - 5.0).abs() <= 1e-3 * 5.0, "{theta:?}");
            assert_eq!(steps.len(), 2);
            assert_eq!(steps[1].criterion, if r.is_some() { "iv" } else { "ls" });
        }
    }
    /// The continuation through its stages: a run resumed from the state saved after any
    /// iteration (through JSON, as a checkpoint) ends bit for bit like the uninterrupted
    /// one, the stages advance at `max_iterations * (k + 1) / stages`, and each stage's
    /// anchor is where the previous stage ended.
    #[test]
    fn the_continuation_resumes_exactly_from_any_checkpoint() {
        let mut sim = SimulationSpec::default();
        sim.disturbance.sigma = 0.0;
        let sig = sim.run(None).unwrap();
        let mut net = Network::new(sim.ts, 2, &InputTransform::Derivative, &[3]).unwrap();
        net.randomize(2);
        let data = TrainingData::single(&sig.u, &sig.y, Some(&sig.r));
        let (start, _) = physics_start(&net, None, &data).unwrap();
        let opts = LmOptions {
            max_iterations: 2 * CONTINUATION.len(),
            ftol: 0.0,
            xtol: 0.0,
            gtol: 0.0,
            ..LmOptions::default()
        };
        let mut states = Vec::new();
        let (_, whole) = train_joint(
            &start,
            None,
            CriterionKind::Ls,
            None,
            &data,
            &opts,
            |p, st| {
                assert_eq!(p.max_iterations, opts.max_iterations);
                states.push(st.clone());
                ControlFlow::Continue(())
            },
        )
        .unwrap();
        assert_eq!(whole.iterations, opts.max_iterations);
        let stages: Vec<usize> = states.iter().map(|s| s.stage).collect();
        assert_eq!(stages, vec![0, 0, 1, 1, 2, 2, 3, 3]);
        assert_eq!(states[2].stage_start, states[1].params);
        assert!(whole.cost_history.len() == opts.max_iterations);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        for st in states {
            let saved: LmState =
                serde_json::from_str(&serde_json::to_string(&st).unwrap()).unwrap();
            let k = st.iterations;
            let (_, rest) = train_joint(
                &start,
                Some(saved),
                CriterionKind::Ls,
                None,
                &data,
                &opts,
                |p, _| {
                    assert!(p.iteration > k);
                    ControlFlow::Continue(())
                },
            )
            .unwrap();
            assert_eq!(bits(&rest.params), bits(&whole.params), "resumed after {k}");
            assert_eq!(bits(&rest.cost_history), bits(&whole.cost_history));
            assert_eq!(rest.iterations, whole.iterations);
        }
    }

    /// The noise variance from the spread of the repetitions around the physics start
    /// matches the variance of the true disturbance d the simulation recorded.
    #[test]
    fn noise_variance_matches_the_recorded_disturbance() {
        let p = 4;
        let mut sim = SimulationSpec::default();
        sim.disturbance.sigma = 0.005;
        let runs: Vec<_> = (0..p)
            .map(|i| {
                sim.seed = repetition_seed(11, i);
                sim.run(None).unwrap()
            })
            .collect();
        let cat = |f: fn(&crate::control::LoopSignals) -> &Vec<f64>| -> Vec<f64> {
            runs.iter().flat_map(|r| f(r).iter().copied()).collect()
        };
        let (u, y, r, d) = (cat(|s| &s.u), cat(|s| &s.y), cat(|s| &s.r), cat(|s| &s.d));
        let lengths = vec![runs[0].u.len(); p];
        let raw = TrainingData {
            u: &u,
            y: &y,
            r: Some(&r),
            instrument_y: None,
            experiments: &lengths,
        };
        let avg = Averaged::of(&raw).unwrap();
        let mut net = Network::new(1e-3, 2, &InputTransform::Derivative, &[10, 10]).unwrap();
        net.randomize(1);
        let (start, _) = physics_start(&net, None, &avg.data()).unwrap();
        let est = noise_variance(&start, &raw).unwrap();
        let mean_d = d.iter().sum::<f64>() / d.len() as f64;
        let var_d = d.iter().map(|v| (v - mean_d).powi(2)).sum::<f64>() / d.len() as f64;
        eprintln!("sigma_d^2: estimated {est:.4e}, recorded d {var_d:.4e} N^2 (sigma^2 = 2.5e-5)");
        // Measured: 2.238e-5 vs 2.229e-5 N^2 (0.4 %).
        assert!((est / var_d - 1.0).abs() < 0.05, "{est} vs {var_d}");
    }
}
