//! Tests of the LM driver on small problems with known minima: convergence, exact
//! resumption from saved states, the stopping rules and the option checks.

use super::*;

/// A fresh run of `obj` from `params` with `opts` (checked here).
fn fresh_run(
    obj: &impl LeastSquares,
    params: Vec<f64>,
    opts: &LmOptions,
    mut hook: impl FnMut(&Progress) -> ControlFlow<()>,
) -> LmReport {
    let opts = opts.check().expect("valid options");
    run(obj, LmState::fresh(obj, params), &opts, |p, _| hook(p))
}

/// Rosenbrock as residuals `[10 (x2 - x1^2), 1 - x1]`: minimum 0 at (1, 1).
struct Rosenbrock;
impl LeastSquares for Rosenbrock {
    fn n_params(&self) -> usize {
        2
    }
    fn cost(&self, x: &[f64]) -> f64 {
        (10.0 * (x[1] - x[0] * x[0])).powi(2) + (1.0 - x[0]).powi(2)
    }
    fn linearize(&self, x: &[f64]) -> Linearization {
        let r = [10.0 * (x[1] - x[0] * x[0]), 1.0 - x[0]];
        let j = [[-20.0 * x[0], 10.0], [-1.0, 0.0]];
        let mut normal = Mat::zeros(2, 2);
        let mut gradient = vec![0.0; 2];
        for a in 0..2 {
            gradient[a] = j[0][a] * r[0] + j[1][a] * r[1];
            for b in 0..2 {
                normal[(a, b)] = j[0][a] * j[0][b] + j[1][a] * j[1][b];
            }
        }
        Linearization {
            cost: r[0] * r[0] + r[1] * r[1],
            gradient,
            normal,
        }
    }
}

#[test]
fn solves_rosenbrock_from_the_classic_start() {
    let mut costs = Vec::new();
    let rep = fresh_run(&Rosenbrock, vec![-1.2, 1.0], &LmOptions::default(), |p| {
        costs.push(p.cost);
        ControlFlow::Continue(())
    });
    assert!(
        (rep.params[0] - 1.0).abs() < 1e-8 && (rep.params[1] - 1.0).abs() < 1e-8,
        "{:?}",
        rep.params
    );
    assert!(rep.cost_final < 1e-20);
    assert!(rep.iterations < 100);
    // The accepted cost never increases.
    assert!(costs.windows(2).all(|w| w[1] <= w[0]));
    assert_eq!(costs, rep.cost_history);
}

#[test]
fn a_run_resumed_from_any_saved_state_ends_exactly_like_the_uninterrupted_one() {
    let opts = LmOptions::default().check().unwrap();
    let mut states = Vec::new();
    let start = LmState::fresh(&Rosenbrock, vec![-1.2, 1.0]);
    let whole = run(&Rosenbrock, start, &opts, |_, st| {
        states.push(st.clone());
        ControlFlow::Continue(())
    });
    assert!(states.len() > 10, "{} iterations", states.len());
    for st in states {
        // Through JSON, as a checkpoint is stored.
        let saved: LmState = serde_json::from_str(&serde_json::to_string(&st).unwrap()).unwrap();
        assert_eq!(saved, st);
        let k = st.iterations;
        let rest = run(&Rosenbrock, LmState::resume(saved), &opts, |p, _| {
            assert!(p.iteration > k);
            ControlFlow::Continue(())
        });
        assert_eq!(rest.termination, whole.termination, "resumed after {k}");
        assert_eq!(rest.iterations, whole.iterations);
        assert_eq!(rest.evaluations, whole.evaluations);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&rest.params), bits(&whole.params), "resumed after {k}");
        assert_eq!(bits(&rest.cost_history), bits(&whole.cost_history));
        assert_eq!(rest.cost_initial.to_bits(), whole.cost_initial.to_bits());
    }
}

