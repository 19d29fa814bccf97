//! What every [`Store`] must do, written over `&dyn Store` so each backend runs the same
//! checks: a backend's tests call [`store_conformance!`] with a harness that opens it.

use std::sync::Arc;
use std::sync::atomic::{AtomicI64, Ordering};

use super::{
    CancelOutcome, Clock, DatasetSource, DeleteOutcome, IDEMPOTENCY_TTL_MS, IdempotencyState,
    JobEnd, JobProgress, JobStatus, LeasePolicy, NewBatch, NewDataset, NewJob, NewStudy, Store,
    StoreError, StoredResponse, SystemClock, new_id,
};
use crate::train::CriterionKind;

/// Opens the backend under test on one location, fixed for the test: called again after
/// the previous store was dropped, it reopens the same data, as a restarted process does.
pub(crate) type Open<'a> = dyn Fn(Arc<dyn Clock>, LeasePolicy) -> Box<dyn Store> + 'a;

/// One test for each check of this module; `$harness` is a `fn(&dyn Fn(&Open))` that
/// gives the check an opener of a fresh location and cleans up after it.
macro_rules! store_conformance {
    ($harness:path) => {
        $crate::store::conformance::store_conformance!(
            @each $harness;
            a_batch_is_written_whole_or_not_at_all,
            dataset_columns_round_trip_bit_exact_and_delete,
            experiment_boundaries_round_trip_and_a_bad_split_writes_nothing,
            expired_leases_are_taken_over_and_the_old_worker_is_fenced,
            a_key_left_in_flight_by_an_earlier_process_is_marked_interrupted_when_the_store_opens,
            idempotency_keys_replay_refuse_and_expire,
            checkpoints_are_fenced_and_cleared_at_the_end,
            claim_is_fifo_and_fenced_by_attempt
        );
    };
    (@each $harness:path; $($check:ident),*) => {$(
        #[test]
        fn $check() {
            $harness(&$crate::store::conformance::$check);
        }
    )*};
}
pub(crate) use store_conformance;

/// A clock the test moves by hand, ms since the epoch.
struct FakeClock(AtomicI64);

impl FakeClock {
    fn at(ms: i64) -> Arc<Self> {
        Arc::new(FakeClock(AtomicI64::new(ms)))
    }

    fn advance(&self, ms: i64) {
        self.0.fetch_add(ms, Ordering::SeqCst);
    }
}

impl Clock for FakeClock {
    fn now_ms(&self) -> i64 {
        self.0.load(Ordering::SeqCst)
    }
}

/// The backend with the system clock and default leases.
fn open_default(open: &Open<'_>) -> Box<dyn Store> {
    open(Arc::new(SystemClock), LeasePolicy::default())
}

fn job(ds: &str) -> NewJob {
    NewJob {
        criterion: CriterionKind::Ls,
        dataset_id: ds.into(),
        uses: vec![],
        spec: serde_json::json!({"criterion": "ls"}),
        max_iterations: 10,
        depends_on: None,
        study_id: None,
    }
}

fn small_dataset() -> NewDataset {
    NewDataset {
        name: None,
        ts: 1e-3,
        source: DatasetSource::Upload,
        simulation: None,
        columns: vec![("u".into(), vec![1.0; 8]), ("y".into(), vec![2.0; 8])].into(),
        experiment_samples: vec![],
    }
}

/// What the store knows of key `key` with body hash `hash` in `scope`.
fn begin(s: &dyn Store, scope: &str, key: &str, hash: &str) -> IdempotencyState {
    s.idempotency_begin(key, scope, hash).unwrap()
}

/// Datasets, jobs, the studies among `studies` that exist, and columns over all datasets.
fn totals(s: &dyn Store, studies: &[&str]) -> (usize, usize, usize, usize) {
    let datasets = s.list_datasets(None, 1000).unwrap();
    let columns = datasets
        .iter()
        .map(|d| s.get_columns(&d.id).unwrap().map_or(0, |c| c.len()))
        .sum();
    let studies = studies
        .iter()
        .filter(|id| s.get_study(id).unwrap().is_some())
        .count();
    (
        datasets.len(),
        s.list_jobs(None, 1000).unwrap().len(),
        studies,
        columns,
    )
}

