//! Levenberg–Marquardt on faer, MINPACK-style: scaled damping `(G + lambda D^2) delta = -g`
//! with `D` the running maximum of the column norms of the residual Jacobian, gain-ratio
//! accept/reject with Nielsen's damping update, and MINPACK's stopping tests.
//!
//! The damped system is solved by Cholesky on the small `N_phi x N_phi` matrix. `Z^T J` of
//! the paper's instruments is nearly singular (condition ~1e23): when the factorization
//! fails or the step is useless, the damping grows, so the iteration never blows up; it
//! just moves in the directions the data determine.

use std::ops::ControlFlow;

use faer::linalg::solvers::Solve;
use faer::{Mat, Side};
use serde::{Deserialize, Serialize};

/// A nonlinear least-squares problem `min |res(phi)|^2` as the optimizer sees it: the cost
/// at a point, and the linearization (cost, `J^T res`, `J^T J`) at a point. The training
/// criteria implement it (`train::criteria::Objective`); the optimizer knows nothing else of
/// them.
pub trait LeastSquares {
    /// Number of parameters.
    fn n_params(&self) -> usize;
    /// `|res(phi)|^2`.
    fn cost(&self, params: &[f64]) -> f64;
    /// Cost, gradient `J^T res` and Gauss–Newton matrix `J^T J` at `params`.
    fn linearize(&self, params: &[f64]) -> Linearization;
}

/// The linearization the optimizer needs at one point: cost, gradient `g = J^T res`, and
/// `G = J^T J`, where `res` is the problem's residual and `J = d res / d phi`.
#[derive(Debug, Clone)]
pub struct Linearization {
    /// `|res|^2`.
    pub cost: f64,
    /// Gradient `J^T res` (half the gradient of the cost).
    pub gradient: Vec<f64>,
    /// Gauss-Newton matrix `J^T J`, full (both triangles).
    pub normal: Mat<f64>,
}

/// Stopping rules of the optimizer. All tolerances are relative.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LmOptions {
    /// Most Jacobian evaluations (iterations).
    pub max_iterations: usize,
    /// Stop when both the actual and the predicted relative cost decrease are below this.
    pub ftol: f64,
    /// Stop when the scaled step is below `xtol` times the scaled parameter norm.
    pub xtol: f64,
    /// Stop when the largest cosine between the residual and a Jacobian column is below this.
    pub gtol: f64,
    /// Iterations the stall rule looks back over; 0 turns the rule off (the default: long
    /// fits such as the noiseless and `auto` ones gain little per iteration for thousands
    /// of iterations and must not be cut short; a study's runs have a fixed budget).
    pub stall_window: usize,
    /// Stall rule: stop (`stalled`) after an iteration when the cost's decrease over the
    /// last `stall_window` iterations is at most this fraction of its decrease since the
    /// stage's first iteration, `c[k-w] - c[k] <= stall_tolerance (c[1] - c[k])`; 0 turns
    /// the rule off. Relative to the progress made, not to the cost: a run whose cost
    /// still falls at a steady rate is not stalled (until about `k = w / stall_tolerance`).
    pub stall_tolerance: f64,
}

/// Largest `max_iterations` a request may ask for.
pub const MAX_ITERATIONS_LIMIT: usize = 100_000;

impl Default for LmOptions {
    fn default() -> Self {
        Self {
            max_iterations: 1000,
            ftol: 1e-12,
            xtol: 1e-12,
            gtol: 1e-12,
            stall_window: 0,
            stall_tolerance: 0.0,
        }
    }
}

impl LmOptions {
    /// The options as the driver takes them, or the first one out of range by name: the
    /// iteration budgets at most [`MAX_ITERATIONS_LIMIT`], the tolerances finite and >= 0,
    /// `stall_tolerance` (a fraction) at most 1.
    pub fn check(&self) -> Result<CheckedOptions, InvalidOption> {
        let invalid = |field, reason: &str| {
            Err(InvalidOption {
                field,
                reason: reason.into(),
            })
        };
        if self.max_iterations > MAX_ITERATIONS_LIMIT {
            return invalid("max_iterations", &format!("at most {MAX_ITERATIONS_LIMIT}"));
        }
        if self.stall_window > MAX_ITERATIONS_LIMIT {
            return invalid("stall_window", &format!("at most {MAX_ITERATIONS_LIMIT}"));
        }
        for (name, v) in [
            ("ftol", self.ftol),
            ("xtol", self.xtol),
            ("gtol", self.gtol),
            ("stall_tolerance", self.stall_tolerance),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return invalid(name, "must be finite and >= 0");
            }
        }
        if self.stall_tolerance > 1.0 {
            return invalid("stall_tolerance", "a fraction of the cost: at most 1");
        }
        Ok(CheckedOptions(*self))
    }
}

