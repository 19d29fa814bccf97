//! Starting and stopping the service, as `ivnn serve` does and tests may: the store the
//! flags name ([`open_store`]), a public bind refused without a token ([`check_bind`]), an
//! [`Application`] built on a bound listener (the workers started, the router assembled),
//! run until a shutdown signal ([`Application::run_until_stopped`]), and [`serve`], the
//! whole life of the process around them (logging, the runtime, the store's lifetime).

use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use tokio::net::TcpListener;
use tokio::sync::watch;

use crate::config::Config;
use crate::http::AppState;
use crate::http::server::ConnectionLimits;
use crate::jobs::WorkerPool;
use crate::store::Store;

/// A service ready to serve: its listener bound, its workers started, its router built.
/// [`Application::run_until_stopped`] serves until told to stop, then drains the
/// connections and gives running jobs back to the queue.
pub struct Application {
    listener: TcpListener,
    address: SocketAddr,
    router: Router,
    pool: Arc<WorkerPool>,
    workers: usize,
    limits: ConnectionLimits,
    shutdown: (watch::Sender<bool>, watch::Receiver<bool>),
}

impl Application {
    /// Binds `config.bind` (port 0 picks a free one, see [`Application::address`]), starts
    /// `config.worker_count()` workers on `store` (requeueing this instance's jobs left
    /// running by an earlier process) and builds the router over them. The store is given
    /// ([`open_store`]) rather than opened here: a PostgreSQL store must be opened and
    /// finally dropped outside the async runtime, as [`serve`] does.
    pub async fn build(config: Config, store: Arc<dyn Store>) -> Result<Self, String> {
        let listener = TcpListener::bind(config.bind)
            .await
            .map_err(|e| format!("cannot listen on {}: {e}", config.bind))?;
        let address = listener.local_addr().map_err(|e| e.to_string())?;
        let workers = config.worker_count();
        // Off the runtime: starting requeues this instance's jobs, a blocking store call.
        let (pool_store, every) = (
            Arc::clone(&store),
            Duration::from_secs(config.checkpoint_seconds),
        );
        let pool =
            tokio::task::spawn_blocking(move || WorkerPool::start_with(pool_store, workers, every))
                .await
                .map_err(|e| format!("starting the workers failed: {e}"))?;
        let limits = ConnectionLimits {
            header_read_timeout: Duration::from_secs(config.header_read_timeout.max(1)),
            max_connections: config.max_connections,
            grace: Duration::from_secs(config.shutdown_grace),
        };
        let (tx, rx) = watch::channel(false);
        let router = crate::http::app(AppState {
            store,
            pool: Arc::clone(&pool),
            config: Arc::new(config),
            shutdown: rx.clone(),
        });
        Ok(Self {
            listener,
            address,
            router,
            pool,
            workers,
            limits,
            shutdown: (tx, rx),
        })
    }

    /// The address the listener is bound to (with its port when `--bind` asked for 0).
    pub fn address(&self) -> SocketAddr {
        self.address
    }

    /// Training worker threads started.
    pub fn workers(&self) -> usize {
        self.workers
    }

    /// The whole HTTP application (routes and middleware) as a tower service, for requests
    /// sent in-process instead of over the listener.
    pub fn router(&self) -> Router {
        self.router.clone()
    }

    /// Serves until `stop` resolves (for the binary, [`shutdown_signal`]), then stops
    /// accepting, lets open connections finish and the workers give running jobs back to
    /// the queue, both within `--shutdown-grace`.
    pub async fn run_until_stopped(
        self,
        stop: impl Future<Output = ()> + Send + 'static,
    ) -> Result<(), String> {
        let (tx, rx) = self.shutdown;
        let grace = self.limits.grace;
        tokio::spawn(async move {
            stop.await;
            tracing::info!(
                grace_s = grace.as_secs(),
                "shutting down: no new requests, ending event streams, giving running jobs back"
            );
            let _ = tx.send(true);
        });
        // The workers stop while the connections drain; both are bounded by the grace period.
        let mut down = rx.clone();
        let pool = self.pool;
        let workers_stopped = tokio::spawn(async move {
            let _ = down.wait_for(|d| *d).await;
            tokio::task::spawn_blocking(move || pool.shutdown_within(grace)).await
        });
        crate::http::server::serve(self.listener, self.router, self.limits, rx).await;
        match workers_stopped.await {
            Ok(Ok(forced)) if !forced.is_empty() => {
                tracing::warn!(jobs = ?forced, "gave jobs back to the queue mid-iteration");
            }
            Ok(Ok(_)) => tracing::info!("running jobs are back in the queue"),
            Ok(Err(e)) | Err(e) => return Err(format!("stopping the workers failed: {e}")),
        }
        Ok(())
    }
}

