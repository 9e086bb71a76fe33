//! The integration tests, linked into one binary (one link instead of one per file, and one
//! process whose threads share the slow tests): each module tests one part of mavtrack.
//! `cargo test --release --test integration <module>::` runs one module's tests.

mod common;

mod batch;
mod cli_errors;
mod config;
mod crash_safety;
mod dynamics;
mod ensemble;
mod export;
mod filter;
mod gpu_layout;
mod gpu_learner;
mod gpu_parity;
mod gradients;
mod lqg_reference;
mod observe;
mod policy_file;
mod replay;
mod reward;
mod rollout;
mod shipped_policy;
mod suite;
mod train;
mod validation_lqg;
