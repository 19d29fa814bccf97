//! The model as JSON (docs/model-format.md): self-describing, so a user can evaluate the
//! feedforward in any language from the document alone. What a job returns, what `init`
//! accepts and what evaluation uses.

use serde::{Deserialize, Serialize};

use super::basis::PhysicsDocument;
use super::error::ModelError;
use super::network::{Activation, MAX_DELAY, Network};

/// The `format` tag of version 1 documents (a network only).
pub const FORMAT_V1: &str = "ivnn.feedforward.v1";

/// The `format` tag of version 2 documents: version 1 plus an optional `physics` part.
/// Written only for models that have one, so plain networks stay version 1.
pub const FORMAT_V2: &str = "ivnn.feedforward.v2";

/// One dense layer as written in the document.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LayerDocument {
    /// `n_out` rows of `n_in` weights: `weights[i][j]` from input j to neuron i.
    pub weights: Vec<Vec<f64>>,
    /// One bias per neuron.
    pub bias: Vec<f64>,
    /// `tanh` for hidden layers, `linear` for the output.
    pub activation: Activation,
}

/// The feedforward model document.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelDocument {
    /// `ivnn.feedforward.v1`, or `ivnn.feedforward.v2` with a physical part.
    pub format: String,
    /// Sample time, s.
    pub ts: f64,
    /// Lags p of the delay line `[x(k), ..., x(k-p)]`.
    pub lags: usize,
    /// `(p+1) x (p+1)` matrix applied to the delay line.
    pub input_transform: Vec<Vec<f64>>,
    /// Layers from input to output.
    pub layers: Vec<LayerDocument>,
    /// The physical part `theta^T b(x)` added to the network's output (v2 only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub physics: Option<PhysicsDocument>,
    /// Input delay d, samples (0 to `MAX_DELAY`): the force at k is computed from the
    /// reference up to k + d. Written only when d > 0, so every document of a model without
    /// delay stays as it was, in either format.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub delay: usize,
}

fn is_zero(d: &usize) -> bool {
    *d == 0
}

impl Network {
    /// The document of this network with its current parameters.
    pub fn to_document(&self) -> ModelDocument {
        let n = self.lags + 1;
        let input_transform = self.transform.chunks(n).map(<[f64]>::to_vec).collect();
        let layers = self
            .layers
            .iter()
            .map(|l| {
                let p = &self.params[l.offset..l.offset + l.n_params()];
                let (w, b) = p.split_at(l.n_in * l.n_out);
                LayerDocument {
                    weights: w.chunks(l.n_in).map(<[f64]>::to_vec).collect(),
                    bias: b.to_vec(),
                    activation: l.activation,
                }
            })
            .collect();
        let format = if self.physics.is_some() {
            FORMAT_V2
        } else {
            FORMAT_V1
        };
        ModelDocument {
            format: format.to_string(),
            ts: self.ts,
            lags: self.lags,
            input_transform,
            layers,
            physics: self.physics.as_ref().map(PhysicsDocument::from),
            delay: self.delay,
        }
    }

    /// Builds the network a document describes, checking every shape and value; errors
    /// carry the JSON pointer of the first offending entry.
    pub fn from_document(doc: &ModelDocument) -> Result<Self, ModelError> {
        if doc.format != FORMAT_V1 && doc.format != FORMAT_V2 {
            return Err(ModelError::new(
                "/format",
                format!(
                    "must be \"{FORMAT_V1}\" or \"{FORMAT_V2}\", got \"{}\"",
                    doc.format
                ),
            ));
        }
        if doc.format == FORMAT_V1 && doc.physics.is_some() {
            return Err(ModelError::new(
                "/physics",
                format!("needs format \"{FORMAT_V2}\""),
            ));
        }
        if doc.delay > MAX_DELAY {
            return Err(ModelError::new(
                "/delay",
                format!("must be between 0 and {MAX_DELAY} samples"),
            ));
        }
        if doc.layers.is_empty() {
            return Err(ModelError::new(
                "/layers",
                "needs at least the output layer",
            ));
        }
        let mut hidden = Vec::new();
        let mut n_in = doc.lags + 1;
        let last = doc.layers.len() - 1;
        for (l, layer) in doc.layers.iter().enumerate() {
            let n_out = layer.check(&format!("/layers/{l}"), n_in, l == last)?;
            if l != last {
                hidden.push(n_out);
            }
            n_in = n_out;
        }
        let mut net =
            Network::from_architecture(doc.ts, doc.lags, Some(&doc.input_transform), &hidden)?;
        let mut params = Vec::with_capacity(net.n_params());
        for layer in &doc.layers {
            for row in &layer.weights {
                params.extend_from_slice(row);
            }
            params.extend_from_slice(&layer.bias);
        }
        net.params = params;
        net.physics = match &doc.physics {
            Some(p) => Some(p.to_physics(doc.lags)?),
            None => None,
        };
        net.delay = doc.delay;
        Ok(net)
    }
}

