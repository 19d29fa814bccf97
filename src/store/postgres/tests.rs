//! The conformance suite and the checks only a shared store has, on a real PostgreSQL:
//! `IVNN_TEST_DATABASE_URL` names the database; each test makes a schema of its own and
//! drops it at the end, so tests run in parallel. Without the variable they print that they
//! were skipped and pass.

use std::sync::Arc;
use std::time::Duration;

use super::{PgOptions, PgStore};
use crate::store::conformance::{Open, store_conformance};
use crate::store::{
    BatchStore, Clock, IdempotencyState, IdempotencyStore, JobEnd, JobQueue, JobStatus, JobStore,
    LeasePolicy, NewJob, Store, SystemClock,
};
use crate::train::CriterionKind;

/// The test database's URL, or `None` (after saying the test is skipped).
pub(crate) fn test_database_url(test: &str) -> Option<String> {
    match std::env::var("IVNN_TEST_DATABASE_URL") {
        Ok(url) if !url.is_empty() => Some(url),
        _ => {
            eprintln!("skipped {test}: IVNN_TEST_DATABASE_URL is not set (no PostgreSQL)");
            None
        }
    }
}

/// A schema made for one test, dropped with everything in it when this is dropped.
pub(crate) struct TestSchema {
    url: String,
    name: String,
}

impl TestSchema {
    pub(crate) fn new(url: &str) -> Self {
        let name = format!("ivnn_test_{}", uuid::Uuid::new_v4().simple());
        TestSchema {
            url: url.into(),
            name,
        }
    }

    /// Options for a store of instance `instance` in this schema.
    pub(crate) fn options(&self, instance: &str) -> PgOptions {
        PgOptions {
            url: self.url.clone(),
            pool_size: 4,
            schema: Some(self.name.clone()),
            instance: instance.into(),
        }
    }

    pub(crate) fn open(
        &self,
        instance: &str,
        clock: Arc<dyn Clock>,
        leases: LeasePolicy,
    ) -> PgStore {
        PgStore::connect(&self.options(instance), clock, leases)
            .expect("connect to the test database")
    }
}

impl Drop for TestSchema {
    fn drop(&mut self) {
        if let Ok(mut c) = postgres::Client::connect(&self.url, postgres::NoTls) {
            let _ = c.batch_execute(&format!("DROP SCHEMA IF EXISTS \"{}\" CASCADE", self.name));
        }
    }
}

