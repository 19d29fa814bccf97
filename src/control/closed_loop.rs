//! The closed loop of the paper's Fig. 1: `y = P(u + f + d)`, `u = C(r - y)`, `d = H(z) nu`
//! (`docs/mathematics.md#closed-loop`), with what a real machine adds when asked: a
//! two-degree-of-freedom controller with saturation and gain, an input delay of whole
//! samples between controller output and plant input, and an encoder that quantizes y.
//!
//! This is how ivnn makes datasets when no machine is at hand, and how it measures the
//! tracking error a learned feedforward leaves on the noiseless loop.

use std::collections::VecDeque;

use rand::SeedableRng;
use rand_chacha::ChaCha20Rng;
use rand_distr::{Distribution, Normal};

use super::controller::Controller;
use super::plant::StribeckPlant;
use super::tf::TransferFunction;

/// Why a closed-loop simulation cannot run or did not finish.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LoopError {
    /// The controller has direct feedthrough from y and there is no input delay, which
    /// would make `u(k)` depend on `y(k)`.
    #[error(
        "controller must be strictly proper (numerator degree below denominator degree) when delay is 0"
    )]
    ControllerNotStrictlyProper,
    /// The feedforward signal has another length than the reference.
    #[error("feedforward has {got} samples, the reference has {expected}")]
    FeedforwardLength {
        /// Reference length.
        expected: usize,
        /// Feedforward length.
        got: usize,
    },
    /// The noise standard deviation is negative or not finite.
    #[error("sigma must be finite and >= 0, got {0}")]
    Sigma(f64),
    /// The output ran away: the loop is unstable with these settings.
    #[error("closed loop is unstable: |y| exceeded {limit} m at sample {k}")]
    Unstable {
        /// 0-based sample index.
        k: usize,
        /// Bound that was crossed, m.
        limit: f64,
    },
    /// The plant's forward solve failed.
    #[error("plant forward solve did not converge at sample {k}")]
    Plant {
        /// 0-based sample index.
        k: usize,
    },
}

/// Plant, feedback controller, disturbance filter, input delay and sensor of one closed
/// loop.
#[derive(Debug, Clone)]
pub struct ClosedLoop {
    /// The plant P.
    pub plant: StribeckPlant,
    /// Feedback controller; its feedback filter strictly proper when `delay` is 0.
    pub controller: Controller,
    /// Disturbance filter H(z) that colours the white noise nu.
    pub disturbance: TransferFunction,
    /// Samples between the controller output (plus feedforward) and the plant input:
    /// the plant takes u(k - delay) + f(k - delay) + d(k), zero before the start.
    pub delay: usize,
    /// Encoder resolution, m: the controller sees and the log records
    /// `q round(y / q)`; 0 measures y exactly.
    pub quantization: f64,
}

/// An encoder of resolution `q` (m): `q round(y / q)`, or y itself when `q` is 0.
pub fn quantize(y: f64, q: f64) -> f64 {
    if q == 0.0 { y } else { q * (y / q).round() }
}

/// The signals of one closed-loop run, all of the reference's length, sample k at index
/// k-1. Forces in N, positions in m.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopSignals {
    /// Reference r, m.
    pub r: Vec<f64>,
    /// Feedback controller output u = C(r - y) (or `gain sat(C_r r - C_y y)`), N, at the
    /// sample it was computed (before any input delay). This is what a machine logs as "u".
    pub u: Vec<f64>,
    /// Plant output y as measured (quantized when the loop has a resolution), m.
    pub y: Vec<f64>,
    /// True input disturbance d = H nu, N.
    pub d: Vec<f64>,
    /// Feedforward f applied, N (zeros when none).
    pub f: Vec<f64>,
}

impl LoopSignals {
    /// Several runs one after the other (a dataset of experiments), with each run's sample
    /// count; an empty list gives empty signals.
    pub fn concat(runs: Vec<LoopSignals>) -> (LoopSignals, Vec<usize>) {
        let lengths = runs.iter().map(|r| r.u.len()).collect();
        let mut runs = runs.into_iter();
        let mut all = runs.next().unwrap_or(LoopSignals {
            r: vec![],
            u: vec![],
            y: vec![],
            d: vec![],
            f: vec![],
        });
        for mut run in runs {
            all.r.append(&mut run.r);
            all.u.append(&mut run.u);
            all.y.append(&mut run.y);
            all.d.append(&mut run.d);
            all.f.append(&mut run.f);
        }
        (all, lengths)
    }
}

