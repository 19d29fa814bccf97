//! The figures a finished job reports (defined in docs/mathematics.md), computed from the
//! model and the data, never from the optimizer's own bookkeeping.

use crate::control::ClosedLoop;
use crate::nn::Network;
use crate::nn::network::fill_window;

/// `u - F(y)` over the training samples `k = p+1 .. N` (N), the physical part included.
pub fn residuals(net: &Network, u: &[f64], y: &[f64]) -> Vec<f64> {
    let p = net.lags;
    let mut ws = net.workspace();
    let mut window = vec![0.0; p + 1];
    (p..u.len().min(y.len()))
        .map(|k| {
            fill_window(y, k, &mut window);
            u[k] - net.output_at(&window, &mut ws)
        })
        .collect()
}

/// Euclidean norm.
pub fn norm(x: &[f64]) -> f64 {
    x.iter().map(|v| v * v).sum::<f64>().sqrt()
}

/// `J_LS = sum (u - F(y))^2`, N^2.
pub fn j_ls(net: &Network, u: &[f64], y: &[f64]) -> f64 {
    norm(&residuals(net, u, y)).powi(2)
}

/// `sqrt(J_LS / (N - p))`, N: the typical size of the force the model misses.
pub fn train_residual_rms(net: &Network, u: &[f64], y: &[f64]) -> f64 {
    let e = residuals(net, u, y);
    (norm(&e).powi(2) / e.len().max(1) as f64).sqrt()
}

/// `||phi - phi0||_2`.
pub fn parameter_distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// Tracking error `||r - y||_2` (m) of the noiseless closed loop with the feedforward
/// `F(r)` applied, and without any feedforward.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tracking {
    /// With the learned feedforward, m.
    pub with_feedforward: f64,
    /// Feedback only, m.
    pub without_feedforward: f64,
}

/// Runs the noiseless loop on `r` with and without `F(r)` (padded at the start; a model
/// with an input delay reads r that many samples ahead, `Network::feedforward_held`).
pub fn tracking(
    cl: &ClosedLoop,
    net: &Network,
    r: &[f64],
) -> Result<Tracking, crate::control::LoopError> {
    let f = net.feedforward_held(r);
    let with = cl.simulate(r, Some(&f), 0.0, 0)?;
    let without = cl.simulate(r, None, 0.0, 0)?;
    let err = |s: &crate::control::LoopSignals| {
        norm(&s.r.iter().zip(&s.y).map(|(r, y)| r - y).collect::<Vec<_>>())
    };
    Ok(Tracking {
        with_feedforward: err(&with),
        without_feedforward: err(&without),
    })
}
