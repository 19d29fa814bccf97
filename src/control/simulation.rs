//! A closed-loop experiment described by data, every field defaulting to the paper's
//! setting (`docs/defaults.md`): the settings a user posts to `/v1/simulations` and that a
//! stored simulated dataset keeps beside its signals.

use serde::{Deserialize, Serialize};

use super::closed_loop::{ClosedLoop, LoopError, LoopSignals, paper_controller, paper_disturbance};
use super::plant::{PlantError, PlantParams, StribeckPlant};
use super::reference::{Bounds, ReferenceError, Segment, build_reference, default_segments};
use super::tf::{TfError, TransferFunction};

/// The disturbance `d = H(z) nu`: filter coefficients and the standard deviation of the
/// white noise nu (N).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DisturbanceSpec {
    /// Numerator of H, descending powers of z.
    #[serde(default = "default_h_num")]
    pub num: Vec<f64>,
    /// Denominator of H, descending powers of z.
    #[serde(default = "default_h_den")]
    pub den: Vec<f64>,
    /// Standard deviation of nu, N. The paper sweeps 0 ..= 0.01.
    #[serde(default)]
    pub sigma: f64,
}

fn default_h_num() -> Vec<f64> {
    paper_disturbance().num
}
fn default_h_den() -> Vec<f64> {
    paper_disturbance().den
}

impl Default for DisturbanceSpec {
    fn default() -> Self {
        Self {
            num: default_h_num(),
            den: default_h_den(),
            sigma: 0.0,
        }
    }
}

/// The reference to track: planned segments with bounds, or given samples (m).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum ReferenceSpec {
    /// Samples given directly, m, one per ts.
    Samples(SampledReference),
    /// Fourth-order moves and dwells.
    Planned(PlannedReference),
}

/// A reference given sample by sample.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SampledReference {
    /// r(1..N), m, one per ts.
    pub samples: Vec<f64>,
}

/// Segments and the planner's bounds (m/s, m/s^2, m/s^3, m/s^4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlannedReference {
    /// Dwells and moves in order.
    #[serde(default = "default_segments")]
    pub segments: Vec<Segment>,
    /// Velocity bound, m/s.
    #[serde(default = "d_vmax")]
    pub vmax: f64,
    /// Acceleration bound, m/s^2.
    #[serde(default = "d_amax")]
    pub amax: f64,
    /// Jerk bound, m/s^3.
    #[serde(default = "d_jmax")]
    pub jmax: f64,
    /// Snap bound, m/s^4.
    #[serde(default = "d_smax")]
    pub smax: f64,
}

fn d_vmax() -> f64 {
    Bounds::default().vmax
}
fn d_amax() -> f64 {
    Bounds::default().amax
}
fn d_jmax() -> f64 {
    Bounds::default().jmax
}
fn d_smax() -> f64 {
    Bounds::default().smax
}

impl Default for PlannedReference {
    fn default() -> Self {
        Self {
            segments: default_segments(),
            vmax: d_vmax(),
            amax: d_amax(),
            jmax: d_jmax(),
            smax: d_smax(),
        }
    }
}

impl Default for ReferenceSpec {
    fn default() -> Self {
        ReferenceSpec::Planned(PlannedReference::default())
    }
}

/// A whole closed-loop experiment; `Default` is the paper's with sigma = 0.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimulationSpec {
    /// Sample time, s.
    pub ts: f64,
    /// Seed of the noise stream.
    pub seed: u64,
    /// Plant parameters.
    pub plant: PlantParams,
    /// Feedback controller C(z), strictly proper.
    pub controller: TransferFunction,
    /// Disturbance filter and noise level.
    pub disturbance: DisturbanceSpec,
    /// Reference to track.
    pub reference: ReferenceSpec,
}

impl Default for SimulationSpec {
    fn default() -> Self {
        Self {
            ts: 1e-3,
            seed: 0,
            plant: PlantParams::default(),
            controller: paper_controller(),
            disturbance: DisturbanceSpec::default(),
            reference: ReferenceSpec::default(),
        }
    }
}

