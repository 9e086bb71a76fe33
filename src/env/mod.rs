//! The tracking environment: the CPU reference kernel and the batched API.
//!
//! Files follow the order of one step: [`dynamics`] (eqs. 1-3),
//! [`target`],
//! [`observe`] (eqs. 4-6, 9), [`filter`] (the tracker's estimate of the relative velocity and
//! acceleration), [`reward`] (eqs. 7-11), [`kernel`] (reset, step, auto-reset)
//! and [`batch`] (many environments at once).

pub mod batch;
pub mod dynamics;
pub mod filter;
pub mod kernel;
pub mod observe;
pub mod params;
pub mod reward;
pub mod state;
pub mod target;

pub use batch::{BatchedEnv, CpuEnv, EnvError, EnvSnapshot, StepOut, ACT_DIM};
pub use observe::CRITIC_OBS_DIM;
pub use params::SimParams;
pub use state::{flags, EnvState, EpisodeParams, StepInfo};