/// An option of [`LmOptions`] out of range: its field name (as in a request's
/// `optimizer` object) and why.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{field}: {reason}")]
pub struct InvalidOption {
    /// The field, e.g. `"ftol"`.
    pub field: &'static str,
    /// What the field must be.
    pub reason: String,
}

/// Options that passed [`LmOptions::check`]: the only kind [`run`] takes, so a run never
/// meets a negative tolerance or an iteration budget beyond the limit. Reads as the
/// options it holds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CheckedOptions(LmOptions);

impl std::ops::Deref for CheckedOptions {
    type Target = LmOptions;

    fn deref(&self) -> &LmOptions {
        &self.0
    }
}

/// Why the optimizer stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Termination {
    /// Relative cost decrease below `ftol`.
    Ftol,
    /// Relative step below `xtol`.
    Xtol,
    /// Scaled gradient below `gtol`.
    Gtol,
    /// Cost is exactly zero.
    ZeroCost,
    /// `max_iterations` reached.
    MaxIterations,
    /// The damping grew past any useful value: no step decreases the cost.
    NoProgress,
    /// The progress hook asked to stop.
    Cancelled,
    /// The stall rule: the cost fell by less than `stall_tolerance` (relative) over the
    /// last `stall_window` iterations.
    Stalled,
}

/// What the per-iteration hook is told.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    /// Iterations done (Jacobian evaluations).
    pub iteration: usize,
    /// The limit.
    pub max_iterations: usize,
    /// Cost after this iteration.
    pub cost: f64,
    /// Current damping lambda.
    pub lambda: f64,
}

/// What a run returns.
#[derive(Debug, Clone, PartialEq)]
pub struct LmReport {
    /// Final parameters (the best point visited).
    pub params: Vec<f64>,
    /// Iterations done.
    pub iterations: usize,
    /// Why it stopped.
    pub termination: Termination,
    /// Cost at the start.
    pub cost_initial: f64,
    /// Cost at the end.
    pub cost_final: f64,
    /// Cost after each iteration (index 0 = after the first).
    pub cost_history: Vec<f64>,
    /// Trial points whose cost was evaluated (accepted and rejected), one pass each.
    pub evaluations: usize,
}

/// Damping past which a step is hopeless (relative to D^2).
const LAMBDA_MAX: f64 = 1e32;
/// Rejected trials allowed in one iteration before it is counted as no progress.
const MAX_REJECTS: usize = 60;

/// Everything the iteration carries from one iteration to the next: a run continued from
/// a saved state takes exactly the steps the uninterrupted run would have taken (the
/// linearization is recomputed from `params`, deterministically). Saved by the job runner
/// as a checkpoint, so a job interrupted by a crash or a restart resumes where it was.
///
/// Its floats are serialized as their IEEE-754 bit patterns (u64), so a saved state is
/// exact and an infinite initial cost (an overflowing start) survives the round trip.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LmState {
    /// Current parameters (the best point visited).
    #[serde(with = "f64_bits::vec")]
    pub params: Vec<f64>,
    /// Cost at `params`, as the iteration computed it.
    #[serde(with = "f64_bits")]
    pub cost: f64,
    /// Cost at the start of the run.
    #[serde(with = "f64_bits")]
    pub cost_initial: f64,
    /// Running maximum of the Jacobian's column norms (MINPACK scaling `D`).
    #[serde(with = "f64_bits::vec")]
    pub diag: Vec<f64>,
    /// Damping lambda.
    #[serde(with = "f64_bits")]
    pub lambda: f64,
    /// Nielsen's growth factor of the damping.
    #[serde(with = "f64_bits")]
    pub nu: f64,
    /// Iterations done.
    pub iterations: usize,
    /// Trial points evaluated.
    pub evaluations: usize,
    /// Cost after each iteration.
    #[serde(with = "f64_bits::vec")]
    pub cost_history: Vec<f64>,
    /// Set once a stopping test has fired: a run resumed from this state ends at once.
    pub termination: Option<Termination>,
    /// Stage of a run in stages (a continuation schedule: each stage minimizes its own
    /// objective from where the last one ended); 0 for a plain run and for older saves.
    #[serde(default)]
    pub stage: usize,
    /// Parameters at the start of the current stage (empty for stage 0 of a fresh run):
    /// the anchor a stage's objective may pull toward.
    #[serde(default, with = "f64_bits::vec")]
    pub stage_start: Vec<f64>,
    /// Iterations done when the current stage began (0 for stage 0 and for older saves):
    /// the stall rule compares costs of one stage's objective only.
    #[serde(default)]
    pub stage_iteration: usize,
}

