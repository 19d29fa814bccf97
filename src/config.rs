//! Service configuration: command-line flags, each with an `IVNN_*` environment fallback.

use std::net::SocketAddr;
use std::path::PathBuf;

/// How the service runs; every flag has an `IVNN_*` environment variable.
#[derive(Debug, Clone, clap::Args)]
pub struct Config {
    /// Address to listen on.
    #[arg(
        long,
        global = true,
        env = "IVNN_BIND",
        default_value = "127.0.0.1:8080"
    )]
    pub bind: SocketAddr,
    /// Folder of the embedded store.
    #[arg(
        long,
        global = true,
        env = "IVNN_DATA_DIR",
        default_value = "./ivnn-data"
    )]
    pub data_dir: PathBuf,
    /// Training worker threads (default: the number of cores).
    #[arg(long, global = true, env = "IVNN_WORKERS")]
    pub workers: Option<usize>,
    /// Most queued jobs; beyond it job submission answers 429.
    #[arg(long, global = true, env = "IVNN_MAX_QUEUE", default_value_t = 1000)]
    pub max_queue: usize,
    /// Largest request body, bytes (64 MiB default: ~1e6 samples of JSON).
    #[arg(long, global = true, env = "IVNN_MAX_BODY_BYTES", default_value_t = 64 * 1024 * 1024)]
    pub max_body_bytes: usize,
    /// Bearer token required on every /v1 route (health, readiness and metrics stay open).
    #[arg(long, global = true, env = "IVNN_API_TOKEN", hide_env_values = true)]
    pub api_token: Option<String>,
    /// Seconds a worker holds a running job without renewing it; past that the job is
    /// taken over (its process is presumed dead).
    #[arg(long, global = true, env = "IVNN_LEASE_SECONDS", default_value_t = 30, value_parser = clap::value_parser!(u64).range(1..=86_400))]
    pub lease_seconds: u64,
    /// Attempts after which a job whose worker keeps dying fails.
    #[arg(long, global = true, env = "IVNN_MAX_ATTEMPTS", default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub max_attempts: u32,
    /// Seconds between two saves of a running job's optimizer state (0: after every
    /// iteration); a job interrupted by a crash or a restart resumes from its last save.
    #[arg(long, global = true, env = "IVNN_CHECKPOINT_SECONDS", default_value_t = 10, value_parser = clap::value_parser!(u64).range(0..=86_400))]
    pub checkpoint_seconds: u64,
    /// Allows binding a non-loopback address without --api-token.
    #[arg(long, global = true, env = "IVNN_INSECURE_NO_AUTH")]
    pub insecure_no_auth: bool,
    /// Seconds a request may take before it is answered 408 (event streams excepted).
    #[arg(long, global = true, env = "IVNN_REQUEST_TIMEOUT", default_value_t = 60, value_parser = clap::value_parser!(u64).range(1..=86_400))]
    pub request_timeout: u64,
    /// Seconds a client has to send a request's headers (and the longest a keep-alive
    /// connection may sit idle); a client trickling them is disconnected.
    #[arg(long, global = true, env = "IVNN_HEADER_READ_TIMEOUT", default_value_t = 30, value_parser = clap::value_parser!(u64).range(1..=3600))]
    pub header_read_timeout: u64,
    /// Most HTTP connections served at once; further clients wait to be accepted.
    #[arg(long, global = true, env = "IVNN_MAX_CONNECTIONS", default_value_t = 1024, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=1_000_000))]
    pub max_connections: usize,
    /// Seconds from SIGTERM until the process exits at the latest: requests in flight may
    /// finish and running jobs go back to the queue within it.
    #[arg(long, global = true, env = "IVNN_SHUTDOWN_GRACE", default_value_t = 10, value_parser = clap::value_parser!(u64).range(0..=3600))]
    pub shutdown_grace: u64,
    /// PostgreSQL to keep everything in instead of the data folder, as
    /// `postgres://user[:password]@host[:port]/database`; several instances given one
    /// database share its API state and its job queue.
    #[arg(long, global = true, env = "IVNN_DATABASE_URL", hide_env_values = true)]
    pub database_url: Option<String>,
    /// Most connections to PostgreSQL this instance holds open.
    #[arg(long, global = true, env = "IVNN_DB_POOL_SIZE", default_value_t = 8, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub db_pool_size: u32,
    /// The PostgreSQL schema the tables live in (created if missing; default `public`):
    /// separate schemas are separate services on one database.
    #[arg(long, global = true, env = "IVNN_DATABASE_SCHEMA", value_parser = parse_schema)]
    pub database_schema: Option<String>,
    /// This instance's name: recorded on the jobs it runs and carried by /metrics. Two live
    /// instances must not share one (a restart requeues the running jobs of its name).
    #[arg(long, global = true, env = "IVNN_INSTANCE_NAME", default_value_t = default_instance_name())]
    pub instance_name: String,
}

/// `host-pid`: unique among the live processes of a set of hosts with distinct names.
pub fn default_instance_name() -> String {
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "host".into());
    format!("{host}-{}", std::process::id())
}

/// A schema name: lowercase letters, digits and `_`, not starting with a digit.
fn parse_schema(s: &str) -> Result<String, String> {
    if crate::store::postgres::valid_schema(s) {
        Ok(s.to_string())
    } else {
        Err("use 1 to 63 lowercase letters, digits and _, not starting with a digit".into())
    }
}

/// The flags alone, as a parser (the binary flattens [`Config`] into its own).
#[derive(clap::Parser)]
struct Flags {
    #[command(flatten)]
    config: Config,
}

impl Config {
    /// The settings given by command-line words (without the program name), completed from
    /// the `IVNN_*` environment and the defaults as `ivnn serve` completes them: how code
    /// (a test, an embedding program) configures the service it starts (`startup::Application`).
    pub fn from_args<I, T>(args: I) -> Result<Config, clap::Error>
    where
        I: IntoIterator<Item = T>,
        T: Into<std::ffi::OsString> + Clone,
    {
        use clap::Parser;
        let words = std::iter::once(std::ffi::OsString::from("ivnn"))
            .chain(args.into_iter().map(Into::into));
        Flags::try_parse_from(words).map(|f| f.config)
    }

    /// The worker count in effect.
    pub fn worker_count(&self) -> usize {
        self.workers
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
    }
}
