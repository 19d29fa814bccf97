//! Training: the LS and IV criteria, instruments, Levenberg–Marquardt, and the metrics a
//! finished job reports.

pub mod criteria;
pub mod lm;
pub mod metrics;
pub mod physics;

use serde::{Deserialize, Serialize};

pub use criteria::{
    Criterion, CriterionError, InstrumentKind, InstrumentSource, Instruments, Objective,
};
pub use lm::{
    LeastSquares, Linearization, LmOptions, LmReport, LmState, Progress, Termination,
    levenberg_marquardt, minimize,
};

/// LS or IV.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CriterionKind {
    /// Least squares (paper's eq. 10).
    Ls,
    /// Instrumental variables (paper's eq. 20).
    Iv,
}

impl CriterionKind {
    /// `"ls"` or `"iv"`.
    pub fn as_str(self) -> &'static str {
        match self {
            CriterionKind::Ls => "ls",
            CriterionKind::Iv => "iv",
        }
    }

    /// Parses `"ls"` or `"iv"`.
    pub fn parse(s: &str) -> Option<Self> {
        [CriterionKind::Ls, CriterionKind::Iv]
            .into_iter()
            .find(|c| c.as_str() == s)
    }
}
