//! Request bodies the black-box suites share: experiments short enough to keep jobs cheap,
//! small jobs, and a job that never ends by itself.

use serde_json::{Value, json};

/// A reference of about 0.4 s: two 5 cm moves, each between 0.1 s dwells.
pub fn short_reference() -> Value {
    json!({"segments": [{"dwell": 0.1}, {"move": 0.05}, {"dwell": 0.1}, {"move": -0.05}, {"dwell": 0.1}]})
}

/// A reference of about 0.1 s: one 1 cm move between 0.05 s dwells.
pub fn tiny_reference() -> Value {
    json!({"segments": [{"dwell": 0.05}, {"move": 0.01}, {"dwell": 0.05}]})
}

/// A simulation request along `reference` with output noise of standard deviation
/// `sigma` [N], drawn from `seed`.
pub fn simulation(reference: Value, sigma: f64, seed: u64) -> Value {
    json!({"seed": seed, "disturbance": {"sigma": sigma}, "reference": reference})
}

/// A simulation along [`short_reference`].
pub fn short_sim(sigma: f64, seed: u64) -> Value {
    simulation(short_reference(), sigma, seed)
}

/// A simulation along [`tiny_reference`].
pub fn tiny_sim(sigma: f64, seed: u64) -> Value {
    simulation(tiny_reference(), sigma, seed)
}

/// Optimizer options that never converge (every tolerance 0): only the 100,000-iteration
/// cap stops it, minutes away.
pub fn endless_optimizer() -> Value {
    json!({"max_iterations": 100000, "ftol": 0, "xtol": 0, "gtol": 0})
}

/// An LS job on a stored dataset that trains for minutes unless stopped.
pub fn long_job(dataset_id: &str) -> Value {
    json!({"dataset_id": dataset_id, "criterion": "ls", "optimizer": endless_optimizer()})
}

/// An LS job on a stored dataset, at most `max_iterations` LM iterations, default model.
pub fn ls_job(dataset_id: &str, max_iterations: usize) -> Value {
    json!({"dataset_id": dataset_id, "criterion": "ls", "optimizer": {"max_iterations": max_iterations}})
}

/// A small LS job: 5 iterations of a 3-neuron network from a seeded random start.
pub fn small_ls_job(dataset_id: &str) -> Value {
    let mut job = ls_job(dataset_id, 5);
    job["model"] = json!({"lags": 2, "hidden": [3]});
    job["init"] = json!({"kind": "random", "seed": 1});
    job
}
