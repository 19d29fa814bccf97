//! The feedback controller of a simulated loop (`docs/mathematics.md#controller`): the
//! paper's `u = C(z) (r - y)`, or a discrete two-degree-of-freedom linear controller
//! `u = gain * sat(C_r(z) r - C_y(z) y)` as real machines run (a P/PD position cascade is
//! one: its reference and measurement paths differ by the velocity feedback).

use serde::{Deserialize, Serialize};

use super::field_error::{SimulationError, err, tf_err};
use super::tf::{Filter, TransferFunction};

/// The paper's feedback controller `C(z) = (123.38 z - 122.76) / (z^2 - 1.908 z + 0.91)`.
pub fn paper_controller() -> TransferFunction {
    TransferFunction {
        num: vec![123.38, -122.76],
        den: vec![1.0, -1.908, 0.91],
    }
}

/// A transfer function by its coefficients in ascending powers of `z^-1`:
/// `(num[0] + num[1] z^-1 + ...) / (den[0] + den[1] z^-1 + ...)`, `den[0] != 0`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZInverseTf {
    /// Numerator, coefficients of z^0, z^-1, ...
    pub num: Vec<f64>,
    /// Denominator, coefficients of z^0, z^-1, ...; `den[0] != 0`.
    pub den: Vec<f64>,
}

/// The controller as a request gives it and a stored dataset records it: either the
/// one-degree-of-freedom `C(z)` as `num`/`den` in descending powers of z (the paper's form,
/// and what every stored document before the two-degree-of-freedom form holds), or `c_r`
/// and `c_y` in powers of z^-1; optionally an output saturation and a gain. With neither
/// `num`/`den` nor `c_r`/`c_y` it is the paper's C(z).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerSpec {
    /// Numerator of C(z) acting on r - y, descending powers of z.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub num: Option<Vec<f64>>,
    /// Denominator of C(z), descending powers of z.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub den: Option<Vec<f64>>,
    /// C_r(z), acting on the reference r (m), powers of z^-1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub c_r: Option<ZInverseTf>,
    /// C_y(z), acting on the measured output y (m), powers of z^-1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub c_y: Option<ZInverseTf>,
    /// Symmetric limit on the controller's own output (its unit, e.g. V), before `gain`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub saturation: Option<f64>,
    /// Force per unit of controller output, N per unit (e.g. a drive's N/V); absent: 1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gain: Option<f64>,
}

impl From<TransferFunction> for ControllerSpec {
    fn from(c: TransferFunction) -> Self {
        Self {
            num: Some(c.num),
            den: Some(c.den),
            ..Self::default()
        }
    }
}

impl ControllerSpec {
    /// The paper's `C(z) = (123.38 z - 122.76) / (z^2 - 1.908 z + 0.91)`, no saturation,
    /// gain 1.
    pub fn paper() -> Self {
        paper_controller().into()
    }

    /// The same controller with the paper's C(z) written out when neither form is given,
    /// so a recorded spec says what ran.
    pub fn filled(mut self) -> Self {
        if self.num.is_none() && self.den.is_none() && self.c_r.is_none() && self.c_y.is_none() {
            let c = paper_controller();
            self.num = Some(c.num);
            self.den = Some(c.den);
        }
        self
    }

    /// The controller, checked; errors point under `/controller`. Strict properness is the
    /// loop's to check (it depends on the delay).
    pub fn build(&self) -> Result<Controller, SimulationError> {
        let spec = self.clone().filled();
        let one_dof = spec.num.is_some() || spec.den.is_some();
        let two_dof = spec.c_r.is_some() || spec.c_y.is_some();
        if one_dof && two_dof {
            let field = if spec.c_r.is_some() { "c_r" } else { "c_y" };
            return Err(err(
                format!("/controller/{field}"),
                "give either num/den (C(z) on r - y) or c_r and c_y, not both",
            ));
        }
        let law = match (&spec.num, &spec.den, &spec.c_r, &spec.c_y) {
            (Some(num), Some(den), _, _) => Law::Error(
                TransferFunction::new(num.clone(), den.clone())
                    .map_err(|e| tf_err("/controller", e))?,
            ),
            (Some(_), None, _, _) => return Err(err("/controller/den", "needed with num")),
            (None, Some(_), _, _) => return Err(err("/controller/num", "needed with den")),
            (None, None, Some(r), Some(y)) => Law::TwoDof {
                r: TransferFunction::from_z_inverse(&r.num, &r.den)
                    .map_err(|e| tf_err("/controller/c_r", e))?,
                y: TransferFunction::from_z_inverse(&y.num, &y.den)
                    .map_err(|e| tf_err("/controller/c_y", e))?,
            },
            (None, None, Some(_), None) => return Err(err("/controller/c_y", "needed with c_r")),
            (None, None, None, _) => return Err(err("/controller/c_r", "needed with c_y")),
        };
        if let Some(s) = spec.saturation
            && !(s.is_finite() && s > 0.0)
        {
            return Err(err(
                "/controller/saturation",
                "must be positive and finite (controller output unit)",
            ));
        }
        if let Some(g) = spec.gain
            && !(g.is_finite() && g > 0.0)
        {
            return Err(err(
                "/controller/gain",
                "must be positive and finite (N per controller unit)",
            ));
        }
        Ok(Controller {
            law,
            saturation: spec.saturation,
            gain: spec.gain,
        })
    }
}

