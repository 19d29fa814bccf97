//! The paper's example plant (`docs/mathematics.md#plant`): a mass with Stribeck-like
//! friction, in inverse NFIR form, and its forward simulation; with the terms a real axis
//! adds (asymmetric viscous and Coulomb friction, a constant offset force, cogging).
//!
//! The inverse form gives the force from the output history:
//! `u_tilde(k) = m d2y(k) + c1 dy(k) + (c2 - c1) dy(k) / cosh(alpha dy(k))` with backward
//! differences `dy = (y(k) - y(k-1))/ts`, `d2y = (y(k) - 2y(k-1) + y(k-2))/ts^2`, plus
//! (when set) `c1_neg` in place of `c1` in the viscous term for `dy < 0`,
//! `coulomb tanh(dy / coulomb_eps)`, `offset` and `A sin(2 pi y(k) / period)`.
//! Simulating forward means solving that scalar equation for y(k).

use serde::{Deserialize, Serialize};

/// Physical parameters of the Stribeck mass-damper. Units: `m` kg, `c1`, `c2` N s/m
/// (viscous damping at high and at zero velocity), `alpha` s/m (how fast the Stribeck
/// hump decays with velocity). The further terms default to absent, which is the paper's
/// plant exactly (and how documents stored before they existed read back).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantParams {
    /// Moving mass, kg.
    pub m: f64,
    /// Viscous friction coefficient at high velocity, N s/m.
    pub c1: f64,
    /// Friction slope at zero velocity, N s/m.
    pub c2: f64,
    /// Decay rate of the Stribeck term, s/m.
    pub alpha: f64,
    /// Viscous coefficient for negative velocity, N s/m, in place of `c1` in the `c1 dy`
    /// term when `dy < 0` (real axes differ by direction); absent: `c1` both ways.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub c1_neg: Option<f64>,
    /// Coulomb friction level, N (>= 0): the term `coulomb tanh(dy / coulomb_eps)`.
    #[serde(skip_serializing_if = "is_zero")]
    pub coulomb: f64,
    /// Smoothing velocity of the Coulomb term, m/s (> 0): smooth so the forward solve's
    /// Newton steps see a derivative.
    #[serde(skip_serializing_if = "is_default_coulomb_eps")]
    pub coulomb_eps: f64,
    /// A constant force, N, acting on the plant as friction does (the force the plant
    /// needs at rest): e.g. a cable carrier's pull or an amplifier's offset.
    #[serde(skip_serializing_if = "is_zero")]
    pub offset: f64,
    /// A position-dependent force ripple (cogging of a linear motor's magnets).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ripple: Option<Ripple>,
}

/// Cogging: the force `amplitude sin(2 pi y / period)`, N, that a linear motor's magnet
/// pitch adds as a function of position y (m).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ripple {
    /// Amplitude, N.
    pub amplitude: f64,
    /// Spatial period, m (> 0).
    pub period: f64,
}

/// Default smoothing velocity of the Coulomb term, m/s.
pub const DEFAULT_COULOMB_EPS: f64 = 1e-3;

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

fn is_default_coulomb_eps(v: &f64) -> bool {
    *v == DEFAULT_COULOMB_EPS
}

impl Default for PlantParams {
    fn default() -> Self {
        Self {
            m: 5.0,
            c1: 1.0,
            c2: 20.0,
            alpha: 2.5,
            c1_neg: None,
            coulomb: 0.0,
            coulomb_eps: DEFAULT_COULOMB_EPS,
            offset: 0.0,
            ripple: None,
        }
    }
}

impl Ripple {
    /// The ripple force at position `y` (m), N.
    pub fn force(&self, y: f64) -> f64 {
        self.amplitude * (std::f64::consts::TAU * y / self.period).sin()
    }

    /// Its derivative with respect to y, N/m.
    pub fn stiffness(&self, y: f64) -> f64 {
        let w = std::f64::consts::TAU / self.period;
        self.amplitude * w * (w * y).cos()
    }
}

/// Why a plant cannot be simulated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlantError {
    /// A parameter is out of its physical range.
    #[error("plant.{field}: {reason}")]
    Invalid {
        /// Parameter name.
        field: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// The scalar solve for y(k) did not converge (only for parameter sets where the
    /// inverse form is not monotone).
    #[error("forward solve did not converge at sample {k}")]
    NoConvergence {
        /// 0-based sample index.
        k: usize,
    },
}