/// Serde for f64 as its bit pattern: exact, and defined for NaN and infinities (which JSON
/// numbers cannot carry).
mod f64_bits {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(x: &f64, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_u64(x.to_bits())
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        u64::deserialize(d).map(f64::from_bits)
    }

    /// The same for a vector.
    pub mod vec {
        use serde::{Deserialize, Deserializer, Serializer};

        pub fn serialize<S: Serializer>(v: &[f64], s: S) -> Result<S::Ok, S::Error> {
            s.collect_seq(v.iter().map(|x| x.to_bits()))
        }

        pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
            Vec::<u64>::deserialize(d).map(|v| v.into_iter().map(f64::from_bits).collect())
        }
    }
}

impl LmState {
    fn start(params: Vec<f64>, cost: f64) -> Self {
        let p = params.len();
        Self {
            params,
            cost,
            cost_initial: cost,
            diag: vec![0.0; p],
            lambda: 1e-3,
            nu: 2.0,
            iterations: 0,
            evaluations: 0,
            cost_history: Vec::new(),
            termination: None,
            stage: 0,
            stage_start: Vec::new(),
            stage_iteration: 0,
        }
    }

    /// Moves on to the next stage of a staged run: the current parameters become the
    /// stage's start, `cost` (the new objective at them) its cost, and the damping, its
    /// growth and the scaling start afresh, as a new run would; iterations, evaluations
    /// and the cost history keep counting.
    pub fn next_stage(&mut self, cost: f64) {
        self.stage += 1;
        self.stage_start = self.params.clone();
        self.stage_iteration = self.iterations;
        self.cost = cost;
        self.lambda = 1e-3;
        self.nu = 2.0;
        self.diag.iter_mut().for_each(|d| *d = 0.0);
        self.termination = None;
    }

    /// The stop that holds before an iteration starts: one recorded earlier, a zero cost,
    /// or the iteration limit.
    fn stop_before_iteration(&self, opts: &CheckedOptions) -> Option<Termination> {
        if let Some(t) = self.termination {
            Some(t)
        } else if self.cost == 0.0 {
            Some(Termination::ZeroCost)
        } else if self.iterations >= opts.max_iterations {
            Some(Termination::MaxIterations)
        } else {
            None
        }
    }

    /// The stall rule after an iteration: with `c[k]` the cost after the stage's k-th
    /// iteration and `w = stall_window`, `Stalled` when the last `w` iterations gained at
    /// most `stall_tolerance` of what the stage gained since its first iteration,
    /// `c[k-w] - c[k] <= stall_tolerance (c[1] - c[k])`, tested from `k = w + 1` on (all
    /// costs of the stage's objective).
    fn stalled(&self, opts: &CheckedOptions) -> Option<Termination> {
        let (w, tol) = (opts.stall_window, opts.stall_tolerance);
        let stage = &self.cost_history[self.stage_iteration.min(self.cost_history.len())..];
        let k = stage.len();
        if w == 0 || tol == 0.0 || k <= w {
            return None;
        }
        let (first, old, now) = (stage[0], stage[k - 1 - w], stage[k - 1]);
        (old - now <= tol * (first - now)).then_some(Termination::Stalled)
    }

    /// One iteration's search: tries damped steps, growing the damping after each one that
    /// fails (no factorization) or is rejected, until a step is accepted or a stopping test
    /// fires. `linearize_first`: the first trial is evaluated with its linearization.
    fn search(
        &mut self,
        obj: &impl LeastSquares,
        lin: &Linearization,
        opts: &CheckedOptions,
        linearize_first: bool,
    ) -> Search {
        let mut rejects = 0;
        loop {
            let first = rejects == 0 && linearize_first;
            let trial = match damped_step(lin, &self.diag, self.lambda) {
                Some(step) => self.try_step(obj, lin, &step, opts, first),
                None => Trial::UNSOLVED,
            };
            if trial.accepted {
                return Search {
                    stop: trial.stop,
                    linearization: trial.linearization,
                    first_taken: rejects == 0,
                };
            }
            self.lambda *= self.nu;
            self.nu *= 2.0;
            rejects += 1;
            let stop = if trial.stop.is_some() {
                trial.stop
            } else if self.lambda > LAMBDA_MAX || rejects > MAX_REJECTS {
                Some(Termination::NoProgress)
            } else {
                continue;
            };
            return Search {
                stop,
                linearization: None,
                first_taken: false,
            };
        }
    }

