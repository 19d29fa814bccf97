//! Discrete-time systems: transfer functions, the paper's plant, the trajectory planner
//! and the closed loop. No HTTP, no storage.

pub mod closed_loop;
pub mod plant;
pub mod reference;
pub mod simulation;
pub mod tf;

pub use closed_loop::{ClosedLoop, LoopError, LoopSignals, paper_controller, paper_disturbance};
pub use plant::{PlantParams, StribeckPlant};
pub use tf::{TfError, TransferFunction};
