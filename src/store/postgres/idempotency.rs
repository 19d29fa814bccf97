//! The `idempotency` table, shared by every instance, so a retry replays from any of them:
//! one row per key and request scope, holding the body hash of the first request, the
//! instance that reserved it and, once it answered, its answer. The `status` column doubles
//! as the key's state: [`IN_FLIGHT`], [`INTERRUPTED`], or the HTTP status of the answer.

use postgres::GenericClient;

use crate::store::{IDEMPOTENCY_TTL_MS, IdempotencyState, StoreResult, StoredResponse};

/// The first request with the key is still running.
const IN_FLIGHT: i64 = 0;
/// The first request was cut off by the end of its process before it answered.
const INTERRUPTED: i64 = -1;

/// At start: a key this instance's name reserved belongs to its previous process (one live
/// process per name), which ended before answering: it is marked interrupted. Keys other
/// live instances hold stay in flight.
pub(super) fn interrupt_in_flight(c: &mut impl GenericClient, instance: &str) -> StoreResult<()> {
    c.execute(
        "UPDATE idempotency SET status = $1 WHERE status = $2 AND instance = $3",
        &[&INTERRUPTED, &IN_FLIGHT, &instance],
    )?;
    Ok(())
}

/// Forgets keys older than the time to live, then looks the key up, reserving it if unseen
/// (`INSERT ... ON CONFLICT DO NOTHING`: of two instances racing on one key, one reserves
/// it and the other sees it in flight).
pub(super) fn begin(
    c: &mut impl GenericClient,
    now_ms: i64,
    instance: &str,
    [key, scope, hash]: [&str; 3],
) -> StoreResult<IdempotencyState> {
    let mut tx = c.transaction()?;
    tx.execute(
        "DELETE FROM idempotency WHERE created_ms < $1",
        &[&(now_ms - IDEMPOTENCY_TTL_MS)],
    )?;
    let reserved = tx.execute(
        "INSERT INTO idempotency (key, scope, hash, status, created_ms, instance) VALUES ($1, $2, $3, $4, $5, $6) ON CONFLICT (key, scope) DO NOTHING",
        &[&key, &scope, &hash, &IN_FLIGHT, &now_ms, &instance],
    )?;
    if reserved == 1 {
        tx.commit()?;
        return Ok(IdempotencyState::Fresh);
    }
    let r = tx.query_one(
        "SELECT hash, status, content_type, location, body FROM idempotency WHERE key = $1 AND scope = $2",
        &[&key, &scope],
    )?;
    tx.commit()?;
    let (h, status): (&str, i64) = (r.try_get(0)?, r.try_get(1)?);
    Ok(match status {
        _ if h != hash => IdempotencyState::Mismatch,
        IN_FLIGHT => IdempotencyState::InFlight,
        INTERRUPTED => IdempotencyState::Interrupted,
        status => IdempotencyState::Done(StoredResponse {
            status: status as u16,
            content_type: r.try_get(2)?,
            location: r.try_get(3)?,
            body: r.try_get::<_, Option<Vec<u8>>>(4)?.unwrap_or_default(),
        }),
    })
}

/// Keeps the answer for a reserved key.
pub(super) fn finish(
    c: &mut impl GenericClient,
    key: &str,
    scope: &str,
    resp: &StoredResponse,
) -> StoreResult<()> {
    c.execute(
        "UPDATE idempotency SET status = $3, content_type = $4, location = $5, body = $6 WHERE key = $1 AND scope = $2",
        &[
            &key,
            &scope,
            &i64::from(resp.status),
            &resp.content_type,
            &resp.location,
            &resp.body,
        ],
    )?;
    Ok(())
}

/// Releases a key still in flight, answer-less.
pub(super) fn abort(c: &mut impl GenericClient, key: &str, scope: &str) -> StoreResult<()> {
    c.execute(
        "DELETE FROM idempotency WHERE key = $1 AND scope = $2 AND status = $3",
        &[&key, &scope, &IN_FLIGHT],
    )?;
    Ok(())
}
