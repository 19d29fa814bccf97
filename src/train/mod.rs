//! Training: the LS and IV criteria, instruments, Levenberg–Marquardt, and the metrics a
//! finished job reports.

pub mod correlate;
pub mod criteria;
pub mod joint;
pub mod lm;
pub mod metrics;
pub mod normal;

use serde::{Deserialize, Serialize};

pub use criteria::{
    Criterion, CriterionError, InstrumentKind, InstrumentSource, Instruments, Objective,
};
pub use lm::{
    CheckedOptions, InvalidOption, LeastSquares, Linearization, LmOptions, LmReport, LmStart,
    LmState, Progress, Termination,
};

/// LS, IV, or the automatic recipe.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CriterionKind {
    /// Least squares (paper's eq. (9), docs/mathematics.md#ls).
    Ls,
    /// Instrumental variables (paper's eq. (16)–(17), docs/mathematics.md#iv).
    Iv,
    /// The recommended recipe for the data given (docs/estimators.md, section 5): a
    /// physics-guided model, theta in closed form, then LS with the orthogonal penalty
    /// and a ridge.
    Auto,
}

impl CriterionKind {
    /// `"ls"`, `"iv"` or `"auto"`.
    pub fn as_str(self) -> &'static str {
        match self {
            CriterionKind::Ls => "ls",
            CriterionKind::Iv => "iv",
            CriterionKind::Auto => "auto",
        }
    }

    /// Parses `"ls"`, `"iv"` or `"auto"`.
    pub fn parse(s: &str) -> Option<Self> {
        [CriterionKind::Ls, CriterionKind::Iv, CriterionKind::Auto]
            .into_iter()
            .find(|c| c.as_str() == s)
    }
}
