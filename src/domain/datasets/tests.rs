//! The checks of uploaded signals, called directly: each refusal's field pointer and
//! reason (the cases `tests/malformed/` sends as JSON and CSV), every problem of an upload
//! reported at once, and uploads that pass into what the store keeps.

use super::*;
use crate::domain::test_support::at;

fn cols(columns: &[(&str, &[f64])]) -> Columns {
    Columns(
        columns
            .iter()
            .map(|(n, v)| (n.to_string(), v.to_vec()))
            .collect(),
    )
}

/// The (field, reason) of every refusal in `result`.
fn refusals<T: std::fmt::Debug>(result: Result<T, DomainError>) -> Vec<(String, String)> {
    match result {
        Err(DomainError::Invalid(errors)) => {
            errors.into_iter().map(|e| (e.field, e.reason)).collect()
        }
        other => panic!("expected field errors, got {other:?}"),
    }
}

#[test]
fn the_sample_time_is_positive_and_finite() {
    let reason = "sample time must be positive and finite (s)";
    for ts in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        assert_eq!(refusals(check_ts(ts)), vec![at("/ts", reason)], "{ts}");
    }
    assert!(check_ts(1e-3).is_ok());
    let ok = cols(&[("u", &[1.0, 2.0, 3.0]), ("y", &[0.0, 1.0, 2.0])]);
    assert_eq!(refusals(upload(-1.0, None, ok)), vec![at("/ts", reason)]);
}

#[test]
fn every_problem_of_the_columns_is_reported_at_once() {
    let bad = cols(&[
        ("u", &[1.0, 2.0]),
        ("y", &[0.0, f64::NAN, 2.0]),
        ("r", &[0.0, 1.0]),
    ]);
    assert_eq!(
        refusals(validate_columns(1e-3, &bad)),
        vec![
            at("/y", "has 3 samples, u has 2"),
            at("/y/1", "must be a finite number"),
            at("/u", "a dataset needs at least 3 samples, got 2"),
        ]
    );
}

#[test]
fn an_upload_that_passes_keeps_its_columns_as_one_experiment() {
    let ok = cols(&[("u", &[1.0, 2.0, 3.0]), ("y", &[0.0, 1.0, 2.0])]);
    let ds = upload(1e-3, Some("run 1".into()), ok.clone()).unwrap();
    assert_eq!(ds.columns, ok);
    assert_eq!((ds.ts, ds.name.as_deref()), (1e-3, Some("run 1")));
    assert!(ds.experiment_samples.is_empty());
    assert!(matches!(ds.source, DatasetSource::Upload));
}

#[test]
fn experiments_need_the_columns_of_the_first_and_are_concatenated() {
    let a = cols(&[("u", &[1.0, 2.0, 3.0]), ("y", &[0.0, 1.0, 2.0])]);
    let b = cols(&[("u", &[4.0, 5.0, 6.0, 7.0]), ("y", &[3.0, 4.0, 5.0, 6.0])]);
    let ds = upload_experiments(1e-3, None, vec![a.clone(), b]).unwrap();
    assert_eq!(ds.experiment_samples, vec![3, 4]);
    assert_eq!(
        ds.columns,
        cols(&[
            ("u", &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]),
            ("y", &[0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0]),
        ])
    );
    let other = cols(&[("u", &[1.0, 2.0, 3.0]), ("r", &[0.0, 1.0, 2.0])]);
    assert_eq!(
        refusals(upload_experiments(1e-3, None, vec![a, other])),
        vec![
            at(
                "/experiments/1/y",
                "experiment 0 has a y column; every experiment needs the same columns"
            ),
            at(
                "/experiments/1/r",
                "experiment 0 has no r column; every experiment needs the same columns"
            ),
        ]
    );
    assert_eq!(
        refusals(upload_experiments(1e-3, None, vec![])),
        vec![at("/experiments", "needs at least one experiment")]
    );
    let short = cols(&[("u", &[1.0, 2.0]), ("y", &[0.0, 1.0])]);
    assert_eq!(
        refusals(upload_experiments(1e-3, None, vec![short])),
        vec![at(
            "/experiments/0/u",
            "a dataset needs at least 3 samples, got 2"
        )]
    );
}

#[test]
fn experiment_labels_must_form_contiguous_blocks() {
    let labels = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
    assert_eq!(
        experiment_blocks(&labels(&["a", "a", "b", "b", "b", "c"])).unwrap(),
        vec![2, 3, 1]
    );
    assert_eq!(
        refusals(experiment_blocks(&labels(&["a", "b", "b", "a"]))),
        vec![at(
            "/experiment/3",
            "experiment \"a\" appears again after another one; each experiment's rows must be one contiguous block"
        )]
    );
}

#[test]
fn the_sample_time_of_a_t_column_is_its_uniform_step() {
    assert_eq!(ts_from_t(&[0.0, 0.5, 1.0, 1.5]).unwrap(), 0.5);
    assert_eq!(
        refusals(ts_from_t(&[0.0])),
        vec![at("/t", "needs at least 2 samples to give ts")]
    );
    assert_eq!(
        refusals(ts_from_t(&[0.0, 1.0, 3.0])),
        vec![at(
            "/t/1",
            "time steps must be uniform; step 1 differs from the mean 1.5"
        )]
    );
}