pub(crate) fn a_batch_is_written_whole_or_not_at_all(open: &Open<'_>) {
    let s = open_default(open);
    let study = |phi0: &str| NewStudy {
        id: new_id("study"),
        spec: serde_json::json!({}),
        phi0_job_id: phi0.into(),
        test_dataset_id: "ds_a".into(),
    };
    // The last job reuses the first one's id: the insert fails after the datasets, the
    // first jobs and (in statement order) before the study — and nothing stays.
    let clash = new_id("job");
    let failed_study = study(&clash);
    let failed_study_id = failed_study.id.clone();
    let bad = NewBatch {
        datasets: vec![
            ("ds_a".into(), small_dataset()),
            ("ds_b".into(), small_dataset()),
        ],
        jobs: vec![
            (clash.clone(), job("ds_a")),
            (new_id("job"), job("ds_b")),
            (clash.clone(), job("ds_b")),
        ],
        study: Some(failed_study),
        max_queued: None,
    };
    let refused = s.write_batch(bad);
    assert!(
        matches!(&refused, Err(e) if !matches!(e, StoreError::QueueFull { .. })),
        "{refused:?}"
    );
    assert_eq!(totals(&*s, &[&failed_study_id]), (0, 0, 0, 0));
    // Past the queue limit: refused as a whole, nothing written.
    s.insert_job(job("ds_x")).unwrap();
    let over = NewBatch {
        datasets: vec![("ds_c".into(), small_dataset())],
        jobs: vec![(new_id("job"), job("ds_c")), (new_id("job"), job("ds_c"))],
        study: None,
        max_queued: Some(2),
    };
    match s.write_batch(over) {
        Err(StoreError::QueueFull {
            queued,
            adding,
            max,
        }) => {
            assert_eq!((queued, adding, max), (1, 2, 2));
        }
        other => panic!("expected QueueFull, got {other:?}"),
    }
    assert_eq!(totals(&*s, &[&failed_study_id]), (0, 1, 0, 0));
    // The same batch within the limit is written entirely, ids as given.
    let phi0 = new_id("job");
    let ok = NewBatch {
        datasets: vec![("ds_a".into(), small_dataset())],
        jobs: vec![(phi0.clone(), job("ds_a")), (new_id("job"), job("ds_a"))],
        study: Some(study(&phi0)),
        max_queued: Some(3),
    };
    let b = s.write_batch(ok).unwrap();
    assert_eq!(b.jobs[0].id, phi0);
    assert_eq!(b.datasets[0].id, "ds_a");
    let st = b.study.unwrap();
    assert_eq!(totals(&*s, &[&failed_study_id, &st.id]), (1, 3, 1, 2));
    assert_eq!(s.get_study(&st.id).unwrap().unwrap(), st);
}

pub(crate) fn dataset_columns_round_trip_bit_exact_and_delete(open: &Open<'_>) {
    let s = open_default(open);
    let u = vec![1.0 / 3.0, -0.0, f64::MIN_POSITIVE, 1e300];
    let meta = s
        .insert_dataset(NewDataset {
            name: Some("a".into()),
            ts: 1e-3,
            source: DatasetSource::Upload,
            simulation: None,
            columns: vec![("u".into(), u.clone()), ("y".into(), vec![0.0; 4])].into(),
            experiment_samples: vec![],
        })
        .unwrap();
    assert_eq!(meta.n, 4);
    let cols = s.get_columns(&meta.id).unwrap().unwrap();
    assert_eq!(cols[0].0, "u");
    for (a, b) in cols[0].1.iter().zip(&u) {
        assert_eq!(a.to_bits(), b.to_bits());
    }
    assert_eq!(s.get_dataset(&meta.id).unwrap().unwrap(), meta);
    let j = s.insert_job(job(&meta.id)).unwrap();
    assert!(matches!(s.delete_dataset(&meta.id).unwrap(), DeleteOutcome::InUse(id) if id == j.id));
    assert!(
        matches!(s.request_cancel(&j.id).unwrap(), CancelOutcome::Accepted(r) if r.status == JobStatus::Cancelled)
    );
    assert_eq!(s.delete_dataset(&meta.id).unwrap(), DeleteOutcome::Deleted);
    assert_eq!(s.delete_dataset(&meta.id).unwrap(), DeleteOutcome::NotFound);
    assert!(s.get_columns(&meta.id).unwrap().is_none());
}

