//! `SimParams`: the constants every environment of a batch shares (one uniform buffer on the
//! GPU), derived once from the validated [`Config`].

use super::filter::steady_state_gain;
use super::observe::own_state_dim;
use crate::config::{Config, ModelVariant, PeriodDraw, ThrustRateMapping};
use bytemuck::{Pod, Zeroable};

crate::gpu_shared! {
    /// Shared simulation constants, in SI units, `f32` as the kernels use them.
    ///
    /// Scalars only (no arrays), so the layout is the same in a WGSL uniform buffer; the size is
    /// a multiple of 16 bytes. Its WGSL declaration is generated from it (`shaders/shared.wgsl`).
    #[repr(C)]
    #[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
    pub struct SimParams {
        /// Gravity g, m/s^2.
        pub gravity: f32,
        /// Nominal mass m0, kg.
        pub nominal_mass: f32,
        /// Sampling time t_s, s.
        pub ts: f32,
        /// RK4 sub-steps per constant-input segment.
        pub substeps: u32,
        /// Thrust limits, N.
        pub thrust_min: f32,
        /// Thrust limits, N.
        pub thrust_max: f32,
        /// Thrust at reset, N.
        pub initial_thrust: f32,
        /// Body-rate saturation, rad/s.
        pub max_body_rate: f32,
        /// Thrust-rate saturation, N/s.
        pub max_thrust_rate: f32,
        /// 0: paper model, 1: authors' model, 2: validation model (see [`ModelVariant`]).
        pub model: u32,
        /// Set point y_r, m.
        pub set_point_x: f32,
        /// Set point y_r, m.
        pub set_point_y: f32,
        /// Set point y_r, m.
        pub set_point_z: f32,
        /// Keep-out radius y_m, m.
        pub min_distance: f32,
        /// Lost-target distance, m.
        pub lost_distance: f32,
        /// History length H.
        pub history_len: u32,
        /// Measurement noise std, m.
        pub noise_std: f32,
        /// Spawn noise std, m.
        pub spawn_std: f32,
        /// Probability of the far spawn per episode.
        pub far_spawn_fraction: f32,
        /// Far spawn noise std, m.
        pub far_spawn_std: f32,
        /// Tracker start box half-width, m.
        pub spawn_box: f32,
        /// Start yaw range, rad.
        pub yaw_min: f32,
        /// Start yaw range, rad.
        pub yaw_max: f32,
        /// Steps per episode (time limit).
        pub max_steps: u32,
        /// Reward exponent beta.
        pub beta: f32,
        /// Velocity penalty weight.
        pub k_v: f32,
        /// Effort penalty weight.
        pub k_u: f32,
        /// Collision penalty c.
        pub collision_penalty: f32,
        /// Lost-target penalty.
        pub lost_penalty: f32,
        /// Alpha range.
        pub alpha_min: f32,
        /// Alpha range.
        pub alpha_max: f32,
        /// Delay range, s.
        pub delay_min: f32,
        /// Delay range, s.
        pub delay_max: f32,
        /// Probability that an episode draws alpha and delay from the inner box.
        pub inner_fraction: f32,
        /// Inner box's alpha range.
        pub inner_alpha_min: f32,
        /// Inner box's alpha range.
        pub inner_alpha_max: f32,
        /// Inner box's delay range, s.
        pub inner_delay_min: f32,
        /// Inner box's delay range, s.
        pub inner_delay_max: f32,
        /// Cumulative family probability: fixed.
        pub cdf_fixed: f32,
        /// Cumulative family probability: fixed + sinusoid.
        pub cdf_sinusoid: f32,
        /// Sinusoid amplitude range x, y, m.
        pub amp_xy_min: f32,
        /// Sinusoid amplitude range x, y, m.
        pub amp_xy_max: f32,
        /// Sinusoid amplitude range z, m.
        pub amp_z_min: f32,
        /// Sinusoid amplitude range z, m.
        pub amp_z_max: f32,
        /// Range of k in f = 1 / (A k).
        pub k_min: f32,
        /// Range of k in f = 1 / (A k).
        pub k_max: f32,
        /// Phase range, rad.
        pub phase_min: f32,
        /// Phase range, rad.
        pub phase_max: f32,
        /// Ramp speed range, m/s.
        pub ramp_speed_min: f32,
        /// Ramp speed range, m/s.
        pub ramp_speed_max: f32,
        /// Probability of a stop per episode.
        pub stop_probability: f32,
        /// Stop duration, s.
        pub stop_duration: f32,
        /// Run seed.
        pub seed: u32,
        /// Validation model: inertia J, kg m^2.
        pub inertia_x: f32,
        /// Validation model: inertia J, kg m^2.
        pub inertia_y: f32,
        /// Validation model: inertia J, kg m^2.
        pub inertia_z: f32,
        /// Validation model: rate-loop gain k_w.
        pub rate_gain: f32,
        /// Validation model: RK4 sub-steps per segment.
        pub validation_substeps: u32,
        /// 1: a lost target terminates the episode with -lost_penalty; 0: it truncates it
        /// (bootstrapped, the shaped reward as usual).
        pub lost_terminal: u32,
        /// 1: the actor observation ends with [`COMMAND_OBS_DIM`] command-state values
        /// (thrust, last command; `task.observe_command`), 0: the error history alone.
        pub observe_command: u32,
        /// Gain g of the observed thrust's low-pass filter, f_lp <- f_lp + g (f - f_lp) once per
        /// step: `1 - exp(-t_s / tau)` for `task.thrust_washout = tau`; 0: the thrust is observed
        /// as it is (no washout), or not at all (`observe_command` 0).
        pub thrust_washout_gain: f32,
        /// How the thrust-rate action maps to N/s: a [`thrust_rate_mapping`] code
        /// (`task.thrust_rate_mapping`).
        pub thrust_rate_mapping: u32,
        /// How k is drawn from [k_min, k_max]: a [`period_draw`] code (`target.period_draw`).
        pub period_draw: u32,
        /// Norm the actor's error readings are clipped to, m (`task.error_clip`; 0: no clip).
        pub error_clip: f32,
        /// 1: the command state is preceded by [`ATTITUDE_OBS_DIM`] values, the world's up axis
        /// in the body frame R^T e3 (`task.observe_attitude`; only with `observe_command`).
        pub observe_attitude: u32,
        /// 1: the attitude is followed by [`crate::env::filter::FILTER_OBS_DIM`] values, the relative velocity and
        /// acceleration the filter estimates (`task.observe_filter`; only with
        /// `observe_attitude`).
        pub observe_filter: u32,
        /// The filter's steady-state gain on the relative position (`filter::steady_state_gain`).
        pub filter_gain_d: f32,
        /// Its gain on the relative velocity, 1/s.
        pub filter_gain_v: f32,
        /// Its gain on the unexplained relative acceleration, 1/s^2.
        pub filter_gain_b: f32,
        /// With a prior (`task.filter_prior`), the filter's covariance model: the variance of
        /// the jerk held over a step, m^2/s^6 (`task.filter_jerk_std`^2).
        pub filter_jerk_var: f32,
        /// The measurement variance per axis, m^2 (`task.noise_std`^2).
        pub filter_meas_var: f32,
        /// The prior variance of the relative velocity at the first reading, m^2/s^2; 0: no
        /// prior, the steady-state gains from the first reading on.
        pub filter_prior_v: f32,
        /// The prior variance of the unexplained relative acceleration, m^2/s^4.
        pub filter_prior_b: f32,
        /// Padding to a multiple of 16 bytes.
        pub pad0: u32,
        /// Padding.
        pub pad1: u32,
        /// Padding.
        pub pad2: u32,
    }
}

