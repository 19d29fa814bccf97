//! Waking the instances that share a queue: a write that can make a job claimable sends
//! `NOTIFY` on [`CHANNEL`] with the schema as payload (inside the write's transaction, so
//! it arrives only once the job is visible), and each instance keeps one connection
//! `LISTEN`ing that wakes its idle workers. Without it an instance starts another's new job
//! only at its next poll, up to a second later; lease expiry still comes by the poll.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use postgres::fallible_iterator::FallibleIterator;
use postgres::{GenericClient, NoTls};

use crate::store::{QueueWatch, StoreResult, Wake};

/// The notification channel, one per database; the payload names the schema, so instances
/// on other schemas of the same database ignore it.
pub const CHANNEL: &str = "ivnn_jobs";

/// Tells the instances on `schema` that a job may have become claimable (delivered when the
/// surrounding transaction commits).
pub(super) fn announce(c: &mut impl GenericClient, schema: &str) -> StoreResult<()> {
    c.execute("SELECT pg_notify($1, $2)", &[&CHANNEL, &schema])?;
    Ok(())
}

/// Starts the listening thread for `schema`; it connects with `config` and reconnects
/// after every loss, waking once on each (re)connection for what it may have missed.
pub(super) fn start(config: postgres::Config, schema: String, wake: Wake) -> QueueWatch {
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
                    lost = false;
                }
                wake();
                if let Err(e) = listen(&mut client, schema, wake, stop) {
                    tracing::warn!(error = %e, "queue watch lost its connection");
                    lost = true;
                }
            }
            Err(e) => {
                if !lost {
                    tracing::warn!(error = %e, "queue watch cannot connect; retrying each second");
                    lost = true;
                }
                std::thread::sleep(QueueWatch::POLL);
            }
        }
    }
}

/// Wakes on each notification for `schema` until `stop` or the connection ends (an error).
fn listen(
    client: &mut postgres::Client,
    schema: &str,
    wake: &Wake,
    stop: &AtomicBool,
) -> Result<(), postgres::Error> {
    while !stop.load(Ordering::SeqCst) {
        {
            let mut notes = client.notifications();
            let mut waiting = notes.timeout_iter(QueueWatch::POLL);
            while let Some(n) = waiting.next()? {
                if n.payload() == schema && !stop.load(Ordering::SeqCst) {
                    wake();
                }
            }
        }
        if client.is_closed() {
            // A closed connection ends the iterator as a timeout does; asking tells which.
            client.simple_query("")?;
        }
    }
    Ok(())
}