pub(crate) fn experiment_boundaries_round_trip_and_a_bad_split_writes_nothing(open: &Open<'_>) {
    let s = open_default(open);
    let split = |lengths: Vec<usize>| NewDataset {
        experiment_samples: lengths,
        ..small_dataset()
    };
    let meta = s.insert_dataset(split(vec![3, 5])).unwrap();
    assert_eq!((meta.n, meta.experiments), (8, 2));
    assert_eq!(meta.experiment_samples, [3, 5]);
    assert_eq!(s.get_dataset(&meta.id).unwrap().unwrap(), meta);
    let one = s.insert_dataset(split(vec![])).unwrap();
    assert_eq!(
        (one.experiments, one.experiment_samples.clone()),
        (1, vec![8])
    );
    assert_eq!(s.get_dataset(&one.id).unwrap().unwrap(), one);
    for bad in [vec![3, 4], vec![0, 8], vec![4, 4, 1]] {
        assert!(s.insert_dataset(split(bad)).is_err());
    }
    assert_eq!(s.list_datasets(None, 100).unwrap().len(), 2);
}

pub(crate) fn expired_leases_are_taken_over_and_the_old_worker_is_fenced(open: &Open<'_>) {
    let clock = FakeClock::at(1_000_000);
    let policy = LeasePolicy {
        lease_ms: 30_000,
        max_attempts: 3,
    };
    let s = open(clock.clone(), policy);
    let a = s.insert_job(job("ds_x")).unwrap();
    let first = s.claim_next().unwrap().unwrap();
    assert_eq!(first.attempt, 1);
    let p = JobProgress {
        iteration: 1,
        max_iterations: 10,
        cost: Some(2.0),
    };
    // Renewing keeps it: 25 s, renew, 25 s more is still inside the lease.
    clock.advance(25_000);
    assert!(s.update_progress(&a.id, 1, p).unwrap());
    clock.advance(25_000);
    assert!(s.claim_next().unwrap().is_none());
    // No renewal for longer than the lease: another worker takes it over.
    clock.advance(30_001);
    let second = s.claim_next().unwrap().unwrap();
    assert_eq!((second.id.as_str(), second.attempt), (a.id.as_str(), 2));
    // The first worker can no longer write progress or a result.
    assert!(!s.update_progress(&a.id, 1, p).unwrap());
    assert!(!s.finish_job(&a.id, 1, JobStatus::Succeeded.into()).unwrap());
    // Two more lost workers: the third expiry fails it with a reason.
    clock.advance(30_001);
    assert_eq!(s.claim_next().unwrap().unwrap().attempt, 3);
    clock.advance(30_001);
    assert!(s.claim_next().unwrap().is_none());
    let gone = s.get_job(&a.id).unwrap().unwrap();
    assert_eq!(gone.status, JobStatus::Failed);
    assert!(gone.error.unwrap().contains("lost 3 times"));
    assert!(!s.finish_job(&a.id, 3, JobStatus::Succeeded.into()).unwrap());
}

pub(crate) fn a_key_left_in_flight_by_an_earlier_process_is_marked_interrupted_when_the_store_opens(
    open: &Open<'_>,
) {
    let s = open_default(open);
    let scope = "POST /v1/studies";
    assert_eq!(begin(&*s, scope, "k", "h"), IdempotencyState::Fresh);
    s.idempotency_begin("done", scope, "h").unwrap();
    let answer = StoredResponse {
        status: 202,
        content_type: None,
        location: None,
        body: b"{}".to_vec(),
    };
    s.idempotency_finish("done", scope, &answer).unwrap();
    assert_eq!(begin(&*s, scope, "k", "h"), IdempotencyState::InFlight);
    drop(s);
    let s = open_default(open);
    assert_eq!(begin(&*s, scope, "k", "h"), IdempotencyState::Interrupted);
    // The same key with another body is still a mismatch; a new key runs.
    assert_eq!(begin(&*s, scope, "k", "other"), IdempotencyState::Mismatch);
    assert_eq!(begin(&*s, scope, "k2", "h"), IdempotencyState::Fresh);
    // Kept answers survive the restart.
    assert_eq!(
        begin(&*s, scope, "done", "h"),
        IdempotencyState::Done(answer)
    );
}

