//! The validation of job requests, called directly: each refusal's field pointer and
//! reason (the cases `tests/malformed/job_*.json` send over HTTP, and more), every error
//! of a request gathered at once, and requests that resolve into the spec a worker runs.
//! Datasets live in a real SQLite store in a fresh folder.

use serde_json::{Value, json};

use super::*;
use crate::domain::datasets::{upload, upload_experiments};
use crate::domain::test_support::{TempStore, at};
use crate::store::{BatchStore, Columns};
use crate::train::lm::MAX_ITERATIONS_LIMIT;

/// A store in a fresh folder (removed on drop) with the datasets the cases name.
struct Fixture {
    store: TempStore,
    /// u and y, 4 samples at 1 ms: no reference.
    no_r: String,
    /// r, u and y, 3 samples: too short for 2 lags.
    tiny: String,
    /// r, u and y, 40 samples.
    with_r: String,
    /// Two experiments of 20 samples with the same r.
    repeated: String,
    /// Two experiments of 20 samples whose r differ.
    different: String,
}

/// Columns r, u and y (u and y derived from r), or u and y only.
fn columns(r: &[f64], with_r: bool) -> Columns {
    let u: Vec<f64> = r.iter().map(|x| 2.0 * x + 1.0).collect();
    let y: Vec<f64> = r.iter().map(|x| 0.5 * x).collect();
    let mut cols = vec![("u".to_string(), u), ("y".to_string(), y)];
    if with_r {
        cols.push(("r".to_string(), r.to_vec()));
    }
    Columns(cols)
}

/// `n` samples of a smooth reference, scaled by `gain`.
fn reference(n: usize, gain: f64) -> Vec<f64> {
    (0..n).map(|i| gain * (i as f64 * 0.1).sin()).collect()
}

impl Fixture {
    fn new() -> Self {
        let store = TempStore::new("jobs");
        let insert = |ds: NewDataset| store.insert_dataset(ds).unwrap().id;
        let no_r = insert(
            upload(
                1e-3,
                None,
                Columns(vec![
                    ("u".into(), vec![1.0, 2.0, 3.0, 4.0]),
                    ("y".into(), vec![0.0, 1.0, 2.0, 3.0]),
                ]),
            )
            .unwrap(),
        );
        let tiny = insert(upload(1e-3, None, columns(&[0.0, 1.0, 2.0], true)).unwrap());
        let with_r = insert(upload(1e-3, None, columns(&reference(40, 1.0), true)).unwrap());
        let two = |second_gain: f64| {
            let experiments = vec![
                columns(&reference(20, 1.0), true),
                columns(&reference(20, second_gain), true),
            ];
            insert(upload_experiments(1e-3, None, experiments).unwrap())
        };
        let repeated = two(1.0);
        let different = two(2.0);
        Self {
            store,
            no_r,
            tiny,
            with_r,
            repeated,
            different,
        }
    }

    /// The request `body` resolved against the store.
    fn resolve(&self, body: Value) -> Result<ResolvedJob, DomainError> {
        let req: JobRequest = serde_json::from_value(body).expect("a well-formed request");
        resolve_job(&*self.store, req)
    }

    /// The (field, reason) of every refusal of `body`, in the order they were found.
    fn refusals(&self, body: Value) -> Vec<(String, String)> {
        match self.resolve(body.clone()) {
            Err(DomainError::Invalid(errors)) => {
                errors.into_iter().map(|e| (e.field, e.reason)).collect()
            }
            other => panic!("{body}: expected field errors, got {other:?}"),
        }
    }

    /// The one refusal of `body`.
    fn refusal(&self, body: Value) -> (String, String) {
        let mut all = self.refusals(body.clone());
        assert_eq!(all.len(), 1, "{body}: {all:?}");
        all.remove(0)
    }

    /// The spec `body` resolves into.
    fn accepted(&self, body: Value) -> ResolvedJob {
        match self.resolve(body.clone()) {
            Ok(job) => job,
            Err(e) => panic!("{body}: refused: {e}"),
        }
    }
}

