//! The asymmetric SAC learner: policy head, replay buffer, the update, checkpoints and the
//! exported policy file.

pub mod agent;
pub mod checkpoint;
pub mod policy;
pub mod replay;
pub mod squash;

pub use agent::{Sac, UpdateStats};
pub use replay::{Batch, ReplayBuffer};
