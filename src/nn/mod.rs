//! The feedforward model: forward pass, analytic Jacobian, and its JSON document.

mod batch;
pub mod document;
mod gram;
pub mod network;
pub mod physics;

pub use batch::BatchWorkspace;
pub use document::{FORMAT_V1, FORMAT_V2, LayerDocument, ModelDocument};
pub use gram::GramAccumulator;
pub use network::{Activation, InputTransform, LayerShape, ModelError, Network, Workspace};
pub use physics::{BasisFn, Physics, PhysicsDocument};