/// How the controller combines reference and measurement.
#[derive(Debug, Clone, PartialEq)]
pub enum Law {
    /// `C(z) (r - y)`: the paper's one-degree-of-freedom loop, one filter on the error.
    Error(TransferFunction),
    /// `C_r(z) r - C_y(z) y`.
    TwoDof {
        /// C_r, on the reference.
        r: TransferFunction,
        /// C_y, on the measured output.
        y: TransferFunction,
    },
}

/// A checked controller `u = gain * sat(law)`, u in N.
#[derive(Debug, Clone, PartialEq)]
pub struct Controller {
    /// The linear part.
    pub law: Law,
    /// Symmetric output limit in the controller's unit, if any.
    pub saturation: Option<f64>,
    /// N per controller unit, if not 1.
    pub gain: Option<f64>,
}

impl From<TransferFunction> for Controller {
    fn from(c: TransferFunction) -> Self {
        Self {
            law: Law::Error(c),
            saturation: None,
            gain: None,
        }
    }
}

impl Controller {
    /// The filter the measured output goes through (C or C_y): it must be strictly proper
    /// when the plant takes u(k) at sample k (no delay), or u(k) would need y(k).
    pub fn feedback(&self) -> &TransferFunction {
        match &self.law {
            Law::Error(c) => c,
            Law::TwoDof { y, .. } => y,
        }
    }

    /// The controller at rest, ready to run sample by sample.
    pub fn start(&self) -> ControllerState {
        let law = match &self.law {
            Law::Error(c) => StateLaw::Error(c.filter()),
            Law::TwoDof { r, y } => StateLaw::TwoDof {
                r: r.filter(),
                y: y.filter(),
            },
        };
        ControllerState {
            law,
            saturation: self.saturation,
            gain: self.gain,
        }
    }
}

#[derive(Debug, Clone)]
enum StateLaw {
    Error(Filter),
    TwoDof { r: Filter, y: Filter },
}

/// A running controller: the filters' histories.
#[derive(Debug, Clone)]
pub struct ControllerState {
    law: StateLaw,
    saturation: Option<f64>,
    gain: Option<f64>,
}

impl ControllerState {
    fn output(&self, v: f64) -> f64 {
        let v = match self.saturation {
            Some(l) => v.clamp(-l, l),
            None => v,
        };
        match self.gain {
            Some(g) => g * v,
            None => v,
        }
    }

    /// u(k) (N) from r(k) and the past alone, before y(k) is measured: exact when the
    /// feedback filter is strictly proper. Does not advance; call [`Self::step`] after.
    pub fn ahead(&self, r: f64) -> f64 {
        self.output(match &self.law {
            StateLaw::Error(c) => c.peek(),
            StateLaw::TwoDof { r: cr, y: cy } => cr.output(r) - cy.peek(),
        })
    }

