//! The paper's Monte-Carlo consistency study (section 5): noise levels x realizations x
//! criteria, every run started at the noiseless fit phi0 and judged on the noiseless data.
//! Shared by `POST /v1/studies` (runs as jobs on the pool) and `ivnn reproduce` (in-process).

pub mod command;
pub mod figures;
pub mod practical;
pub mod reproduce;

use serde::{Deserialize, Serialize};

use crate::pipeline::spec::{
    ClosedForm, InitSpec, InstrumentSpec, JobSpec, PhysicsSpec, Preprocess, StudyRun,
};
use crate::train::{CriterionKind, InstrumentKind, InvalidOption, LmOptions};

/// What a study run trains: a criterion and the recipe around it (docs/estimators.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Estimator {
    /// LS on the raw experiments (the paper's LS).
    Ls,
    /// IV with the study's instruments (the paper's IV).
    Iv,
    /// LS on the average of the repetitions (`preprocess: average`).
    LsAveraged,
    /// IV with instruments from the other experiments (`cross_experiment`).
    IvCross,
    /// The service's recipe (`criterion: auto`, a physics-guided model).
    Auto,
    /// The closed-form physical model alone, theta by linear LS on b(y) (no network).
    PhysicsLs,
    /// The closed-form physical model alone, theta by linear IV with instruments b(r).
    PhysicsIv,
}

impl Estimator {
    /// Every estimator, in table order.
    pub const ALL: [Estimator; 7] = [
        Estimator::Ls,
        Estimator::Iv,
        Estimator::LsAveraged,
        Estimator::IvCross,
        Estimator::Auto,
        Estimator::PhysicsLs,
        Estimator::PhysicsIv,
    ];

    /// Its name in requests, rows and tables.
    pub fn as_str(self) -> &'static str {
        match self {
            Estimator::Ls => "ls",
            Estimator::Iv => "iv",
            Estimator::LsAveraged => "ls_averaged",
            Estimator::IvCross => "iv_cross",
            Estimator::Auto => "auto",
            Estimator::PhysicsLs => "physics_ls",
            Estimator::PhysicsIv => "physics_iv",
        }
    }

    /// The job criterion it trains with.
    pub fn criterion(self) -> CriterionKind {
        match self {
            Estimator::Ls | Estimator::LsAveraged => CriterionKind::Ls,
            Estimator::PhysicsLs | Estimator::PhysicsIv => CriterionKind::Ls,
            Estimator::Iv | Estimator::IvCross => CriterionKind::Iv,
            Estimator::Auto => CriterionKind::Auto,
        }
    }

    /// The estimator a study job runs, read back from its spec.
    pub fn of(job: &JobSpec) -> Self {
        let cross = job
            .instruments
            .as_ref()
            .is_some_and(|i| i.kind == InstrumentKind::CrossExperiment);
        let physics_only = job.physics.as_ref().filter(|p| !p.network);
        match job.criterion {
            CriterionKind::Ls if let Some(p) = physics_only => match p.closed_form {
                Some(ClosedForm::Iv) => Estimator::PhysicsIv,
                _ => Estimator::PhysicsLs,
            },
            CriterionKind::Ls if job.preprocess == Some(Preprocess::Average) => {
                Estimator::LsAveraged
            }
            CriterionKind::Ls => Estimator::Ls,
            CriterionKind::Iv if cross => Estimator::IvCross,
            CriterionKind::Iv => Estimator::Iv,
            CriterionKind::Auto => Estimator::Auto,
        }
    }

    /// The physical part of a closed-form physics estimator's job (None for the others).
    pub fn physics(self) -> Option<PhysicsSpec> {
        let closed_form = match self {
            Estimator::PhysicsLs => ClosedForm::Ls,
            Estimator::PhysicsIv => ClosedForm::Iv,
            _ => return None,
        };
        Some(PhysicsSpec {
            basis: crate::pipeline::guided::DEFAULT_BASIS.to_vec(),
            eps: None,
            closed_form: Some(closed_form),
            network: false,
        })
    }

    /// Whether it needs at least two repetitions of the experiment.
    pub fn needs_repetitions(self) -> bool {
        matches!(self, Estimator::LsAveraged | Estimator::IvCross)
    }
}