#[test]
fn the_training_data_is_exactly_one_existing_long_enough_dataset_or_a_simulation() {
    let fx = Fixture::new();
    let one_of = at(
        "/dataset_id",
        "give exactly one of dataset_id and simulation",
    );
    assert_eq!(fx.refusal(json!({"criterion": "ls"})), one_of);
    assert_eq!(
        fx.refusal(json!({"criterion": "ls", "dataset_id": "ds_x", "simulation": {}})),
        one_of
    );
    assert_eq!(
        fx.refusal(json!({"criterion": "ls", "dataset_id": "ds_nope"})),
        at("/dataset_id", "dataset ds_nope does not exist")
    );
    assert_eq!(
        fx.refusal(json!({"criterion": "ls", "dataset_id": fx.tiny})),
        at(
            "/dataset_id",
            "the dataset has 3 samples; 2 lags need at least 4"
        )
    );
    // Four samples are enough for 2 lags, not for 3.
    fx.accepted(json!({"criterion": "ls", "dataset_id": fx.no_r}));
    assert_eq!(
        fx.refusal(json!({"criterion": "ls", "dataset_id": fx.no_r, "model": {"lags": 3}})),
        at(
            "/dataset_id",
            "the dataset has 4 samples; 3 lags need at least 5"
        )
    );
}

#[test]
fn an_inline_simulation_is_checked_under_simulation() {
    let fx = Fixture::new();
    let (field, reason) = fx.refusal(json!({
        "criterion": "ls",
        "simulation": {"controller": {"num": [1], "den": [0]}}
    }));
    assert_eq!(field, "/simulation/controller/den");
    assert!(!reason.is_empty());
}

#[test]
fn every_experiment_must_be_longer_than_the_delay_line() {
    let fx = Fixture::new();
    assert_eq!(
        fx.refusal(json!({"criterion": "ls", "dataset_id": fx.repeated, "model": {"lags": 19}})),
        at(
            "/dataset_id",
            "experiment 0 has 20 samples; 19 lags need at least 21 in every experiment"
        )
    );
}

#[test]
fn the_architecture_is_checked_under_model() {
    let fx = Fixture::new();
    assert_eq!(
        fx.refusal(json!({"criterion": "ls", "dataset_id": fx.no_r, "model": {"hidden": [0]}})),
        at("/model/hidden/0", "a layer needs at least one neuron")
    );
    let (field, reason) = fx.refusal(
        json!({"criterion": "ls", "dataset_id": fx.no_r, "model": {"hidden": [1000, 1000]}}),
    );
    assert_eq!(field, "/model/hidden");
    assert!(reason.ends_with("at most 100000 allowed"), "{reason}");
    assert_eq!(
        fx.refusal(json!({
            "criterion": "ls",
            "dataset_id": fx.no_r,
            "model": {"input_transform": "integral"}
        })),
        at(
            "/model/input_transform",
            "unknown transform \"integral\"; use \"derivative\" or a (lags+1) x (lags+1) matrix"
        )
    );
}

#[test]
fn the_optimizer_settings_are_bounded() {
    let fx = Fixture::new();
    let job = |optimizer: Value| json!({"criterion": "ls", "dataset_id": fx.no_r, "optimizer": optimizer});
    let limit = format!("at most {MAX_ITERATIONS_LIMIT}");
    assert_eq!(
        fx.refusal(job(json!({"max_iterations": 1_000_000_000}))),
        at("/optimizer/max_iterations", &limit)
    );
    assert_eq!(
        fx.refusal(job(
            json!({"stall_window": 1_000_000_000, "stall_tolerance": 0.01})
        )),
        at("/optimizer/stall_window", &limit)
    );
    assert_eq!(
        fx.refusal(job(json!({"ftol": -1}))),
        at("/optimizer/ftol", "must be finite and >= 0")
    );
    assert_eq!(
        fx.refusal(job(json!({"stall_window": 10, "stall_tolerance": 1.5}))),
        at(
            "/optimizer/stall_tolerance",
            "a fraction of the cost: at most 1"
        )
    );
}

