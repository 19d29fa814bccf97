//! ivnn: learns neural-network feedforward controllers from closed-loop data, by least
//! squares or by the instrumental-variable criterion of Kon, Heertjes and Oomen (IVNN).
//!
//! # Layout
//!
//! From the science at the bottom to the service on top.
//!
//! The science, which knows nothing of HTTP or storage:
//! - [`control`]: discrete-time systems — transfer functions, the paper's plant, the
//!   trajectory planner, the closed loop and its simulation.
//! - [`nn`]: the feedforward network (forward pass, analytic Jacobian, physical part) and
//!   its JSON model document.
//! - [`train`]: the LS and IV criteria, instruments, Levenberg–Marquardt and the metrics a
//!   finished fit reports.
//!
//! Putting the science to work:
//! - [`pipeline`]: one training job from data to metrics (a job's spec, its experiments,
//!   the physics-guided fit), shared by the workers and the in-process study.
//! - [`study`]: the paper's Monte-Carlo study (and the practical one): its plan, its runs
//!   in-process (`ivnn reproduce`), its summaries and figures.
//! - [`export`]: a trained model as C99 or Python source.
//! - [`signal`]: conditioning of logged signals (the zero-phase prefilter, the shift that
//!   aligns two recordings of one reference).
//!
//! The service:
//! - [`store`]: persistence of datasets, jobs, studies and idempotency keys, on SQLite (one
//!   process) or PostgreSQL (several instances).
//! - [`domain`]: requests resolved and checked against the store into what the science
//!   runs, every refusal naming its field; for [`http`] and the command line alike.
//! - [`jobs`]: the worker pool that claims queued jobs, trains them and writes back.
//! - [`http`]: the HTTP API (`openapi/openapi.yaml`), its middleware, the status page and
//!   the listener.
//! - [`config`]: the settings, from flags and `IVNN_*` variables.
//! - [`telemetry`]: the `/metrics` counters and the log.
//! - [`startup`]: opening the store, starting workers and listener, serving until a
//!   signal, and stopping within the grace period ([`startup::Application`]).
//!
//! The binary (`src/main.rs`) only parses the command line and calls into these.

pub mod config;
pub mod control;
pub mod domain;
pub mod export;
pub mod http;
pub mod jobs;
pub mod nn;
pub mod pipeline;
pub mod signal;
pub mod startup;
pub mod store;
pub mod study;
pub mod telemetry;
pub mod train;

/// Sets faer's global parallelism to sequential. ivnn parallelizes at the level of
/// sample blocks and jobs, so faer's own kernels must not spawn threads on top of that
/// (concurrent jobs would oversubscribe the cores). Call once at start-up.
pub fn init_numerics() {
    faer::set_global_parallelism(faer::Par::Seq);
}
