//! Closed-loop simulations (docs/mathematics.md, "Plant" and "Closed loop"): a request
//! with the paper's defaults (docs/defaults.md), checked into an [`Experiment`], run with
//! or without a feedforward, and recorded as a dataset that keeps the true disturbance d
//! and the settings used.

use serde::{Deserialize, Serialize};

use super::DomainError;
use super::datasets::MAX_SAMPLES;
use super::models::ModelRef;
use crate::control::preset::Preset;
use crate::control::simulation::{DisturbanceSpec, ReferenceSpec, SensorSpec, SimulationSpec};
use crate::control::{ClosedLoop, ControllerSpec, LoopSignals, PlantParams};
use crate::nn::Network;
use crate::store::{
    DatasetSource, FeedforwardRecord, InlineModel, NewDataset, RecordedSimulation, Store,
};

/// A simulation request: every field optional with the paper's defaults, or a preset's
/// when `preset` names one (a field given beside it replaces the preset's as a whole).
#[derive(Debug, Clone, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SimulationRequest {
    /// A named machine whose settings replace the paper's defaults.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub preset: Option<Preset>,
    /// Sample time, s.
    #[serde(default)]
    pub ts: Option<f64>,
    /// Noise seed.
    #[serde(default)]
    pub seed: Option<u64>,
    /// Plant parameters.
    #[serde(default)]
    pub plant: Option<PlantParams>,
    /// Feedback controller: the paper's C(z) form or a two-degree-of-freedom one.
    #[serde(default)]
    pub controller: Option<ControllerSpec>,
    /// Disturbance filter and sigma.
    #[serde(default)]
    pub disturbance: Option<DisturbanceSpec>,
    /// Reference.
    #[serde(default)]
    pub reference: Option<ReferenceSpec>,
    /// Position sensor (encoder quantization).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sensor: Option<SensorSpec>,
    /// Input delay, samples (0 ..= 100) between controller output and plant input.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delay: Option<usize>,
    /// Feedforward applied during the experiment.
    #[serde(default)]
    pub feedforward: Option<ModelRef>,
    /// Name of the resulting dataset.
    #[serde(default)]
    pub name: Option<String>,
    /// Repetitions P of the experiment (default 1): the same reference P times, each from
    /// rest, with independent noise (seeds by [`repetition_seed`]), stored one after the
    /// other as P experiments.
    #[serde(default)]
    pub repetitions: Option<usize>,
}

/// Most repetitions per simulation request.
pub const MAX_REPETITIONS: usize = 1000;

pub use crate::control::simulation::repetition_seed;

impl SimulationRequest {
    /// The spec with defaults (the preset's, or the paper's) filled in.
    pub fn spec(&self) -> SimulationSpec {
        let d = self
            .preset
            .map_or_else(SimulationSpec::default, |p| p.spec_at(self.ts));
        SimulationSpec {
            ts: self.ts.unwrap_or(d.ts),
            seed: self.seed.unwrap_or(d.seed),
            plant: self.plant.unwrap_or(d.plant),
            controller: self.controller.clone().unwrap_or(d.controller).filled(),
            disturbance: self.disturbance.clone().unwrap_or(d.disturbance),
            reference: self.reference.clone().unwrap_or(d.reference),
            sensor: self.sensor.unwrap_or(d.sensor),
            delay: self.delay.unwrap_or(d.delay),
        }
    }
}

/// Runs a simulation request into a dataset ready to store (nothing is stored). Field
/// errors point into the request.
pub fn simulate(store: &dyn Store, req: &SimulationRequest) -> Result<NewDataset, DomainError> {
    let experiment = Experiment::new(req.spec())?;
    let feedforward = match &req.feedforward {
        Some(m) => Some(m.resolve(store).map_err(|e| e.under("/feedforward"))?.0),
        None => None,
    };
    let repetitions = req.repetitions.unwrap_or(1);
    if repetitions == 0 || repetitions > MAX_REPETITIONS {
        return Err(DomainError::field(
            "/repetitions",
            format!("must be 1 ..= {MAX_REPETITIONS}"),
        ));
    }
    if repetitions.saturating_mul(experiment.reference.len()) > MAX_SAMPLES {
        return Err(DomainError::field(
            "/repetitions",
            format!(
                "{repetitions} repetitions of {} samples exceed {MAX_SAMPLES} samples",
                experiment.reference.len()
            ),
        ));
    }
    let mut runs = Vec::with_capacity(repetitions);
    for i in 0..repetitions {
        let seed = repetition_seed(experiment.spec.seed, i);
        runs.push(experiment.run_seeded(feedforward.as_ref(), seed)?);
    }
    let record = req.feedforward.as_ref().map(|m| match m {
        ModelRef::Job { job_id } => FeedforwardRecord::Job {
            job_id: job_id.clone(),
        },
        ModelRef::Model { .. } => FeedforwardRecord::Inline {
            model: InlineModel::GivenInline,
        },
    });
    let (signals, lengths) = LoopSignals::concat(runs);
    let mut ds = recorded(req.name.clone(), experiment.spec, record, signals);
    if repetitions > 1 {
        ds.experiment_samples = lengths;
    }
    Ok(ds)
}