#[test]
fn the_start_is_checked_where_it_is_given() {
    let fx = Fixture::new();
    assert_eq!(
        fx.refusal(json!({
            "criterion": "ls",
            "dataset_id": fx.no_r,
            "init": {"kind": "job", "job_id": "job_nope"}
        })),
        at("/init/job_id", "job job_nope does not exist")
    );
    assert_eq!(
        fx.refusal(json!({
            "criterion": "ls",
            "dataset_id": fx.no_r,
            "init": {"kind": "random", "restarts": 0}
        })),
        at(
            "/init/restarts",
            &format!("must be between 1 and {MAX_RESTARTS}")
        )
    );
    // Given weights must fit the data's sample time and any architecture given beside them.
    let net = Network::new(2e-3, 2, &InputTransform::Derivative, &[3]).unwrap();
    assert_eq!(
        fx.refusals(json!({
            "criterion": "ls",
            "dataset_id": fx.no_r,
            "init": {"kind": "weights", "model": net.to_document()},
            "model": {"lags": 2, "hidden": [4]}
        })),
        vec![
            at(
                "/init/model/ts",
                "model ts 0.002 s differs from the dataset's 0.001 s"
            ),
            at(
                "/model",
                "differs from the architecture of the init model; omit it"
            ),
        ]
    );
}

#[test]
fn the_instruments_must_suit_the_criterion_and_the_data() {
    let fx = Fixture::new();
    assert_eq!(
        fx.refusal(json!({"criterion": "iv", "dataset_id": fx.no_r})),
        at(
            "/criterion",
            "IV with reference instruments needs the reference r in the dataset; upload it with an r column"
        )
    );
    assert_eq!(
        fx.refusal(json!({
            "criterion": "iv",
            "dataset_id": fx.no_r,
            "instruments": {"kind": "dataset_output_lags"}
        })),
        at(
            "/instruments/dataset_id",
            "dataset_output_lags needs the id of another realization's dataset"
        )
    );
    assert_eq!(
        fx.refusal(json!({
            "criterion": "iv",
            "dataset_id": fx.with_r,
            "instruments": {"kind": "dataset_output_lags", "dataset_id": fx.no_r}
        })),
        at(
            "/instruments/dataset_id",
            "has 4 samples, the training dataset 40"
        )
    );
    assert_eq!(
        fx.refusals(json!({
            "criterion": "iv",
            "dataset_id": fx.with_r,
            "instruments": {"kind": "reference_jacobian", "lags": 3, "dataset_id": fx.no_r}
        })),
        vec![
            at(
                "/instruments/dataset_id",
                "only dataset_output_lags takes a dataset"
            ),
            at(
                "/instruments/lags",
                "reference_jacobian has one column per parameter; lags does not apply"
            ),
        ]
    );
    assert_eq!(
        fx.refusal(json!({
            "criterion": "iv",
            "dataset_id": fx.with_r,
            "instruments": {"lags": 0}
        })),
        at("/instruments/lags", "must be between 1 and 10000")
    );
    assert_eq!(
        fx.refusal(json!({
            "criterion": "ls",
            "dataset_id": fx.with_r,
            "instruments": {"kind": "reference_lags"}
        })),
        at("/instruments", "instruments apply to criterion \"iv\" only")
    );
}

#[test]
fn averaging_and_cross_experiment_instruments_need_repetitions_of_one_reference() {
    let fx = Fixture::new();
    let cases = [
        (
            json!({"criterion": "ls", "preprocess": "average"}),
            "/preprocess",
        ),
        (
            json!({"criterion": "iv", "instruments": {"kind": "cross_experiment"}}),
            "/instruments/kind",
        ),
    ];
    for (body, field) in cases {
        let on = |id: &str| {
            let mut b = body.clone();
            b["dataset_id"] = json!(id);
            b
        };
        fx.accepted(on(&fx.repeated));
        let (f, reason) = fx.refusal(on(&fx.different));
        assert_eq!(f, field, "{body}");
        assert!(
            reason.starts_with("needs repetitions of one reference (same length and r): "),
            "{reason}"
        );
        let (f, _) = fx.refusal(on(&fx.with_r));
        assert_eq!(f, field, "{body} on one experiment");
    }
    assert_eq!(
        fx.refusal(json!({
            "criterion": "iv",
            "dataset_id": fx.repeated,
            "instruments": {"kind": "cross_experiment", "lags": 2}
        })),
        at(
            "/instruments",
            "cross_experiment instruments come from the dataset's own experiments; dataset_id and lags do not apply"
        )
    );
}

