//! The paper's example plant (`docs/mathematics.md#plant`): a mass with Stribeck-like
//! friction, in inverse NFIR form, and its forward simulation.
//!
//! The inverse form gives the force from the output history:
//! `u_tilde(k) = m d2y(k) + c1 dy(k) + (c2 - c1) dy(k) / cosh(alpha dy(k))` with backward
//! differences `dy = (y(k) - y(k-1))/ts`, `d2y = (y(k) - 2y(k-1) + y(k-2))/ts^2`.
//! Simulating forward means solving that scalar equation for y(k).

use serde::{Deserialize, Serialize};

/// Physical parameters of the Stribeck mass-damper. Units: `m` kg, `c1`, `c2` N s/m
/// (viscous damping at high and at zero velocity), `alpha` s/m (how fast the Stribeck
/// hump decays with velocity).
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
}

impl Default for PlantParams {
    fn default() -> Self {
        Self {
            m: 5.0,
            c1: 1.0,
            c2: 20.0,
            alpha: 2.5,
        }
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
        for (field, v) in [
            ("m", params.m),
            ("c1", params.c1),
            ("c2", params.c2),
            ("alpha", params.alpha),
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
        if !(ts.is_finite() && ts > 0.0) {
            return Err(PlantError::Invalid {
                field: "ts",
                reason: "sample time must be positive and finite (s)".into(),
            });
        }
        Ok(Self { params, ts })
    }

    /// Friction force (N) at velocity `v` (m/s): `c1 v + (c2 - c1) v / cosh(alpha v)`.
    pub fn friction(&self, v: f64) -> f64 {
        let p = &self.params;
        p.c1 * v + (p.c2 - p.c1) * v / (p.alpha * v).cosh()
    }

    fn friction_slope(&self, v: f64) -> f64 {
        let p = &self.params;
        let x = p.alpha * v;
        p.c1 + (p.c2 - p.c1) * (1.0 - x * x.tanh()) / x.cosh()
    }

    /// The inverse form: force u_tilde(k) (N) from y(k), y(k-1), y(k-2) (m).
    pub fn inverse(&self, y: f64, y1: f64, y2: f64) -> f64 {
        let dy = (y - y1) / self.ts;
        let d2y = (y - 2.0 * y1 + y2) / (self.ts * self.ts);
        self.params.m * d2y + self.friction(dy)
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
        let g = |v: f64| m * (v - v1) / ts + self.friction(v) - u;
        let dg = |v: f64| m / ts + self.friction_slope(v);
        // Start from the linear solution with the damping frozen at its value at v1.
        let k_lin = m / ts + self.params.c1.max(0.0);
        let mut v = v1 + (u - (self.friction(v1))) / k_lin;
        let mut gv = g(v);
        if gv == 0.0 {
            return Some(y1 + ts * v);
        }
        // Bracket: walk away from v against the sign of g until it changes.
        let mut step = (gv.abs() / k_lin).max(1e-12 * (1.0 + v.abs()));
        let (mut lo, mut hi);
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
        if other < v {
            lo = other;
            hi = v;
        } else {
            lo = v;
            hi = other;
        }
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

#[cfg(test)]
mod tests {
    use super::*;

    fn plant() -> StribeckPlant {
        StribeckPlant::new(PlantParams::default(), 1e-3).unwrap()
    }

    #[test]
    fn forward_solve_inverts_the_inverse_form() {
        let p = plant();
        // Random-ish histories and forces spanning the friction hump.
        for i in 0..2000 {
            let t = i as f64 * 0.37;
            let y2 = 0.1 * t.sin();
            let y1 = y2 + 1e-3 * (0.8 * (1.3 * t).cos());
            let u = 12.0 * (0.7 * t).sin();
            let y = p.solve_output(u, y1, y2).unwrap();
            let back = p.inverse(y, y1, y2);
            assert!((back - u).abs() <= 1e-9 * (1.0 + u.abs()), "{back} vs {u}");
        }
    }

    #[test]
    fn friction_is_odd_and_matches_the_formula() {
        let p = plant();
        for v in [-0.5, -0.1, 0.0, 0.05, 0.3] {
            assert_eq!(p.friction(-v), -p.friction(v));
            let expect = v + 19.0 * v / (2.5 * v).cosh();
            assert!((p.friction(v) - expect).abs() < 1e-15);
        }
    }

    #[test]
    fn friction_slope_matches_central_difference() {
        let p = plant();
        for v in [-0.7, -0.2, 0.0, 0.1, 0.4, 1.3] {
            let h = 1e-6;
            let fd = (p.friction(v + h) - p.friction(v - h)) / (2.0 * h);
            assert!((fd - p.friction_slope(v)).abs() < 1e-7);
        }
    }

    #[test]
    fn rejects_nonphysical_parameters() {
        let pp = PlantParams {
            m: 0.0,
            ..PlantParams::default()
        };
        assert!(matches!(
            StribeckPlant::new(pp, 1e-3),
            Err(PlantError::Invalid { field: "m", .. })
        ));
        let pp = PlantParams {
            c2: f64::NAN,
            ..PlantParams::default()
        };
        assert!(matches!(
            StribeckPlant::new(pp, 1e-3),
            Err(PlantError::Invalid { field: "c2", .. })
        ));
        assert!(StribeckPlant::new(PlantParams::default(), 0.0).is_err());
    }
}