impl std::str::FromStr for Estimator {
    type Err = String;

    /// Its name in requests (`ls`, `physics_iv`, ...), as the `--criteria` flag takes it.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Estimator::ALL
            .into_iter()
            .find(|e| e.as_str() == s)
            .ok_or_else(|| {
                let names: Vec<_> = Estimator::ALL.iter().map(|e| e.as_str()).collect();
                format!("unknown estimator {s:?}; one of {}", names.join(", "))
            })
    }
}

/// Where every run of a study starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StudyStart {
    /// At the noiseless fit phi0 (the paper's setup: consistency near the truth).
    #[default]
    Phi0,
    /// From the study's seeded random init, as a user without noiseless data starts.
    /// (`auto` always starts from its physics start on the study's seed.)
    Random,
}

/// Most repetitions of the experiment per study dataset.
pub const MAX_STUDY_REPETITIONS: usize = 64;

/// Network architecture of a study.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StudyModel {
    /// Delay-line lags p.
    #[serde(default = "default_lags")]
    pub lags: usize,
    /// Hidden layer sizes.
    #[serde(default = "default_hidden")]
    pub hidden: Vec<usize>,
}

fn default_lags() -> usize {
    2
}
fn default_hidden() -> Vec<usize> {
    vec![10, 10]
}

impl Default for StudyModel {
    fn default() -> Self {
        Self {
            lags: default_lags(),
            hidden: default_hidden(),
        }
    }
}

/// A study request; every field has the paper's default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StudySpec {
    /// Noise standard deviations sigma (N).
    pub sigmas: Vec<f64>,
    /// Noise realizations per level.
    pub realizations: usize,
    /// Estimators to compare.
    pub criteria: Vec<Estimator>,
    /// Where each run starts.
    pub start: StudyStart,
    /// Repetitions of the experiment (same reference, independent noise) in each
    /// realization's dataset.
    pub repetitions: usize,
    /// Seed all other seeds derive from.
    pub seed: u64,
    /// The experiment (its `disturbance.sigma` and `seed` are set per run).
    pub simulation: crate::control::simulation::SimulationSpec,
    /// Network architecture.
    pub model: StudyModel,
    /// Optimizer of each run from phi0: a fixed budget of 100 iterations by default. The
    /// stall rule is off here too: IV's `|phi - phi0|` grows steadily over the whole budget
    /// (docs/paper-study.md), so any rule that ends IV runs earlier changes the table
    /// beyond its spread (docs/mathematics.md, the stall rule, has the measured trade-off).
    pub optimizer: LmOptions,
    /// Optimizer of the noiseless fit phi0.
    pub phi0_optimizer: LmOptions,
    /// IV instruments.
    pub instruments: InstrumentSpec,
}

/// The paper's grid: sigma = 0, 0.001, ..., 0.01.
pub fn paper_sigmas() -> Vec<f64> {
    (0..=10).map(|i| i as f64 / 1000.0).collect()
}

impl Default for StudySpec {
    fn default() -> Self {
        Self {
            sigmas: paper_sigmas(),
            realizations: 20,
            criteria: vec![Estimator::Ls, Estimator::Iv],
            start: StudyStart::Phi0,
            repetitions: 1,
            seed: 1,
            simulation: Default::default(),
            model: StudyModel::default(),
            optimizer: LmOptions {
                max_iterations: 100,
                ..LmOptions::default()
            },
            phi0_optimizer: LmOptions {
                max_iterations: 3000,
                ..LmOptions::default()
            },
            instruments: InstrumentSpec::default(),
        }
    }
}

/// Largest number of runs one study may ask for.
pub const MAX_RUNS: usize = 10_000;

/// One planned run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlannedRun {
    /// Index into `sigmas`.
    pub sigma_index: usize,
    /// Noise level, N.
    pub sigma: f64,
    /// Realization number, 0-based.
    pub realization: usize,
    /// Estimator.
    pub criterion: Estimator,
}