/// A fresh Rosenbrock start from (-1.2, 1) as the service has saved checkpoints since
/// the stage fields were added (floats as IEEE-754 bits; cost 24.2 as the f64 nearest
/// to `(10 (1 - 1.44))^2 + 2.2^2`).
const SAVED_START: &str = r#"{"params":[13831455175580267315,4607182418800017408],"cost":4627504912118526770,"cost_initial":4627504912118526770,"diag":[0,0],"lambda":4562254508917369340,"nu":4611686018427387904,"iterations":0,"evaluations":0,"cost_history":[],"termination":null,"stage":0,"stage_start":[],"stage_iteration":0}"#;

#[test]
fn a_checkpoint_in_the_saved_format_resumes_like_a_fresh_run() {
    let saved: LmState = serde_json::from_str(SAVED_START).unwrap();
    assert_eq!(serde_json::to_string(&saved).unwrap(), SAVED_START);
    let fresh = LmState::fresh(&Rosenbrock, vec![-1.2, 1.0]);
    assert_eq!(&saved, fresh.state());
    let opts = LmOptions::default().check().unwrap();
    let go = |_: &Progress, _: &LmState| ControlFlow::Continue(());
    let resumed = run(&Rosenbrock, LmState::resume(saved), &opts, go);
    let whole = run(&Rosenbrock, fresh, &opts, go);
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&resumed.params), bits(&whole.params));
    assert_eq!(bits(&resumed.cost_history), bits(&whole.cost_history));
    assert_eq!(
        (resumed.iterations, resumed.evaluations, resumed.termination),
        (whole.iterations, whole.evaluations, whole.termination)
    );
    assert!(whole.cost_final < 1e-20, "{}", whole.cost_final);
}

#[test]
fn a_saved_state_keeps_non_finite_and_signed_zero_values_exactly() {
    let st = LmState {
        params: vec![-0.0, f64::MIN_POSITIVE, 1.0 / 3.0],
        cost: 2.5,
        cost_initial: f64::INFINITY,
        diag: vec![f64::MAX, 1e-300, 0.0],
        lambda: 1e-3,
        nu: 2.0,
        iterations: 4,
        evaluations: 9,
        cost_history: vec![f64::NAN, 3.0],
        termination: None,
        stage: 2,
        stage_start: vec![f64::NEG_INFINITY],
        stage_iteration: 3,
    };
    let back: LmState = serde_json::from_str(&serde_json::to_string(&st).unwrap()).unwrap();
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&back.params), bits(&st.params));
    assert_eq!(bits(&back.diag), bits(&st.diag));
    assert_eq!(bits(&back.cost_history), bits(&st.cost_history));
    assert_eq!(back.cost_initial, f64::INFINITY);
    assert_eq!((back.iterations, back.evaluations), (4, 9));
    assert_eq!((back.stage, back.stage_start[0]), (2, f64::NEG_INFINITY));
    assert_eq!(back.stage_iteration, 3);
}