/// The per-step gain of a first-order low-pass filter with time constant `tau` s sampled
/// every `ts` s (exact for a constant input over the step); 0 for `tau = 0` (no filter).
pub fn washout_gain(tau: f64, ts: f64) -> f32 {
    if tau > 0.0 {
        (1.0 - (-ts / tau).exp()) as f32
    } else {
        0.0
    }
}

/// Codes of `SimParams::thrust_rate_mapping` (`task.thrust_rate_mapping`).
pub mod thrust_rate_mapping {
    /// lambda = a lambda_max.
    pub const ABSOLUTE: u32 = 0;
    /// lambda = a lambda_max max(f / (m0 g), 1), saturated at lambda_max.
    pub const RELATIVE_ABOVE_HOVER: u32 = 1;
}

/// Codes of `SimParams::period_draw` (`target.period_draw`).
pub mod period_draw {
    /// k = k_min + u (k_max - k_min).
    pub const UNIFORM: u32 = 0;
    /// k = k_min exp(u ln(k_max / k_min)).
    pub const LOG_UNIFORM: u32 = 1;
}

/// Trajectory family codes stored in [`crate::env::EpisodeParams::family`].
pub mod family {
    /// Fixed point.
    pub const FIXED: u32 = 0;
    /// Sinusoid per axis.
    pub const SINUSOID: u32 = 1;
    /// Straight line at constant velocity.
    pub const RAMP: u32 = 2;
}