/// The plant with a sample time: the inverse map and the forward solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StribeckPlant {
    /// Physical parameters.
    pub params: PlantParams,
    /// Sample time, s.
    pub ts: f64,
}

impl StribeckPlant {
    /// Checks the parameters: `m > 0` (so y(k) enters the inverse form), all finite,
    /// `alpha >= 0`, `ts > 0`.
    pub fn new(params: PlantParams, ts: f64) -> Result<Self, PlantError> {
        let bad = |field, reason: &str| {
            Err(PlantError::Invalid {
                field,
                reason: reason.to_string(),
            })
        };
        let ripple = params
            .ripple
            .map_or([0.0, 1.0], |r| [r.amplitude, r.period]);
        for (field, v) in [
            ("m", params.m),
            ("c1", params.c1),
            ("c2", params.c2),
            ("alpha", params.alpha),
            ("c1_neg", params.c1_neg.unwrap_or(0.0)),
            ("coulomb", params.coulomb),
            ("coulomb_eps", params.coulomb_eps),
            ("offset", params.offset),
            ("ripple/amplitude", ripple[0]),
            ("ripple/period", ripple[1]),
        ] {
            if !v.is_finite() {
                return bad(field, "must be finite");
            }
        }
        if params.m <= 0.0 {
            return bad("m", "must be positive (kg)");
        }
        if params.alpha < 0.0 {
            return bad("alpha", "must be non-negative (s/m)");
        }
        if params.coulomb < 0.0 {
            return bad("coulomb", "must be non-negative (N)");
        }
        if params.coulomb_eps <= 0.0 {
            return bad("coulomb_eps", "must be positive (m/s)");
        }
        if ripple[1] <= 0.0 {
            return bad("ripple/period", "must be positive (m)");
        }
        if !(ts.is_finite() && ts > 0.0) {
            return Err(PlantError::Invalid {
                field: "ts",
                reason: "sample time must be positive and finite (s)".into(),
            });
        }
        // The ripple's stiffness must stay below the mass term's m / ts^2 so that the
        // inverse form stays increasing in y(k) and the forward solve has one root.
        if let Some(r) = params.ripple
            && r.amplitude.abs() * std::f64::consts::TAU / r.period >= 0.5 * params.m / (ts * ts)
        {
            return bad(
                "ripple/amplitude",
                "too stiff: 2 pi amplitude / period must stay below m / (2 ts^2) (N/m)",
            );
        }
        Ok(Self { params, ts })
    }

    /// True when the plant has a force that depends on y(k) itself rather than on the
    /// velocity (offset or ripple).
    fn has_position_force(&self) -> bool {
        self.params.offset != 0.0 || self.params.ripple.is_some()
    }

    /// The forces that do not depend on velocity, N: offset plus ripple at position `y` (m).
    pub fn position_force(&self, y: f64) -> f64 {
        let ripple = self.params.ripple.map_or(0.0, |r| r.force(y));
        self.params.offset + ripple
    }

    fn viscous(&self, v: f64) -> f64 {
        match self.params.c1_neg {
            Some(c) if v < 0.0 => c,
            _ => self.params.c1,
        }
    }

    /// Friction force (N) at velocity `v` (m/s): `c1 v + (c2 - c1) v / cosh(alpha v)`,
    /// with `c1_neg` for `c1` in the first term when `v < 0`, plus
    /// `coulomb tanh(v / coulomb_eps)`.
    pub fn friction(&self, v: f64) -> f64 {
        let p = &self.params;
        let f = self.viscous(v) * v + (p.c2 - p.c1) * v / (p.alpha * v).cosh();
        if p.coulomb == 0.0 {
            f
        } else {
            f + p.coulomb * (v / p.coulomb_eps).tanh()
        }
    }

    fn friction_slope(&self, v: f64) -> f64 {
        let p = &self.params;
        let x = p.alpha * v;
        let s = self.viscous(v) + (p.c2 - p.c1) * (1.0 - x * x.tanh()) / x.cosh();
        if p.coulomb == 0.0 {
            s
        } else {
            let t = (v / p.coulomb_eps).tanh();
            s + p.coulomb / p.coulomb_eps * (1.0 - t * t)
        }
    }