#[test]
fn physics_guided_requests_are_checked_against_the_criterion_and_the_basis() {
    let fx = Fixture::new();
    let auto = |model: Value| json!({"criterion": "auto", "dataset_id": fx.no_r, "model": model});
    assert_eq!(
        fx.refusal(auto(json!({"lags": 1, "physics": {"basis": ["d2x"]}}))),
        at(
            "/model/physics/basis/0",
            "\"d2x\" needs at least 2 lags, the model has 1"
        )
    );
    assert_eq!(
        fx.refusal(auto(
            json!({"physics": {"basis": ["sign_dx"], "eps": -0.1}})
        )),
        at("/model/physics/eps", "must be positive and finite (m/s)")
    );
    assert_eq!(
        fx.refusal(auto(
            json!({"physics": {"basis": ["d2x"], "closed_form": "iv"}})
        )),
        at(
            "/model/physics/closed_form",
            "iv uses instruments b(r): it needs the reference r in the dataset; upload it with an r column"
        )
    );
    assert_eq!(
        fx.refusal(auto(
            json!({"physics": {"basis": ["d2x"], "network": false}})
        )),
        at(
            "/model/physics/network",
            "false keeps the closed-form physical model alone, which only criterion ls describes"
        )
    );
    // IV on data without r: both of its refusals, in the order they were found.
    assert_eq!(
        fx.refusals(json!({"criterion": "iv", "dataset_id": fx.no_r, "init": {"kind": "physics"}})),
        vec![
            at(
                "/criterion",
                "IV with reference instruments needs the reference r in the dataset; upload it with an r column"
            ),
            at(
                "/criterion",
                "iv does not train physics-guided models; use ls or auto"
            ),
        ]
    );
    assert_eq!(
        fx.refusal(json!({"criterion": "auto", "dataset_id": fx.no_r, "init": {"kind": "random", "restarts": 2}})),
        at(
            "/init/restarts",
            "restarts apply to a plain network's random init, not to a physics-guided start"
        )
    );
    let net = Network::new(1e-3, 2, &InputTransform::Derivative, &[3]).unwrap();
    assert_eq!(
        fx.refusal(json!({
            "criterion": "auto",
            "dataset_id": fx.no_r,
            "init": {"kind": "weights", "model": net.to_document()}
        })),
        at(
            "/init",
            "criterion auto builds a physics-guided model: start from init random or physics, or from a physics-guided model"
        )
    );
}

#[test]
fn regularization_applies_to_physics_guided_models_with_non_negative_values() {
    let fx = Fixture::new();
    assert_eq!(
        fx.refusal(
            json!({"criterion": "ls", "dataset_id": fx.no_r, "regularization": {"orthogonal": 1}})
        ),
        at(
            "/regularization",
            "applies to physics-guided models only (auto, init physics, model.physics)"
        )
    );
    assert_eq!(
        fx.refusal(
            json!({"criterion": "auto", "dataset_id": fx.no_r, "regularization": {"ridge": -1}})
        ),
        at("/regularization/ridge", "must be finite and >= 0")
    );
}

#[test]
fn the_judges_must_exist_and_fit_the_trained_network() {
    let fx = Fixture::new();
    assert_eq!(
        fx.refusal(json!({"criterion": "ls", "dataset_id": fx.no_r, "test_dataset_id": "ds_nope"})),
        at("/test_dataset_id", "dataset ds_nope does not exist")
    );
    assert_eq!(
        fx.refusal(json!({
            "criterion": "ls",
            "dataset_id": fx.with_r,
            "model": {"lags": 3},
            "test_dataset_id": fx.tiny
        })),
        at("/test_dataset_id", "has 3 samples, too few for 3 lags")
    );
    let other = Network::new(1e-3, 2, &InputTransform::Derivative, &[3]).unwrap();
    let (field, reason) = fx.refusal(json!({
        "criterion": "ls",
        "dataset_id": fx.no_r,
        "reference_model": {"model": other.to_document()}
    }));
    assert_eq!(field, "/reference_model");
    assert_eq!(
        reason,
        format!(
            "has {} parameters, the trained network {}",
            other.n_params(),
            Network::new(1e-3, 2, &InputTransform::Derivative, &[10, 10])
                .unwrap()
                .n_params()
        )
    );
}