/// A checked experiment: its closed loop and reference, ready to run.
pub struct Experiment {
    /// The settings, defaults filled in.
    pub spec: SimulationSpec,
    /// Plant, controller and disturbance filter.
    pub closed_loop: ClosedLoop,
    /// Reference r, m, 3 to [`MAX_SAMPLES`] samples.
    pub reference: Vec<f64>,
}

impl Experiment {
    /// Checks the settings; field errors point into them.
    pub fn new(spec: SimulationSpec) -> Result<Self, DomainError> {
        let closed_loop = spec.closed_loop()?;
        let reference = spec.reference()?;
        if reference.len() < 3 {
            return Err(DomainError::field(
                "/reference",
                format!(
                    "the reference has {} samples; at least 3 are needed",
                    reference.len()
                ),
            ));
        }
        if reference.len() > MAX_SAMPLES {
            return Err(DomainError::field(
                "/reference",
                format!("at most {MAX_SAMPLES} samples"),
            ));
        }
        Ok(Self {
            spec,
            closed_loop,
            reference,
        })
    }

    /// Runs the loop, with the feedforward `F(r)` of a network when given.
    pub fn run(&self, feedforward: Option<&Network>) -> Result<LoopSignals, DomainError> {
        self.run_seeded(feedforward, self.spec.seed)
    }

    /// [`Experiment::run`] with the noise seed `seed` instead of the spec's.
    pub fn run_seeded(
        &self,
        feedforward: Option<&Network>,
        seed: u64,
    ) -> Result<LoopSignals, DomainError> {
        let f = feedforward.map(|net| net.feedforward_held(&self.reference));
        self.closed_loop
            .simulate(
                &self.reference,
                f.as_deref(),
                self.spec.disturbance.sigma,
                seed,
            )
            .map_err(|e| DomainError::field("", e.to_string()))
    }
}

/// The tracking error `||r - y||`, m, of a run.
pub fn tracking_error_norm(signals: &LoopSignals) -> f64 {
    let e: f64 = signals
        .r
        .iter()
        .zip(&signals.y)
        .map(|(r, y)| (r - y).powi(2))
        .sum();
    e.sqrt()
}

/// The dataset a run is stored as: columns u, y, r, d (and f when a feedforward was
/// applied), with the settings it was recorded with.
pub fn recorded(
    name: Option<String>,
    spec: SimulationSpec,
    feedforward: Option<FeedforwardRecord>,
    signals: LoopSignals,
) -> NewDataset {
    let mut columns = vec![
        ("u".to_string(), signals.u),
        ("y".to_string(), signals.y),
        ("r".to_string(), signals.r),
        ("d".to_string(), signals.d),
    ];
    if feedforward.is_some() {
        columns.push(("f".to_string(), signals.f));
    }
    NewDataset {
        name,
        ts: spec.ts,
        source: DatasetSource::Simulation,
        simulation: Some(RecordedSimulation { spec, feedforward }),
        columns: columns.into(),
        experiment_samples: vec![],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn request(json: &str) -> SimulationRequest {
        serde_json::from_str(json).unwrap()
    }

    fn invalid_field(json: &str) -> String {
        match Experiment::new(request(json).spec()) {
            Err(DomainError::Invalid(errors)) => errors[0].field.clone(),
            Err(e) => panic!("{e}"),
            Ok(_) => panic!("{json} was accepted"),
        }
    }

    #[test]
    fn a_preset_fills_the_settings_and_fields_beside_it_replace_its_own() {
        let spec = request(r#"{"preset": "linear_axis", "seed": 1}"#).spec();
        let mut expect = Preset::LinearAxis.spec();
        expect.seed = 1;
        assert_eq!(spec, expect);
        assert_eq!(spec.delay, 2);
        let spec = request(r#"{"preset": "linear_axis", "delay": 0, "sensor": {}}"#).spec();
        assert_eq!((spec.delay, spec.sensor.quantization), (0, 0.0));
        assert_eq!(spec.plant, Preset::LinearAxis.spec().plant);
        // A preset at another sample time keeps its continuous-time gains.
        let spec = request(r#"{"preset": "linear_axis", "ts": 0.0005}"#).spec();
        assert_eq!(
            spec.controller.c_y.unwrap().num,
            vec![38880.0 + 486000.0, -486000.0]
        );
        // Without a preset, the paper's loop, its controller written out.
        let spec = request(r#"{"controller": {"saturation": 20}}"#).spec();
        assert_eq!(
            spec.controller.num,
            Some(crate::control::paper_controller().num)
        );
        assert_eq!(request("{}").spec(), SimulationSpec::default());
    }

    #[test]
    fn the_new_fields_answer_field_errors() {
        assert_eq!(invalid_field(r#"{"delay": 101}"#), "/delay");
        assert_eq!(
            invalid_field(r#"{"sensor": {"quantization": -1}}"#),
            "/sensor/quantization"
        );
        assert_eq!(
            invalid_field(r#"{"preset": "linear_axis", "delay": 0}"#),
            "/controller/c_y/num"
        );
        assert_eq!(
            invalid_field(r#"{"controller": {"gain": -35}}"#),
            "/controller/gain"
        );
        assert_eq!(
            invalid_field(r#"{"plant": {"coulomb": 1, "coulomb_eps": 0}}"#),
            "/plant/coulomb_eps"
        );
        assert!(serde_json::from_str::<SimulationRequest>(r#"{"preset": "lathe"}"#).is_err());
    }
}
