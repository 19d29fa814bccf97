//! Several instances on one PostgreSQL database, as black boxes: real server processes
//! sharing one schema, each with one worker. Skipped (and saying so) without
//! `IVNN_TEST_DATABASE_URL`.

use std::collections::BTreeSet;
use std::time::{Duration, Instant};

use crate::common::bodies::{long_job, short_reference, small_ls_job, tiny_sim};
use crate::common::{Server, TestApp, drop_schema, fresh_schema, postgres_or_skip};
use serde_json::{Value, json};

/// A shared schema, dropped (after its servers) at the end of the test.
struct Shared {
    url: String,
    schema: String,
}

impl Shared {
    fn new(url: String) -> Self {
        Shared {
            url,
            schema: fresh_schema(),
        }
    }

    /// An instance named `name` with one worker and a `lease` s lease on the schema.
    fn start(&self, name: &str, lease: u64) -> Server {
        TestApp::new()
            .shared_postgres(&self.url, &self.schema)
            .instance(name)
            .workers(1)
            .lease_seconds(lease)
            .checkpoint_seconds(0)
            .start()
    }
}

impl Drop for Shared {
    fn drop(&mut self) {
        drop_schema(&self.url, &self.schema);
    }
}

/// Polls job `id` on `s` until `done`, at most `limit`.
fn wait(s: &Server, id: &str, limit: Duration, done: impl Fn(&Value) -> bool) -> Value {
    s.poll(&format!("/v1/jobs/{id}"), limit, done)
}

fn dataset(s: &Server) -> String {
    let r = s.post("/v1/simulations", &tiny_sim(0.0, 1));
    assert_eq!(r.status, 201, "{}", r.text());
    r.id()
}

#[test]
fn thirty_jobs_round_robin_on_three_instances_each_succeed_once() {
    let Some(url) = postgres_or_skip("thirty_jobs_round_robin") else {
        return;
    };
    let db = Shared::new(url);
    let servers: Vec<Server> = ["a", "b", "c"].iter().map(|n| db.start(n, 30)).collect();
    let ds = dataset(&servers[0]);
    let ids: Vec<String> = (0..30)
        .map(|i| {
            let r = servers[i % 3].post("/v1/jobs", &small_ls_job(&ds));
            assert_eq!(r.status, 202, "{}", r.text());
            r.id()
        })
        .collect();
    let mut ran_on = BTreeSet::new();
    for (i, id) in ids.iter().enumerate() {
        // Read back from another instance than the one it was submitted to.
        let s = &servers[(i + 1) % 3];
        let v = s.wait_job(id, Duration::from_secs(120));
        assert_eq!(v["status"], "succeeded", "{v}");
        assert_eq!(v["attempt"], 1, "ran once: {v}");
        ran_on.insert(v["instance"].as_str().unwrap().to_string());
        assert_eq!(s.get(&format!("/v1/jobs/{id}/result")).status, 200);
    }
    assert!(ran_on.len() >= 2, "jobs ran on {ran_on:?} only");
    assert!(ran_on.is_subset(&["a", "b", "c"].map(String::from).into()));
    let listed = servers[2].count("/v1/jobs");
    assert_eq!(listed, 30, "one job each, from any instance");
    for s in &servers {
        let m = s.get("/metrics").text();
        assert!(m.contains("ivnn_instance_info{instance=\""), "{m}");
    }
}

#[test]
fn a_killed_instance_s_job_is_taken_over_after_its_lease_and_succeeds() {
    let Some(url) = postgres_or_skip("killed instance takeover") else {
        return;
    };
    let db = Shared::new(url);
    let a = db.start("a", 2);
    let ds = dataset(&a);
    // Long enough to be killed mid-run (tolerances 0: it runs all its iterations).
    let mut body = long_job(&ds);
    body["optimizer"]["max_iterations"] = json!(400);
    let id = a.post("/v1/jobs", &body).id();
    let running = wait(&a, &id, Duration::from_secs(60), |v| {
        v["status"] == "running" && v["progress"]["iteration"].as_u64() >= Some(1)
    });
    assert_eq!(running["instance"], "a");
    let b = db.start("b", 2);
    let _c = db.start("c", 2);
    a.kill();
    let v = b.wait_job(&id, Duration::from_secs(180));
    assert_eq!(v["status"], "succeeded", "{v}");
    assert_eq!(v["attempt"], 2, "{v}");
    assert!(v["instance"] == "b" || v["instance"] == "c", "{v}");
    assert_eq!(b.get(&format!("/v1/jobs/{id}/result")).status, 200);
}