#[test]
fn every_independent_refusal_of_a_request_is_reported_at_once() {
    let fx = Fixture::new();
    assert_eq!(
        fx.refusals(json!({
            "criterion": "ls",
            "dataset_id": fx.no_r,
            "instruments": {"kind": "reference_lags"},
            "optimizer": {"ftol": -1},
            "test_dataset_id": "ds_nope",
            "regularization": {"orthogonal": 1}
        })),
        vec![
            at("/instruments", "instruments apply to criterion \"iv\" only"),
            at("/optimizer/ftol", "must be finite and >= 0"),
            at("/test_dataset_id", "dataset ds_nope does not exist"),
            at(
                "/regularization",
                "applies to physics-guided models only (auto, init physics, model.physics)"
            ),
        ]
    );
}

#[test]
fn a_plain_request_resolves_to_the_defaults() {
    let fx = Fixture::new();
    let job = fx.accepted(json!({"criterion": "ls", "dataset_id": fx.no_r}));
    assert!(job.simulated.is_none());
    let spec = job.spec;
    assert_eq!(spec.criterion, CriterionKind::Ls);
    assert_eq!(spec.dataset_id, fx.no_r);
    assert_eq!((spec.lags, spec.hidden.clone()), (2, vec![10, 10]));
    assert!(spec.instruments.is_none() && spec.input_transform.is_none());
    assert!(matches!(
        spec.init,
        InitSpec::Random {
            seed: 0,
            restarts: DEFAULT_RESTARTS
        }
    ));
    assert_eq!(
        spec.optimizer.max_iterations,
        LmOptions::default().max_iterations
    );
}

#[test]
fn an_iv_job_on_a_simulation_gets_reference_lags_and_the_dataset_to_store() {
    let fx = Fixture::new();
    let job = fx.accepted(json!({"criterion": "iv", "simulation": {}}));
    let ds = job
        .simulated
        .expect("the simulated dataset, to be stored with the job");
    assert!(ds.columns.get("r").is_some());
    assert_eq!(job.spec.dataset_id, "", "named when the batch is written");
    let ins = job.spec.instruments.expect("IV has instruments");
    assert_eq!(ins.kind, InstrumentKind::ReferenceLags);
}

#[test]
fn a_physics_start_for_ls_gets_the_continuations_budget_unless_an_optimizer_is_given() {
    let fx = Fixture::new();
    let physics = |extra: Value| {
        let mut body = json!({"criterion": "ls", "dataset_id": fx.with_r, "init": {"kind": "physics", "seed": 7}});
        if let (Some(b), Some(e)) = (body.as_object_mut(), extra.as_object()) {
            b.extend(e.clone());
        }
        body
    };
    let spec = fx.accepted(physics(json!({}))).spec;
    assert!(matches!(spec.init, InitSpec::Physics { seed: 7 }));
    assert_eq!(
        spec.optimizer.max_iterations,
        crate::pipeline::guided::CONTINUATION_ITERATIONS
    );
    let given = fx
        .accepted(physics(json!({"optimizer": {"max_iterations": 12}})))
        .spec;
    assert_eq!(given.optimizer.max_iterations, 12);
    // auto turns the default random init into a physics start.
    let auto = fx
        .accepted(json!({"criterion": "auto", "dataset_id": fx.with_r, "init": {"kind": "random", "seed": 3}}))
        .spec;
    assert!(matches!(auto.init, InitSpec::Physics { seed: 3 }));
}

#[test]
fn a_job_from_a_full_queue_is_refused_before_it_is_resolved() {
    let fx = Fixture::new();
    let req: JobRequest =
        serde_json::from_value(json!({"criterion": "ls", "dataset_id": fx.no_r})).unwrap();
    let batch = plan_job(&*fx.store, req.clone(), 1).expect("room for one");
    assert_eq!(batch.jobs.len(), 1);
    fx.store.write_batch(batch).unwrap();
    match plan_job(&*fx.store, req, 1) {
        Err(DomainError::QueueFull {
            queued: 1,
            adding: 1,
            max_queue: 1,
        }) => {}
        other => panic!("expected a full queue, got {other:?}"),
    }
}