/// Why a simulation spec cannot run; `field` is a JSON pointer into the spec.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}: {reason}")]
pub struct SimulationError {
    /// JSON pointer of the offending field, e.g. `/controller/den`.
    pub field: String,
    /// What is wrong.
    pub reason: String,
}

fn err(field: impl Into<String>, reason: impl ToString) -> SimulationError {
    SimulationError {
        field: field.into(),
        reason: reason.to_string(),
    }
}

fn tf_err(prefix: &str, e: TfError) -> SimulationError {
    let field = match &e {
        TfError::Empty { field } | TfError::NonFinite { field, .. } => format!("{prefix}/{field}"),
        TfError::LeadingZero => format!("{prefix}/den"),
        TfError::Improper { .. } => format!("{prefix}/num"),
    };
    err(field, e)
}

impl SimulationSpec {
    /// The plant, controller and disturbance filter, checked.
    pub fn closed_loop(&self) -> Result<ClosedLoop, SimulationError> {
        let plant = StribeckPlant::new(self.plant, self.ts).map_err(|e| match &e {
            PlantError::Invalid { field: "ts", .. } => err("/ts", e),
            PlantError::Invalid { field, .. } => err(format!("/plant/{field}"), e),
            PlantError::NoConvergence { .. } => err("/plant", e),
        })?;
        self.controller
            .validate()
            .map_err(|e| tf_err("/controller", e))?;
        if !self.controller.is_strictly_proper() {
            return Err(err(
                "/controller/num",
                LoopError::ControllerNotStrictlyProper,
            ));
        }
        let disturbance =
            TransferFunction::new(self.disturbance.num.clone(), self.disturbance.den.clone())
                .map_err(|e| tf_err("/disturbance", e))?;
        if !(self.disturbance.sigma.is_finite() && self.disturbance.sigma >= 0.0) {
            return Err(err("/disturbance/sigma", "must be finite and >= 0 (N)"));
        }
        Ok(ClosedLoop {
            plant,
            controller: self.controller.clone(),
            disturbance,
        })
    }

    /// The reference samples r (m).
    pub fn reference(&self) -> Result<Vec<f64>, SimulationError> {
        match &self.reference {
            ReferenceSpec::Samples(SampledReference { samples }) => {
                if let Some(i) = samples.iter().position(|v| !v.is_finite()) {
                    return Err(err(format!("/reference/samples/{i}"), "must be finite"));
                }
                if samples.is_empty() {
                    return Err(err("/reference/samples", "needs at least one sample"));
                }
                Ok(samples.clone())
            }
            ReferenceSpec::Planned(p) => {
                let bounds = Bounds {
                    vmax: p.vmax,
                    amax: p.amax,
                    jmax: p.jmax,
                    smax: p.smax,
                };
                build_reference(&p.segments, &bounds, self.ts).map_err(|e| {
                    let field = match &e {
                        ReferenceError::InvalidBound { name, .. } => format!("/reference/{name}"),
                        ReferenceError::InvalidSampleTime(_) => "/ts".to_string(),
                        ReferenceError::InvalidDwell { index, .. }
                        | ReferenceError::InvalidMove { index, .. }
                        | ReferenceError::TooLong { index, .. } => {
                            format!("/reference/segments/{index}")
                        }
                        _ => "/reference".to_string(),
                    };
                    err(field, e)
                })
            }
        }
    }

    /// Runs the experiment with an optional feedforward signal f (N, one per reference
    /// sample).
    pub fn run(&self, feedforward: Option<&[f64]>) -> Result<LoopSignals, SimulationError> {
        let cl = self.closed_loop()?;
        let r = self.reference()?;
        cl.simulate(&r, feedforward, self.disturbance.sigma, self.seed)
            .map_err(|e| err("", e))
    }