    /// Evaluates the trial point `params + step` (with its linearization when `linearize`
    /// is set: the pass that the next iteration would make if the trial is taken), takes it
    /// when the gain ratio says so (shrinking the damping), and runs MINPACK's tests on this
    /// trial whether or not it was taken. A rejected trial leaves the damping to the
    /// caller.
    fn try_step(
        &mut self,
        obj: &impl LeastSquares,
        lin: &Linearization,
        step: &[f64],
        opts: &CheckedOptions,
        linearize: bool,
    ) -> Trial {
        let trial: Vec<f64> = self.params.iter().zip(step).map(|(a, b)| a + b).collect();
        let trial_lin = linearize.then(|| obj.linearize(&trial));
        let trial_cost = trial_lin
            .as_ref()
            .map_or_else(|| obj.cost(&trial), |l| l.cost);
        self.evaluations += 1;
        let dg: f64 = step.iter().zip(&lin.gradient).map(|(s, g)| s * g).sum();
        let dd = scaled_square(step, &self.diag);
        let predicted = (-dg + self.lambda * dd).max(0.0);
        let actual = self.cost - trial_cost;
        let rho = if predicted > 0.0 {
            actual / predicted
        } else {
            -1.0
        };
        let xnorm = scaled_square(&self.params, &self.diag).sqrt();
        let accepted = trial_cost.is_finite() && rho > 1e-4;
        if accepted {
            self.params = trial;
            self.cost = trial_cost;
            self.lambda *= (1.0f64 / 3.0).max(1.0 - (2.0 * rho - 1.0).powi(3));
            self.nu = 2.0;
        }
        let rel_actual = if trial_cost.is_finite() {
            actual.abs() / self.cost.max(trial_cost)
        } else {
            f64::INFINITY
        };
        let rel_pred = predicted / self.cost.max(f64::MIN_POSITIVE);
        let stop = if rel_actual <= opts.ftol && rel_pred <= opts.ftol && rho <= 2.0 {
            Some(Termination::Ftol)
        } else if dd.sqrt() <= opts.xtol * xnorm {
            Some(Termination::Xtol)
        } else {
            None
        };
        Trial {
            accepted,
            stop,
            linearization: trial_lin.filter(|_| accepted),
        }
    }

    /// What the hook is told after an iteration.
    fn progress(&self, opts: &CheckedOptions) -> Progress {
        Progress {
            iteration: self.iterations,
            max_iterations: opts.max_iterations,
            cost: self.cost,
            lambda: self.lambda,
        }
    }

    fn into_report(self, termination: Termination) -> LmReport {
        LmReport {
            params: self.params,
            iterations: self.iterations,
            termination,
            cost_initial: self.cost_initial,
            cost_final: self.cost,
            cost_history: self.cost_history,
            evaluations: self.evaluations,
        }
    }
}

/// One trial point of an iteration, as [`LmState::try_step`] judged it.
struct Trial {
    /// The gain ratio took the step: the state moved to the trial point.
    accepted: bool,
    /// The MINPACK test (`ftol`, `xtol`) that fired on this trial, taken or not.
    stop: Option<Termination>,
    /// The trial's linearization, when it was computed and the trial taken: the next
    /// iteration's, which it then need not recompute.
    linearization: Option<Linearization>,
}

impl Trial {
    /// A trial whose damped system had no solution (no factorization, or a non-finite
    /// step): nothing evaluated, nothing taken.
    const UNSOLVED: Trial = Trial {
        accepted: false,
        stop: None,
        linearization: None,
    };
}

/// How one iteration's search ended, as [`LmState::search`] returns it.
struct Search {
    /// The stopping test that fired (`ftol`, `xtol`, or `NoProgress`), if any.
    stop: Option<Termination>,
    /// The accepted trial's linearization, when it was computed with the trial.
    linearization: Option<Linearization>,
    /// The iteration's first trial was the one taken.
    first_taken: bool,
}

/// Where a run begins: the optimizer state, and for a fresh start the linearization at its
/// parameters (the first iteration uses it rather than computing it again). Made by
/// [`LmState::fresh`] or [`LmState::resume`]; [`run`] takes it.
#[derive(Debug, Clone)]
pub struct LmStart {
    state: LmState,
    linearization: Option<Linearization>,
}

impl LmStart {
    /// The state the run will begin from.
    pub fn state(&self) -> &LmState {
        &self.state
    }
}

impl LmState {
    /// A fresh run of `obj` from `params`: one linearization pass (the starting cost,
    /// kept for the first iteration), the default damping (1e-3) and no scaling yet.
    pub fn fresh(obj: &impl LeastSquares, params: Vec<f64>) -> LmStart {
        let linearization = obj.linearize(&params);
        LmStart {
            state: LmState::start(params, linearization.cost),
            linearization: Some(linearization),
        }
    }

