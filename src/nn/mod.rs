//! The feedforward model: forward pass, analytic Jacobian, and its JSON document.

pub mod basis;
mod batch;
pub mod document;
mod error;
mod gram;
pub mod network;

pub use basis::{BasisFn, Physics, PhysicsDocument};
pub use batch::BatchWorkspace;
pub use document::{FORMAT_V1, FORMAT_V2, LayerDocument, ModelDocument};
pub use error::ModelError;
pub use gram::GramAccumulator;
pub use network::{Activation, InputTransform, LayerShape, Network, Workspace};
