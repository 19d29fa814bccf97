//! Training: the LS and IV criteria, instruments, Levenberg–Marquardt, and the metrics a
//! finished job reports.

pub mod criteria;
pub mod lm;
pub mod metrics;

pub use criteria::{
    Criterion, CriterionError, InstrumentKind, InstrumentSource, Instruments, Objective,
};
pub use lm::{
    LeastSquares, LmOptions, LmReport, LmState, Progress, Termination, levenberg_marquardt,
    minimize,
};
