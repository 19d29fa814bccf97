//! Discrete-time transfer functions run as difference equations.
//!
//! A transfer function is given as `num`/`den` coefficient lists in descending powers of
//! `z`, the way control engineers write `C(z) = (123.38 z - 122.76) / (z^2 - 1.908 z + 0.91)`.
//! The system is at rest before the first sample.

use serde::{Deserialize, Serialize};

/// Why a coefficient list does not describe a causal, runnable system.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TfError {
    /// `num` or `den` has no coefficients.
    #[error("{field} is empty: give at least one coefficient")]
    Empty {
        /// `"num"` or `"den"`.
        field: &'static str,
    },
    /// The leading denominator coefficient is zero, so the degree is ill-defined.
    #[error("den[0] is 0: the leading denominator coefficient must be nonzero")]
    LeadingZero,
    /// A coefficient is NaN or infinite.
    #[error("{field}[{index}] is not finite ({value})")]
    NonFinite {
        /// `"num"` or `"den"`.
        field: &'static str,
        /// Position in the list.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// More numerator than denominator degree: the output would depend on future input.
    #[error(
        "improper: numerator degree {num_degree} exceeds denominator degree {den_degree} (the output would need future inputs)"
    )]
    Improper {
        /// Degree of the numerator after dropping leading zeros.
        num_degree: usize,
        /// Degree of the denominator.
        den_degree: usize,
    },
}

/// A proper discrete-time transfer function `num(z)/den(z)`, coefficients in descending
/// powers of `z`. Kept as given so it serializes back the way the user wrote it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransferFunction {
    /// Numerator coefficients, descending powers of z.
    pub num: Vec<f64>,
    /// Denominator coefficients, descending powers of z; `den[0] != 0`.
    pub den: Vec<f64>,
}

impl TransferFunction {
    /// Checks the coefficients and builds one.
    pub fn new(num: Vec<f64>, den: Vec<f64>) -> Result<Self, TfError> {
        let tf = Self { num, den };
        tf.validate()?;
        Ok(tf)
    }

    /// Says why the coefficients are not a proper causal system, if they are not.
    pub fn validate(&self) -> Result<(), TfError> {
        for (field, list) in [("num", &self.num), ("den", &self.den)] {
            if list.is_empty() {
                return Err(TfError::Empty { field });
            }
            if let Some((index, &value)) = list.iter().enumerate().find(|(_, v)| !v.is_finite()) {
                return Err(TfError::NonFinite {
                    field,
                    index,
                    value,
                });
            }
        }
        if self.den[0] == 0.0 {
            return Err(TfError::LeadingZero);
        }
        let den_degree = self.den.len() - 1;
        let lead = self
            .num
            .iter()
            .position(|&c| c != 0.0)
            .unwrap_or(self.num.len() - 1);
        let num_degree = self.num.len() - 1 - lead;
        if num_degree > den_degree {
            return Err(TfError::Improper {
                num_degree,
                den_degree,
            });
        }
        Ok(())
    }

    /// The same system from coefficients in ascending powers of `z^-1`
    /// (`(b0 + b1 z^-1 + ...) / (a0 + a1 z^-1 + ...)`, the way a controller's difference
    /// equation is written): both lists padded with zeros to one length are its
    /// descending-`z` coefficients. Errors name `num`/`den` as given.
    pub fn from_z_inverse(num: &[f64], den: &[f64]) -> Result<Self, TfError> {
        // Padding would hide an empty list; finiteness and den[0] read the same after it.
        for (field, list) in [("num", num), ("den", den)] {
            if list.is_empty() {
                return Err(TfError::Empty { field });
            }
        }
        let len = num.len().max(den.len());
        let pad = |c: &[f64]| {
            let mut v = c.to_vec();
            v.resize(len, 0.0);
            v
        };
        Self::new(pad(num), pad(den))
    }

