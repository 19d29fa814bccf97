//! A closed-loop experiment described by data, every field defaulting to the paper's
//! setting (`docs/defaults.md`): the settings a user posts to `/v1/simulations` and that a
//! stored simulated dataset keeps beside its signals.

use serde::{Deserialize, Serialize};

use super::closed_loop::{ClosedLoop, LoopError, LoopSignals, paper_disturbance};
use super::controller::ControllerSpec;
pub use super::field_error::SimulationError;
pub(crate) use super::field_error::{err, tf_err};
use super::plant::{PlantError, PlantParams, StribeckPlant};
use super::reference::{Bounds, ReferenceError, Segment, build_reference, default_segments};
use super::tf::TransferFunction;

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

/// The position sensor: what the controller sees and the log records of y.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorSpec {
    /// Encoder resolution q, m (>= 0): the measured y is `q round(y / q)`; 0 = exact.
    pub quantization: f64,
}

impl SensorSpec {
    fn is_exact(&self) -> bool {
        self.quantization == 0.0
    }
}

/// Largest input delay a simulation takes, samples.
pub const MAX_DELAY: usize = 100;

fn is_zero_delay(d: &usize) -> bool {
    *d == 0
}

/// A whole closed-loop experiment; `Default` is the paper's with sigma = 0. The fields a
/// real machine adds (sensor, delay, the plant's further terms, a two-degree-of-freedom
/// controller) are left out of the JSON when they are the paper's, so every document
/// written before them reads back as the same experiment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimulationSpec {
    /// Sample time, s.
    pub ts: f64,
    /// Seed of the noise stream.
    pub seed: u64,
    /// Plant parameters.
    pub plant: PlantParams,
    /// Feedback controller: the paper's C(z), or a two-degree-of-freedom one.
    pub controller: ControllerSpec,
    /// Disturbance filter and noise level.
    pub disturbance: DisturbanceSpec,
    /// Reference to track.
    pub reference: ReferenceSpec,
    /// Position sensor (quantization).
    #[serde(skip_serializing_if = "SensorSpec::is_exact")]
    pub sensor: SensorSpec,
    /// Input delay, samples (0 ..= [`MAX_DELAY`]): the plant's input at k is the
    /// controller output plus feedforward at k - delay.
    #[serde(skip_serializing_if = "is_zero_delay")]
    pub delay: usize,
}

impl Default for SimulationSpec {
    fn default() -> Self {
        Self {
            ts: 1e-3,
            seed: 0,
            plant: PlantParams::default(),
            controller: ControllerSpec::paper(),
            disturbance: DisturbanceSpec::default(),
            reference: ReferenceSpec::default(),
            sensor: SensorSpec::default(),
            delay: 0,
        }
    }
}

