//! Discrete-time systems: transfer functions, the paper's plant, the trajectory planner
//! and the closed loop. No HTTP, no storage.

pub mod closed_loop;
pub mod controller;
pub mod plant;
pub mod preset;
pub mod reference;
pub mod simulation;
pub mod tf;

pub use closed_loop::{ClosedLoop, LoopError, LoopSignals, paper_controller, paper_disturbance};
pub use controller::{Controller, ControllerSpec};
pub use plant::{PlantParams, Ripple, StribeckPlant};
pub use tf::{TfError, TransferFunction};
