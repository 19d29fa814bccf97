//! Discrete-time systems: transfer functions, the paper's plant, the trajectory planner
//! and the closed loop. No HTTP, no storage.

pub mod closed_loop;
pub mod controller;
mod field_error;
pub mod plant;
pub mod preset;
pub mod reference;
pub mod simulation;
pub mod tf;

pub use closed_loop::{ClosedLoop, LoopError, LoopSignals, paper_disturbance};
pub use controller::{Controller, ControllerSpec, paper_controller};
pub use plant::{PlantParams, Ripple, StribeckPlant};
pub use tf::{TfError, TransferFunction};