impl SimulationSpec {
    /// The plant, controller, disturbance filter, delay and sensor, checked.
    pub fn closed_loop(&self) -> Result<ClosedLoop, SimulationError> {
        let plant = StribeckPlant::new(self.plant, self.ts).map_err(|e| match &e {
            PlantError::Invalid { field: "ts", .. } => err("/ts", e),
            PlantError::Invalid { field, .. } => err(format!("/plant/{field}"), e),
            PlantError::NoConvergence { .. } => err("/plant", e),
        })?;
        let controller = self.controller.build()?;
        if self.delay > MAX_DELAY {
            return Err(err("/delay", format!("must be 0 ..= {MAX_DELAY} samples")));
        }
        if self.delay == 0 && !controller.feedback().is_strictly_proper() {
            let field = match controller.law {
                super::controller::Law::Error(_) => "/controller/num",
                super::controller::Law::TwoDof { .. } => "/controller/c_y/num",
            };
            return Err(err(field, LoopError::ControllerNotStrictlyProper));
        }
        let q = self.sensor.quantization;
        if !(q.is_finite() && q >= 0.0) {
            return Err(err("/sensor/quantization", "must be finite and >= 0 (m)"));
        }
        let disturbance =
            TransferFunction::new(self.disturbance.num.clone(), self.disturbance.den.clone())
                .map_err(|e| tf_err("/disturbance", e))?;
        if !(self.disturbance.sigma.is_finite() && self.disturbance.sigma >= 0.0) {
            return Err(err("/disturbance/sigma", "must be finite and >= 0 (N)"));
        }
        Ok(ClosedLoop {
            plant,
            controller,
            disturbance,
            delay: self.delay,
            quantization: q,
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
        spec.controller.den = Some(vec![0.0, 1.0]);
        assert_eq!(spec.run(None).unwrap_err().field, "/controller/den");
        let mut spec = SimulationSpec::default();
        spec.controller.num = Some(vec![1.0, 0.0, 0.0]);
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

    /// (sigma, seed, hashes of u, y, r, d, y and u with the true inverse fed forward),
    /// printed by the code of commit 90a1dce.
    const GOLDEN: [(f64, u64, [u64; 6]); 3] = [
        (
            0.0,
            0,
            [
                0x6d3dedd54851f24a,
                0x15e1de1888c27914,
                0x47db194ba89362bc,
                0xa08a9432cd8da605,
                0x774fcf7f31b896a8,
                0x314ff858c02d4c91,
            ],
        ),
        (
            0.005,
            3,
            [
                0x66464d2646861402,
                0xc363d392d004a064,
                0x47db194ba89362bc,
                0x1aa505b672a12be8,
                0x695eb1d132141fff,
                0x6f14d58b82c71e69,
            ],
        ),
        (
            0.01,
            11,
            [
                0xe048a1b11a806eb8,
                0xf0165b029ec8c07e,
                0x47db194ba89362bc,
                0x92854f6834e9e278,
                0x56f015dd4b46972b,
                0xac2ede4a66371527,
            ],
        ),
    ];

    /// `SimulationSpec::default()` as commit 90a1dce wrote it.
    const GOLDEN_JSON: &str = r#"{"ts":0.001,"seed":0,"plant":{"m":5.0,"c1":1.0,"c2":20.0,"alpha":2.5},"controller":{"num":[123.38,-122.76],"den":[1.0,-1.908,0.91]},"disturbance":{"num":[0.8048,-1.61,0.8048],"den":[1.0,-1.57,0.65],"sigma":0.0},"reference":{"segments":[{"dwell":0.5},{"move":0.25},{"dwell":0.5},{"move":-0.35},{"dwell":0.5},{"move":0.1},{"dwell":1.0}],"vmax":0.5,"amax":1.0,"jmax":62.0,"smax":4100.0}}"#;

    /// FNV-1a over the bit patterns of a signal.
    fn bits_hash(v: &[f64]) -> u64 {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for x in v {
            for b in x.to_bits().to_le_bytes() {
                h ^= u64::from(b);
                h = h.wrapping_mul(0x0100_0000_01b3);
            }
        }
        h
    }

    #[test]
    fn the_default_loop_is_bit_identical_to_the_papers_before_the_new_terms() {
        // Hashes of u, y, r, d and of the loop with the true inverse as feedforward,
        // computed by the code of commit 90a1dce (before sensor, delay, the plant's further
        // terms and the two-degree-of-freedom controller existed).
        for (sigma, seed, golden) in GOLDEN {
            let mut spec = SimulationSpec::default();
            spec.disturbance.sigma = sigma;
            spec.seed = seed;
            let s = spec.run(None).unwrap();
            let cl = spec.closed_loop().unwrap();
            let f = cl.plant.inverse_sequence(&s.r);
            let g = cl.simulate(&s.r, Some(&f), sigma, seed).unwrap();
            let got = [
                bits_hash(&s.u),
                bits_hash(&s.y),
                bits_hash(&s.r),
                bits_hash(&s.d),
                bits_hash(&g.y),
                bits_hash(&g.u),
            ];
            assert_eq!(got, golden, "sigma {sigma} seed {seed}");
        }
    }

    #[test]
    fn the_default_spec_reads_and_writes_as_before() {
        let json = serde_json::to_string(&SimulationSpec::default()).unwrap();
        assert_eq!(json, GOLDEN_JSON);
        let back: SimulationSpec = serde_json::from_str(GOLDEN_JSON).unwrap();
        assert_eq!(back, SimulationSpec::default());
    }

    #[test]
    fn a_two_dof_controller_with_c_r_equal_c_y_runs_the_papers_loop() {
        let mut spec = SimulationSpec::default();
        spec.disturbance.sigma = 0.005;
        spec.seed = 2;
        let paper = spec.run(None).unwrap();
        let z = crate::control::controller::ZInverseTf {
            num: vec![0.0, 123.38, -122.76],
            den: vec![1.0, -1.908, 0.91],
        };
        spec.controller = ControllerSpec {
            c_r: Some(z.clone()),
            c_y: Some(z),
            ..ControllerSpec::default()
        };
        let twin = spec.run(None).unwrap();
        let scale = paper.u.iter().fold(0.0f64, |m, u| m.max(u.abs()));
        for k in 0..paper.u.len() {
            assert!((paper.u[k] - twin.u[k]).abs() <= 1e-9 * scale, "u at {k}");
            assert!((paper.y[k] - twin.y[k]).abs() <= 1e-12, "y at {k}");
        }
        assert_eq!(paper.d, twin.d);
    }

    #[test]
    fn new_fields_are_checked_with_pointers() {
        let spec = SimulationSpec {
            delay: MAX_DELAY + 1,
            ..SimulationSpec::default()
        };
        assert_eq!(spec.run(None).unwrap_err().field, "/delay");
        let mut spec = SimulationSpec::default();
        spec.sensor.quantization = -1e-6;
        assert_eq!(spec.run(None).unwrap_err().field, "/sensor/quantization");
        let mut spec = SimulationSpec::default();
        spec.plant.ripple = Some(crate::control::Ripple {
            amplitude: 1.0,
            period: -0.02,
        });
        assert_eq!(spec.run(None).unwrap_err().field, "/plant/ripple/period");
        let spec: SimulationSpec = serde_json::from_str(
            r#"{"delay": 1, "controller": {"c_r": {"num": [1], "den": [1]}, "c_y": {"num": [2, -1], "den": [1]}, "saturation": 5, "gain": 3}}"#,
        )
        .unwrap();
        assert!(spec.closed_loop().is_ok());
        assert!(serde_json::from_str::<SimulationSpec>(r#"{"delay": -1}"#).is_err());
        assert!(serde_json::from_str::<SimulationSpec>(r#"{"sensor": {"q": 1}}"#).is_err());
    }
}