    /// True when the direct feedthrough is zero (numerator degree < denominator degree):
    /// the output at k depends only on inputs up to k-1, so a loop closed over it has no
    /// algebraic loop.
    pub fn is_strictly_proper(&self) -> bool {
        self.filter().b[0] == 0.0
    }

    /// A filter state at rest, ready to run this transfer function sample by sample.
    pub fn filter(&self) -> Filter {
        let n = self.den.len() - 1;
        let a0 = self.den[0];
        // Numerator padded on the left to n + 1 coefficients (leading zeros of a
        // lower-degree numerator are a pure delay).
        let mut b = vec![0.0; n + 1];
        let lead = self
            .num
            .iter()
            .position(|&c| c != 0.0)
            .unwrap_or(self.num.len());
        let num = &self.num[lead.min(self.num.len())..];
        let offset = n + 1 - num.len();
        for (i, &c) in num.iter().enumerate() {
            b[offset + i] = c / a0;
        }
        let a = self.den.iter().map(|&c| c / a0).collect();
        Filter {
            b,
            a,
            x_hist: vec![0.0; n],
            y_hist: vec![0.0; n],
        }
    }

    /// Runs the system on a whole input sequence from rest.
    pub fn simulate(&self, input: &[f64]) -> Vec<f64> {
        let mut f = self.filter();
        input.iter().map(|&x| f.step(x)).collect()
    }
}

/// Direct-form difference equation `y(k) = sum b_i x(k-i) - sum_{i>=1} a_i y(k-i)` with
/// `a_0 = 1`, holding the last `n` inputs and outputs.
#[derive(Debug, Clone)]
pub struct Filter {
    b: Vec<f64>,
    a: Vec<f64>,
    x_hist: Vec<f64>,
    y_hist: Vec<f64>,
}

impl Filter {
    /// The output the next call to [`Filter::step`] would give for input 0, i.e. the part
    /// of y(k) that is fixed by the past. For a strictly proper system that is y(k) itself.
    pub fn peek(&self) -> f64 {
        self.past_part()
    }

    /// The output the next [`Filter::step`] with input `x` would give, without advancing.
    pub fn output(&self, x: f64) -> f64 {
        self.b[0] * x + self.past_part()
    }

    fn past_part(&self) -> f64 {
        let mut acc = 0.0;
        for i in 1..self.b.len() {
            acc += self.b[i] * self.x_hist[i - 1] - self.a[i] * self.y_hist[i - 1];
        }
        acc
    }

