//! Time and leases: the clock the store reads (injectable, so lease tests rewind time
//! instead of sleeping) and how long a worker holds a job.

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