/// SplitMix64: decorrelates derived seeds.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl StudySpec {
    /// Names the first field out of range.
    pub fn validate(&self) -> Result<(), (String, String)> {
        let bad = |f: &str, r: String| Err((f.to_string(), r));
        if self.sigmas.is_empty() {
            return bad("/sigmas", "needs at least one noise level".into());
        }
        if let Some(i) = self
            .sigmas
            .iter()
            .position(|s| !(s.is_finite() && *s >= 0.0))
        {
            return bad(
                &format!("/sigmas/{i}"),
                "must be finite and >= 0 (N)".into(),
            );
        }
        if self.realizations == 0 {
            return bad("/realizations", "must be at least 1".into());
        }
        if self.criteria.is_empty() {
            return bad("/criteria", "needs at least one criterion".into());
        }
        if !(1..=MAX_STUDY_REPETITIONS).contains(&self.repetitions) {
            return bad(
                "/repetitions",
                format!("must be 1 ..= {MAX_STUDY_REPETITIONS}"),
            );
        }
        if let Some(i) = self.criteria.iter().position(|c| c.needs_repetitions())
            && self.repetitions < 2
        {
            return bad(
                &format!("/criteria/{i}"),
                format!(
                    "{} needs repetitions of the experiment: set repetitions >= 2",
                    self.criteria[i].as_str()
                ),
            );
        }
        let runs = self.sigmas.len() * self.realizations * self.criteria.len();
        if runs > MAX_RUNS {
            return bad(
                "/realizations",
                format!("{runs} runs; at most {MAX_RUNS} per study"),
            );
        }
        if let Err(InvalidOption {
            field: f,
            reason: r,
        }) = self.optimizer.check()
        {
            return bad(&format!("/optimizer/{f}"), r);
        }
        if let Err(InvalidOption {
            field: f,
            reason: r,
        }) = self.phi0_optimizer.check()
        {
            return bad(&format!("/phi0_optimizer/{f}"), r);
        }
        if self.instruments.kind == crate::train::InstrumentKind::DatasetOutputLags {
            return bad(
                "/instruments/kind",
                "studies use reference_lags or reference_jacobian".into(),
            );
        }
        Ok(())
    }

    /// Every run in a fixed order: sigma, then realization, then criterion.
    pub fn runs(&self) -> Vec<PlannedRun> {
        let mut out = Vec::new();
        for (sigma_index, &sigma) in self.sigmas.iter().enumerate() {
            for realization in 0..self.realizations {
                for &criterion in &self.criteria {
                    out.push(PlannedRun {
                        sigma_index,
                        sigma,
                        realization,
                        criterion,
                    });
                }
            }
        }
        out
    }

    /// Noise seed of one (sigma, realization) dataset; LS and IV share it, as in the paper.
    pub fn noise_seed(&self, sigma_index: usize, realization: usize) -> u64 {
        mix(mix(self.seed ^ 0x5151) ^ ((sigma_index as u64) << 32) ^ realization as u64)
    }

    /// Seed of phi0's Glorot init: the study seed itself (seed 1, the default, reaches a
    /// noiseless rms of 1e-5 N in about 750 iterations).
    pub fn init_seed(&self) -> u64 {
        self.seed
    }

    /// The experiment of one dataset.
    pub fn simulation_for(
        &self,
        sigma: f64,
        seed: u64,
    ) -> crate::control::simulation::SimulationSpec {
        let mut s = self.simulation.clone();
        s.disturbance.sigma = sigma;
        s.seed = seed;
        s
    }

    /// phi0's job: LS on the noiseless dataset `clean_id` from the best of
    /// [`crate::pipeline::plain::PHI0_RESTARTS`] seeds starting at the study's seed.
    pub fn phi0_job(&self, clean_id: &str) -> JobSpec {
        JobSpec {
            criterion: CriterionKind::Ls,
            dataset_id: clean_id.to_string(),
            instruments: None,
            lags: self.model.lags,
            hidden: self.model.hidden.clone(),
            input_transform: None,
            init: InitSpec::Random {
                seed: self.init_seed(),
                restarts: crate::pipeline::plain::PHI0_RESTARTS,
            },
            optimizer: self.phi0_optimizer,
            test_dataset_id: None,
            reference_model: None,
            reference_job_id: None,
            study_run: None,
            init_job_id: None,
            physics: None,
            regularization: None,
            preprocess: None,
            delay: 0,
            validation: None,
            validation_dataset_id: None,
        }
    }

    /// The job of one run: its estimator's criterion and recipe on `dataset_id`, started
    /// where the study says (`phi0` is the phi0 job's start, the model of `phi0_job_id`),
    /// judged on `test_dataset_id` and against phi0.
    pub fn job_for(
        &self,
        run: &PlannedRun,
        phi0: &JobSpec,
        phi0_job_id: &str,
        dataset_id: String,
    ) -> JobSpec {
        let seed = self.init_seed();
        let init = match (self.start, run.criterion) {
            // auto and the physical models start from their own physics start.
            (_, Estimator::Auto | Estimator::PhysicsLs | Estimator::PhysicsIv) => {
                InitSpec::Physics { seed }
            }
            (StudyStart::Random, _) => InitSpec::Random { seed, restarts: 1 },
            (StudyStart::Phi0, _) => InitSpec::Job {
                job_id: phi0_job_id.to_string(),
            },
        };
        let instruments = match run.criterion {
            Estimator::Iv => Some(self.instruments.clone()),
            Estimator::IvCross => Some(InstrumentSpec {
                kind: InstrumentKind::CrossExperiment,
                ..InstrumentSpec::default()
            }),
            _ => None,
        };
        JobSpec {
            criterion: run.criterion.criterion(),
            dataset_id,
            instruments,
            init,
            optimizer: self.optimizer,
            test_dataset_id: Some(phi0.dataset_id.clone()),
            reference_job_id: Some(phi0_job_id.to_string()),
            study_run: Some(StudyRun {
                sigma: run.sigma,
                sigma_index: run.sigma_index,
                realization: run.realization,
            }),
            preprocess: (run.criterion == Estimator::LsAveraged).then_some(Preprocess::Average),
            physics: run.criterion.physics(),
            ..phi0.clone()
        }
    }
}