#[test]
fn hook_can_cancel() {
    let rep = fresh_run(&Rosenbrock, vec![-1.2, 1.0], &LmOptions::default(), |p| {
        if p.iteration == 3 {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    });
    assert_eq!(rep.termination, Termination::Cancelled);
    assert_eq!(rep.iterations, 3);
}

#[test]
fn max_iterations_and_tolerances_stop_the_run() {
    let opts = LmOptions {
        max_iterations: 2,
        ftol: 0.0,
        xtol: 0.0,
        gtol: 0.0,
        ..LmOptions::default()
    };
    let rep = fresh_run(&Rosenbrock, vec![-1.2, 1.0], &opts, |_| {
        ControlFlow::Continue(())
    });
    assert_eq!(rep.termination, Termination::MaxIterations);
    assert_eq!(rep.iterations, 2);
    let loose = LmOptions {
        ftol: 1e-2,
        ..LmOptions::default()
    };
    let rep = fresh_run(&Rosenbrock, vec![-1.2, 1.0], &loose, |_| {
        ControlFlow::Continue(())
    });
    assert!(matches!(
        rep.termination,
        Termination::Ftol | Termination::ZeroCost | Termination::Xtol | Termination::Gtol
    ));
    assert!(
        LmOptions {
            ftol: -1.0,
            ..LmOptions::default()
        }
        .check()
        .is_err()
    );
}

/// A linear problem whose Jacobian has condition ~1e16: LM must stay finite and not
/// increase the cost.
struct IllConditioned;
impl LeastSquares for IllConditioned {
    fn n_params(&self) -> usize {
        3
    }
    fn cost(&self, x: &[f64]) -> f64 {
        self.linearize(x).cost
    }
    fn linearize(&self, x: &[f64]) -> Linearization {
        // Rows nearly collinear: J = [[1,1,1],[1,1+1e-8,1],[1,1,1+1e-8]].
        let j = [
            [1.0, 1.0, 1.0],
            [1.0, 1.0 + 1e-8, 1.0],
            [1.0, 1.0, 1.0 + 1e-8],
        ];
        let b = [1.0, 2.0, 3.0];
        let r: Vec<f64> = (0..3)
            .map(|i| (0..3).map(|k| j[i][k] * x[k]).sum::<f64>() - b[i])
            .collect();
        let mut normal = Mat::zeros(3, 3);
        let mut gradient = vec![0.0; 3];
        for a in 0..3 {
            gradient[a] = (0..3).map(|i| j[i][a] * r[i]).sum();
            for c in 0..3 {
                normal[(a, c)] = (0..3).map(|i| j[i][a] * j[i][c]).sum();
            }
        }
        Linearization {
            cost: r.iter().map(|v| v * v).sum(),
            gradient,
            normal,
        }
    }
}

#[test]
fn survives_a_nearly_singular_jacobian() {
    let rep = fresh_run(&IllConditioned, vec![0.0; 3], &LmOptions::default(), |_| {
        ControlFlow::Continue(())
    });
    assert!(rep.params.iter().all(|v| v.is_finite()));
    assert!(rep.cost_final <= rep.cost_initial);
    assert!(rep.cost_history.windows(2).all(|w| w[1] <= w[0]));
}

/// `cost = x^2 + floor` with a Gauss-Newton matrix `stiffness` times the true one: LM's
/// step is `1 / stiffness` of Newton's, so the excess over the floor falls by the factor
/// `(1 - 1 / stiffness)^2` per iteration, a geometric tail toward the floor.
struct Stiff {
    stiffness: f64,
    floor: f64,
}
impl LeastSquares for Stiff {
    fn n_params(&self) -> usize {
        1
    }
    fn cost(&self, x: &[f64]) -> f64 {
        x[0] * x[0] + self.floor
    }
    fn linearize(&self, x: &[f64]) -> Linearization {
        Linearization {
            cost: self.cost(x),
            gradient: vec![x[0]],
            normal: Mat::from_fn(1, 1, |_, _| self.stiffness),
        }
    }
}

fn stall_opts(window: usize, tolerance: f64) -> LmOptions {
    LmOptions {
        max_iterations: 100,
        stall_window: window,
        stall_tolerance: tolerance,
        ..LmOptions::default()
    }
}

fn run_stiff(obj: &Stiff, opts: &LmOptions) -> LmReport {
    fresh_run(obj, vec![1.0], opts, |_| ControlFlow::Continue(()))
}

/// The first k > w at which the last w iterations gained at most `tol` of the gain
/// since the first iteration (the rule, restated on a history).
fn first_stall(h: &[f64], w: usize, tol: f64) -> Option<usize> {
    (w + 1..=h.len()).find(|&k| h[k - 1 - w] - h[k - 1] <= tol * (h[0] - h[k - 1]))
}

#[test]
fn a_geometric_tail_stalls_at_the_first_iteration_the_rule_holds() {
    let obj = Stiff {
        stiffness: 4.0,
        floor: 1.0,
    };
    // Without the rule the run goes on until ftol (the excess at ~1e-12 of the cost).
    let free = run_stiff(&obj, &stall_opts(0, 0.0));
    assert_eq!(free.termination, Termination::Ftol);
    // The excess falls by (3/4)^2 per iteration (to 1e-3 of that relatively).
    let excess: Vec<f64> = free.cost_history.iter().map(|c| c - 1.0).collect();
    for w in excess[1..12].windows(2) {
        assert!((w[1] / w[0] - 0.5625).abs() < 1e-3, "{excess:?}");
    }
    let (w, tol) = (5, 1e-3);
    let expected = first_stall(&free.cost_history, w, tol).unwrap();
    // (3/4)^(2(k - w - 1)) ~ tol: about w + 1 + 12.
    assert!((15..=21).contains(&expected), "{expected}");
    assert!(free.iterations > expected + 10, "{}", free.iterations);
    let rep = run_stiff(&obj, &stall_opts(w, tol));
    assert_eq!(rep.termination, Termination::Stalled);
    assert_eq!(rep.iterations, expected);
    assert_eq!(rep.cost_history, free.cost_history[..expected]);
}

#[test]
fn a_steady_decrease_does_not_stall_however_small_relative_to_the_cost() {
    // The excess (1 at the start) falls by ~0.2 % per iteration on a cost of ~101:
    // 2e-4 of the cost per 10 iterations, but a steady tenth of the gain so far.
    let obj = Stiff {
        stiffness: 1000.0,
        floor: 100.0,
    };
    let rep = run_stiff(&obj, &stall_opts(10, 0.05));
    assert_eq!(rep.termination, Termination::MaxIterations);
    assert_eq!(rep.iterations, 100);
    let h = &rep.cost_history;
    assert!(h.windows(2).all(|w| w[1] < w[0]));
    assert!((h[89] - h[99]) / h[89] < 3e-4, "{} {}", h[89], h[99]);
    // The rule off (either field 0) runs the same path.
    for off in [stall_opts(0, 0.05), stall_opts(10, 0.0)] {
        assert_eq!(run_stiff(&obj, &off).cost_history, *h);
    }
}

#[test]
fn the_stall_rule_compares_costs_of_the_current_stage_only() {
    let opts = stall_opts(2, 0.5).check().unwrap();
    let mut st = LmState::start(vec![0.0], 20.0);
    st.cost_history = vec![10.0, 5.0];
    assert_eq!(st.stalled(&opts), None, "k = w: too early");
    st.cost_history.push(4.9);
    // 10 - 4.9 = 5.1 > 0.5 (10 - 4.9): the window still holds most of the gain.
    assert_eq!(st.stalled(&opts), None);
    st.cost_history.push(4.85);
    // 5 - 4.85 = 0.15 <= 0.5 (10 - 4.85).
    assert_eq!(st.stalled(&opts), Some(Termination::Stalled));
    st.iterations = 4;
    st.next_stage(100.0);
    assert_eq!(st.stage_iteration, 4);
    // A new objective: its costs are not compared with the last stage's.
    st.cost_history.extend([90.0, 80.0]);
    assert_eq!(st.stalled(&opts), None, "two iterations into the stage");
    st.cost_history.push(79.0);
    assert_eq!(st.stalled(&opts), None, "11 > 0.5 (90 - 79)");
    st.cost_history.push(78.9);
    assert_eq!(st.stalled(&opts), Some(Termination::Stalled), "1.1 <= 5.55");
}

#[test]
fn stall_options_are_validated_by_name_and_default_off() {
    let name = |o: LmOptions| o.check().err().map(|e| e.field);
    assert_eq!(name(stall_opts(10, 0.05)), None);
    assert_eq!(name(stall_opts(10, 1.0)), None);
    for tol in [-0.1, 1.5, f64::NAN, f64::INFINITY] {
        assert_eq!(name(stall_opts(10, tol)), Some("stall_tolerance"), "{tol}");
    }
    let huge = stall_opts(MAX_ITERATIONS_LIMIT + 1, 0.1);
    assert_eq!(name(huge), Some("stall_window"));
    // A stored spec or checkpoint from before the rule parses, with the rule off.
    let old: LmOptions =
        serde_json::from_str(r#"{"max_iterations":5,"ftol":0,"xtol":0,"gtol":0}"#).unwrap();
    assert_eq!((old.stall_window, old.stall_tolerance), (0, 0.0));
    let mut st = serde_json::to_value(LmState::start(vec![1.0], 2.0)).unwrap();
    st.as_object_mut().unwrap().remove("stage_iteration");
    let back: LmState = serde_json::from_value(st).unwrap();
    assert_eq!(back.stage_iteration, 0);
    assert_eq!(
        serde_json::to_value(Termination::Stalled).unwrap(),
        serde_json::json!("stalled")
    );
}
