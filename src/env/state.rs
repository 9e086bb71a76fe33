//! The per-environment GPU-shared structs: what changes every step ([`EnvState`]), what is
//! drawn once per episode ([`EpisodeParams`]) and what a step reports ([`StepInfo`]).
//!
//! Each is `#[repr(C)]`, `Pod`, built from `f32`/`u32` scalars and arrays of them only, and
//! declared through [`crate::gpu_shared!`], so its WGSL declaration is generated from it
//! (`shaders/shared.wgsl`) with the same size and offsets (arrays of scalars have a 4-byte
//! stride in storage buffers).

use crate::limits::CMD_BUF_LEN;
use bytemuck::{Pod, Zeroable};

crate::gpu_shared! {
    /// Dynamic state of one environment.
    #[repr(C)]
    #[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
    pub struct EnvState {
        /// Tracker position p, world frame, m.
        pub p: [f32; 3],
        /// Tracker velocity v, world frame, m/s.
        pub v: [f32; 3],
        /// Attitude as a unit quaternion `[w, x, y, z]` (body to world).
        pub q: [f32; 4],
        /// Total thrust f, N.
        pub thrust: f32,
        /// Steps taken in this episode.
        pub step: u32,
        /// Episode counter of this environment (part of every RNG key).
        pub episode: u32,
        /// Sum of rewards so far in this episode.
        pub ep_return: f32,
        /// Sum of |e| so far in this episode, m.
        pub ep_err_sum: f32,
        /// Past commands `[w_x, w_y, w_z, lambda]` (rad/s, N/s), newest first:
        /// `cmd_hist[4 j .. 4 j + 4]` is u(k - 1 - j).
        pub cmd_hist: [f32; 4 * CMD_BUF_LEN],
        /// Slot of the oldest entry in this environment's observation-history ring.
        pub hist_head: u32,
        /// Actual body rate w_s of the validation model, rad/s (zero in the other models).
        pub w_s: [f32; 3],
        /// The thrust low-passed for the observation's washout (`SimParams::thrust_washout_gain`),
        /// N; equal to the thrust at the start of an episode.
        pub thrust_lp: f32,
        /// With `observe_filter`: the filter's estimate `[d, d', b]` of each world axis
        /// ([`crate::env::filter`]), m, m/s, m/s^2; `kf[3 i .. 3 i + 3]` is axis i.
        pub kf: [f32; 9],
        /// With `observe_filter`: the own acceleration at the nominal mass at the filter's
        /// last update, world frame, m/s^2.
        pub kf_acc: [f32; 3],
        /// With a filter prior: the estimate's covariance after the last update (the same for
        /// the three axes), `[dd, dd', db, d'd', d'b, bb]`.
        pub kf_p: [f32; 6],
    }
}

impl EnvState {
    /// The start of an episode: position `p`, velocity `v`, attitude `q`, thrust `thrust`;
    /// no past commands (they hold), empty counters and return, the thrust filter at `thrust`,
    /// the relative-position filter empty (`filter::filter_start` fills it from a reading).
    pub fn start(p: [f32; 3], v: [f32; 3], q: [f32; 4], thrust: f32, episode: u32) -> Self {
        EnvState {
            p,
            v,
            q,
            thrust,
            step: 0,
            episode,
            ep_return: 0.0,
            ep_err_sum: 0.0,
            cmd_hist: [0.0; 4 * CMD_BUF_LEN],
            hist_head: 0,
            w_s: [0.0; 3],
            thrust_lp: thrust,
            kf: [0.0; 9],
            kf_acc: [0.0; 3],
            kf_p: [0.0; 6],
        }
    }
}

crate::gpu_shared! {
    /// What is drawn once per episode: the domain randomisation and the target trajectory.
    #[repr(C)]
    #[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
    pub struct EpisodeParams {
        /// Gain alpha: the mass is alpha m0.
        pub alpha: f32,
        /// Control delay delta, s.
        pub delay: f32,
        /// Trajectory family, see [`crate::env::params::family`].
        pub family: u32,
        /// Time the target stops, s (ignored when `stop_duration` is 0).
        pub stop_start: f32,
        /// How long the target stops, s (0: no stop).
        pub stop_duration: f32,
        /// Target position at t = 0, m.
        pub target_p0: [f32; 3],
        /// Sinusoid amplitudes A, m.
        pub amplitude: [f32; 3],
        /// Sinusoid frequencies f, Hz.
        pub frequency: [f32; 3],
        /// Sinusoid phases phi, rad.
        pub phase: [f32; 3],
        /// Ramp velocity, m/s.
        pub ramp_velocity: [f32; 3],
    }
}

/// Flag bits of [`StepInfo::flags`].
pub mod flags {
    /// The episode ended by a terminal event (collision or lost target): no bootstrap.
    pub const TERMINATED: u32 = 1;
    /// The episode hit the time limit: bootstrap from the final observation.
    pub const TRUNCATED: u32 = 2;
    /// |y| < y_m.
    pub const COLLISION: u32 = 4;
    /// |y| > lost distance.
    pub const LOST: u32 = 8;
}

crate::gpu_shared! {
    /// Per-environment scalars one step reports, reward broken down by term.
    #[repr(C)]
    #[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
    pub struct StepInfo {
        /// Reward r(k), eq. 11.
        pub reward: f32,
        /// Tracking term r_e, eq. 7.
        pub r_e: f32,
        /// Velocity penalty r_v, eq. 9 (before the weight k_v).
        pub r_v: f32,
        /// Effort penalty r_u, eq. 10 (before the weight k_u).
        pub r_u: f32,
        /// Tracking error |e|, m (noise-free).
        pub track_err: f32,
        /// Relative distance |y|, m.
        pub dist: f32,
        /// [`flags`] bits.
        pub flags: u32,
        /// Length of the episode that just ended (0 when none ended).
        pub ep_len: u32,
        /// Return of the episode that just ended.
        pub ep_return: f32,
        /// Mean |e| of the episode that just ended, m.
        pub ep_mean_err: f32,
        /// Padding to 48 bytes.
        pub _pad: [u32; 2],
    }
}

impl StepInfo {
    /// Ended by a terminal event.
    pub fn terminated(&self) -> bool {
        self.flags & flags::TERMINATED != 0
    }
    /// Ended by the time limit.
    pub fn truncated(&self) -> bool {
        self.flags & flags::TRUNCATED != 0
    }
    /// Ended either way (the environment was reset in this step).
    pub fn done(&self) -> bool {
        self.flags & (flags::TERMINATED | flags::TRUNCATED) != 0
    }
}

const _: () = assert!(std::mem::size_of::<EpisodeParams>() == 80);
const _: () = assert!(std::mem::size_of::<StepInfo>() == 48);