/// One run's outcome, as the study table and figures show it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Row {
    /// Noise level, N.
    pub sigma: f64,
    /// Realization, 0-based.
    pub realization: usize,
    /// Estimator.
    pub criterion: Estimator,
    /// The job that ran it (None in-process).
    pub job_id: Option<String>,
    /// Job status.
    pub status: String,
    /// W0(3,1) of the trained network.
    pub w0_31: Option<f64>,
    /// `|phi - phi0|`.
    pub parameter_distance: Option<f64>,
    /// `|u0 - F(y0)|`, N.
    pub test_residual_norm: Option<f64>,
    /// Noiseless tracking error with the learned feedforward, m.
    pub tracking_error_norm: Option<f64>,
    /// LM iterations.
    pub iterations: Option<usize>,
    /// Training time, s.
    #[serde(default)]
    pub seconds: Option<f64>,
}

impl Row {
    /// A row from a run and its metrics.
    pub fn new(
        run: &PlannedRun,
        job_id: Option<String>,
        status: &str,
        m: Option<&crate::pipeline::spec::JobMetrics>,
    ) -> Self {
        Self {
            sigma: run.sigma,
            realization: run.realization,
            criterion: run.criterion,
            job_id,
            status: status.to_string(),
            w0_31: m.and_then(|m| m.w0_31),
            parameter_distance: m.and_then(|m| m.parameter_distance),
            test_residual_norm: m.and_then(|m| m.test_residual_norm),
            tracking_error_norm: m.and_then(|m| m.tracking_error_norm),
            iterations: m.map(|m| m.iterations),
            seconds: m.map(|m| m.training_seconds),
        }
    }
}

/// Rows of every run of `spec` whose test residual and tracking error are
/// `value(estimator, sigma)` (synthetic results for tests of tables and figures).
#[cfg(test)]
pub(crate) fn rows_with(spec: &StudySpec, value: impl Fn(Estimator, f64) -> f64) -> Vec<Row> {
    spec.runs()
        .iter()
        .map(|run| Row {
            sigma: run.sigma,
            realization: run.realization,
            criterion: run.criterion,
            job_id: None,
            status: "succeeded".into(),
            w0_31: None,
            parameter_distance: None,
            test_residual_norm: Some(value(run.criterion, run.sigma)),
            tracking_error_norm: Some(value(run.criterion, run.sigma)),
            iterations: Some(3),
            seconds: Some(1.0),
        })
        .collect()
}

