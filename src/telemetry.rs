//! What the process tells about itself: counters exported at `/metrics` in the Prometheus
//! text format, and the log on stderr ([`init_logging`]).

use std::collections::BTreeMap;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

/// Counters of the running process.
pub struct Metrics {
    /// LM iterations done by all jobs.
    pub lm_iterations: AtomicU64,
    training_micros: AtomicU64,
    http: Mutex<BTreeMap<(String, String, u16), u64>>,
}

/// The process's counters.
pub static METRICS: Metrics = Metrics {
    lm_iterations: AtomicU64::new(0),
    training_micros: AtomicU64::new(0),
    http: Mutex::new(BTreeMap::new()),
};

impl Metrics {
    /// Adds wall-clock training time, s.
    pub fn add_training_seconds(&self, s: f64) {
        self.training_micros
            .fetch_add((s * 1e6) as u64, Ordering::Relaxed);
    }

    /// Counts one HTTP response by method, route template and status.
    pub fn count_request(&self, method: &str, route: &str, status: u16) {
        let mut m = self.http.lock().unwrap_or_else(|p| p.into_inner());
        *m.entry((method.to_string(), route.to_string(), status))
            .or_insert(0) += 1;
    }

    /// The Prometheus text exposition, with the job counts passed in (read from the store).
    pub fn render(&self, jobs: &[(crate::store::JobStatus, u64)]) -> String {
        let mut out = String::new();
        out.push_str(
            "# HELP ivnn_http_requests_total HTTP responses by method, route and status.\n",
        );
        out.push_str("# TYPE ivnn_http_requests_total counter\n");
        for ((method, route, status), n) in
            self.http.lock().unwrap_or_else(|p| p.into_inner()).iter()
        {
            out.push_str(&format!(
                "ivnn_http_requests_total{{method=\"{method}\",route=\"{}\",status=\"{status}\"}} {n}\n",
                route.replace('\\', "\\\\").replace('"', "\\\"")
            ));
        }
        out.push_str("# HELP ivnn_jobs Jobs in the store by state.\n# TYPE ivnn_jobs gauge\n");
        for (state, n) in jobs {
            out.push_str(&format!("ivnn_jobs{{state=\"{}\"}} {n}\n", state.as_str()));
        }
        out.push_str("# HELP ivnn_lm_iterations_total Levenberg-Marquardt iterations done.\n# TYPE ivnn_lm_iterations_total counter\n");
        out.push_str(&format!(
            "ivnn_lm_iterations_total {}\n",
            self.lm_iterations.load(Ordering::Relaxed)
        ));
        out.push_str("# HELP ivnn_training_seconds_total Wall-clock seconds spent training.\n# TYPE ivnn_training_seconds_total counter\n");
        out.push_str(&format!(
            "ivnn_training_seconds_total {}\n",
            self.training_micros.load(Ordering::Relaxed) as f64 / 1e6
        ));
        out
    }
}

/// Logs to stderr at the level `RUST_LOG` names (default `info`), for the process's whole
/// life; call once, at start-up.
pub fn init_logging() {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "info,tower_http=info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
}
