//! The shared store: PostgreSQL, for several ivnn instances serving one API and sharing
//! one job queue. The schema is the numbered SQL steps of `migrations/`, applied at start
//! under an advisory lock; the queries are the shared ones of [`super::sql`], and this
//! module holds only PostgreSQL's part: the connection pool, its transactions and locks,
//! the bindings, and the `NOTIFY` wake-ups of [`queue_watch`].
//!
//! Driver: the synchronous `postgres` crate with an `r2d2` pool. The store's traits are
//! synchronous and is called from `tokio::task::spawn_blocking` (HTTP handlers) and from
//! the workers' plain OS threads; a blocking client fits both without a runtime handle
//! (an async driver would need `Handle::block_on`, which the worker threads have no runtime
//! for). Each pooled `postgres::Client` drives its connection on a private current-thread
//! runtime, which is allowed on these threads because none of them is inside an async
//! task. A call waits at most [`CHECKOUT_TIMEOUT`] for a connection; a database that cannot
//! be reached is [`StoreError::Unavailable`], which the API answers 503.
//!
//! Several instances: a claim takes the oldest runnable job with `FOR UPDATE SKIP LOCKED`
//! (claims of other instances skip the row instead of waiting on it) and leases it with
//! the next attempt, so the lease and the fencing by attempt work across processes. A
//! restarting instance requeues only the jobs its own name claimed: another live instance's
//! jobs come back by lease expiry alone.

mod migrations;
mod queue_watch;

use std::sync::Arc;
use std::time::Duration;

use postgres::types::{ToSql, Type};
use postgres::{GenericClient, NoTls};
use r2d2_postgres::PostgresConnectionManager;

use super::sql::{Backend, Claimant, Dialect, Param, Row, Sql, Value};
use super::{Clock, LeasePolicy, QueueWatch, StoreError, StoreResult, Wake};

/// The longest a store call waits for a pooled connection (or for a new one to be
/// made) before it reports the database unavailable.
pub const CHECKOUT_TIMEOUT: Duration = Duration::from_secs(3);

/// How a [`PgStore`] connects.
#[derive(Debug, Clone)]
pub struct PgOptions {
    /// `postgres://user@host:port/database` (libpq URL or key=value form).
    pub url: String,
    /// Most connections this instance holds open.
    pub pool_size: u32,
    /// The schema the tables live in (created if missing); `None`: `public`.
    pub schema: Option<String>,
    /// The name this instance gives the jobs it claims (`--instance-name`).
    pub instance: String,
}

/// PostgreSQL-backed [`Store`], safe to share among many instances.
pub struct PgStore {
    pool: r2d2::Pool<PostgresConnectionManager<NoTls>>,
    claimant: Claimant,
    /// How to connect (the queue watch holds a connection of its own, outside the pool).
    config: postgres::Config,
    /// The schema the tables live in: the payload of the queue's notifications.
    schema: String,
}

/// A pooled connection.
type Conn = r2d2::PooledConnection<PostgresConnectionManager<NoTls>>;

/// Whether `s` is a schema name used unquoted-safe: lowercase letters, digits and `_`,
/// not starting with a digit, at most 63 bytes (PostgreSQL's identifier limit).
pub fn valid_schema(s: &str) -> bool {
    !s.is_empty()
        && s.len() <= 63
        && !s.starts_with(|c: char| c.is_ascii_digit())
        && s.bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_')
}

impl PgStore {
    /// Connects (failing at once, with the reason, when the database cannot be reached),
    /// migrates the schema and marks the idempotency keys this instance's previous process
    /// left in flight as interrupted.
    pub fn connect(
        opts: &PgOptions,
        clock: Arc<dyn Clock>,
        leases: LeasePolicy,
    ) -> StoreResult<Self> {
        let schema = opts.schema.clone().unwrap_or_else(|| "public".into());
        if !valid_schema(&schema) {
            return Err(StoreError::Corrupt(format!(
                "schema name {schema:?}: use lowercase letters, digits and _"
            )));
        }
        let mut config: postgres::Config = opts
            .url
            .parse()
            .map_err(|e| StoreError::Unavailable(format!("database url: {e}")))?;
        config.connect_timeout(CHECKOUT_TIMEOUT);
        if opts.schema.is_some() {
            config.options(&format!("-csearch_path={schema}"));
        }
        // The first connection is made here, so an unreachable database is an error now.
        let mut first = config.connect(NoTls)?;
        migrations::migrate(&mut first, &schema)?;
        super::sql::idempotency::interrupt_in_flight(&mut Pg(&mut first), Some(&opts.instance))?;
        drop(first);
        let pool = r2d2::Pool::builder()
            .max_size(opts.pool_size.max(1))
            .min_idle(Some(1))
            .connection_timeout(CHECKOUT_TIMEOUT)
            .error_handler(Box::new(r2d2::LoggingErrorHandler))
            .build_unchecked(PostgresConnectionManager::new(config.clone(), NoTls));
        Ok(Self {
            pool,
            claimant: Claimant {
                clock,
                leases,
                instance: opts.instance.clone(),
            },
            config,
            schema,
        })
    }

    fn conn(&self) -> StoreResult<Conn> {
        self.pool
            .get()
            .map_err(|e| StoreError::Unavailable(format!("no database connection: {e}")))
    }
}

/// Whether an error of the driver means the database is out of reach (rather than a
/// query that is wrong): a closed or failed connection, a server shutting down or full.
pub(super) fn is_unavailable(e: &postgres::Error) -> bool {
    use std::error::Error as _;
    if e.is_closed() || e.source().is_some_and(|s| s.is::<std::io::Error>()) {
        return true;
    }
    e.code().is_some_and(|c| {
        let code = c.code();
        code.starts_with("08") || matches!(code, "57P01" | "57P02" | "57P03" | "53300")
    })
}

