//! Waking the instances that share a queue: a write that can make a job claimable sends
//! `NOTIFY` on [`CHANNEL`] with the schema as payload (inside the write's transaction, so
//! it arrives only once the job is visible), and each instance keeps one connection
//! `LISTEN`ing that wakes its idle workers. Without it an instance starts another's new job
//! only at its next poll, up to a second later; lease expiry still comes by the poll.
//! An instance hears its own notifications too. Its pool has already woken itself for
//! those, so its idle workers make one claim more, which finds nothing. That is cheaper than
//! naming the sender in every payload.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use postgres::NoTls;
use postgres::fallible_iterator::FallibleIterator;

use crate::store::sql::{Param, Sql};
use crate::store::{JobStatus, QueueWatch, StoreResult, Wake};

/// The notification channel, one per database; the payload names the schema, so instances
/// on other schemas of the same database ignore it.
pub const CHANNEL: &str = "ivnn_jobs";

/// Tells the instances on `schema` that a job may have become claimable (delivered when the
/// surrounding transaction commits).
pub(super) fn announce(c: &mut dyn Sql, schema: &str) -> StoreResult<()> {
    c.execute(
        "SELECT pg_notify($1, $2)",
        &[Param::text(CHANNEL), Param::text(schema)],
    )?;
    Ok(())
}

/// Announces the end of job `id` if jobs are queued that start from it (a study's runs
/// waiting for phi0); otherwise says nothing, so ordinary successes wake no one.
pub(super) fn announce_dependants(c: &mut dyn Sql, schema: &str, id: &str) -> StoreResult<()> {
    c.execute(
        "SELECT pg_notify($1, $2) WHERE EXISTS (SELECT 1 FROM jobs WHERE depends_on = $3 AND status = $4)",
        &[
            Param::text(CHANNEL),
            Param::text(schema),
            Param::text(id),
            Param::name(JobStatus::Queued),
        ],
    )?;
    Ok(())
}

/// How often the listening connection sends an empty query: a connection that died without
/// a word (a lost host, a NAT timeout) is noticed, and the session never counts as idle
/// (`idle_session_timeout`).
const HEARTBEAT: Duration = Duration::from_secs(30);

/// Starts the listening thread for `schema`; it connects with `config` and reconnects
/// after every loss (a second later), waking once on each (re)connection for what it may
/// have missed.
pub(super) fn start(mut config: postgres::Config, schema: String, wake: Wake) -> QueueWatch {
    // TCP keepalives and a bound on unacknowledged data: a heartbeat to a vanished server
    // fails within about HEARTBEAT instead of TCP's quarter of an hour.
    config
        .keepalives(true)
        .keepalives_idle(HEARTBEAT)
        .keepalives_interval(Duration::from_secs(10))
        .keepalives_retries(3)
        .tcp_user_timeout(HEARTBEAT);
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    let spawned = std::thread::Builder::new()
        .name("ivnn-queue-watch".into())
        .spawn(move || watch(&config, &schema, &wake, &flag));
    if let Err(e) = spawned {
        tracing::error!(error = %e, "could not start the queue watch; workers poll instead");
    }
    QueueWatch::new(stop)
}

fn watch(config: &postgres::Config, schema: &str, wake: &Wake, stop: &AtomicBool) {
    let mut lost = false;
    while !stop.load(Ordering::SeqCst) {
        let listening = config.connect(NoTls).and_then(|mut c| {
            c.batch_execute(&format!("LISTEN {CHANNEL}"))?;
            Ok(c)
        });
        match listening {
            Ok(mut client) => {
                if lost {
                    tracing::info!("queue watch listening again");
                }
                wake();
                // Ends with Ok only when asked to stop.
                if let Err(e) = listen(&mut client, schema, wake, stop) {
                    tracing::warn!(error = %e, "queue watch lost its connection; reconnecting in a second");
                    lost = true;
                } else {
                    return;
                }
            }
            Err(e) if !lost => {
                tracing::warn!(error = %e, "queue watch cannot connect; retrying each second");
                lost = true;
            }
            Err(_) => {}
        }
        std::thread::sleep(QueueWatch::POLL);
    }
}

/// Wakes on each notification for `schema` until `stop` (`Ok`) or until the connection
/// ends (an error).
fn listen(
    client: &mut postgres::Client,
    schema: &str,
    wake: &Wake,
    stop: &AtomicBool,
) -> Result<(), postgres::Error> {
    let mut beat = Instant::now();
    while !stop.load(Ordering::SeqCst) {
        {
            let mut notes = client.notifications();
            let mut waiting = notes.timeout_iter(QueueWatch::POLL);
            // The iterator's deadline restarts with every notification: under a steady
            // stream it would not end, so the stop flag and the heartbeat are looked at
            // between notifications too.
            while let Some(n) = waiting.next()? {
                if stop.load(Ordering::SeqCst) {
                    return Ok(());
                }
                if n.payload() == schema {
                    wake();
                }
                if beat.elapsed() >= HEARTBEAT {
                    break;
                }
            }
        }
        // A closed connection ends the iterator as a timeout does; a query tells which.
        if client.is_closed() || beat.elapsed() >= HEARTBEAT {
            client.simple_query("")?;
            beat = Instant::now();
        }
    }
    Ok(())
}
