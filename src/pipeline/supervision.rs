//! What a training run asks of its caller (the job worker, or the in-process study): where
//! to resume, and what to do after each iteration.

use std::ops::ControlFlow;

use crate::nn::Network;
use crate::train::{LmState, Progress};

/// What a training run asks of its caller: where to resume, and what to do after each
/// iteration (report progress, save checkpoints, stop).
pub trait Supervision {
    /// Called once with the network training starts from (after a physics start or the
    /// restarts' choice): a saved optimizer state to resume from, when one fits it.
    fn start(&mut self, start: &Network) -> Option<LmState>;
    /// Called after every iteration; `Break` stops the run.
    fn after_iteration(&mut self, p: &Progress, st: &LmState) -> ControlFlow<()>;
}

/// Supervision that never resumes and never stops a run (the in-process study).
pub struct Unsupervised;

impl Supervision for Unsupervised {
    fn start(&mut self, _: &Network) -> Option<LmState> {
        None
    }
    fn after_iteration(&mut self, _: &Progress, _: &LmState) -> ControlFlow<()> {
        ControlFlow::Continue(())
    }
}
