//! The physical part of a physics-guided feedforward, `F(x) = theta^T b(x) + NN(x)`
//! (docs/mathematics.md, "Physics-guided models"): a few basis functions of the delay line
//! `[x(k), x(k-1), x(k-2)]` with their weights theta. It lives beside the network's
//! parameters so that every place a feedforward is evaluated adds it.

use serde::{Deserialize, Serialize};

use super::error::ModelError;

/// One basis function of the physical part, named as in requests and model documents.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BasisFn {
    /// Position `x(k)`, m.
    X,
    /// Backward difference `(x(k) - x(k-1)) / ts`, m/s.
    Dx,
    /// Second backward difference `(x(k) - 2 x(k-1) + x(k-2)) / ts^2`, m/s^2.
    D2x,
    /// Smoothed Coulomb friction `tanh(dx / eps)` (dimensionless; needs `eps`).
    SignDx,
    /// The constant 1 (an offset force).
    One,
}

impl BasisFn {
    /// The name in requests and documents.
    pub fn as_str(self) -> &'static str {
        match self {
            BasisFn::X => "x",
            BasisFn::Dx => "dx",
            BasisFn::D2x => "d2x",
            BasisFn::SignDx => "sign_dx",
            BasisFn::One => "one",
        }
    }

    /// How many past samples the function reads (`x(k-order)` is the oldest).
    pub fn order(self) -> usize {
        match self {
            BasisFn::X | BasisFn::One => 0,
            BasisFn::Dx | BasisFn::SignDx => 1,
            BasisFn::D2x => 2,
        }
    }
}

/// The physical part: basis, smoothing and weights.
#[derive(Debug, Clone, PartialEq)]
pub struct Physics {
    /// The basis functions, in the order of `weights`.
    pub basis: Vec<BasisFn>,
    /// Smoothing velocity of `sign_dx`, m/s (present exactly when the basis has `sign_dx`).
    pub eps: Option<f64>,
    /// theta, one per basis function (units: N per unit of the function).
    pub weights: Vec<f64>,
}

impl Physics {
    /// A physical part with zero weights, checked: the basis is non-empty without
    /// repetitions, `eps` is positive and finite exactly when `sign_dx` is used, and the
    /// network's `lags` reach every function's oldest sample. Errors name the pointer under
    /// `/physics`.
    pub fn new(basis: Vec<BasisFn>, eps: Option<f64>, lags: usize) -> Result<Self, ModelError> {
        if basis.is_empty() {
            return Err(ModelError::new(
                "/physics/basis",
                "needs at least one function",
            ));
        }
        for (i, f) in basis.iter().enumerate() {
            if basis[..i].contains(f) {
                return Err(ModelError::new(
                    format!("/physics/basis/{i}"),
                    format!("{:?} is listed twice", f.as_str()),
                ));
            }
            if f.order() > lags {
                return Err(ModelError::new(
                    format!("/physics/basis/{i}"),
                    format!(
                        "{:?} needs at least {} lags, the model has {lags}",
                        f.as_str(),
                        f.order()
                    ),
                ));
            }
        }
        let needs_eps = basis.contains(&BasisFn::SignDx);
        match eps {
            Some(e) if !(e.is_finite() && e > 0.0) => {
                return Err(ModelError::new(
                    "/physics/eps",
                    "must be positive and finite (m/s)",
                ));
            }
            Some(_) if !needs_eps => {
                return Err(ModelError::new(
                    "/physics/eps",
                    "applies to \"sign_dx\" only, which the basis does not have",
                ));
            }
            None if needs_eps => {
                return Err(ModelError::new(
                    "/physics/eps",
                    "\"sign_dx\" needs the smoothing eps (m/s)",
                ));
            }
            _ => {}
        }
        let weights = vec![0.0; basis.len()];
        Ok(Self {
            basis,
            eps,
            weights,
        })
    }

    /// Number of weights.
    pub fn len(&self) -> usize {
        self.basis.len()
    }

    /// Whether there are no basis functions (never, for a checked part).
    pub fn is_empty(&self) -> bool {
        self.basis.is_empty()
    }

    /// Writes `b(x(k))` into `out` from the delay line `window = [x(k), x(k-1), ...]`
    /// (at least the functions' order plus one samples), sample time `ts` (s).
    #[inline]
    pub fn eval(&self, window: &[f64], ts: f64, out: &mut [f64]) {
        let at = |i: usize| window.get(i).copied().unwrap_or(window[0]);
        let (x0, x1, x2) = (at(0), at(1), at(2));
        let dx = (x0 - x1) / ts;
        let eps = self.eps.unwrap_or(1.0);
        for (o, f) in out.iter_mut().zip(&self.basis) {
            *o = match f {
                BasisFn::X => x0,
                BasisFn::Dx => dx,
                BasisFn::D2x => (x0 - 2.0 * x1 + x2) / (ts * ts),
                BasisFn::SignDx => (dx / eps).tanh(),
                BasisFn::One => 1.0,
            };
        }
    }

    /// `theta^T b(x(k))` with the given weights `theta`, N.
    #[inline]
    pub fn apply_with(&self, theta: &[f64], window: &[f64], ts: f64) -> f64 {
        let mut b = [0.0; 5];
        let n = self.len().min(b.len());
        self.eval(window, ts, &mut b[..n]);
        b[..n].iter().zip(theta).map(|(b, t)| b * t).sum()
    }

    /// `theta^T b(x(k))` with the part's own weights, N.
    #[inline]
    pub fn apply(&self, window: &[f64], ts: f64) -> f64 {
        self.apply_with(&self.weights, window, ts)
    }
}

/// The `physics` member of an `ivnn.feedforward.v2` document (docs/model-format.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhysicsDocument {
    /// Basis function names.
    pub basis: Vec<BasisFn>,
    /// Smoothing of `sign_dx`, m/s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eps: Option<f64>,
    /// theta, one per basis function.
    pub weights: Vec<f64>,
}

impl PhysicsDocument {
    /// The physical part this document describes, for a network with `lags` lags.
    pub fn to_physics(&self, lags: usize) -> Result<Physics, ModelError> {
        let mut p = Physics::new(self.basis.clone(), self.eps, lags)?;
        if self.weights.len() != p.len() {
            return Err(ModelError::new(
                "/physics/weights",
                format!(
                    "must have {} entries (one per basis function), has {}",
                    p.len(),
                    self.weights.len()
                ),
            ));
        }
        if let Some(j) = self.weights.iter().position(|v| !v.is_finite()) {
            return Err(ModelError::new(
                format!("/physics/weights/{j}"),
                "must be finite",
            ));
        }
        p.weights.clone_from(&self.weights);
        Ok(p)
    }
}

impl From<&Physics> for PhysicsDocument {
    fn from(p: &Physics) -> Self {
        Self {
            basis: p.basis.clone(),
            eps: p.eps,
            weights: p.weights.clone(),
        }
    }
}