/// PostgreSQL's fragments: a claim locks the row it takes and skips rows other claims
/// hold; a job's `uses` is searched as `jsonb`.
static DIALECT: Dialect = Dialect {
    claim_lock: " FOR UPDATE OF j SKIP LOCKED",
    row_lock: " FOR UPDATE",
    uses_dataset: "uses::jsonb ? $3",
};

impl Backend for PgStore {
    fn transaction<T>(&self, f: impl FnOnce(&mut dyn Sql) -> StoreResult<T>) -> StoreResult<T> {
        let mut conn = self.conn()?;
        let mut tx = conn.transaction()?;
        let out = f(&mut Pg(&mut tx))?;
        tx.commit()?;
        Ok(out)
    }

    fn single<T>(&self, f: impl FnOnce(&mut dyn Sql) -> StoreResult<T>) -> StoreResult<T> {
        f(&mut Pg(&mut *self.conn()?))
    }

    fn snapshot<T>(&self, f: impl FnOnce(&mut dyn Sql) -> StoreResult<T>) -> StoreResult<T> {
        let mut conn = self.conn()?;
        let mut tx = conn
            .build_transaction()
            .read_only(true)
            .isolation_level(postgres::IsolationLevel::RepeatableRead)
            .start()?;
        let out = f(&mut Pg(&mut tx))?;
        tx.commit()?;
        Ok(out)
    }

    fn claim<T>(
        &self,
        sweep: impl FnOnce(&mut dyn Sql) -> StoreResult<()>,
        take: impl FnOnce(&mut dyn Sql) -> StoreResult<T>,
    ) -> StoreResult<T> {
        // The sweep commits on its own, so the rows it fails are not locked while the
        // claim's transaction runs: other instances' claims do not wait for this one.
        self.single(sweep)?;
        self.transaction(take)
    }

    fn claimant(&self) -> &Claimant {
        &self.claimant
    }

    fn owner(&self) -> Option<&str> {
        Some(&self.claimant.instance)
    }

    fn lock_queue_limit(&self, tx: &mut dyn Sql) -> StoreResult<()> {
        // Serializes the batches that check the limit, so together they cannot pass it.
        let lock = format!(
            "SELECT pg_advisory_xact_lock({}, hashtext('queue limit'))",
            migrations::LOCK_SPACE
        );
        tx.execute(&lock, &[])?;
        Ok(())
    }

    fn announce(&self, tx: &mut dyn Sql) -> StoreResult<()> {
        queue_watch::announce(tx, &self.schema)
    }

    fn announce_dependants(&self, tx: &mut dyn Sql, id: &str) -> StoreResult<()> {
        queue_watch::announce_dependants(tx, &self.schema, id)
    }

    fn watch_queue(&self, wake: Wake) -> Option<QueueWatch> {
        Some(queue_watch::start(
            self.config.clone(),
            self.schema.clone(),
            wake,
        ))
    }
}

/// A connection or transaction of the driver running the shared statements.
pub(crate) struct Pg<'a, C: GenericClient>(pub &'a mut C);

/// The driver's parameters for the shared ones (the driver checks each against the type
/// the server expects).
fn bind<'p>(params: &'p [Param<'_>]) -> Vec<&'p (dyn ToSql + Sync)> {
    params
        .iter()
        .map(|p| match p {
            Param::Text(s) => s as &(dyn ToSql + Sync),
            Param::Int(n) => n,
            Param::Real(x) => x,
            Param::Blob(b) => b,
        })
        .collect()
}

/// A row of the driver as a shared one, each column by its type.
fn row(r: &postgres::Row) -> StoreResult<Row> {
    let value = |i: usize, ty: &Type| -> StoreResult<Value> {
        let v = match *ty {
            Type::TEXT | Type::VARCHAR => r.try_get::<_, Option<String>>(i)?.map(Value::Text),
            Type::INT8 => r.try_get::<_, Option<i64>>(i)?.map(Value::Int),
            Type::INT4 => r
                .try_get::<_, Option<i32>>(i)?
                .map(|n| Value::Int(n.into())),
            Type::FLOAT8 => r.try_get::<_, Option<f64>>(i)?.map(Value::Real),
            Type::BOOL => r.try_get::<_, Option<bool>>(i)?.map(Value::Bool),
            Type::BYTEA => r.try_get::<_, Option<Vec<u8>>>(i)?.map(Value::Blob),
            _ => return Err(StoreError::Corrupt(format!("column {i} has type {ty}"))),
        };
        Ok(v.unwrap_or(Value::Null))
    };
    r.columns()
        .iter()
        .enumerate()
        .map(|(i, c)| value(i, c.type_()))
        .collect::<StoreResult<Vec<_>>>()
        .map(Row)
}

impl<C: GenericClient> Sql for Pg<'_, C> {
    fn dialect(&self) -> &'static Dialect {
        &DIALECT
    }

    fn execute(&mut self, sql: &str, params: &[Param<'_>]) -> StoreResult<u64> {
        Ok(self.0.execute(sql, &bind(params))?)
    }

    fn query(&mut self, sql: &str, params: &[Param<'_>]) -> StoreResult<Vec<Row>> {
        self.0.query(sql, &bind(params))?.iter().map(row).collect()
    }

    fn batch(&mut self, sql: &str) -> StoreResult<()> {
        Ok(self.0.batch_execute(sql)?)
    }
}

#[cfg(test)]
pub(crate) mod tests;
