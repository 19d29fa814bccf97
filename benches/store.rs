//! Store figures on SQLite and, with `IVNN_TEST_DATABASE_URL`, on PostgreSQL (a fresh
//! schema, dropped after): claims per second of trivial jobs (claim + finish, one thread
//! and four), and storing and reading a 1e6-sample dataset (three columns). Medians of 5
//! runs, wall clock; `cargo bench --bench store`.

use std::sync::Arc;
use std::time::Instant;

use ivnn::store::postgres::{PgOptions, PgStore};
use ivnn::store::sqlite::SqliteStore;
use ivnn::store::{DatasetSource, JobStatus, LeasePolicy, NewDataset, NewJob, Store, SystemClock};
use ivnn::train::CriterionKind;

const RUNS: usize = 5;
const JOBS: usize = 500;

fn job() -> NewJob {
    NewJob {
        criterion: CriterionKind::Ls,
        dataset_id: "ds_x".into(),
        uses: vec![],
        spec: serde_json::json!({}),
        max_iterations: 1,
        depends_on: None,
        study_id: None,
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Claims per second: `JOBS` queued, then claimed and finished by `threads` threads.
fn claims_per_second(s: &Arc<dyn Store>, threads: usize) -> f64 {
    for _ in 0..JOBS {
        s.insert_job(job()).unwrap();
    }
    let t = Instant::now();
    std::thread::scope(|sc| {
        for _ in 0..threads {
            sc.spawn(|| {
                while let Some(j) = s.claim_next().unwrap() {
                    assert!(
                        s.finish_job(&j.id, j.attempt, JobStatus::Succeeded.into())
                            .unwrap()
                    );
                }
            });
        }
    });
    JOBS as f64 / t.elapsed().as_secs_f64()
}

/// Seconds to store and to read a dataset of three 1e6-sample columns.
fn big_dataset(s: &Arc<dyn Store>) -> (f64, f64) {
    let n = 1_000_000;
    let col = |k: f64| (0..n).map(|i| (i as f64 * k).sin()).collect::<Vec<f64>>();
    let ds = NewDataset {
        name: None,
        ts: 1e-3,
        source: DatasetSource::Upload,
        simulation: None,
        columns: vec![
            ("u".into(), col(1e-3)),
            ("y".into(), col(2e-3)),
            ("r".into(), col(3e-3)),
        ]
        .into(),
        experiment_samples: vec![],
    };
    let t = Instant::now();
    let meta = s.insert_dataset(ds).unwrap();
    let up = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let cols = s.get_columns(&meta.id).unwrap().unwrap();
    let read = t.elapsed().as_secs_f64();
    assert_eq!(cols.samples(), n);
    (up, read)
}

fn report(name: &str, s: Arc<dyn Store>) {
    let one = median((0..RUNS).map(|_| claims_per_second(&s, 1)).collect());
    let four = median((0..RUNS).map(|_| claims_per_second(&s, 4)).collect());
    let data: Vec<(f64, f64)> = (0..RUNS).map(|_| big_dataset(&s)).collect();
    let up = median(data.iter().map(|d| d.0).collect());
    let read = median(data.iter().map(|d| d.1).collect());
    println!(
        "{name:10} claims/s (claim + finish): 1 thread {one:7.0}, 4 threads {four:7.0} | 1e6 samples x 3 columns: store {up:.3} s, read {read:.3} s (medians of {RUNS})"
    );
}

fn main() {
    let dir = std::env::temp_dir().join(format!("ivnn-bench-{}", std::process::id()));
    let sqlite = SqliteStore::open(&dir).unwrap();
    report("sqlite", Arc::new(sqlite));
    std::fs::remove_dir_all(&dir).ok();
    let Ok(url) = std::env::var("IVNN_TEST_DATABASE_URL") else {
        println!("postgres   skipped: IVNN_TEST_DATABASE_URL is not set");
        return;
    };
    let schema = format!("ivnn_bench_{}", std::process::id());
    let opts = PgOptions {
        url: url.clone(),
        pool_size: 8,
        schema: Some(schema.clone()),
        instance: "bench".into(),
    };
    let pg = PgStore::connect(&opts, Arc::new(SystemClock), LeasePolicy::default()).unwrap();
    report("postgres", Arc::new(pg));
    if let Ok(mut c) = postgres::Client::connect(&url, postgres::NoTls) {
        let _ = c.batch_execute(&format!("DROP SCHEMA \"{schema}\" CASCADE"));
    }
}
