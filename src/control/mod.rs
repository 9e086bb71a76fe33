//! Model-based control: Riccati solvers and the feedback-linearisation + LQG baseline.

pub mod lqg;
pub mod riccati;

pub use lqg::{Lqg, LqgDesign};