/// `ivnn serve`: logs to stderr, opens the store, serves until SIGINT or SIGTERM, and
/// stops within the grace period. Prints `ivnn listening on http://ADDR` once serving
/// (tests and operators read it to learn the port).
pub fn serve(config: Config) -> Result<(), String> {
    crate::telemetry::init_logging();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start the runtime: {e}"))?;
    // The store is opened and finally dropped here, outside the runtime: the PostgreSQL
    // client blocks on a runtime of its own, which may not start inside another's task.
    check_bind(&config)?;
    let store = open_store(&config)?;
    let served = runtime.block_on(async {
        let app = Application::build(config, Arc::clone(&store)).await?;
        let (addr, workers) = (app.address(), app.workers());
        println!("ivnn listening on http://{addr}");
        tracing::info!(%addr, workers, "serving");
        app.run_until_stopped(shutdown_signal()).await
    });
    // Blocking work still running past the grace period (a request cut off mid-way; its
    // write gate is closed) is abandoned rather than waited for without bound.
    runtime.shutdown_timeout(Duration::from_millis(500));
    drop(store);
    served
}

/// Refuses a public bind without a token (unless `--insecure-no-auth`).
pub fn check_bind(config: &Config) -> Result<(), String> {
    if !config.bind.ip().is_loopback() && config.api_token.is_none() && !config.insecure_no_auth {
        return Err(format!(
            "refusing to serve {} without --api-token (IVNN_API_TOKEN): anyone who can reach it could use it; pass --insecure-no-auth to do it anyway",
            config.bind
        ));
    }
    Ok(())
}

/// The store the flags name: PostgreSQL with `--database-url`, else the SQLite folder. A
/// database that cannot be reached is an error here, before anything is served.
pub fn open_store(config: &Config) -> Result<Arc<dyn Store>, String> {
    let policy = crate::store::LeasePolicy {
        lease_ms: (config.lease_seconds.max(1) * 1000) as i64,
        max_attempts: config.max_attempts.max(1),
    };
    let clock = Arc::new(crate::store::SystemClock);
    let instance = config.instance_name.clone();
    if let Some(url) = &config.database_url {
        let opts = crate::store::postgres::PgOptions {
            url: url.clone(),
            pool_size: config.db_pool_size,
            schema: config.database_schema.clone(),
            instance,
        };
        let store = crate::store::postgres::PgStore::connect(&opts, clock, policy)
            .map_err(|e| format!("cannot open the PostgreSQL store: {e}"))?;
        tracing::info!(instance = %config.instance_name, "store: PostgreSQL");
        return Ok(Arc::new(store));
    }
    let store = crate::store::sqlite::SqliteStore::open_with(&config.data_dir, clock, policy)
        .map_err(|e| {
            format!(
                "cannot open the store in {}: {e}",
                config.data_dir.display()
            )
        })?;
    Ok(Arc::new(store.with_instance(instance)))
}

/// Resolves at SIGINT (Ctrl-C) or, on Unix, SIGTERM (what `docker stop` sends).
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
}

/// `ivnn healthcheck`: probes a running server's `/healthz` at `config.bind` (the loopback
/// address for an unspecified one); the error is the line to print.
pub fn healthcheck(config: &Config) -> Result<(), String> {
    let mut addr = config.bind;
    if addr.ip().is_unspecified() {
        addr.set_ip(std::net::Ipv4Addr::LOCALHOST.into());
    }
    let url = format!("http://{addr}/healthz");
    match ureq::get(&url).call() {
        Ok(r) if r.status() == 200 => Ok(()),
        Ok(r) => Err(format!("{url}: status {}", r.status())),
        Err(e) => Err(format!("{url}: {e}")),
    }
}

#[cfg(test)]
mod tests;