    /// Advances one sample with r(k) and the measured y(k) (m); returns u(k) (N).
    pub fn step(&mut self, r: f64, y: f64) -> f64 {
        let v = match &mut self.law {
            StateLaw::Error(c) => c.step(r - y),
            StateLaw::TwoDof { r: cr, y: cy } => cr.step(r) - cy.step(y),
        };
        self.output(v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn two_dof(c: &TransferFunction) -> ControllerSpec {
        // The descending-z C(z) as z^-1 coefficients: pad the numerator on the left.
        let mut num = vec![0.0; c.den.len() - c.num.len()];
        num.extend(&c.num);
        let z = ZInverseTf {
            num,
            den: c.den.clone(),
        };
        ControllerSpec {
            c_r: Some(z.clone()),
            c_y: Some(z),
            ..ControllerSpec::default()
        }
    }

    #[test]
    fn two_dof_with_equal_filters_is_the_papers_error_feedback() {
        let paper = ControllerSpec::paper().build().unwrap();
        let twin = two_dof(&paper_controller()).build().unwrap();
        assert!(matches!(twin.law, Law::TwoDof { .. }));
        let (mut a, mut b) = (paper.start(), twin.start());
        for k in 0..3000 {
            let t = k as f64 * 1e-3;
            let (r, y) = (0.2 * (3.0 * t).sin(), 0.2 * (3.0 * t - 0.1).sin());
            let (ua, ub) = (a.ahead(r), b.ahead(r));
            assert!(
                (ua - ub).abs() <= 1e-9 * (1.0 + ua.abs()),
                "{k}: {ua} vs {ub}"
            );
            let (sa, sb) = (a.step(r, y), b.step(r, y));
            // Strictly proper feedback: the output fixed before y(k) is the step's output.
            assert_eq!(sa, ua);
            assert_eq!(sb, ub);
        }
    }

    #[test]
    fn saturation_bounds_the_force_by_gain_times_limit() {
        let spec = ControllerSpec {
            c_r: Some(ZInverseTf {
                num: vec![1000.0],
                den: vec![1.0],
            }),
            c_y: Some(ZInverseTf {
                num: vec![0.0, 1000.0],
                den: vec![1.0],
            }),
            saturation: Some(10.0),
            gain: Some(35.0),
            ..ControllerSpec::default()
        };
        let mut c = spec.build().unwrap().start();
        let mut hit = 0;
        for k in 0..100 {
            let r = 0.05 * (k as f64 * 0.3).sin();
            let u = c.step(r, 0.0);
            assert!(u.abs() <= 350.0);
            let unsat = 1000.0 * r;
            if unsat.abs() > 10.0 {
                hit += 1;
                assert_eq!(u, 350.0 * unsat.signum());
            } else {
                assert_eq!(u, 35.0 * unsat);
            }
        }
        assert!(hit > 10);
    }

    #[test]
    fn bad_controllers_point_at_the_field() {
        let z = || {
            Some(ZInverseTf {
                num: vec![1.0],
                den: vec![1.0],
            })
        };
        let field = |s: ControllerSpec| s.build().unwrap_err().field;
        let both = ControllerSpec {
            c_r: z(),
            c_y: z(),
            ..ControllerSpec::paper()
        };
        assert_eq!(field(both), "/controller/c_r");
        let half = ControllerSpec {
            c_r: z(),
            ..ControllerSpec::default()
        };
        assert_eq!(field(half), "/controller/c_y");
        let bad_den = ControllerSpec {
            c_r: z(),
            c_y: Some(ZInverseTf {
                num: vec![1.0],
                den: vec![0.0, 1.0],
            }),
            ..ControllerSpec::default()
        };
        assert_eq!(field(bad_den), "/controller/c_y/den");
        let sat = ControllerSpec {
            saturation: Some(0.0),
            ..ControllerSpec::default()
        };
        assert_eq!(field(sat), "/controller/saturation");
        let gain = ControllerSpec {
            gain: Some(f64::NAN),
            ..ControllerSpec::default()
        };
        assert_eq!(field(gain), "/controller/gain");
        let lone = ControllerSpec {
            num: Some(vec![1.0]),
            ..ControllerSpec::default()
        };
        assert_eq!(field(lone), "/controller/den");
    }

    #[test]
    fn the_old_document_form_reads_and_writes_back_unchanged() {
        let text = r#"{"num":[123.38,-122.76],"den":[1.0,-1.908,0.91]}"#;
        let spec: ControllerSpec = serde_json::from_str(text).unwrap();
        assert_eq!(spec, ControllerSpec::paper());
        assert_eq!(serde_json::to_string(&spec).unwrap(), text);
        assert_eq!(
            serde_json::to_string(&ControllerSpec::paper()).unwrap(),
            serde_json::to_string(&paper_controller()).unwrap()
        );
    }
}