#[test]
fn a_cancel_sent_to_one_instance_stops_the_job_running_on_another() {
    let Some(url) = postgres_or_skip("cancel across instances") else {
        return;
    };
    let db = Shared::new(url);
    let b = db.start("b", 30);
    let ds = dataset(&b);
    let id = b.post("/v1/jobs", &long_job(&ds)).id();
    let running = wait(&b, &id, Duration::from_secs(60), |v| {
        v["status"] == "running" && v["progress"]["iteration"].as_u64() >= Some(1)
    });
    assert_eq!(running["instance"], "b");
    let a = db.start("a", 30);
    let sent = Instant::now();
    let r = a.delete(&format!("/v1/jobs/{id}"));
    assert_eq!(r.status, 202, "{}", r.text());
    // The worker on B reads the flag at its next progress write (every 250 ms).
    let v = a.wait_job(&id, Duration::from_secs(10));
    assert_eq!(v["status"], "cancelled", "{v}");
    assert!(sent.elapsed() < Duration::from_secs(10));
    // The events stream from A shows its end too.
    let events = a.events(&format!("/v1/jobs/{id}/events"));
    let (last_name, last) = events.last().unwrap();
    assert_eq!(
        (last_name.as_str(), &last["status"]),
        ("end", &json!("cancelled"))
    );
}

#[test]
fn a_study_created_on_one_instance_is_trained_by_all_three() {
    let Some(url) = postgres_or_skip("study on three instances") else {
        return;
    };
    let db = Shared::new(url);
    let servers: Vec<Server> = ["a", "b", "c"].iter().map(|n| db.start(n, 30)).collect();
    // 2 noise levels x 6 realizations x 2 criteria = 24 runs (and phi0).
    let study = json!({
        "sigmas": [0.0, 0.005],
        "realizations": 6,
        "criteria": ["ls", "iv"],
        "seed": 1,
        "simulation": {"reference": short_reference()},
        "optimizer": {"max_iterations": 10},
        "phi0_optimizer": {"max_iterations": 60}
    });
    let r = servers[0].post("/v1/studies", &study);
    assert_eq!(r.status, 202, "{}", r.text());
    let id = r.id();
    let v = servers[1].wait_study(&id, Duration::from_secs(300));
    assert_eq!(v["status"], "succeeded", "{v}");
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 24);
    let jobs = servers[2].get("/v1/jobs?limit=100").json();
    let mut runs_on = std::collections::BTreeMap::<String, usize>::new();
    for j in jobs["items"].as_array().unwrap() {
        let name = j["instance"].as_str().unwrap_or("none").to_string();
        *runs_on.entry(name).or_default() += 1;
    }
    eprintln!("jobs (phi0 and runs) per instance: {runs_on:?}");
    // When phi0 succeeds, its NOTIFY wakes the idle workers of all three at once (not at
    // their next poll, up to a second later, by which time two could have run all 24).
    let ran_on: BTreeSet<String> = runs_on.into_keys().collect();
    assert_eq!(
        ran_on,
        ["a", "b", "c"].map(String::from).into(),
        "{ran_on:?}"
    );
}

/// Runs SQL on the test database as its superuser.
fn sql(url: &str, statements: &str) {
    let mut c = postgres::Client::connect(url, postgres::NoTls).expect("connect");
    c.batch_execute(statements).expect(statements);
}

#[test]
fn losing_the_database_answers_503_and_the_service_recovers_by_itself() {
    let Some(url) = postgres_or_skip("database outage") else {
        return;
    };
    // The server logs in as a role of its own, which the test can lock out and let back in.
    let role = format!("ivnn_fault_{}", &fresh_schema()[11..23]);
    let db: String = url
        .rsplit('/')
        .next()
        .unwrap()
        .split('?')
        .next()
        .unwrap()
        .into();
    sql(
        &url,
        &format!("CREATE ROLE {role} LOGIN; GRANT CREATE ON DATABASE \"{db}\" TO {role}"),
    );
    let role_url = url.replacen("://postgres@", &format!("://{role}@"), 1);
    assert_ne!(role_url, url, "the test URL must log in as user postgres");
    let shared = Shared::new(url.clone());
    let s = TestApp::new()
        .shared_postgres(&role_url, &shared.schema)
        .workers(1)
        .start();
    assert_eq!(s.get("/readyz").status, 200);
    assert_eq!(s.post("/v1/simulations", &tiny_sim(0.0, 1)).status, 201);
    // Outage: no new logins, every connection cut.
    sql(
        &url,
        &format!(
            "ALTER ROLE {role} NOLOGIN; SELECT pg_terminate_backend(pid) FROM pg_stat_activity WHERE usename = '{role}'"
        ),
    );
    let ready = s.get("/readyz");
    ready.assert_problem(503, None);
    assert_eq!(ready.json()["store"], false, "{}", ready.text());
    s.post("/v1/simulations", &tiny_sim(0.0, 2))
        .assert_problem(503, None);
    // The database is back: the service recovers without a restart.
    sql(&url, &format!("ALTER ROLE {role} LOGIN"));
    let t = Instant::now();
    while s.get("/readyz").status != 200 {
        assert!(t.elapsed() < Duration::from_secs(30), "not ready again");
        std::thread::sleep(Duration::from_millis(200));
    }
    assert_eq!(s.post("/v1/simulations", &tiny_sim(0.0, 3)).status, 201);
    assert_eq!(
        s.count("/v1/datasets"),
        2,
        "nothing of the refused write stayed"
    );
    drop(s);
    drop(shared);
    sql(&url, &format!("DROP OWNED BY {role}; DROP ROLE {role}"));
}
