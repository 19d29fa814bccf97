//! The job queue's workers: dedicated OS threads (never the async runtime's) that claim
//! queued jobs from the store, train them, and write progress and results back, with
//! cancellation by flag and a clean hand-back of running jobs at shutdown.

pub mod figures;
pub mod result;
pub mod runner;

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use crate::pipeline::spec::JobSpec;
use crate::store::{
    JobEnd, JobRecord, JobStatus, QueueWatch, StoreError, StoreResult, WorkerStore,
};
pub use result::{JobModelError, succeeded_model};
use runner::RunOutcome;

/// How often a running job's progress is written to the store.
pub const PROGRESS_INTERVAL: Duration = Duration::from_millis(250);

/// How often a running job's optimizer state is saved by default (`--checkpoint-seconds`).
pub const CHECKPOINT_INTERVAL: Duration = Duration::from_secs(10);

/// How long a worker keeps retrying the end of a job while the database is unreachable.
pub const OUTAGE_RETRY: Duration = Duration::from_secs(300);

/// A job a worker is training: its cancellation flag and the attempt it holds the lease by.
struct Running {
    cancel: Arc<AtomicBool>,
    attempt: u32,
}

/// The worker pool and the cancellation flags of running jobs.
pub struct WorkerPool {
    store: Arc<dyn WorkerStore>,
    running: Mutex<HashMap<String, Running>>,
    wake: (Mutex<u64>, Condvar),
    shutdown: AtomicBool,
    handles: Mutex<Vec<JoinHandle<()>>>,
    checkpoint_every: Duration,
    /// The shared store's wake-ups from other instances (none on SQLite); dropped at
    /// shutdown.
    watch: Mutex<Option<QueueWatch>>,
}

impl WorkerPool {
    /// Starts `workers` threads that checkpoint running jobs every [`CHECKPOINT_INTERVAL`].
    pub fn start(store: Arc<dyn WorkerStore>, workers: usize) -> Arc<Self> {
        Self::start_with(store, workers, CHECKPOINT_INTERVAL)
    }

    /// Starts `workers` threads that save a running job's optimizer state every
    /// `checkpoint_every`, so a later attempt resumes from it. Jobs left running by this
    /// instance's previous process are queued again first, so they run (with the next
    /// attempt number); on a shared store, other instances' jobs are left to their leases
    /// (see [`JobQueue::requeue_running`](crate::store::JobQueue::requeue_running)).
    pub fn start_with(
        store: Arc<dyn WorkerStore>,
        workers: usize,
        checkpoint_every: Duration,
    ) -> Arc<Self> {
        match store.requeue_running() {
            Ok(0) => {}
            Ok(n) => tracing::warn!(jobs = n, "requeued jobs left running by an earlier process"),
            Err(e) => tracing::error!(error = %e, "could not requeue running jobs"),
        }
        let pool = Arc::new(Self {
            store,
            running: Mutex::new(HashMap::new()),
            wake: (Mutex::new(0), Condvar::new()),
            shutdown: AtomicBool::new(false),
            handles: Mutex::new(Vec::new()),
            checkpoint_every,
            watch: Mutex::new(None),
        });
        let weak = Arc::downgrade(&pool);
        let watch = pool.store.watch_queue(Box::new(move || {
            if let Some(p) = weak.upgrade() {
                p.notify();
            }
        }));
        *pool.watch.lock().unwrap_or_else(|p| p.into_inner()) = watch;
        let mut handles = pool.handles.lock().expect("fresh mutex");
        for i in 0..workers.max(1) {
            let p = Arc::clone(&pool);
            handles.push(
                std::thread::Builder::new()
                    .name(format!("ivnn-worker-{i}"))
                    .spawn(move || p.work())
                    .expect("spawn worker thread"),
            );
        }
        drop(handles);
        pool
    }

    /// Wakes every idle worker to try a claim: a job was queued here, one succeeded here
    /// (jobs may start from it), or the store's queue watch says another instance made one
    /// claimable.
    pub fn notify(&self) {
        let (lock, cv) = &self.wake;
        *lock.lock().unwrap_or_else(|p| p.into_inner()) += 1;
        cv.notify_all();
    }

    /// Asks a running job to stop at its next iteration.
    pub fn cancel(&self, id: &str) {
        if let Some(run) = self.lock_running().get(id) {
            run.cancel.store(true, Ordering::Relaxed);
        }
    }