/// Bound on |y| (m) past which a run counts as unstable.
pub const RUNAWAY_LIMIT: f64 = 1e3;

/// The paper's disturbance filter `H(z) = (0.8048 z^2 - 1.61 z + 0.8048) / (z^2 - 1.57 z + 0.65)`.
pub fn paper_disturbance() -> TransferFunction {
    TransferFunction {
        num: vec![0.8048, -1.61, 0.8048],
        den: vec![1.0, -1.57, 0.65],
    }
}

/// White Gaussian noise nu of standard deviation `sigma` from a ChaCha20 stream: the same
/// seed gives the same sequence on every platform.
pub fn white_noise(n: usize, sigma: f64, seed: u64) -> Result<Vec<f64>, LoopError> {
    if !(sigma.is_finite() && sigma >= 0.0) {
        return Err(LoopError::Sigma(sigma));
    }
    if sigma == 0.0 {
        return Ok(vec![0.0; n]);
    }
    let mut rng = ChaCha20Rng::seed_from_u64(seed);
    let normal = Normal::new(0.0, sigma).map_err(|_| LoopError::Sigma(sigma))?;
    Ok((0..n).map(|_| normal.sample(&mut rng)).collect())
}

impl ClosedLoop {
    /// Runs the loop on reference `r` with optional feedforward `f` and disturbance noise
    /// of standard deviation `sigma` (N, before H) drawn from `seed`.
    pub fn simulate(
        &self,
        r: &[f64],
        f: Option<&[f64]>,
        sigma: f64,
        seed: u64,
    ) -> Result<LoopSignals, LoopError> {
        if self.delay == 0 && !self.controller.feedback().is_strictly_proper() {
            return Err(LoopError::ControllerNotStrictlyProper);
        }
        let n = r.len();
        if let Some(f) = f
            && f.len() != n
        {
            return Err(LoopError::FeedforwardLength {
                expected: n,
                got: f.len(),
            });
        }
        let nu = white_noise(n, sigma, seed)?;
        let d = self.disturbance.simulate(&nu);
        let ff = f.map(<[f64]>::to_vec).unwrap_or_else(|| vec![0.0; n]);
        let mut c = self.controller.start();
        let mut u = Vec::with_capacity(n);
        let mut y = Vec::with_capacity(n);
        let (mut y1, mut y2) = (0.0, 0.0);
        // u(j) + f(j) on their way to the plant, oldest first (only with a delay).
        let mut pipe: VecDeque<f64> = VecDeque::with_capacity(self.delay + 1);
        for k in 0..n {
            let (ut, ahead) = if self.delay == 0 {
                // Strictly proper feedback: u(k) is fixed by r(k) and outputs up to k-1.
                let uk = c.ahead(r[k]);
                (uk + ff[k] + d[k], Some(uk))
            } else {
                let applied = if k >= self.delay {
                    pipe.pop_front().unwrap_or(0.0)
                } else {
                    0.0
                };
                (applied + d[k], None)
            };
            let yk = self
                .plant
                .solve_output(ut, y1, y2)
                .ok_or(LoopError::Plant { k })?;
            if !yk.is_finite() || yk.abs() > RUNAWAY_LIMIT {
                return Err(LoopError::Unstable {
                    k,
                    limit: RUNAWAY_LIMIT,
                });
            }
            let measured = quantize(yk, self.quantization);
            let stepped = c.step(r[k], measured);
            let uk = ahead.unwrap_or(stepped);
            if self.delay > 0 {
                pipe.push_back(uk + ff[k]);
            }
            u.push(uk);
            y.push(measured);
            y2 = y1;
            y1 = yk;
        }
        Ok(LoopSignals {
            r: r.to_vec(),
            u,
            y,
            d,
            f: ff,
        })
    }
}

#[cfg(test)]
mod tests;
