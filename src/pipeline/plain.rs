//! The training of a plain network (no physical part): the best of a random init's
//! restarts, then Levenberg-Marquardt on the job's criterion, or cross-experiment IV's
//! rounds with instruments recomputed at the current parameters.

use std::ops::ControlFlow;

use super::criterion::criterion_for;
use super::data::{
    Fitted, PipelineError, TrainingData, check_repetitions, leave_one_out_means, lm_start,
};
use super::spec::{InitSpec, InstrumentSpec, JobSpec, MethodStep};
use super::supervision::Supervision;
use crate::nn::Network;
use crate::train::{
    Criterion, CriterionKind, InstrumentKind, InstrumentSource, Instruments, LmOptions, LmReport,
    LmState, Objective, Progress, lm,
};

/// Trains the plain network `net` (the job's initial network) as `spec` asks on `data`:
/// from the best of the restarts when its random init has them, resumed from the saved
/// state `supervision` gives, with the job's criterion.
pub fn fit(
    spec: &JobSpec,
    net: Network,
    data: &TrainingData,
    supervision: &mut dyn Supervision,
) -> Result<Fitted, PipelineError> {
    let resume = supervision.start(&net);
    let (start, resume) = restarted(spec, net, resume, data)?;
    let hook = |p: &Progress, st: &LmState| supervision.after_iteration(p, st);
    let ins = spec.instruments.as_ref();
    let (trained, report) = train(
        &start,
        resume,
        spec.criterion,
        ins,
        data,
        &spec.optimizer,
        hook,
    )?;
    Ok(Fitted {
        start,
        trained,
        report,
        method: None,
        averaged: None,
        prepared: Default::default(),
    })
}

/// Trains the plain network `net` with LM, continuing from a saved optimizer state when
/// given (`net` is still the job's initial network: the criterion's instruments may be
/// taken there); `hook` sees the progress and the state after every iteration (to report
/// and save them) and may stop the run.
pub fn train(
    net: &Network,
    resume: Option<LmState>,
    kind: CriterionKind,
    instruments: Option<&InstrumentSpec>,
    data: &TrainingData,
    opts: &LmOptions,
    hook: impl FnMut(&Progress, &LmState) -> ControlFlow<()>,
) -> Result<(Network, LmReport), PipelineError> {
    if kind == CriterionKind::Iv
        && instruments.is_some_and(|i| i.kind == InstrumentKind::CrossExperiment)
    {
        let (trained, rep, _) = train_cross(net, data, opts, hook)?;
        return Ok((trained, rep));
    }
    let criterion = criterion_for(kind, instruments, net, data)?;
    let obj = Objective::with_experiments(net, data.u, data.y, criterion, 1, data.experiments)?;
    let rep = lm::run(
        &obj,
        lm_start(&obj, resume, net.params.clone()),
        &opts.check()?,
        hook,
    );
    let mut trained = net.clone();
    trained.params = rep.params.clone();
    Ok((trained, rep))
}

/// Seeds a study's phi0 tries (`seed .. seed + 5`, the best after [`RESTART_ITERATIONS`]
/// continued): the seed alone can land in a basin 20 times worse (docs/estimators.md, 4).
pub const PHI0_RESTARTS: usize = 6;

/// LM iterations of each short run when a random init has restarts (capped by the job's
/// `max_iterations`): enough to tell the seeds' basins apart (docs/estimators.md, section 4).
pub const RESTART_ITERATIONS: usize = 100;

/// The best of `restarts` short runs: `template` (an architecture) randomized from each seed
/// `seed .. seed + restarts - 1`, trained [`RESTART_ITERATIONS`] LM iterations with the job's
/// criterion, the lowest final cost kept (the first seed on a tie). Returns that seed's
/// initial network and its optimizer state, which the job continues with [`train`];
/// `None` when the job allows no iteration at all.
pub fn best_restart(
    template: &Network,
    seed: u64,
    restarts: usize,
    kind: CriterionKind,
    instruments: Option<&InstrumentSpec>,
    data: &TrainingData,
    opts: &LmOptions,
) -> Result<Option<(Network, LmState)>, PipelineError> {
    let short = LmOptions {
        max_iterations: opts.max_iterations.min(RESTART_ITERATIONS),
        ..*opts
    };
    let mut best: Option<(Network, LmState)> = None;
    for s in seed..seed.saturating_add(restarts.max(1) as u64) {
        let mut net = template.clone();
        net.randomize(s);
        let mut last = None;
        let continue_ = |_: &Progress, st: &LmState| {
            last = Some(st.clone());
            ControlFlow::Continue(())
        };
        train(&net, None, kind, instruments, data, &short, continue_)?;
        let Some(st) = last else { return Ok(None) };
        let better = best.as_ref().is_none_or(|(_, b)| st.cost < b.cost);
        if st.cost.is_finite() && better {
            best = Some((net, st));
        }
    }
    Ok(best)
}