impl LayerDocument {
    /// Checks this layer (at JSON pointer `path`) against its `n_in` inputs and its place
    /// (the output layer or a hidden one); returns its number of neurons.
    fn check(&self, path: &str, n_in: usize, output: bool) -> Result<usize, ModelError> {
        let n_out = self.weights.len();
        if n_out == 0 {
            return Err(ModelError::new(format!("{path}/weights"), "has no rows"));
        }
        for (i, row) in self.weights.iter().enumerate() {
            if row.len() != n_in {
                return Err(ModelError::new(
                    format!("{path}/weights/{i}"),
                    format!(
                        "must have {n_in} entries (inputs of this layer), has {}",
                        row.len()
                    ),
                ));
            }
            check_finite(&format!("{path}/weights/{i}"), row)?;
        }
        if self.bias.len() != n_out {
            return Err(ModelError::new(
                format!("{path}/bias"),
                format!(
                    "must have {n_out} entries (one per row of weights), has {}",
                    self.bias.len()
                ),
            ));
        }
        check_finite(&format!("{path}/bias"), &self.bias)?;
        let (expected, wrong) = if output {
            (Activation::Linear, "the output layer must be linear")
        } else {
            (Activation::Tanh, "hidden layers must be tanh")
        };
        if self.activation != expected {
            return Err(ModelError::new(format!("{path}/activation"), wrong));
        }
        if output && n_out != 1 {
            return Err(ModelError::new(
                format!("{path}/weights"),
                "the output layer must have exactly one neuron",
            ));
        }
        Ok(n_out)
    }
}

