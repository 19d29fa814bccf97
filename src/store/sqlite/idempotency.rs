//! The `idempotency` table: one row per key and request scope, holding the body hash of
//! the first request and, once it answered, its answer. The `status` column doubles as the
//! key's state: [`IN_FLIGHT`], [`INTERRUPTED`], or the HTTP status of the kept answer.

use rusqlite::{Connection, params};

use super::{first_row, immediate};
use crate::store::{Clock, IDEMPOTENCY_TTL_MS, IdempotencyState, StoreResult, StoredResponse};

/// The first request with the key is still running.
const IN_FLIGHT: i64 = 0;
/// The first request was cut off by the end of its process before it answered.
const INTERRUPTED: i64 = -1;

/// One process owns the folder: a key reserved by a request of an earlier process is in
/// flight no longer. Its write may have committed before the process ended, so a retry must
/// neither wait forever nor run again: it is marked interrupted.
pub(super) fn interrupt_in_flight(conn: &Connection) -> StoreResult<()> {
    conn.execute(
        "UPDATE idempotency SET status = ?1 WHERE status = ?2",
        params![INTERRUPTED, IN_FLIGHT],
    )?;
    Ok(())
}

/// Forgets keys older than the time to live, then looks the key up, reserving it if unseen.
pub(super) fn begin(
    conn: &mut Connection,
    clock: &dyn Clock,
    key: &str,
    scope: &str,
    hash: &str,
) -> StoreResult<IdempotencyState> {
    let now_ms = clock.now_ms();
    let tx = immediate(conn)?;
    tx.execute(
        "DELETE FROM idempotency WHERE created_ms < ?1",
        [now_ms - IDEMPOTENCY_TTL_MS],
    )?;
    type Row = (String, i64, Option<String>, Option<String>, Option<Vec<u8>>);
    let row: Option<Row> = first_row(
        &tx,
        "SELECT hash, status, content_type, location, body FROM idempotency WHERE key = ?1 AND scope = ?2",
        params![key, scope],
        |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?, r.get(4)?)),
    )?;
    let state = match row {
        None => {
            tx.execute(
                "INSERT INTO idempotency (key, scope, hash, status, created_ms) VALUES (?1, ?2, ?3, ?4, ?5)",
                params![key, scope, hash, IN_FLIGHT, now_ms],
            )?;
            IdempotencyState::Fresh
        }
        Some((h, _, _, _, _)) if h != hash => IdempotencyState::Mismatch,
        Some((_, IN_FLIGHT, _, _, _)) => IdempotencyState::InFlight,
        Some((_, INTERRUPTED, _, _, _)) => IdempotencyState::Interrupted,
        Some((_, status, content_type, location, body)) => IdempotencyState::Done(StoredResponse {
            status: status as u16,
            content_type,
            location,
            body: body.unwrap_or_default(),
        }),
    };
    tx.commit()?;
    Ok(state)
}

/// Keeps the answer for a reserved key.
pub(super) fn finish(
    conn: &Connection,
    key: &str,
    scope: &str,
    resp: &StoredResponse,
) -> StoreResult<()> {
    conn.execute(
        "UPDATE idempotency SET status = ?3, content_type = ?4, location = ?5, body = ?6 WHERE key = ?1 AND scope = ?2",
        params![key, scope, resp.status, resp.content_type, resp.location, resp.body],
    )?;
    Ok(())
}

/// Releases a key still in flight, answer-less.
pub(super) fn abort(conn: &Connection, key: &str, scope: &str) -> StoreResult<()> {
    conn.execute(
        "DELETE FROM idempotency WHERE key = ?1 AND scope = ?2 AND status = ?3",
        params![key, scope, IN_FLIGHT],
    )?;
    Ok(())
}