impl SimParams {
    /// Derive the kernel constants from a validated config.
    pub fn from_config(c: &Config) -> Self {
        let w = &c.target.weights;
        let total = w.fixed + w.sinusoid + w.ramp;
        let f = |x: f64| x as f32;
        let t = &c.task;
        let filter = t.observe_command && t.observe_attitude && t.observe_filter;
        // Validated: a positive jerk and measurement noise have a stabilising gain.
        let gain = if filter {
            steady_state_gain(c.dynamics.sampling_time, t.filter_jerk_std, t.noise_std)
                .expect("a validated config has a steady-state filter gain")
        } else {
            [0.0; 3]
        };
        SimParams {
            gravity: f(c.dynamics.gravity),
            nominal_mass: f(c.dynamics.nominal_mass),
            ts: f(c.dynamics.sampling_time),
            substeps: c.dynamics.substeps,
            thrust_min: f(c.dynamics.thrust_min),
            thrust_max: f(c.dynamics.thrust_max),
            initial_thrust: f(c.dynamics.initial_thrust),
            max_body_rate: f(c.dynamics.max_body_rate),
            max_thrust_rate: f(c.dynamics.max_thrust_rate),
            model: match c.dynamics.model {
                ModelVariant::Paper => 0,
                ModelVariant::Authors => 1,
                ModelVariant::Validation => 2,
            },
            set_point_x: f(c.task.set_point[0]),
            set_point_y: f(c.task.set_point[1]),
            set_point_z: f(c.task.set_point[2]),
            min_distance: f(c.task.min_distance),
            lost_distance: f(c.task.lost_distance),
            history_len: c.task.history_len,
            noise_std: f(c.task.noise_std),
            spawn_std: f(c.task.spawn_std),
            far_spawn_fraction: f(c.task.far_spawn_fraction),
            far_spawn_std: f(c.task.far_spawn_std),
            spawn_box: f(c.task.spawn_box),
            yaw_min: f(c.task.initial_yaw[0]),
            yaw_max: f(c.task.initial_yaw[1]),
            max_steps: c.max_episode_steps(),
            beta: f(c.reward.beta),
            k_v: f(c.reward.k_v),
            k_u: f(c.reward.k_u),
            collision_penalty: f(c.reward.collision_penalty),
            lost_penalty: f(c.reward.lost_penalty),
            alpha_min: f(c.domain.alpha[0]),
            alpha_max: f(c.domain.alpha[1]),
            delay_min: f(c.domain.delay[0]),
            delay_max: f(c.domain.delay[1]),
            inner_fraction: f(c.domain.inner_fraction),
            inner_alpha_min: f(c.domain.inner_alpha[0]),
            inner_alpha_max: f(c.domain.inner_alpha[1]),
            inner_delay_min: f(c.domain.inner_delay[0]),
            inner_delay_max: f(c.domain.inner_delay[1]),
            cdf_fixed: f(w.fixed / total),
            cdf_sinusoid: f((w.fixed + w.sinusoid) / total),
            amp_xy_min: f(c.target.amplitude_xy[0]),
            amp_xy_max: f(c.target.amplitude_xy[1]),
            amp_z_min: f(c.target.amplitude_z[0]),
            amp_z_max: f(c.target.amplitude_z[1]),
            k_min: f(c.target.period_factor[0]),
            k_max: f(c.target.period_factor[1]),
            phase_min: f(c.target.phase[0]),
            phase_max: f(c.target.phase[1]),
            ramp_speed_min: f(c.target.ramp_speed[0]),
            ramp_speed_max: f(c.target.ramp_speed[1]),
            stop_probability: f(c.target.stop_probability),
            stop_duration: f(c.target.stop_duration),
            seed: c.seed,
            inertia_x: f(c.dynamics.inertia[0]),
            inertia_y: f(c.dynamics.inertia[1]),
            inertia_z: f(c.dynamics.inertia[2]),
            rate_gain: f(c.dynamics.rate_gain),
            validation_substeps: c.dynamics.validation_substeps,
            lost_terminal: u32::from(c.task.lost_terminal),
            observe_command: u32::from(c.task.observe_command),
            // No observed thrust, no filter: the paper's layout has the gain 0 whatever the key.
            thrust_washout_gain: if c.task.observe_command {
                washout_gain(c.task.thrust_washout, c.dynamics.sampling_time)
            } else {
                0.0
            },
            thrust_rate_mapping: match c.task.thrust_rate_mapping {
                ThrustRateMapping::Absolute => thrust_rate_mapping::ABSOLUTE,
                ThrustRateMapping::RelativeAboveHover => thrust_rate_mapping::RELATIVE_ABOVE_HOVER,
            },
            period_draw: match c.target.period_draw {
                PeriodDraw::Uniform => period_draw::UNIFORM,
                PeriodDraw::LogUniform => period_draw::LOG_UNIFORM,
            },
            error_clip: f(c.task.error_clip),
            observe_attitude: u32::from(c.task.observe_command && c.task.observe_attitude),
            observe_filter: u32::from(filter),
            filter_gain_d: f(gain[0]),
            filter_gain_v: f(gain[1]),
            filter_gain_b: f(gain[2]),
            filter_jerk_var: f(t.filter_jerk_std.powi(2)),
            filter_meas_var: f(t.noise_std.powi(2)),
            filter_prior_v: if filter {
                f(t.filter_prior[0].powi(2))
            } else {
                0.0
            },
            filter_prior_b: if filter {
                f(t.filter_prior[1].powi(2))
            } else {
                0.0
            },
            pad0: 0,
            pad1: 0,
            pad2: 0,
        }
    }

    /// The nominal hover thrust m0 g, N: the scale of the observed thrust and of the relative
    /// thrust-rate mappings.
    pub fn nominal_hover_thrust(&self) -> f32 {
        self.nominal_mass * self.gravity
    }

    /// The set point y_r as a vector.
    pub fn set_point(&self) -> [f32; 3] {
        [self.set_point_x, self.set_point_y, self.set_point_z]
    }

    /// Width of the error-history ring, 3 H.
    pub fn history_dim(&self) -> usize {
        3 * self.history_len as usize
    }

    /// Values after the history in the actor observation, the tracker's own state
    /// ([`own_state_dim`] of `observe_command`, `observe_attitude` and `observe_filter`).
    pub fn command_obs_dim(&self) -> usize {
        own_state_dim(
            self.observe_command != 0,
            self.observe_attitude != 0,
            self.observe_filter != 0,
        )
    }

    /// Actor observation width: 3 H, then the attitude, the filter's estimates and the command
    /// state.
    pub fn actor_obs_dim(&self) -> usize {
        self.history_dim() + self.command_obs_dim()
    }
}
