//! Neural-network pieces for the learner: a hand-written MLP on `gemm`, and Adam.

pub mod adam;
pub mod linalg;
pub mod mlp;

pub use adam::Adam;
pub use mlp::{Activations, Mlp, LAYER_NORM_EPS};