    /// A run continued from a saved state (a checkpoint, or a staged run's state after
    /// [`LmState::next_stage`]): it takes exactly the steps the uninterrupted run would
    /// have taken, the first linearization recomputed from the saved parameters.
    pub fn resume(saved: LmState) -> LmStart {
        LmStart {
            state: saved,
            linearization: None,
        }
    }
}

/// The one LM driver: runs from `start` until a stopping test fires, the iteration budget
/// is spent, or `hook` (called after every iteration with its progress and the state, to
/// save it) returns `Break`; the state the hook saw then resumes the run unchanged
/// ([`LmState::resume`]). Panics when the start's parameters do not have `obj`'s length.
pub fn run(
    obj: &impl LeastSquares,
    start: LmStart,
    opts: &CheckedOptions,
    mut hook: impl FnMut(&Progress, &LmState) -> ControlFlow<()>,
) -> LmReport {
    let LmStart {
        state: mut st,
        linearization: mut fresh_lin,
    } = start;
    let p = st.params.len();
    assert_eq!(p, obj.n_params(), "parameters have the wrong length");
    assert_eq!(st.diag.len(), p, "scaling has the wrong length");
    let mut linearize_trials = true;
    let termination = loop {
        if let Some(t) = st.stop_before_iteration(opts) {
            break t;
        }
        let lin = fresh_lin
            .take()
            .unwrap_or_else(|| obj.linearize(&st.params));
        st.iterations += 1;
        update_scaling(&lin, &mut st.diag);
        if scaled_gradient(&lin, st.cost) <= opts.gtol {
            st.cost_history.push(st.cost);
            break Termination::Gtol;
        }
        // The first trial is linearized while the previous iteration's first trial was
        // taken (nearly always): an accepted step then costs one pass instead of two.
        let search = st.search(obj, &lin, opts, linearize_trials);
        linearize_trials = search.first_taken;
        fresh_lin = search.linearization;
        st.cost_history.push(st.cost);
        let stop = search.stop.or_else(|| st.stalled(opts));
        st.termination = stop;
        let flow = hook(&st.progress(opts), &st);
        if let Some(t) = stop {
            break t;
        }
        if flow.is_break() {
            break Termination::Cancelled;
        }
    };
    st.into_report(termination)
}

/// `|D v|^2`: the squared norm of `v` in the scaling `D`.
fn scaled_square(v: &[f64], diag: &[f64]) -> f64 {
    v.iter().zip(diag).map(|(a, d)| (a * d).powi(2)).sum()
}

/// D_j = max(D_j, |column j of the residual Jacobian|), floored so that columns the data
/// do not excite still get some damping.
fn update_scaling(lin: &Linearization, diag: &mut [f64]) {
    let mut dmax = 0.0f64;
    for (j, d) in diag.iter_mut().enumerate() {
        *d = d.max(lin.normal[(j, j)].max(0.0).sqrt());
        dmax = dmax.max(*d);
    }
    let floor = if dmax > 0.0 { dmax * 1e-12 } else { 1.0 };
    for d in diag.iter_mut() {
        *d = d.max(floor);
    }
}

/// max_j |g_j| / (|res| |J_j|): the largest cosine between the residual and a column.
fn scaled_gradient(lin: &Linearization, cost: f64) -> f64 {
    let rnorm = cost.sqrt();
    let mut best = 0.0f64;
    for (j, g) in lin.gradient.iter().enumerate() {
        let cn = lin.normal[(j, j)].max(0.0).sqrt();
        if cn > 0.0 {
            best = best.max(g.abs() / (rnorm * cn));
        }
    }
    best
}

/// Solves `(G + lambda D^2) delta = -g`; `None` when the matrix is not numerically
/// positive definite at this damping.
fn damped_step(lin: &Linearization, diag: &[f64], lambda: f64) -> Option<Vec<f64>> {
    let p = diag.len();
    let mut a = lin.normal.clone();
    for j in 0..p {
        a[(j, j)] += lambda * diag[j] * diag[j];
    }
    let llt = a.llt(Side::Lower).ok()?;
    let rhs = Mat::from_fn(p, 1, |i, _| -lin.gradient[i]);
    let sol = llt.solve(&rhs);
    let step: Vec<f64> = (0..p).map(|i| sol[(i, 0)]).collect();
    step.iter().all(|v| v.is_finite()).then_some(step)
}

#[cfg(test)]
mod tests;