/// Mean, standard deviation and median of one metric at one (sigma, criterion).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Noise level, N.
    pub sigma: f64,
    /// Estimator.
    pub criterion: Estimator,
    /// Metric name (a Row field).
    pub metric: String,
    /// Runs with a value.
    pub n: usize,
    /// Mean.
    pub mean: Option<f64>,
    /// Sample standard deviation (n - 1).
    pub std: Option<f64>,
    /// Median.
    pub median: Option<f64>,
}

/// Reads one metric from a row.
pub type MetricReader = fn(&Row) -> Option<f64>;

/// The metrics summarized, with how to read each from a row.
pub const METRICS: [(&str, MetricReader); 6] = [
    ("w0_31", |r| r.w0_31),
    ("parameter_distance", |r| r.parameter_distance),
    ("test_residual_norm", |r| r.test_residual_norm),
    ("tracking_error_norm", |r| r.tracking_error_norm),
    ("iterations", |r| r.iterations.map(|i| i as f64)),
    ("seconds", |r| r.seconds),
];

/// Per (sigma, criterion, metric) statistics over the rows that have a value.
pub fn summarize(spec: &StudySpec, rows: &[Row]) -> Vec<Summary> {
    let mut out = Vec::new();
    for &sigma in &spec.sigmas {
        for &criterion in &spec.criteria {
            for (name, get) in METRICS {
                let mut v: Vec<f64> = rows
                    .iter()
                    .filter(|r| r.sigma == sigma && r.criterion == criterion)
                    .filter_map(get)
                    .collect();
                v.sort_by(f64::total_cmp);
                let n = v.len();
                let mean = (n > 0).then(|| v.iter().sum::<f64>() / n as f64);
                let std = mean.filter(|_| n > 1).map(|m| {
                    (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
                });
                let median = (n > 0).then(|| {
                    if n % 2 == 1 {
                        v[n / 2]
                    } else {
                        0.5 * (v[n / 2 - 1] + v[n / 2])
                    }
                });
                out.push(Summary {
                    sigma,
                    criterion,
                    metric: name.to_string(),
                    n,
                    mean,
                    std,
                    median,
                });
            }
        }
    }
    out
}

/// The rows as CSV (header row, one line per run).
pub fn rows_csv(rows: &[Row]) -> String {
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record([
        "sigma",
        "realization",
        "criterion",
        "status",
        "w0_31",
        "parameter_distance",
        "test_residual_norm",
        "tracking_error_norm",
        "iterations",
        "seconds",
    ])
    .expect("in-memory write");
    let f = |v: Option<f64>| v.map(|x| format!("{x:e}")).unwrap_or_default();
    for r in rows {
        w.write_record([
            r.sigma.to_string(),
            r.realization.to_string(),
            r.criterion.as_str().to_string(),
            r.status.clone(),
            f(r.w0_31),
            f(r.parameter_distance),
            f(r.test_residual_norm),
            f(r.tracking_error_norm),
            r.iterations.map(|i| i.to_string()).unwrap_or_default(),
            f(r.seconds),
        ])
        .expect("in-memory write");
    }
    String::from_utf8(w.into_inner().expect("flush")).expect("utf-8")
}

/// The summaries as a Markdown table: one line per (sigma, criterion), mean ± std of each
/// metric.
pub fn summary_markdown(spec: &StudySpec, summaries: &[Summary]) -> String {
    let mut s = String::from(
        "| sigma [N] | criterion | n | W0(3,1) | ‖φ−φ0‖ | test residual [N] | tracking error [m] | iterations | seconds |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- |\n",
    );
    let cell = |m: &Summary| match (m.mean, m.std) {
        (Some(a), Some(b)) => format!("{a:.4e} ± {b:.1e}"),
        (Some(a), None) => format!("{a:.4e}"),
        _ => "–".into(),
    };
    for &sigma in &spec.sigmas {
        for &c in &spec.criteria {
            let get = |name: &str| {
                summaries
                    .iter()
                    .find(|m| m.sigma == sigma && m.criterion == c && m.metric == name)
                    .expect("summary exists")
            };
            let it = get("iterations");
            let secs = get("seconds");
            s.push_str(&format!(
                "| {sigma} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
                c.as_str(),
                get("w0_31").n,
                cell(get("w0_31")),
                cell(get("parameter_distance")),
                cell(get("test_residual_norm")),
                cell(get("tracking_error_norm")),
                it.mean.map_or("–".into(), |m| format!("{m:.0}")),
                secs.mean.map_or("–".into(), |m| format!("{m:.2}")),
            ));
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plan_covers_the_grid_and_seeds_are_distinct() {
        let spec = StudySpec::default();
        let runs = spec.runs();
        assert_eq!(runs.len(), 11 * 20 * 2);
        let mut seeds: Vec<u64> = (0..11)
            .flat_map(|s| (0..20).map(move |r| (s, r)))
            .map(|(s, r)| spec.noise_seed(s, r))
            .collect();
        seeds.sort();
        seeds.dedup();
        assert_eq!(seeds.len(), 220);
        assert_eq!(spec.noise_seed(3, 4), StudySpec::default().noise_seed(3, 4));
    }

    #[test]
    fn each_estimator_becomes_its_job_and_reads_back_from_it() {
        let mut spec = StudySpec {
            criteria: Estimator::ALL.to_vec(),
            repetitions: 2,
            sigmas: vec![0.005],
            realizations: 1,
            ..Default::default()
        };
        assert!(spec.validate().is_ok());
        let phi0 = spec.phi0_job("ds_clean");
        for start in [StudyStart::Phi0, StudyStart::Random] {
            spec.start = start;
            for run in spec.runs() {
                let job = spec.job_for(&run, &phi0, "job_phi0", "ds_run".into());
                assert_eq!(Estimator::of(&job), run.criterion);
                assert_eq!(job.criterion, run.criterion.criterion());
                assert_eq!(job.test_dataset_id.as_deref(), Some("ds_clean"));
                assert_eq!(job.reference_job_id.as_deref(), Some("job_phi0"));
                let physics = matches!(run.criterion, Estimator::PhysicsLs | Estimator::PhysicsIv);
                assert_eq!(job.physics.is_some(), physics, "{run:?}");
                assert!(!job.physics.as_ref().is_some_and(|p| p.network));
                let want = match (start, run.criterion) {
                    (_, Estimator::Auto | Estimator::PhysicsLs | Estimator::PhysicsIv) => {
                        InitSpec::Physics { seed: 1 }
                    }
                    (StudyStart::Random, _) => InitSpec::Random {
                        seed: 1,
                        restarts: 1,
                    },
                    (StudyStart::Phi0, _) => InitSpec::Job {
                        job_id: "job_phi0".into(),
                    },
                };
                assert_eq!(job.init, want, "{run:?}");
            }
        }
        spec.repetitions = 0;
        assert_eq!(spec.validate().unwrap_err().0, "/repetitions");
    }

    #[test]
    fn summary_statistics_are_right() {
        let spec = StudySpec {
            sigmas: vec![0.1],
            realizations: 4,
            criteria: vec![Estimator::Ls],
            ..Default::default()
        };
        let rows: Vec<Row> = [1.0, 2.0, 4.0, 9.0]
            .iter()
            .enumerate()
            .map(|(i, &v)| Row {
                sigma: 0.1,
                realization: i,
                criterion: Estimator::Ls,
                job_id: None,
                status: "succeeded".into(),
                w0_31: Some(v),
                parameter_distance: None,
                test_residual_norm: None,
                tracking_error_norm: None,
                iterations: Some(10),
                seconds: Some(0.5),
            })
            .collect();
        let s = summarize(&spec, &rows);
        let w = s.iter().find(|m| m.metric == "w0_31").unwrap();
        assert_eq!(w.n, 4);
        assert_eq!(w.mean, Some(4.0));
        assert_eq!(w.median, Some(3.0));
        assert!((w.std.unwrap() - (38.0f64 / 3.0).sqrt()).abs() < 1e-12);
        let p = s.iter().find(|m| m.metric == "parameter_distance").unwrap();
        assert_eq!((p.n, p.mean), (0, None));
        let md = summary_markdown(&spec, &s);
        assert!(md.contains("| 0.1 | ls | 4 | 4.0000e0"));
        assert_eq!(rows_csv(&rows).lines().count(), 5);
    }
}
