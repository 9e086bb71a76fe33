//! mavtrack: robust target tracking for micro aerial vehicles with deep RL.
//!
//! A reproduction of Dionigi et al., "Exploring Deep Reinforcement Learning for Robust Target
//! Tracking using Micro Aerial Vehicles" (ICAR 2023). See `docs/ARCHITECTURE.md` for the map.

#![warn(missing_docs)]

pub mod bench;
pub mod config;
pub mod control;
pub mod env;
pub mod eval;
pub mod export;
pub mod gpu;
pub mod limits;
pub mod math;
pub mod memory;
pub mod nn;
pub mod par;
pub mod plot;
pub mod progress;
pub mod rng;
pub mod rollout;
pub mod rundir;
pub mod sac;
pub mod store;
pub mod train;
pub mod wgsl;
