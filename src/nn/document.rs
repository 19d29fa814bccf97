//! The model as JSON (docs/model-format.md): self-describing, so a user can evaluate the
//! feedforward in any language from the document alone. What a job returns, what `init`
//! accepts and what evaluation uses.

use serde::{Deserialize, Serialize};

use super::network::{Activation, ModelError, Network};

/// The `format` tag of version 1 documents.
pub const FORMAT_V1: &str = "ivnn.feedforward.v1";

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
    /// Always `ivnn.feedforward.v1`.
    pub format: String,
    /// Sample time, s.
    pub ts: f64,
    /// Lags p of the delay line `[x(k), ..., x(k-p)]`.
    pub lags: usize,
    /// `(p+1) x (p+1)` matrix applied to the delay line.
    pub input_transform: Vec<Vec<f64>>,
    /// Layers from input to output.
    pub layers: Vec<LayerDocument>,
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
        ModelDocument {
            format: FORMAT_V1.to_string(),
            ts: self.ts,
            lags: self.lags,
            input_transform,
            layers,
        }
    }

    /// Builds the network a document describes, checking every shape and value; errors
    /// carry the JSON pointer of the first offending entry.
    pub fn from_document(doc: &ModelDocument) -> Result<Self, ModelError> {
        if doc.format != FORMAT_V1 {
            return Err(ModelError::new(
                "/format",
                format!("must be \"{FORMAT_V1}\", got \"{}\"", doc.format),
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
}
