//! The feedforward model: forward pass, analytic Jacobian, and its JSON document.

mod batch;
pub mod document;
pub mod network;

pub use batch::BatchWorkspace;
pub use document::{FORMAT_V1, LayerDocument, ModelDocument};
pub use network::{Activation, InputTransform, LayerShape, ModelError, Network, Workspace};
