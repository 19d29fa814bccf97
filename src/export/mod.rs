//! A trained feedforward as source code for where it runs: one self-contained C99 file for a
//! real-time target ([`c_source`]) and a NumPy-free Python module ([`python_source`]). Both
//! do exactly the arithmetic of `POST /v1/models/evaluate` (`Network::evaluate`): the delay
//! line padded with the first sample, the input transform, the layers, the physical part.
//! Numbers are written in Rust's shortest round-trip form (`{:e}`), which C's and Python's
//! parsers read back to the same `f64` bit for bit.

mod c;
pub mod command;
mod python;

pub use c::c_source;
pub use python::python_source;

use crate::nn::{ModelDocument, ModelError, Network};
use crate::pipeline::spec::JobMetrics;

/// What the generated file says about where the model came from (its header comment).
#[derive(Debug, Clone, Copy, Default)]
pub struct Provenance<'a> {
    /// The job that trained it, when known.
    pub job_id: Option<&'a str>,
    /// The job's metrics, when known.
    pub metrics: Option<&'a JobMetrics>,
}

/// A checked model, ready to be written out: the document and the network it describes
/// (validated by [`Network::from_document`], so every shape the generators index is right).
struct Checked<'a> {
    doc: &'a ModelDocument,
    net: Network,
}

impl<'a> Checked<'a> {
    fn new(doc: &'a ModelDocument) -> Result<Self, ModelError> {
        Ok(Self {
            doc,
            net: Network::from_document(doc)?,
        })
    }
}

/// `v` as a literal both C and Python read back to the same `f64` (shortest round trip,
/// scientific notation, e.g. `-1.25e-3`, `0e0`). `v` must be finite (checked documents are).
fn lit(v: f64) -> String {
    format!("{v:e}")
}

/// The constants of the service's `tanh` (`nn::network::tanh_constants`) as literals, in the
/// order both generators' templates name them: `log2e` (log2 e), `hi` and `lo` (ln 2 split
/// in two), `first` (the Taylor series' first term), `p0..p2` and `q0..q2` (the rational
/// approximation's numerator and denominator); the same bits in C and Python.
fn tanh_literals() -> [String; 10] {
    use crate::nn::network::tanh_constants::{LN2_HI, LN2_LO, P, Q, TAYLOR};
    [
        std::f64::consts::LOG2_E,
        LN2_HI,
        LN2_LO,
        TAYLOR[0],
        P[0],
        P[1],
        P[2],
        Q[0],
        Q[1],
        Q[2],
    ]
    .map(lit)
}

/// The header lines both generators write (without comment markers): the model's format,
/// shape, the job and its training metrics.
fn provenance_lines(c: &Checked<'_>, about: &Provenance<'_>) -> Vec<String> {
    let doc = c.doc;
    let hidden: Vec<String> = doc.layers[..doc.layers.len() - 1]
        .iter()
        .map(|l| l.bias.len().to_string())
        .collect();
    let mut lines = vec![
        format!("format: {}", doc.format),
        format!(
            "ts = {} s, lags = {}, hidden tanh layers [{}], {} trained parameters",
            lit(doc.ts),
            doc.lags,
            hidden.join(", "),
            c.net.n_trainable()
        ),
    ];
    if let Some(p) = &doc.physics {
        let names: Vec<&str> = p.basis.iter().map(|b| b.as_str()).collect();
        lines.push(format!(
            "physical part: theta^T b(x), basis [{}]{}",
            names.join(", "),
            p.eps
                .map(|e| format!(", eps = {} m/s", lit(e)))
                .unwrap_or_default()
        ));
    }
    lines.push(format!("job: {}", about.job_id.unwrap_or("(not given)")));
    if let Some(m) = about.metrics {
        lines.extend(metric_lines(m));
    }
    lines
}

fn metric_lines(m: &JobMetrics) -> Vec<String> {
    let termination = serde_json::to_value(m.termination)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default();
    let opt = |v: Option<f64>, unit: &str| match v {
        Some(v) => format!("{v:.6e} {unit}"),
        None => "n/a".to_string(),
    };
    vec![
        format!(
            "criterion {}, {} iterations ({termination}), cost {:.6e} -> {:.6e}",
            m.criterion.as_str(),
            m.iterations,
            m.cost_initial,
            m.cost_final
        ),
        format!(
            "train residual rms {:.6e} N, test residual norm {}",
            m.train_residual_rms,
            opt(m.test_residual_norm, "N")
        ),
        format!(
            "tracking error norm {} with, {} without feedforward",
            opt(m.tracking_error_norm, "m"),
            opt(m.tracking_error_norm_without_feedforward, "m")
        ),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn literals_round_trip_through_rust_parsing() {
        for v in [
            0.0,
            -0.0,
            1.0,
            0.1,
            1.0 / 3.0,
            -1.234_567_890_123_456_7e-300,
            5e-324,
            f64::MAX,
            9.999_999_999_999_999e200,
            -2_000_000.0,
        ] {
            let s = lit(v);
            assert_eq!(s.parse::<f64>().unwrap().to_bits(), v.to_bits(), "{s}");
            assert!(s.contains('e'), "{s}");
        }
    }
}
