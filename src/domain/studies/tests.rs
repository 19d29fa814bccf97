//! The planning of a study, called directly on a real SQLite store: the refusals the
//! malformed corpus sends over HTTP (field pointer and reason), the queue's limits, and
//! the batch of an accepted study (datasets, phi0, one job per run, the study record).

use serde_json::{Value, json};

use super::*;
use crate::domain::test_support::{TempStore, at};
use crate::store::BatchStore;

/// A store in a fresh folder, removed on drop.
struct Fixture {
    store: TempStore,
}

impl Fixture {
    fn new() -> Self {
        Self {
            store: TempStore::new("studies"),
        }
    }

    /// The study `body` planned against a queue of at most `max_queue` jobs.
    fn plan(&self, body: Value, max_queue: usize) -> Result<NewBatch, DomainError> {
        let spec: StudySpec = serde_json::from_value(body).expect("a well-formed study");
        plan_study(&*self.store, spec, max_queue, || Ok::<(), DomainError>(()))
    }

    /// The one refusal of `body`.
    fn refusal(&self, body: Value, max_queue: usize) -> (String, String) {
        match self.plan(body.clone(), max_queue) {
            Err(DomainError::Invalid(mut errors)) if errors.len() == 1 => {
                let e = errors.remove(0);
                (e.field, e.reason)
            }
            other => panic!("{body}: expected one field error, got {other:?}"),
        }
    }
}

#[test]
fn a_study_that_cannot_run_is_refused_naming_the_field() {
    let fx = Fixture::new();
    assert_eq!(
        fx.refusal(json!({"sigmas": []}), 1000),
        at("/sigmas", "needs at least one noise level")
    );
    assert_eq!(
        fx.refusal(
            json!({"optimizer": {"stall_window": 10, "stall_tolerance": -0.01}}),
            1000
        ),
        at("/optimizer/stall_tolerance", "must be finite and >= 0")
    );
    let (field, reason) = fx.refusal(
        json!({"realizations": 1, "simulation": {"reference": {"segments": [
            {"dwell": 500.0}, {"move": 0.1}, {"dwell": 500.0}
        ]}}}),
        1000,
    );
    assert_eq!(field, "/realizations");
    assert!(reason.starts_with("the study simulates "), "{reason}");
    assert!(
        reason.ends_with(&format!("at most {MAX_STUDY_SAMPLES} samples in all")),
        "{reason}"
    );
}

#[test]
fn a_study_larger_than_the_whole_queue_is_refused_and_a_full_queue_answered_as_such() {
    let fx = Fixture::new();
    // 2 noise levels x 3 realizations x (ls, iv) runs and phi0: 13 jobs.
    let small = json!({"sigmas": [0.0, 0.01], "realizations": 3});
    assert_eq!(
        fx.refusal(small.clone(), 12),
        at(
            "/realizations",
            "the study is 13 jobs (phi0 and the runs); the queue holds at most 12 (--max-queue)"
        )
    );
    fx.store
        .write_batch(fx.plan(small.clone(), 13).unwrap())
        .unwrap();
    let queued = queued_jobs(&*fx.store).unwrap();
    assert!(queued >= 1, "phi0 waits for a worker");
    match fx.plan(small, queued + 12) {
        Err(DomainError::QueueFull {
            queued: q,
            adding: 13,
            max_queue,
        }) => assert_eq!((q, max_queue), (queued, queued + 12)),
        other => panic!("expected a full queue, got {other:?}"),
    }
}

#[test]
fn an_accepted_study_is_one_batch_of_its_datasets_phi0_its_runs_and_the_record() {
    let fx = Fixture::new();
    let batch = fx
        .plan(json!({"sigmas": [0.0, 0.01], "realizations": 3}), 100)
        .unwrap();
    // The noiseless set (phi0's training and every run's test set) and one per
    // (sigma, realization), shared by the criteria.
    assert_eq!(batch.datasets.len(), 1 + 2 * 3);
    assert_eq!(batch.jobs.len(), 1 + 2 * 3 * 2);
    assert_eq!(batch.max_queued, Some(100));
    let study = batch.study.as_ref().expect("the study record");
    let (phi0_id, phi0) = &batch.jobs[0];
    assert_eq!(&study.phi0_job_id, phi0_id);
    assert_eq!(study.test_dataset_id, batch.datasets[0].0);
    assert_eq!(phi0.depends_on, None);
    for (_, run) in &batch.jobs[1..] {
        assert_eq!(
            run.depends_on.as_ref(),
            Some(phi0_id),
            "runs start from phi0"
        );
        assert_eq!(run.study_id.as_ref(), Some(&study.id));
    }
}