/// Runs a conformance check on a store in a fresh schema (one instance name throughout,
/// so a reopened store is that instance restarted).
fn with_postgres(check: &dyn Fn(&Open<'_>)) {
    let Some(url) = test_database_url("a PostgreSQL conformance check") else {
        return;
    };
    let schema = TestSchema::new(&url);
    check(&|clock, leases| Box::new(schema.open("conformance", clock, leases)) as Box<dyn Store>);
}

store_conformance!(with_postgres);

fn job() -> NewJob {
    NewJob {
        criterion: CriterionKind::Ls,
        dataset_id: "ds_x".into(),
        uses: vec![],
        spec: serde_json::json!({}),
        max_iterations: 5,
        depends_on: None,
        study_id: None,
    }
}

#[test]
fn a_restarting_instance_requeues_only_its_own_jobs_and_each_claim_names_its_instance() {
    let Some(url) = test_database_url("requeue by instance") else {
        return;
    };
    let schema = TestSchema::new(&url);
    let clock: Arc<dyn Clock> = Arc::new(SystemClock);
    let a = schema.open("a", clock.clone(), LeasePolicy::default());
    let b = schema.open("b", clock.clone(), LeasePolicy::default());
    let j1 = a.insert_job(job()).unwrap();
    let j2 = a.insert_job(job()).unwrap();
    let on_a = a.claim_next().unwrap().unwrap();
    let on_b = b.claim_next().unwrap().unwrap();
    assert_eq!(
        (on_a.id.as_str(), on_a.instance.as_deref()),
        (j1.id.as_str(), Some("a"))
    );
    assert_eq!(
        (on_b.id.as_str(), on_b.instance.as_deref()),
        (j2.id.as_str(), Some("b"))
    );
    // B restarts: A's job is not B's to requeue; B's own is.
    drop(b);
    let b = schema.open("b", clock, LeasePolicy::default());
    assert_eq!(b.requeue_running().unwrap(), 1);
    let again = b.claim_next().unwrap().unwrap();
    assert_eq!((again.id.as_str(), again.attempt), (j2.id.as_str(), 2));
    assert!(
        b.claim_next().unwrap().is_none(),
        "A's job is still leased to A"
    );
    assert_eq!(
        a.get_job(&j1.id).unwrap().unwrap().status,
        JobStatus::Running
    );
    // A cancel through B reaches A's worker by the flag its progress writes read.
    b.request_cancel(&j1.id).unwrap();
    assert!(a.get_job(&j1.id).unwrap().unwrap().cancel_requested);
}

#[test]
fn concurrent_claims_from_many_stores_take_each_job_once() {
    let Some(url) = test_database_url("concurrent claims") else {
        return;
    };
    let schema = TestSchema::new(&url);
    let clock: Arc<dyn Clock> = Arc::new(SystemClock);
    let stores: Vec<Arc<PgStore>> = (0..4)
        .map(|i| Arc::new(schema.open(&format!("i{i}"), clock.clone(), LeasePolicy::default())))
        .collect();
    let ids: Vec<String> = (0..60)
        .map(|_| stores[0].insert_job(job()).unwrap().id)
        .collect();
    let claimed: Vec<Vec<String>> = std::thread::scope(|s| {
        let handles: Vec<_> = stores
            .iter()
            .map(|st| {
                s.spawn(move || {
                    let mut mine = Vec::new();
                    while let Some(j) = st.claim_next().unwrap() {
                        assert!(
                            st.finish_job(&j.id, j.attempt, JobStatus::Succeeded.into())
                                .unwrap()
                        );
                        mine.push(j.id);
                    }
                    mine
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let mut all: Vec<String> = claimed.concat();
    all.sort();
    let mut want = ids.clone();
    want.sort();
    assert_eq!(all, want, "every job claimed exactly once");
    for id in &ids {
        assert_eq!(stores[1].get_job(id).unwrap().unwrap().attempt, 1);
    }
}

#[test]
fn idempotency_keys_are_shared_and_only_the_reserving_instance_interrupts_them() {
    let Some(url) = test_database_url("shared idempotency") else {
        return;
    };
    let schema = TestSchema::new(&url);
    let clock: Arc<dyn Clock> = Arc::new(SystemClock);
    let a = schema.open("a", clock.clone(), LeasePolicy::default());
    assert_eq!(
        a.idempotency_begin("k", "POST /v1/jobs", "h").unwrap(),
        IdempotencyState::Fresh
    );
    // Another instance starting leaves A's in-flight key alone, and sees it in flight.
    let b = schema.open("b", clock.clone(), LeasePolicy::default());
    assert_eq!(
        b.idempotency_begin("k", "POST /v1/jobs", "h").unwrap(),
        IdempotencyState::InFlight
    );
    drop(a);
    let _a = schema.open("a", clock, LeasePolicy::default());
    assert_eq!(
        b.idempotency_begin("k", "POST /v1/jobs", "h").unwrap(),
        IdempotencyState::Interrupted
    );
}

#[test]
fn an_unreachable_database_is_an_unavailable_error_at_connect() {
    let opts = PgOptions {
        url: "postgres://postgres@127.0.0.1:1/test".into(),
        pool_size: 1,
        schema: None,
        instance: "x".into(),
    };
    match PgStore::connect(&opts, Arc::new(SystemClock), LeasePolicy::default()) {
        Err(crate::store::StoreError::Unavailable(msg)) => assert!(!msg.is_empty()),
        Err(e) => panic!("expected Unavailable, got {e}"),
        Ok(_) => panic!("connected to port 1"),
    }
}

/// A watch on `store` sending one message per wake-up, with the first (on connecting) taken.
fn watched(store: &PgStore) -> (crate::store::QueueWatch, std::sync::mpsc::Receiver<()>) {
    let (tx, rx) = std::sync::mpsc::channel();
    let watch = store
        .watch_queue(Box::new(move || {
            let _ = tx.send(());
        }))
        .expect("PostgreSQL has a queue watch");
    rx.recv_timeout(Duration::from_secs(10))
        .expect("the watch wakes once when it starts listening");
    (watch, rx)
}

/// Whether a wake-up comes within `d`; then drains the wake-ups until none has come for
/// 200 ms, so one that was still on its way (two writes announced one after the other) is
/// not counted by the next check.
fn woken(rx: &std::sync::mpsc::Receiver<()>, d: Duration) -> bool {
    let got = rx.recv_timeout(d).is_ok();
    while rx.recv_timeout(Duration::from_millis(200)).is_ok() {}
    got
}

#[test]
fn another_instance_is_woken_when_a_job_becomes_claimable_and_only_on_its_own_schema() {
    let Some(url) = test_database_url("queue watch") else {
        return;
    };
    let (schema, other) = (TestSchema::new(&url), TestSchema::new(&url));
    let clock: Arc<dyn Clock> = Arc::new(SystemClock);
    let a = schema.open("a", clock.clone(), LeasePolicy::default());
    let b = schema.open("b", clock.clone(), LeasePolicy::default());
    let o = other.open("o", clock, LeasePolicy::default());
    let (watch_b, on_b) = watched(&b);
    let (_watch_o, on_o) = watched(&o);
    // Far under the workers' one-second poll: the wake-up is the notification.
    let soon = Duration::from_millis(500);
    let quiet = Duration::from_millis(300);
    let j1 = a.insert_job(job()).unwrap();
    assert!(woken(&on_b, soon), "a queued job wakes B");
    assert!(!woken(&on_o, quiet), "not an instance on another schema");
    // A success lets new jobs run only if some start from it; a failure never does.
    let c1 = a.claim_next().unwrap().unwrap();
    let r = serde_json::json!({});
    assert!(
        a.finish_job(&j1.id, c1.attempt, JobEnd::succeeded(&r))
            .unwrap()
    );
    assert!(!woken(&on_b, quiet), "no job starts from it");
    let j2 = a.insert_job(job()).unwrap();
    let after_j2 = NewJob {
        depends_on: Some(j2.id.clone()),
        ..job()
    };
    a.insert_job(after_j2).unwrap();
    assert!(woken(&on_b, soon));
    let c2 = a.claim_next().unwrap().unwrap();
    assert_eq!(c2.id, j2.id, "its dependant waits");
    assert!(
        a.finish_job(&j2.id, c2.attempt, JobEnd::succeeded(&r))
            .unwrap()
    );
    assert!(woken(&on_b, soon), "its dependant can run: B is woken");
    let c3 = a.claim_next().unwrap().unwrap();
    assert!(
        a.finish_job(&c3.id, c3.attempt, JobEnd::failed("x"))
            .unwrap()
    );
    assert!(!woken(&on_b, quiet), "a failure is not announced");
    // A job given back (a shutdown) is claimable again.
    let j4 = a.insert_job(job()).unwrap();
    assert!(woken(&on_b, soon));
    let c4 = a.claim_next().unwrap().unwrap();
    assert!(a.release_job(&j4.id, c4.attempt).unwrap());
    assert!(woken(&on_b, soon), "a released job wakes B");
    // A fenced-out end changes nothing and says nothing.
    assert!(!a.release_job(&j4.id, c4.attempt).unwrap());
    assert!(!woken(&on_b, quiet));
    // A restarting instance requeues its own running job: B may take it.
    a.claim_next().unwrap().unwrap();
    let a = schema.open("a", Arc::new(SystemClock), LeasePolicy::default());
    assert_eq!(a.requeue_running().unwrap(), 1);
    assert!(woken(&on_b, soon), "a requeued job wakes B");
    // Dropped, the watch calls no more.
    drop(watch_b);
    a.insert_job(job()).unwrap();
    assert!(!woken(&on_b, Duration::from_millis(1500)));
    assert!(
        !woken(&on_o, Duration::ZERO),
        "nothing reached the other schema"
    );
}