/// A random init with restarts, not resumed from a checkpoint: the best seed's network and
/// its short run's state ([`best_restart`]); otherwise `net` and `resume` as given.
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

/// Outer rounds of cross-experiment IV: the instruments are recomputed at the current
/// parameters this many times.
pub const CROSS_ROUNDS: usize = 5;

/// Cross-experiment IV (docs/estimators.md, section 1): `s = sum_i Z_i^T (u_i - F(y_i))`
/// with `Z_i = dF/dphi` on the leave-one-out mean of the other experiments' y (independent
/// of experiment i's noise, full rank), 2SLS-whitened, recomputed at the current
/// parameters for each of [`CROSS_ROUNDS`] rounds of `max_iterations / rounds` LM
/// iterations. The hook sees every iteration; a break stops all rounds.
pub fn train_cross(
    net: &Network,
    data: &TrainingData,
    opts: &LmOptions,
    mut hook: impl FnMut(&Progress, &LmState) -> ControlFlow<()>,
) -> Result<(Network, LmReport, Vec<MethodStep>), PipelineError> {
    let m = check_repetitions(data.experiments, data.r).map_err(PipelineError::Experiments)?;
    let p = data.experiments.len();
    let loo = leave_one_out_means(data.y, p, m);
    let rounds = CROSS_ROUNDS.min(opts.max_iterations.max(1));
    let mut inner = *opts;
    inner.max_iterations = (opts.max_iterations / rounds).max(1);
    let mut params = net.params.clone();
    let mut steps = Vec::new();
    let mut last: Option<LmReport> = None;
    let mut stopped = false;
    for _ in 0..rounds {
        let ins = Instruments {
            source: InstrumentSource::Jacobian {
                reference: loo.clone(),
                params: params.clone(),
            },
            constant: false,
        };
        let obj = Objective::with_experiments(
            net,
            data.u,
            data.y,
            Criterion::Iv(ins),
            1,
            data.experiments,
        )?
        .whitened();
        let start = LmState::fresh(&obj, params.clone());
        let rep = lm::run(&obj, start, &inner.check()?, |pr, st| {
            let flow = hook(pr, st);
            stopped |= flow.is_break();
            flow
        });
        params = rep.params.clone();
        steps.push(MethodStep {
            step: "cross_experiment_iv".into(),
            criterion: "iv".into(),
            iterations: rep.iterations,
            cost: rep.cost_final,
        });
        last = Some(rep);
        if stopped {
            break;
        }
    }
    let mut rep = last.expect("at least one round");
    rep.iterations = steps.iter().map(|s| s.iterations).sum();
    let mut trained = net.clone();
    trained.params = params;
    Ok((trained, rep, steps))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::simulation::SimulationSpec;
    use crate::nn::InputTransform;

    /// The restarts keep the seed whose short run ends lowest, its network is that seed's
    /// Glorot start, and its state is the short run's (continued by `train`).
    #[test]
    fn restarts_keep_the_best_short_run() {
        let sig = SimulationSpec::default().run(None).unwrap();
        let template = Network::new(0.001, 2, &InputTransform::Derivative, &[3]).unwrap();
        let data = TrainingData::single(&sig.u, &sig.y, Some(&sig.r));
        let opts = LmOptions {
            max_iterations: 4,
            ..LmOptions::default()
        };
        let short = |s: u64| {
            let mut net = template.clone();
            net.randomize(s);
            let go = |_: &Progress, _: &LmState| ControlFlow::Continue(());
            train(&net, None, CriterionKind::Ls, None, &data, &opts, go)
                .unwrap()
                .1
                .cost_final
        };
        let costs: Vec<f64> = (5..9).map(short).collect();
        let ls = CriterionKind::Ls;
        let (net, st) = best_restart(&template, 5, 4, ls, None, &data, &opts)
            .unwrap()
            .unwrap();
        let best = (0..4)
            .min_by(|&a, &b| costs[a].total_cmp(&costs[b]))
            .unwrap();
        assert_eq!(st.cost, costs[best], "{costs:?}");
        let mut expected = template.clone();
        expected.randomize(5 + best as u64);
        assert_eq!(net.params, expected.params);
        assert_eq!(st.iterations, 4);
        let none = LmOptions {
            max_iterations: 0,
            ..opts
        };
        assert!(
            best_restart(&template, 5, 2, ls, None, &data, &none)
                .unwrap()
                .is_none()
        );
    }
}