    /// Advances one sample with input `x`; returns y(k).
    pub fn step(&mut self, x: f64) -> f64 {
        let y = self.output(x);
        if !self.x_hist.is_empty() {
            self.x_hist.rotate_right(1);
            self.y_hist.rotate_right(1);
            self.x_hist[0] = x;
            self.y_hist[0] = y;
        }
        y
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_name_the_problem() {
        assert_eq!(
            TransferFunction::new(vec![], vec![1.0]),
            Err(TfError::Empty { field: "num" })
        );
        assert_eq!(
            TransferFunction::new(vec![1.0], vec![]),
            Err(TfError::Empty { field: "den" })
        );
        assert_eq!(
            TransferFunction::new(vec![1.0], vec![0.0, 1.0]),
            Err(TfError::LeadingZero)
        );
        assert!(matches!(
            TransferFunction::new(vec![1.0, f64::NAN], vec![1.0, 1.0]),
            Err(TfError::NonFinite {
                field: "num",
                index: 1,
                ..
            })
        ));
        assert!(matches!(
            TransferFunction::new(vec![1.0], vec![1.0, f64::INFINITY]),
            Err(TfError::NonFinite { field: "den", .. })
        ));
        assert_eq!(
            TransferFunction::new(vec![1.0, 0.0, 0.0], vec![1.0, 0.5]),
            Err(TfError::Improper {
                num_degree: 2,
                den_degree: 1
            })
        );
        // Leading zeros in the numerator lower its degree: this one is proper.
        assert!(TransferFunction::new(vec![0.0, 0.0, 1.0], vec![1.0, 0.5]).is_ok());
    }

    #[test]
    fn impulse_response_of_first_order_matches_closed_form() {
        // H(z) = 1 / (z - 0.5) = z^-1 / (1 - 0.5 z^-1): h(k) = 0.5^(k-1) for k >= 1, h(0) = 0.
        let tf = TransferFunction::new(vec![1.0], vec![1.0, -0.5]).unwrap();
        assert!(tf.is_strictly_proper());
        let mut x = vec![0.0; 20];
        x[0] = 1.0;
        let h = tf.simulate(&x);
        assert_eq!(h[0], 0.0);
        for (k, &hk) in h.iter().enumerate().skip(1) {
            assert!((hk - 0.5f64.powi(k as i32 - 1)).abs() < 1e-15);
        }
    }

    #[test]
    fn normalizes_by_leading_denominator_and_biproper_feedthrough() {
        // (2 z + 2) / (2 z - 1) = (1 + z^-1)/(1 - 0.5 z^-1): feedthrough 1.
        let tf = TransferFunction::new(vec![2.0, 2.0], vec![2.0, -1.0]).unwrap();
        assert!(!tf.is_strictly_proper());
        let y = tf.simulate(&[1.0, 0.0, 0.0]);
        assert!((y[0] - 1.0).abs() < 1e-15);
        assert!((y[1] - 1.5).abs() < 1e-15);
        assert!((y[2] - 0.75).abs() < 1e-15);
    }

    #[test]
    fn dc_gain_reached_in_steady_state() {
        // Paper's H(z): gain at z = 1 is (0.8048 - 1.61 + 0.8048) / (1 - 1.57 + 0.65).
        let tf =
            TransferFunction::new(vec![0.8048, -1.61, 0.8048], vec![1.0, -1.57, 0.65]).unwrap();
        let y = tf.simulate(&vec![1.0; 2000]);
        let dc = (0.8048 - 1.61 + 0.8048) / (1.0 - 1.57 + 0.65);
        assert!((y[1999] - dc).abs() < 1e-9, "{} vs {}", y[1999], dc);
    }

    #[test]
    fn z_inverse_coefficients_give_the_same_system() {
        // (123.38 z^-1 - 122.76 z^-2) / (1 - 1.908 z^-1 + 0.91 z^-2) is the paper's C(z).
        let a = TransferFunction::from_z_inverse(&[0.0, 123.38, -122.76], &[1.0, -1.908, 0.91])
            .unwrap();
        let b = TransferFunction::new(vec![123.38, -122.76], vec![1.0, -1.908, 0.91]).unwrap();
        assert!(a.is_strictly_proper());
        let x: Vec<f64> = (0..200).map(|k| (0.1 * k as f64).sin()).collect();
        assert_eq!(a.simulate(&x), b.simulate(&x));
        // A backward difference (1 - z^-1) / 1: biproper, y(k) = x(k) - x(k-1).
        let d = TransferFunction::from_z_inverse(&[1.0, -1.0], &[1.0]).unwrap();
        assert!(!d.is_strictly_proper());
        assert_eq!(d.simulate(&[1.0, 3.0, 2.0]), vec![1.0, 2.0, -1.0]);
        assert_eq!(
            TransferFunction::from_z_inverse(&[1.0], &[0.0, 1.0]),
            Err(TfError::LeadingZero)
        );
    }

    #[test]
    fn peek_equals_step_output_for_strictly_proper() {
        let tf = TransferFunction::new(vec![123.38, -122.76], vec![1.0, -1.908, 0.91]).unwrap();
        let mut f = tf.filter();
        for k in 0..50 {
            let p = f.peek();
            let y = f.step((k as f64).sin());
            assert_eq!(p, y);
        }
    }
}
