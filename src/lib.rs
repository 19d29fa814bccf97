//! ivnn: learns neural-network feedforward controllers from closed-loop data, by least
//! squares or by the instrumental-variable criterion of Kon, Heertjes and Oomen (IVNN).
//!
//! The science lives in [`control`] (plant, planner, closed loop), [`nn`] (the network and
//! its JSON form) and [`train`] (criteria, Levenberg–Marquardt, metrics). [`domain`] turns
//! requests into what the science runs (job specs, study plans, simulated datasets), for
//! [`http`] and the command line alike.

pub mod config;
pub mod control;
pub mod domain;
pub mod export;
pub mod http;
pub mod jobs;
pub mod nn;
pub mod pipeline;
pub mod signal;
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