    /// Number of jobs training right now.
    pub fn busy(&self) -> usize {
        self.lock_running().len()
    }

    /// Stops the workers: running jobs stop at their next iteration and go back to the
    /// queue; returns when every worker thread has ended.
    pub fn shutdown(&self) {
        self.shutdown.store(true, Ordering::SeqCst);
        self.stop_watch();
        self.notify();
        for h in self.take_handles() {
            let _ = h.join();
        }
    }

    /// Stops the workers within `grace`: running jobs stop at their next iteration and go
    /// back to the queue; a job still running when `grace` is over (an iteration longer than
    /// the grace period) is given back to the queue by the store directly, fenced by its
    /// attempt, so whatever its worker writes later is refused. Returns the ids given back
    /// that way; worker threads still busy are left to end with the process.
    pub fn shutdown_within(&self, grace: Duration) -> Vec<String> {
        self.shutdown.store(true, Ordering::SeqCst);
        self.stop_watch();
        self.notify();
        let deadline = std::time::Instant::now() + grace;
        let mut handles = self.take_handles();
        loop {
            handles.retain(|h| !h.is_finished());
            if handles.is_empty() || std::time::Instant::now() >= deadline {
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        // Under the lock of the running set: a worker that has left it (its job ended and
        // its result is being written) is not released from under that result.
        let running = self.lock_running();
        let mut released = Vec::new();
        for (id, attempt) in running.iter().map(|(id, run)| (id.clone(), run.attempt)) {
            match self.store.release_job(&id, attempt) {
                Ok(true) => {
                    tracing::warn!(job = %id, attempt, "grace period over: job given back to the queue mid-iteration");
                    released.push(id);
                }
                Ok(false) => {} // it ended (or was released) in the meantime
                Err(e) => {
                    tracing::error!(job = %id, error = %e, "could not give a job back; its lease will expire")
                }
            }
        }
        drop(running);
        *self.handles.lock().unwrap_or_else(|p| p.into_inner()) = handles;
        released
    }

    fn stop_watch(&self) {
        drop(self.watch.lock().unwrap_or_else(|p| p.into_inner()).take());
    }

    fn take_handles(&self) -> Vec<JoinHandle<()>> {
        std::mem::take(&mut *self.handles.lock().unwrap_or_else(|p| p.into_inner()))
    }

    fn lock_running(&self) -> std::sync::MutexGuard<'_, HashMap<String, Running>> {
        self.running.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn work(&self) {
        while !self.shutdown.load(Ordering::SeqCst) {
            let seen = *self.wake.0.lock().unwrap_or_else(|p| p.into_inner());
            match self.store.claim_next() {
                Ok(Some(job)) => self.run_one(job),
                Ok(None) => {
                    let (lock, cv) = &self.wake;
                    let guard = lock.lock().unwrap_or_else(|p| p.into_inner());
                    if *guard == seen && !self.shutdown.load(Ordering::SeqCst) {
                        let _ = cv.wait_timeout(guard, Duration::from_secs(1));
                    }
                }
                Err(e) => {
                    tracing::error!(error = %e, "claiming a job failed");
                    std::thread::sleep(Duration::from_secs(1));
                }
            }
        }
    }

    fn run_one(&self, job: JobRecord) {
        let span = tracing::info_span!("job", id = %job.id, attempt = job.attempt);
        let _enter = span.enter();
        let cancel = self.register(&job);
        tracing::info!("training started");
        let outcome = match serde_json::from_value::<JobSpec>(job.spec.clone()) {
            Ok(spec) => self.train(&job, &spec, &cancel),
            Err(e) => RunOutcome::Failed(format!("stored job spec does not parse: {e}")),
        };
        self.lock_running().remove(&job.id);
        match self.write_outcome_retrying(&job, &outcome) {
            Ok(true) => {
                tracing::info!(outcome = outcome_name(&outcome), "training ended");
                if matches!(outcome, RunOutcome::Succeeded(_)) {
                    // Jobs that start from this one (a study's runs) can run now: wake
                    // this pool's idle workers too, not only the one that goes on.
                    self.notify();
                }
            }
            Ok(false) => tracing::warn!("job was taken over; result discarded"),
            Err(e) => tracing::error!(error = %e, "writing the job's end failed"),
        }
    }

    /// Adds a claimed job to the running set; returns its cancellation flag.
    fn register(&self, job: &JobRecord) -> Arc<AtomicBool> {
        let cancel = Arc::new(AtomicBool::new(job.cancel_requested));
        self.lock_running().insert(
            job.id.clone(),
            Running {
                cancel: Arc::clone(&cancel),
                attempt: job.attempt,
            },
        );
        cancel
    }

    /// Trains a claimed job, resuming from its checkpoint on a later attempt, with progress
    /// and checkpoints written to the store under the job's attempt (fenced).
    fn train(&self, job: &JobRecord, spec: &JobSpec, cancel: &AtomicBool) -> RunOutcome {
        let resume = if job.attempt > 1 {
            self.store.get_checkpoint(&job.id).unwrap_or_else(|e| {
                tracing::error!(error = %e, "reading the checkpoint failed; starting afresh");
                None
            })
        } else {
            None
        };
        let mut save = |bytes: &[u8]| {
            still_ours(
                self.store.save_checkpoint(&job.id, job.attempt, bytes),
                "writing a checkpoint",
            )
        };
        let checkpoints = runner::Checkpoints {
            resume,
            every: self.checkpoint_every,
            save: &mut save,
        };
        let report = |p| {
            let ours = still_ours(
                self.store.update_progress(&job.id, job.attempt, p),
                "writing progress",
            );
            if ours && self.cancel_requested_in_store(&job.id) {
                cancel.store(true, Ordering::Relaxed);
            }
            ours
        };
        runner::run(
            self.store.as_ref(),
            spec,
            cancel,
            &self.shutdown,
            PROGRESS_INTERVAL,
            checkpoints,
            report,
        )
    }

    /// Whether the store holds a cancel request for the job: a cancel sent to another
    /// instance sharing the store reaches this worker so, at its next progress write.
    fn cancel_requested_in_store(&self, id: &str) -> bool {
        match self.store.get_job(id) {
            Ok(job) => job.is_some_and(|j| j.cancel_requested),
            Err(e) => {
                tracing::error!(error = %e, "reading the cancel flag failed");
                false
            }
        }
    }

    /// [`WorkerPool::write_outcome`], retried once a second while the database is out of
    /// reach (for up to [`OUTAGE_RETRY`]), so a job that ended during an outage is not
    /// trained again: the write is fenced by attempt, so a retry after a takeover is refused.
    fn write_outcome_retrying(&self, job: &JobRecord, outcome: &RunOutcome) -> StoreResult<bool> {
        let until = std::time::Instant::now() + OUTAGE_RETRY;
        loop {
            match self.write_outcome(job, outcome) {
                Err(StoreError::Unavailable(why)) if std::time::Instant::now() < until => {
                    tracing::warn!(cause = %why, "store unavailable; retrying the job's end");
                    std::thread::sleep(Duration::from_secs(1));
                }
                other => return other,
            }
        }
    }

    /// Writes how a job ended: its result, error or cancellation, or gives it back to the
    /// queue. False when the job was taken over meanwhile.
    fn write_outcome(&self, job: &JobRecord, outcome: &RunOutcome) -> StoreResult<bool> {
        let (id, attempt) = (job.id.as_str(), job.attempt);
        let (status, stored, error) = match outcome {
            RunOutcome::Succeeded(r) => (JobStatus::Succeeded, Some(result::encode(r)), None),
            RunOutcome::Failed(reason) => {
                tracing::warn!(%reason, "training failed");
                (JobStatus::Failed, None, Some(reason.as_str()))
            }
            RunOutcome::Cancelled => (JobStatus::Cancelled, None, None),
            RunOutcome::Interrupted => return self.store.release_job(id, attempt),
        };
        self.store.finish_job(
            id,
            attempt,
            JobEnd {
                status,
                result: stored.as_ref(),
                error,
            },
        )
    }
}

/// Whether a fenced write found the job still ours; a store error is logged and counts as
/// yes (the lease decides whether the job is taken over).
fn still_ours(written: StoreResult<bool>, what: &str) -> bool {
    written.unwrap_or_else(|e| {
        tracing::error!(error = %e, "{what} failed");
        true
    })
}

fn outcome_name(o: &RunOutcome) -> &'static str {
    match o {
        RunOutcome::Succeeded(_) => "succeeded",
        RunOutcome::Failed(_) => "failed",
        RunOutcome::Cancelled => "cancelled",
        RunOutcome::Interrupted => "requeued",
    }
}