pub(crate) fn idempotency_keys_replay_refuse_and_expire(open: &Open<'_>) {
    let clock = FakeClock::at(5_000_000);
    let s = open(clock.clone(), LeasePolicy::default());
    let scope = "POST /v1/datasets";
    assert_eq!(begin(&*s, scope, "k", "h1"), IdempotencyState::Fresh);
    assert_eq!(begin(&*s, scope, "k", "h1"), IdempotencyState::InFlight);
    let resp = StoredResponse {
        status: 201,
        content_type: Some("application/json".into()),
        location: Some("/v1/datasets/ds_1".into()),
        body: b"{}".to_vec(),
    };
    s.idempotency_finish("k", scope, &resp).unwrap();
    assert_eq!(begin(&*s, scope, "k", "h1"), IdempotencyState::Done(resp));
    assert_eq!(begin(&*s, scope, "k", "h2"), IdempotencyState::Mismatch);
    // Another route is another scope.
    assert_eq!(
        begin(&*s, "POST /v1/jobs", "k", "h2"),
        IdempotencyState::Fresh
    );
    s.idempotency_abort("k", "POST /v1/jobs").unwrap();
    assert_eq!(
        begin(&*s, "POST /v1/jobs", "k", "h3"),
        IdempotencyState::Fresh
    );
    // After 24 h the key is forgotten.
    clock.advance(IDEMPOTENCY_TTL_MS + 1);
    assert_eq!(begin(&*s, scope, "k", "h2"), IdempotencyState::Fresh);
}

pub(crate) fn checkpoints_are_fenced_and_cleared_at_the_end(open: &Open<'_>) {
    let s = open_default(open);
    let a = s.insert_job(job("ds_x")).unwrap();
    assert!(
        !s.save_checkpoint(&a.id, 1, b"queued").unwrap(),
        "not running yet"
    );
    let run = s.claim_next().unwrap().unwrap();
    assert!(s.save_checkpoint(&a.id, run.attempt, b"one").unwrap());
    assert!(!s.save_checkpoint(&a.id, run.attempt + 1, b"other").unwrap());
    assert_eq!(
        s.get_checkpoint(&a.id).unwrap().as_deref(),
        Some(&b"one"[..])
    );
    // A restart: the next attempt reads it and overwrites it; the old one is fenced.
    assert!(s.release_job(&a.id, run.attempt).unwrap());
    let again = s.claim_next().unwrap().unwrap();
    assert_eq!(
        s.get_checkpoint(&a.id).unwrap().as_deref(),
        Some(&b"one"[..])
    );
    assert!(!s.save_checkpoint(&a.id, run.attempt, b"stale").unwrap());
    assert!(s.save_checkpoint(&a.id, again.attempt, b"two").unwrap());
    assert!(
        s.finish_job(&a.id, again.attempt, JobStatus::Succeeded.into())
            .unwrap()
    );
    assert_eq!(s.get_checkpoint(&a.id).unwrap(), None);
}

pub(crate) fn claim_is_fifo_and_fenced_by_attempt(open: &Open<'_>) {
    let s = open_default(open);
    let a = s.insert_job(job("ds_x")).unwrap();
    let b = s.insert_job(job("ds_x")).unwrap();
    let first = s.claim_next().unwrap().unwrap();
    assert_eq!(first.id, a.id);
    assert_eq!(first.attempt, 1);
    assert_eq!(first.status, JobStatus::Running);
    // A restart gives it back; the next claim is attempt 2 and the old attempt is fenced.
    assert_eq!(s.requeue_running().unwrap(), 1);
    let again = s.claim_next().unwrap().unwrap();
    assert_eq!((again.id.as_str(), again.attempt), (a.id.as_str(), 2));
    let p = JobProgress {
        iteration: 3,
        max_iterations: 10,
        cost: Some(1.5),
    };
    assert!(!s.update_progress(&a.id, 1, p).unwrap());
    assert!(!s.finish_job(&a.id, 1, JobStatus::Succeeded.into()).unwrap());
    assert!(s.update_progress(&a.id, 2, p).unwrap());
    assert_eq!(s.get_job(&a.id).unwrap().unwrap().progress, p);
    let result = serde_json::json!({"ok": true});
    assert!(s.finish_job(&a.id, 2, JobEnd::succeeded(&result)).unwrap());
    assert_eq!(s.get_result(&a.id).unwrap(), Some(result));
    assert_eq!(s.claim_next().unwrap().unwrap().id, b.id);
    assert!(s.claim_next().unwrap().is_none());
    let counts: std::collections::HashMap<_, _> = s.count_jobs().unwrap().into_iter().collect();
    assert_eq!(counts[&JobStatus::Succeeded], 1);
    assert_eq!(counts[&JobStatus::Running], 1);
    // Listing with a cursor.
    let all = s.list_jobs(None, 10).unwrap();
    assert_eq!(all.len(), 2);
    assert_eq!(s.list_jobs(Some(&a.id), 10).unwrap()[0].id, b.id);
}
