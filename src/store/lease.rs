//! Time and leases: the clock the store reads (injectable, so lease tests rewind time
//! instead of sleeping), how long a worker holds a job, and the timestamps records carry.

/// Milliseconds since the Unix epoch, injectable so lease tests rewind time instead of
/// sleeping.
pub trait Clock: Send + Sync {
    /// Now, ms since the epoch.
    fn now_ms(&self) -> i64;
}

/// The system clock.
pub struct SystemClock;

impl Clock for SystemClock {
    fn now_ms(&self) -> i64 {
        chrono::Utc::now().timestamp_millis()
    }
}

/// How long a worker holds a job without renewing it, and how often a job may be lost.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LeasePolicy {
    /// Lease length, ms; renewed with every progress write.
    pub lease_ms: i64,
    /// Attempts after which a job whose worker keeps dying fails.
    pub max_attempts: u32,
}

impl Default for LeasePolicy {
    fn default() -> Self {
        Self {
            lease_ms: 30_000,
            max_attempts: 3,
        }
    }
}

/// The wall-clock time records carry (`created_at`, `started_at`, `finished_at`): RFC 3339
/// UTC with milliseconds.
pub fn timestamp() -> String {
    chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Millis, true)
}