    /// `p` repetitions of the experiment without feedforward, each from rest with its own
    /// noise (seeds by [`repetition_seed`]), concatenated; with each one's sample count.
    pub fn run_repeated(&self, p: usize) -> Result<(LoopSignals, Vec<usize>), SimulationError> {
        let cl = self.closed_loop()?;
        let r = self.reference()?;
        let runs = (0..p.max(1))
            .map(|i| {
                let seed = repetition_seed(self.seed, i);
                cl.simulate(&r, None, self.disturbance.sigma, seed)
                    .map_err(|e| err("", e))
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(LoopSignals::concat(runs))
    }
}

/// The noise seed of repetition `i` (0-based) of an experiment with seed `seed`: the seed
/// itself for the first, then steps of the golden-ratio constant, which keeps the streams
/// of nearby seeds and repetitions apart.
pub fn repetition_seed(seed: u64, i: usize) -> u64 {
    seed.wrapping_add((i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_simulation_is_stable_and_paper_sized() {
        let sig = SimulationSpec::default().run(None).unwrap();
        let n = sig.r.len();
        assert!((4000..=8000).contains(&n), "N = {n}");
        // Tracks within a few mm with feedback alone; settles at the end.
        let emax = sig
            .r
            .iter()
            .zip(&sig.y)
            .map(|(r, y)| (r - y).abs())
            .fold(0.0, f64::max);
        assert!(emax < 0.05, "max |e| = {emax}");
        assert!((sig.y[n - 1] - sig.r[n - 1]).abs() < 1e-4);
        assert!(sig.d.iter().all(|&d| d == 0.0));
    }

    #[test]
    fn noise_is_seeded_and_filtered() {
        let mut spec = SimulationSpec::default();
        spec.disturbance.sigma = 0.005;
        spec.seed = 9;
        let a = spec.run(None).unwrap();
        let b = spec.run(None).unwrap();
        assert_eq!(a, b);
        spec.seed = 10;
        let c = spec.run(None).unwrap();
        assert_ne!(a.d, c.d);
        // Plant inverse of y returns u + d exactly (the loop's own consistency).
        let plant = spec.closed_loop().unwrap().plant;
        let ut = plant.inverse_sequence(&a.y);
        let num: f64 = ut
            .iter()
            .zip(a.u.iter().zip(&a.d))
            .map(|(x, (u, d))| (x - u - d).powi(2))
            .sum();
        let den: f64 = a.u.iter().map(|u| u * u).sum();
        assert!((num / den).sqrt() < 1e-9);
    }

    #[test]
    fn bad_specs_point_at_the_field() {
        let mut spec = SimulationSpec::default();
        spec.controller.den = vec![0.0, 1.0];
        assert_eq!(spec.run(None).unwrap_err().field, "/controller/den");
        let mut spec = SimulationSpec::default();
        spec.controller.num = vec![1.0, 0.0, 0.0];
        assert_eq!(spec.run(None).unwrap_err().field, "/controller/num");
        let mut spec = SimulationSpec::default();
        spec.disturbance.sigma = -1.0;
        assert_eq!(spec.run(None).unwrap_err().field, "/disturbance/sigma");
        let mut spec = SimulationSpec::default();
        spec.plant.m = -1.0;
        assert_eq!(spec.run(None).unwrap_err().field, "/plant/m");
    }

    #[test]
    fn json_defaults_and_shapes() {
        let spec: SimulationSpec = serde_json::from_str(
            r#"{"disturbance":{"sigma":0.002},"reference":{"segments":[{"dwell":0.1},{"move":0.05},{"dwell":0.1}]}}"#,
        )
        .unwrap();
        assert_eq!(spec.disturbance.num, paper_disturbance().num);
        assert_eq!(spec.disturbance.sigma, 0.002);
        let r = spec.reference().unwrap();
        assert!((r[r.len() - 1] - 0.05).abs() < 1e-12);
        let s: SimulationSpec =
            serde_json::from_str(r#"{"reference":{"samples":[0,0.001,0.002]}}"#).unwrap();
        assert_eq!(s.reference().unwrap().len(), 3);
        assert!(serde_json::from_str::<SimulationSpec>(r#"{"bogus":1}"#).is_err());
    }
}