/// Names the first entry of `values` (at JSON pointer `path`) that is not finite.
fn check_finite(path: &str, values: &[f64]) -> Result<(), ModelError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(j) => Err(ModelError::new(format!("{path}/{j}"), "must be finite")),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::InputTransform;

    #[test]
    fn json_round_trip_is_exact() {
        let mut net = Network::new(1e-3, 2, &InputTransform::Derivative, &[10, 10]).unwrap();
        net.randomize(11);
        // Awkward values: subnormal-ish, large, many digits.
        net.params[5] = 1.0 / 3.0;
        net.params[6] = -1.234_567_890_123_456_7e-300;
        net.params[160] = 9.999_999_999_999_999e200;
        let text = serde_json::to_string(&net.to_document()).unwrap();
        let doc: ModelDocument = serde_json::from_str(&text).unwrap();
        let back = Network::from_document(&doc).unwrap();
        assert_eq!(back.params.len(), net.params.len());
        for (a, b) in back.params.iter().zip(&net.params) {
            assert_eq!(a.to_bits(), b.to_bits());
        }
        for (a, b) in back.transform.iter().zip(&net.transform) {
            assert_eq!(a.to_bits(), b.to_bits());
        }
        assert_eq!(back, net);
    }

    #[test]
    fn document_shape_matches_spec() {
        let net = Network::new(1e-3, 2, &InputTransform::Derivative, &[10, 10]).unwrap();
        let v = serde_json::to_value(net.to_document()).unwrap();
        assert_eq!(v["format"], "ivnn.feedforward.v1");
        assert_eq!(v["lags"], 2);
        assert_eq!(v["input_transform"][2][1], -2_000_000.0);
        assert_eq!(v["layers"].as_array().unwrap().len(), 3);
        assert_eq!(v["layers"][0]["weights"].as_array().unwrap().len(), 10);
        assert_eq!(v["layers"][0]["weights"][0].as_array().unwrap().len(), 3);
        assert_eq!(v["layers"][2]["activation"], "linear");
        assert_eq!(v["layers"][1]["activation"], "tanh");
    }

    #[test]
    fn bad_documents_name_the_entry() {
        let net = Network::new(1e-3, 2, &InputTransform::Derivative, &[4]).unwrap();
        let mut doc = net.to_document();
        doc.layers[1].weights[0].pop();
        assert_eq!(
            Network::from_document(&doc).unwrap_err().path,
            "/layers/1/weights/0"
        );
        let mut doc = net.to_document();
        doc.layers[0].bias.push(0.0);
        assert_eq!(
            Network::from_document(&doc).unwrap_err().path,
            "/layers/0/bias"
        );
        let mut doc = net.to_document();
        doc.format = "other".into();
        assert_eq!(Network::from_document(&doc).unwrap_err().path, "/format");
        let mut doc = net.to_document();
        doc.input_transform.pop();
        assert_eq!(
            Network::from_document(&doc).unwrap_err().path,
            "/input_transform"
        );
        let mut doc = net.to_document();
        doc.layers[1].activation = Activation::Tanh;
        assert_eq!(
            Network::from_document(&doc).unwrap_err().path,
            "/layers/1/activation"
        );
        let text = serde_json::to_string(&net.to_document()).unwrap();
        let with_extra = text.replacen('{', "{\"extra\":1,", 1);
        assert!(serde_json::from_str::<ModelDocument>(&with_extra).is_err());
    }

    fn physics_net() -> Network {
        use crate::nn::{BasisFn, Physics};
        let mut net = Network::new(1e-3, 2, &InputTransform::Derivative, &[4]).unwrap();
        net.randomize(5);
        let basis = vec![BasisFn::D2x, BasisFn::Dx, BasisFn::SignDx, BasisFn::One];
        let mut ph = Physics::new(basis, Some(0.4), 2).unwrap();
        ph.weights = vec![
            5.000_000_000_000_1,
            -7.56,
            1.0 / 3.0,
            -1.234_567_890_123_456_7e-300,
        ];
        net.physics = Some(ph);
        net
    }

    #[test]
    fn v1_documents_read_as_before_and_stay_v1() {
        let net = Network::new(1e-3, 2, &InputTransform::Derivative, &[4]).unwrap();
        let v = serde_json::to_value(net.to_document()).unwrap();
        assert_eq!(v["format"], FORMAT_V1);
        assert!(v.get("physics").is_none());
        let back = Network::from_document(&serde_json::from_value(v.clone()).unwrap()).unwrap();
        assert_eq!(back, net);
        // A v2 document without physics means the same network.
        let mut v2 = v;
        v2["format"] = FORMAT_V2.into();
        let back = Network::from_document(&serde_json::from_value(v2).unwrap()).unwrap();
        assert_eq!(back, net);
    }

    #[test]
    fn v2_round_trip_is_bit_exact() {
        let net = physics_net();
        let text = serde_json::to_string(&net.to_document()).unwrap();
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(v["format"], FORMAT_V2);
        assert_eq!(v["physics"]["basis"][2], "sign_dx");
        assert_eq!(v["physics"]["eps"], 0.4);
        let back = Network::from_document(&serde_json::from_str(&text).unwrap()).unwrap();
        let (a, b) = (
            back.physics.as_ref().unwrap(),
            net.physics.as_ref().unwrap(),
        );
        for (x, y) in a.weights.iter().zip(&b.weights) {
            assert_eq!(x.to_bits(), y.to_bits());
        }
        assert_eq!(back, net);
        // The physical part is evaluated: F = NN + theta^T b.
        let sig: Vec<f64> = (0..50).map(|k| (k as f64 * 0.01).sin() * 0.1).collect();
        let mut plain = net.clone();
        plain.physics = None;
        let (f, g) = (net.evaluate(&sig), plain.evaluate(&sig));
        let k = 20;
        let window = [sig[k], sig[k - 1], sig[k - 2]];
        let extra = b.apply(&window, 1e-3);
        assert!((f[k] - g[k] - extra).abs() <= 1e-12 * extra.abs().max(1.0));
    }

    #[test]
    fn bad_physics_names_the_entry() {
        let net = physics_net();
        let path = |f: &dyn Fn(&mut serde_json::Value)| {
            let mut v = serde_json::to_value(net.to_document()).unwrap();
            f(&mut v);
            let doc: ModelDocument = serde_json::from_value(v).unwrap();
            Network::from_document(&doc).unwrap_err().path
        };
        let mut doc = net.to_document();
        doc.physics.as_mut().unwrap().weights[1] = f64::NAN;
        assert_eq!(
            Network::from_document(&doc).unwrap_err().path,
            "/physics/weights/1"
        );
        assert_eq!(
            path(&|v| v["physics"]["weights"] = serde_json::json!([1, 2])),
            "/physics/weights"
        );
        assert_eq!(
            path(&|v| v["physics"]["basis"][3] = "d2x".into()),
            "/physics/basis/3"
        );
        assert_eq!(
            path(&|v| v["physics"]["eps"] = (-1.0).into()),
            "/physics/eps"
        );
        assert_eq!(
            path(&|v| {
                v["lags"] = 1.into();
                v["input_transform"] = serde_json::json!([[1, 0], [1000, -1000]]);
                v["layers"][0]["weights"] = serde_json::json!([[0, 0], [0, 0], [0, 0], [0, 0]]);
            }),
            "/physics/basis/0"
        );
        assert_eq!(path(&|v| v["format"] = FORMAT_V1.into()), "/physics");
        let mut v = serde_json::to_value(net.to_document()).unwrap();
        v["physics"]["basis"][0] = "jerk".into();
        assert!(serde_json::from_value::<ModelDocument>(v).is_err());
    }

    /// The delay is written only when it is > 0 (a document without delay is unchanged),
    /// round-trips, is refused above `MAX_DELAY`, and makes the feedforward read the
    /// reference `delay` samples ahead: `f[k]` of the delayed model is `f[k + d]` of the
    /// same network without delay, `n - d` values, and the held form repeats the last one.
    #[test]
    fn the_delay_is_written_when_present_and_shifts_the_feedforward() {
        let mut net = physics_net();
        let v = serde_json::to_value(net.to_document()).unwrap();
        assert!(v.get("delay").is_none());
        net.delay = 2;
        let v = serde_json::to_value(net.to_document()).unwrap();
        assert_eq!(v["delay"], 2);
        let back = Network::from_document(&serde_json::from_value(v.clone()).unwrap()).unwrap();
        assert_eq!(back, net);
        let mut too_long = v;
        too_long["delay"] = (MAX_DELAY + 1).into();
        let doc: ModelDocument = serde_json::from_value(too_long).unwrap();
        assert_eq!(Network::from_document(&doc).unwrap_err().path, "/delay");
        let sig: Vec<f64> = (0..30).map(|k| (k as f64 * 0.05).sin() * 0.1).collect();
        let mut undelayed = net.clone();
        undelayed.delay = 0;
        let (f, g) = (net.feedforward(&sig), undelayed.evaluate(&sig));
        assert_eq!(undelayed.feedforward(&sig), g);
        assert_eq!(f.len(), sig.len() - 2);
        assert_eq!(f[..], g[2..]);
        let held = net.feedforward_held(&sig);
        assert_eq!(held.len(), sig.len());
        assert_eq!(held[..28], f[..]);
        assert_eq!(held[28..], [g[29], g[29]]);
        assert!(net.feedforward(&sig[..2]).is_empty());
    }
}