    /// The inverse form: force u_tilde(k) (N) from y(k), y(k-1), y(k-2) (m).
    pub fn inverse(&self, y: f64, y1: f64, y2: f64) -> f64 {
        let dy = (y - y1) / self.ts;
        let d2y = (y - 2.0 * y1 + y2) / (self.ts * self.ts);
        let u = self.params.m * d2y + self.friction(dy);
        if self.has_position_force() {
            u + self.position_force(y)
        } else {
            u
        }
    }

    /// The inverse form over a whole output sequence, at rest before the first sample
    /// (y(0) = y(-1) = 0).
    pub fn inverse_sequence(&self, y: &[f64]) -> Vec<f64> {
        (0..y.len())
            .map(|k| {
                let y1 = if k >= 1 { y[k - 1] } else { 0.0 };
                let y2 = if k >= 2 { y[k - 2] } else { 0.0 };
                self.inverse(y[k], y1, y2)
            })
            .collect()
    }

    /// Solves `inverse(y, y1, y2) = u` for y (m). Works in the velocity `v = (y - y1)/ts`,
    /// where the equation reads `m (v - v1)/ts + friction(v) = u`: Newton steps kept inside
    /// a sign-change bracket, with bisection when a step would leave it.
    pub fn solve_output(&self, u: f64, y1: f64, y2: f64) -> Option<f64> {
        let ts = self.ts;
        let m = self.params.m;
        let v1 = (y1 - y2) / ts;
        let positional = self.has_position_force();
        // The position forces enter only when present, so the paper's plant runs the very
        // same arithmetic as before they existed.
        let g = |v: f64| {
            let f = m * (v - v1) / ts + self.friction(v);
            if positional {
                f + self.position_force(y1 + ts * v) - u
            } else {
                f - u
            }
        };
        let dg = |v: f64| {
            let s = m / ts + self.friction_slope(v);
            match self.params.ripple {
                Some(r) => s + ts * r.stiffness(y1 + ts * v),
                None => s,
            }
        };
        // Start from the linear solution with the damping frozen at its value at v1.
        let k_lin = m / ts + self.params.c1.max(0.0);
        let u0 = if positional {
            u - self.position_force(y1)
        } else {
            u
        };
        let mut v = v1 + (u0 - (self.friction(v1))) / k_lin;
        let mut gv = g(v);
        if gv == 0.0 {
            return Some(y1 + ts * v);
        }
        let (mut lo, mut hi) = bracket(&g, v, gv, k_lin)?;
        let mut g_lo = g(lo);
        for _ in 0..100 {
            let d = dg(v);
            let mut next = v - gv / d;
            if !(next > lo && next < hi && next.is_finite()) {
                next = 0.5 * (lo + hi);
            }
            let g_next = g(next);
            if g_next == 0.0 {
                return Some(y1 + ts * next);
            }
            if g_next.signum() == g_lo.signum() {
                lo = next;
                g_lo = g_next;
            } else {
                hi = next;
            }
            let converged = (next - v).abs() <= 4.0 * f64::EPSILON * (1.0 + next.abs())
                || hi - lo <= 4.0 * f64::EPSILON * (1.0 + next.abs());
            v = next;
            gv = g_next;
            if converged {
                return Some(y1 + ts * v);
            }
        }
        None
    }
}

/// A sign-change bracket `(lo, hi)` of `g` around `v` (where `g(v) = gv != 0`): walks away
/// from v against the sign of g in doubling steps, starting at `|gv| / k_lin` (m/s, with
/// `k_lin` the linearized slope). None when 200 doublings find no change or g stops being
/// finite.
fn bracket(g: &impl Fn(f64) -> f64, v: f64, gv: f64, k_lin: f64) -> Option<(f64, f64)> {
    let mut step = (gv.abs() / k_lin).max(1e-12 * (1.0 + v.abs()));
    let mut other = v;
    let mut g_other = gv;
    let mut tries = 0;
    while g_other.signum() == gv.signum() {
        other = if gv > 0.0 { v - step } else { v + step };
        g_other = g(other);
        step *= 2.0;
        tries += 1;
        if tries > 200 || !g_other.is_finite() {
            return None;
        }
    }
    Some(if other < v { (other, v) } else { (v, other) })
}

#[cfg(test)]
mod tests;
