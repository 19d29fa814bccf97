//! The `idempotency` table: one row per key and request scope, holding the body hash of
//! the first request and, once it answered, its answer (on a shared store also the
//! instance that reserved it, so a retry replays from any instance). The `status` column
//! doubles as the key's state: [`IN_FLIGHT`], [`INTERRUPTED`], or the HTTP status of the
//! kept answer.

use super::{Param, Sql};
use crate::store::{IDEMPOTENCY_TTL_MS, IdempotencyState, StoreResult, StoredResponse};

/// The first request with the key is still running.
const IN_FLIGHT: i64 = 0;
/// The first request was cut off by the end of its process before it answered.
const INTERRUPTED: i64 = -1;

/// At open: a key reserved by this store's previous process is in flight no longer. Its
/// write may have committed before the process ended, so a retry must neither wait forever
/// nor run again: it is marked interrupted. `owner`: on a shared store, only the keys this
/// instance's name reserved (one live process per name); keys other live instances hold
/// stay in flight. `None`: one process owns the store, so every such key was its
/// predecessor's.
pub(crate) fn interrupt_in_flight(c: &mut dyn Sql, owner: Option<&str>) -> StoreResult<()> {
    let interrupted = [Param::Int(INTERRUPTED), Param::Int(IN_FLIGHT)];
    match owner {
        Some(instance) => c.execute(
            "UPDATE idempotency SET status = $1 WHERE status = $2 AND instance = $3",
            &[interrupted[0], interrupted[1], Param::text(instance)],
        )?,
        None => c.execute(
            "UPDATE idempotency SET status = $1 WHERE status = $2",
            &interrupted,
        )?,
    };
    Ok(())
}

/// Forgets keys older than the time to live, then looks the key up, reserving it if unseen
/// (`INSERT ... ON CONFLICT DO NOTHING`: of two instances racing on one key, one reserves
/// it and the other sees it in flight), in one transaction. `owner` as in
/// [`interrupt_in_flight`]: recorded on the key when given.
pub(crate) fn begin(
    tx: &mut dyn Sql,
    now_ms: i64,
    owner: Option<&str>,
    [key, scope, hash]: [&str; 3],
) -> StoreResult<IdempotencyState> {
    tx.execute(
        "DELETE FROM idempotency WHERE created_ms < $1",
        &[Param::Int(now_ms - IDEMPOTENCY_TTL_MS)],
    )?;
    let mut reserve = vec![
        Param::text(key),
        Param::text(scope),
        Param::text(hash),
        Param::Int(IN_FLIGHT),
        Param::Int(now_ms),
    ];
    let sql = match owner {
        Some(instance) => {
            reserve.push(Param::text(instance));
            "INSERT INTO idempotency (key, scope, hash, status, created_ms, instance) VALUES ($1, $2, $3, $4, $5, $6) ON CONFLICT (key, scope) DO NOTHING"
        }
        None => {
            "INSERT INTO idempotency (key, scope, hash, status, created_ms) VALUES ($1, $2, $3, $4, $5) ON CONFLICT (key, scope) DO NOTHING"
        }
    };
    if tx.execute(sql, &reserve)? == 1 {
        return Ok(IdempotencyState::Fresh);
    }
    let mut r = tx
        .query_opt(
            "SELECT hash, status, content_type, location, body FROM idempotency WHERE key = $1 AND scope = $2",
            &[Param::text(key), Param::text(scope)],
        )?
        .ok_or_else(|| {
            crate::store::StoreError::Corrupt(format!("idempotency key {key:?} vanished"))
        })?;
    let (h, status) = (r.str(0)?, r.int(1)?);
    Ok(match status {
        _ if h != hash => IdempotencyState::Mismatch,
        IN_FLIGHT => IdempotencyState::InFlight,
        INTERRUPTED => IdempotencyState::Interrupted,
        status => IdempotencyState::Done(StoredResponse {
            status: status as u16,
            content_type: r.opt_string(2)?,
            location: r.opt_string(3)?,
            body: r.take_opt_blob(4)?.unwrap_or_default(),
        }),
    })
}

/// Keeps the answer for a reserved key.
pub(crate) fn finish(
    c: &mut dyn Sql,
    key: &str,
    scope: &str,
    resp: &StoredResponse,
) -> StoreResult<()> {
    c.execute(
        "UPDATE idempotency SET status = $3, content_type = $4, location = $5, body = $6 WHERE key = $1 AND scope = $2",
        &[
            Param::text(key),
            Param::text(scope),
            Param::Int(resp.status.into()),
            Param::Text(resp.content_type.as_deref()),
            Param::Text(resp.location.as_deref()),
            Param::Blob(Some(&resp.body)),
        ],
    )?;
    Ok(())
}

/// Releases a key still in flight, answer-less.
pub(crate) fn abort(c: &mut dyn Sql, key: &str, scope: &str) -> StoreResult<()> {
    c.execute(
        "DELETE FROM idempotency WHERE key = $1 AND scope = $2 AND status = $3",
        &[Param::text(key), Param::text(scope), Param::Int(IN_FLIGHT)],
    )?;
    Ok(())
}
