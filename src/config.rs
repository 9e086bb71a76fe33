//! The configuration tree, mirroring the files in `configs/` section by section, and its
//! validation.
//!
//! `Config::default()` is the default recipe (`configs/default.toml` spells out the same
//! values for people, with the source of each; a test checks the two agree).
//! `configs/paper.toml` is the paper's recipe, the default less the keys marked "ours".
//! Every load goes through [`Config::validate`], which names the field, the value and the
//! allowed range of the first bad entry it finds.

use crate::limits::{CMD_BUF_LEN, MAX_HISTORY};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// A configuration error: which field, what value, what was allowed.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ConfigError {
    /// A value outside its allowed range.
    #[error("{field} = {value}: must be {allowed}")]
    OutOfRange {
        /// Dotted path of the field, e.g. `dynamics.sampling_time`.
        field: String,
        /// The offending value as written.
        value: String,
        /// The allowed range in words.
        allowed: String,
    },
    /// The file could not be read or parsed.
    #[error("{0}")]
    Parse(String),
}

/// One key on which two configs differ ([`Config::diff`]).
#[derive(Clone, Debug, PartialEq)]
pub struct KeyDiff {
    /// Dotted key.
    pub key: String,
    /// Its value in the config `diff` was called on, as TOML.
    pub ours: String,
    /// Its value in the other config.
    pub theirs: String,
}

impl std::fmt::Display for KeyDiff {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} ({} against {})", self.key, self.ours, self.theirs)
    }
}

fn bad(field: &str, value: impl std::fmt::Display, allowed: impl Into<String>) -> ConfigError {
    ConfigError::OutOfRange {
        field: field.into(),
        value: value.to_string(),
        allowed: allowed.into(),
    }
}

/// Which backend runs the environments.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Backend {
    /// A hardware wgpu adapter if there is one, else the CPU reference (with a notice).
    Auto,
    /// The wgpu backend (software adapters such as lavapipe included); an error if none.
    Wgpu,
    /// The CPU reference kernel.
    Cpu,
}

/// Where the SAC updates of a training run happen.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Learner {
    /// `sac::Sac::update` on the CPU: the reference.
    #[default]
    Cpu,
    /// `gpu::sac::GpuSac` on the wgpu adapter (`adapter`), fed the host's minibatches and noise.
    Device,
}

/// Which transition model the environment integrates.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelVariant {
    /// The paper's model: continuous delay (eq. 3), thrust integrated continuously (eq. 2).
    Paper,
    /// The authors' code: delay of 0 or 1 whole step, thrust held at its previous value for
    /// the step and updated at its end (one step of thrust lag).
    Authors,
    /// The paper's validation model (section IV-B): the training model plus rigid-body
    /// angular dynamics under a proportional rate loop, `J w_s' = k_w (w - w_s) - w_s x J w_s`,
    /// with `R' = R [w_s]x`. Continuous delay as in `paper`. CPU reference only.
    Validation,
}

/// How a run compares two of its policies on the selection cells ([`crate::train::select`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SelectRule {
    /// The smaller geometric mean over the cells of the median-run error.
    #[default]
    Median,
    /// The smaller geometric mean over the cells of the cell's mean error, the test's metric
    /// per cell: a diverging run raises its cell's mean by orders of magnitude, the score by
    /// a factor of that to the power 1 / cells.
    Mean,
    /// Fewer diverging runs over all selection cells; among equals, [`SelectRule::Median`].
    FewestDivergences,
}

/// How a sinusoid's period factor k is drawn from its range, per axis.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PeriodDraw {
    /// k uniform (Table I).
    #[default]
    Uniform,
    /// ln k uniform: each factor of k alike, so fast targets (small k) come more often.
    LogUniform,
}

/// The thrust an evaluation run starts with.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum StartThrust {
    /// `dynamics.initial_thrust` in every cell (authors' code: 9.8 N, hover only at alpha 1).
    Fixed,
    /// Hover for the cell's mass, alpha m0 g: a diagnostic that removes the start transient.
    Hover,
}

/// Rigid-body model and actuator limits (paper eqs. 1-3).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DynamicsConfig {
    /// Gravity magnitude g, m/s^2 (paper: 9.8).
    pub gravity: f64,
    /// Nominal mass m0, kg (Table I: 1).
    pub nominal_mass: f64,
    /// Sampling time t_s of the zero-order hold, s (Table I: 0.05).
    pub sampling_time: f64,
    /// RK4 sub-steps per constant-input segment of a step.
    pub substeps: u32,
    /// Minimum total thrust, N (authors: 0.1).
    pub thrust_min: f64,
    /// Maximum total thrust, N (authors: 2 g = 19.6).
    pub thrust_max: f64,
    /// Thrust at reset f0, N (authors: m0 g = 9.8, hover at the nominal mass).
    pub initial_thrust: f64,
    /// Body-rate saturation, rad/s (Table I: 4).
    pub max_body_rate: f64,
    /// Thrust-rate saturation, N/s (Table I: 20).
    pub max_thrust_rate: f64,
    /// `paper` (continuous delay), `authors` (0/1-step delay and one-step thrust lag) or
    /// `validation` (paper plus the rate loop below).
    pub model: ModelVariant,
    /// Validation model: diagonal inertia J, kg m^2 (paper silent; a 1 kg quadrotor of
    /// ~0.25 m span: diag(4.9e-3, 4.9e-3, 8.8e-3)).
    pub inertia: [f64; 3],
    /// Validation model: rate-loop gain k_w, N m s/rad (paper silent; 0.163 gives time constants
    /// J / k_w of 30 ms in roll and pitch, 54 ms in yaw).
    pub rate_gain: f64,
    /// Validation model: RK4 sub-steps per constant-input segment (the rate loop is stiffer).
    pub validation_substeps: u32,
}

impl DynamicsConfig {
    /// The thrust that holds a vehicle of mass alpha m0 in hover, N.
    pub fn hover_thrust(&self, alpha: f64) -> f64 {
        alpha * self.nominal_mass * self.gravity
    }
}

/// How the thrust-rate action maps to lambda N/s (`task.thrust_rate_mapping`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ThrustRateMapping {
    /// lambda = a lambda_max (the paper): an acceleration rate a lambda_max / (alpha m0) that
    /// falls with the mass.
    Absolute,
    /// lambda = a lambda_max max(f / (m0 g), 1), saturated at lambda_max (ours, the default):
    /// above the nominal hover thrust an action changes the vertical acceleration at the
    /// nominal rate whatever the mass; below it, the absolute mapping's full authority.
    RelativeAboveHover,
}

/// Domain randomisation, drawn once per episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DomainConfig {
    /// Range of the gain alpha, m = alpha m0 (Table I: [0.6, 1.4]; authors' code: [0.4, 1.6]).
    pub alpha: [f64; 2],
    /// Range of the control delay delta, s (Table I: [0, 0.05]), drawn uniformly.
    pub delay: [f64; 2],
    /// Probability that a training episode draws alpha and delay from the inner box
    /// (`inner_alpha` x `inner_delay`) instead of `alpha` x `delay` (absent from a file: 0, one
    /// box). No evaluation cell draws it.
    #[serde(default)]
    pub inner_fraction: f64,
    /// The inner box's alpha range (absent from a file: Table I's [0.6, 1.4]).
    #[serde(default = "table_i_alpha")]
    pub inner_alpha: [f64; 2],
    /// The inner box's delay range, s (absent from a file: Table I's [0, 0.05]).
    #[serde(default = "table_i_delay")]
    pub inner_delay: [f64; 2],
}

/// Task: set point, observation, termination, episode length.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskConfig {
    /// Desired set point y_r in the body frame, m (Table I: [0.75, 0, 0]).
    pub set_point: [f64; 3],
    /// Keep-out radius y_m, m (Table I: 0.4): |y| < y_m is a collision.
    pub min_distance: f64,
    /// Lost-target distance, m (authors: 10): |y| > this ends the episode.
    pub lost_distance: f64,
    /// Whether losing the target (|y| > lost_distance) is terminal with -lost_penalty
    /// (authors' code, the default) or a truncation that bootstraps from the lost state.
    pub lost_terminal: bool,
    /// Observation history length H, steps (Table I: 15).
    pub history_len: u32,
    /// Append the tracker's own command state to the actor observation: the thrust f and
    /// the last command u(k-1) (ours, the default; false: the paper's eq. 6, the error
    /// history alone).
    pub observe_command: bool,
    /// With `observe_command`: 0 observes the thrust as `f / (m0 g) - 1`; tau > 0 observes it
    /// relative to its own low-pass filter with time constant tau s, `(f - f_lp) / (m0 g)`, a
    /// washout that is zero in every steady state whatever the mass (ours, the default: 0.5 s).
    /// Without `observe_command` there is no observed thrust and it has no effect.
    pub thrust_washout: f64,
    /// With `observe_command`: the actor observation (and with `sac.critic_observes_command`
    /// the critics') also reads the attitude as R^T e3, the world's up axis in the body frame,
    /// noise-free like the LQG's attitude (ours; absent from a file: false, the paper's sensors).
    #[serde(default)]
    pub observe_attitude: bool,
    /// With `observe_attitude`: the actor observation (and the critics' with
    /// `sac.critic_observes_command`) also reads the relative velocity and acceleration in the
    /// body frame as a Kalman filter estimates them from the error readings, the attitude and
    /// the thrust ([`crate::env::filter`]; ours; absent from a file: false).
    #[serde(default)]
    pub observe_filter: bool,
    /// That filter's process noise: the std of the jerk of the relative acceleration it does
    /// not explain, m/s^3 (absent from a file: 1, our LQG's `lqg.accel_jerk_std`); its
    /// measurement noise std is `noise_std`.
    #[serde(default = "default_filter_jerk_std")]
    pub filter_jerk_std: f64,
    /// The filter's prior at the first reading: the std of the relative velocity and of the
    /// unexplained relative acceleration, m/s and m/s^2 (the position's is `noise_std`); the
    /// gain then follows the covariance step by step to its steady state, as our LQG's
    /// (`lqg.initial_velocity_std`, `lqg.initial_accel_std`). [0, 0] (absent from a file): the
    /// steady-state gain from the first reading on.
    #[serde(default)]
    pub filter_prior: [f64; 2],
    /// The actor's error readings e + w are scaled down to this norm where they exceed it, m,
    /// direction kept: a target further away reads as one this far in its direction (absent
    /// from a file: 0, no clip; the critic's errors are never clipped).
    #[serde(default)]
    pub error_clip: f64,
    /// How the thrust-rate action maps to N/s: the paper's absolute mapping or one scaled by
    /// the thrust ([`ThrustRateMapping`]; ours, the default: relative above hover).
    pub thrust_rate_mapping: ThrustRateMapping,
    /// Measurement noise std sigma_w on the actor's errors, m (Table I: 0.003).
    pub noise_std: f64,
    /// Target spawn noise std sigma_s, m (Table I: 0.1).
    pub spawn_std: f64,
    /// Probability that a training episode spawns its target with `far_spawn_std` instead of
    /// `spawn_std` (absent from a file: 0, Table I's single spawn). The test set never does.
    #[serde(default)]
    pub far_spawn_fraction: f64,
    /// The far spawn's noise std, m (absent from a file: 0).
    #[serde(default)]
    pub far_spawn_std: f64,
    /// Tracker start position drawn in [-b, b]^3, m (authors: 2).
    pub spawn_box: f64,
    /// Tracker start yaw range, rad (authors: [0, 0], R(0) = I).
    pub initial_yaw: [f64; 2],
    /// Time limit, s (Table I: 40): a truncation, not a termination.
    pub episode_duration: f64,
}

/// Reward, paper eqs. 7-11.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RewardConfig {
    /// Exponent beta of r_e = (r_x r_y r_z)^beta (Table I: 1/3).
    pub beta: f64,
    /// Velocity penalty weight k_v (Table I: 0.4).
    pub k_v: f64,
    /// Control-effort penalty weight k_u (Table I: 0.4).
    pub k_u: f64,
    /// Collision penalty c (Table I: 10): reward -c when |y| < y_m.
    pub collision_penalty: f64,
    /// Reward when the target is lost (|y| > lost distance) and `task.lost_terminal`; the
    /// paper is silent, we use c (an exit no cheaper than a collision).
    pub lost_penalty: f64,
}

/// Relative frequencies of the target trajectory families (need not sum to 1).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FamilyWeights {
    /// Target stays at its spawn point.
    pub fixed: f64,
    /// Paper's sinusoid per axis.
    pub sinusoid: f64,
    /// Straight line at constant speed (the paper's test-set ramps).
    pub ramp: f64,
}

/// Target trajectory families and their parameter ranges.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetConfig {
    /// Mix of trajectory families.
    pub weights: FamilyWeights,
    /// Sinusoid amplitude range for x and y, m (Table I: [1, 30]).
    pub amplitude_xy: [f64; 2],
    /// Sinusoid amplitude range for z, m (Table I: [1, 30]; the authors' code uses [1, 4]).
    pub amplitude_z: [f64; 2],
    /// Range of k in f = 1 / (A k) (authors: [5, 15]; gives f in [0.002, 0.2] Hz and at most
    /// 2 pi / 5 = 1.26 m/s per axis).
    pub period_factor: [f64; 2],
    /// How k is drawn from `period_factor` (absent from a file: uniform, Table I).
    #[serde(default)]
    pub period_draw: PeriodDraw,
    /// Sinusoid phase range, rad (Table I: [0, 2 pi]).
    pub phase: [f64; 2],
    /// Ramp speed range, m/s (the paper is silent; ours matches the sinusoids' speeds).
    pub ramp_speed: [f64; 2],
    /// Probability that the target stops once in an episode (authors: always).
    pub stop_probability: f64,
    /// How long a stop lasts, s (authors: 200 steps = 10 s).
    pub stop_duration: f64,
}

/// Soft Actor-Critic hyperparameters (paper section III-C, Table I; SB3 defaults elsewhere).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SacConfig {
    /// Hidden layer widths of the actor A-DNN (paper: 3 x 256, ReLU).
    pub actor_hidden: Vec<usize>,
    /// Hidden layer widths of each critic C-DNN (paper: 3 x 256, ReLU).
    pub critic_hidden: Vec<usize>,
    /// Adam learning rate for actor, critics and temperature (Table I: 3e-4).
    pub learning_rate: f64,
    /// The learning rate at the end of `train.budget_updates`, as a fraction of
    /// `learning_rate`: linear in the update count from 1 at update 0 (absent from a file: 1,
    /// constant). CPU learner only.
    #[serde(default = "constant_learning_rate")]
    pub learning_rate_final: f64,
    /// Minibatch size (Table I: 256).
    pub batch_size: usize,
    /// Replay buffer capacity, transitions (Table I: 1e6).
    pub buffer_size: usize,
    /// Discount gamma (Table I: 0.99).
    pub gamma: f64,
    /// Rewards per return of the critics' target, n-step returns (absent from a file: 1, the
    /// paper's one-step SAC). CPU learner only.
    #[serde(default = "one_step")]
    pub n_step: usize,
    /// Polyak coefficient of the target critics (SB3: 0.005).
    pub tau: f64,
    /// Target entropy of the automatic temperature, on tanh's range (SB3: -dim(action) = -4).
    pub target_entropy: f64,
    /// Initial temperature alpha (SB3 "auto": 1.0).
    pub initial_temperature: f64,
    /// Clamp of the actor's log-std (SB3: [-20, 2]).
    pub log_std_range: [f64; 2],
    /// Initial log-std of the policy: the bias of the actor's log-std outputs, whose weights
    /// start at zero, so exploration starts at this std everywhere (SB3 starts near 0).
    pub initial_log_std: f64,
    /// Polyak coefficient of the deployed actor, a running average of the actor's weights
    /// (ours, paper silent): 1 deploys the live actor; 0.001 averages ~1000 updates.
    pub actor_average_tau: f64,
    /// Action scale per channel [w_x, w_y, w_z, lambda]: the policy's action is s tanh(u), a
    /// fraction s of the saturation range (Table I's limits stay the environment's). 1: the
    /// paper's tanh onto the full range.
    pub action_scale: [f64; 4],
    /// Temporal smoothness weight lambda_T (ours, paper silent; CAPS, Mysore et al. 2021):
    /// the actor loss gains lambda_T mean |tanh mu(o) - tanh mu(o')|^2 over consecutive
    /// observations. 0: off.
    pub smooth_temporal: f64,
    /// Spatial smoothness weight lambda_S (CAPS): lambda_S mean |tanh mu(o) - tanh mu(o~)|^2
    /// with o~ = o + N(0, sigma_S^2) per history entry. 0: off.
    pub smooth_spatial: f64,
    /// sigma_S, m: the observation perturbation of the spatial term.
    pub smooth_spatial_std: f64,
    /// Rows of each minibatch the two smoothness terms use (the first ones; at most the batch).
    pub smooth_rows: usize,
    /// The critics also read the command state of the actor observation (f and u(k-1), exact
    /// values): input `[o_c, f / (m0 g) - 1, u(k-1), u]` (ours). Needs `task.observe_command`.
    pub critic_observes_command: bool,
    /// The critics' hidden layers normalised per row before each ReLU, without gain or bias
    /// (ours; Ba et al. 2016; [`crate::nn::Mlp::layer_norm`]). The actor and the policy file are
    /// unchanged. Files without the key read it as false.
    #[serde(default)]
    pub critic_layer_norm: bool,
}

/// Training-loop settings the paper leaves open.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Environments stepped in parallel (paper: 8 agents).
    pub num_envs: usize,
    /// Gradient updates after each batched environment step (SB3 with 8 envs: 1).
    pub updates_per_step: usize,
    /// Threads of the training session (learner and CPU environments); 0: every core. The
    /// update splits its work the same way whatever the count, so results do not depend on it;
    /// with more than one the learner runs on one thread while that is faster (`train::threads`).
    pub threads: usize,
    /// Environment steps collected with uniform random actions before learning starts.
    pub warmup_steps: u64,
    /// Stop after this many environment steps (0: no limit).
    pub budget_env_steps: u64,
    /// Stop after this many gradient updates (0: no limit).
    pub budget_updates: u64,
    /// Stop after this many minutes of training wall-clock, summed over resumes (0: no limit).
    pub budget_minutes: f64,
    /// Deterministic evaluation every this many updates (0: never).
    pub eval_every_updates: u64,
    /// Episodes (one per environment) of each evaluation.
    pub eval_episodes: usize,
    /// Seed of the evaluation episodes (fixed, so evaluations are comparable).
    pub eval_seed: u32,
    /// Checkpoint every this many updates (0: only at the end).
    pub checkpoint_every_updates: u64,
    /// Metrics row every this many updates.
    pub log_every_updates: u64,
    /// Write policy files trimmed (`mavtrack trim`): the policy's action at the equilibrium
    /// observation is subtracted, so a still target at the set point is held at zero error.
    /// Needs an observation whose equilibrium is the same at every mass (not the absolute thrust).
    pub trim_policy: bool,
    /// The run's own choice of policy: every this many updates the deployed policy flies the
    /// selection cells, and the best measured so far is the run's `policy.safetensors`
    /// ([`crate::train::select`]); 0: the run's policy is its latest.
    pub select_every_updates: u64,
    /// Gains alpha of the selection cells.
    pub select_alphas: Vec<f64>,
    /// Delays of the selection cells, s.
    pub select_delays: Vec<f64>,
    /// Runs per selection cell (the test conditions of `eval`, `eval.duration` long).
    pub select_runs: usize,
    /// Seed of the selection runs; never the test grid's `eval.seed`.
    pub select_seed: u32,
    /// How two policies compare on the selection cells (absent from a file: `median`).
    #[serde(default)]
    pub select_rule: SelectRule,
    /// Gains of the selection cells flown with fast targets, the stress suite's target speeds
    /// ([`crate::eval::suite::FAST_PERIOD_FACTOR`], [`crate::eval::suite::FAST_RAMP_SPEED`]);
    /// empty (or absent from a file): none.
    #[serde(default)]
    pub select_fast_alphas: Vec<f64>,
    /// Delays of the fast-target selection cells, s (empty or absent: none).
    #[serde(default)]
    pub select_fast_delays: Vec<f64>,
    /// Where the updates run (absent from a file: the CPU).
    #[serde(default)]
    pub learner: Learner,
    /// With the device learner and the environments on the same device (`backend = "wgpu"`):
    /// environment steps recorded into one command buffer with their updates (absent from a
    /// file: 16).
    #[serde(default = "default_steps_per_submit")]
    pub steps_per_submit: usize,
    /// Members of the run's ensemble: member k trains as a run of its own with seed `seed +
    /// MEMBER_SEED_STRIDE k` (and every budget), and the run's policy is their mean
    /// ([`crate::sac::policy::Policy::mean_of`]); 1 (or absent from a file): a single run.
    #[serde(default = "default_members")]
    pub members: usize,
}

/// Seeds between an ensemble's members (`train.members`): member 0 is the run's own seed.
pub const MEMBER_SEED_STRIDE: u32 = 1000;

fn default_members() -> usize {
    1
}

fn default_filter_jerk_std() -> f64 {
    1.0
}

fn table_i_alpha() -> [f64; 2] {
    [0.6, 1.4]
}

fn table_i_delay() -> [f64; 2] {
    [0.0, 0.05]
}

fn constant_learning_rate() -> f64 {
    1.0
}

fn one_step() -> usize {
    1
}

fn default_steps_per_submit() -> usize {
    16
}

/// The feedback-linearisation + LQG baseline (paper section IV-B; weights are ours).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LqgConfig {
    /// LQR weight on the relative position error, per axis.
    pub q_pos: f64,
    /// LQR weight on the relative velocity.
    pub q_vel: f64,
    /// LQR weight on the relative acceleration.
    pub q_acc: f64,
    /// LQR weight on the commanded jerk.
    pub r_jerk: f64,
    /// Kalman process noise: std of the jerk, held over a step, of the relative acceleration
    /// the own-acceleration model does not explain (target acceleration, mass error), m/s^3.
    pub accel_jerk_std: f64,
    /// Kalman measurement noise std, m (the sensor's sigma_w).
    pub meas_std: f64,
    /// Kalman prior at the first measurement: std of the relative velocity, m/s.
    pub initial_velocity_std: f64,
    /// Kalman prior at the first measurement: std of the unexplained relative acceleration, m/s^2.
    pub initial_accel_std: f64,
    /// Heading loop: yaw rate per radian of target bearing, 1/s.
    pub yaw_gain: f64,
}

/// The Monte Carlo evaluation (paper section IV-B, Table II).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalConfig {
    /// Gain values of the grid (paper: 0.6, 0.7, ..., 1.4).
    pub alphas: Vec<f64>,
    /// Delays of the grid, s (paper: 0, 10, ..., 50 ms).
    pub delays: Vec<f64>,
    /// Runs per cell, each with its own target trajectory (paper: 20).
    pub runs: usize,
    /// Duration of a run, s (paper: 40); runs are not cut at a collision.
    pub duration: f64,
    /// Seed of the runs' draws: the same for every controller and cell.
    pub seed: u32,
    /// Trajectory families of the test set (paper: sinusoids and ramps).
    pub weights: FamilyWeights,
    /// Probability of a target stop in an evaluation run.
    pub stop_probability: f64,
    /// Transition model of the evaluation (paper: the validation model).
    pub model: ModelVariant,
    /// Start thrust of every run (paper silent; authors' code: `fixed`, 9.8 N).
    pub start_thrust: StartThrust,
    /// Sinusoid period factors k of the test set (the training range `target.period_factor`
    /// may differ: the test set stays the paper's).
    pub period_factor: [f64; 2],
    /// How the test set draws k (absent from a file: uniform, Table I).
    #[serde(default)]
    pub period_draw: PeriodDraw,
    /// Ramp speeds of the test set, m/s.
    pub ramp_speed: [f64; 2],
    /// Target spawn noise std of the test set, m (the training's `task.spawn_std` may differ;
    /// absent from a file: Table I's 0.1).
    #[serde(default = "table_i_spawn_std")]
    pub spawn_std: f64,
    /// Distance beyond which a test run counts as having lost the target, m (the training's
    /// `task.lost_distance` may differ; absent from a file: the authors' 10 m).
    #[serde(default = "authors_lost_distance")]
    pub lost_distance: f64,
    /// Sinusoid amplitude range x, y of the test set, m (the training's `target.amplitude_xy`
    /// may differ; absent from a file: Table I's [1, 30]).
    #[serde(default = "table_i_amplitude")]
    pub amplitude_xy: [f64; 2],
    /// Sinusoid amplitude range z of the test set, m (absent from a file: Table I's [1, 30]).
    #[serde(default = "table_i_amplitude")]
    pub amplitude_z: [f64; 2],
}

/// Table I's target spawn noise std sigma_s, m.
fn table_i_spawn_std() -> f64 {
    0.1
}

/// The authors' code's lost-target distance, m.
fn authors_lost_distance() -> f64 {
    10.0
}

/// Table I's sinusoid amplitude range, m.
fn table_i_amplitude() -> [f64; 2] {
    [1.0, 30.0]
}

/// The whole configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Run seed for every counter-based draw.
    pub seed: u32,
    /// Where environments run: `auto` (a hardware GPU if any, else the CPU reference),
    /// `wgpu` (any wgpu adapter, software ones included) or `cpu`.
    pub backend: Backend,
    /// wgpu adapter by index or name substring (`mavtrack info`); empty: the preferred one.
    pub adapter: String,
    /// Rigid-body model and limits.
    pub dynamics: DynamicsConfig,
    /// Domain randomisation.
    pub domain: DomainConfig,
    /// Task definition.
    pub task: TaskConfig,
    /// Reward.
    pub reward: RewardConfig,
    /// Target trajectories.
    pub target: TargetConfig,
    /// SAC hyperparameters.
    pub sac: SacConfig,
    /// Training loop.
    pub train: TrainConfig,
    /// The LQG baseline.
    pub lqg: LqgConfig,
    /// The Monte Carlo evaluation.
    pub eval: EvalConfig,
}

impl Default for Config {
    /// The paper's Table I and text, and the authors' code where the paper is silent.
    fn default() -> Self {
        let g = 9.8;
        Config {
            seed: 0,
            backend: Backend::Auto,
            adapter: String::new(),
            dynamics: DynamicsConfig {
                gravity: g,
                nominal_mass: 1.0,
                sampling_time: 0.05,
                substeps: 2,
                thrust_min: 0.1,
                thrust_max: 2.0 * g,
                initial_thrust: g,
                max_body_rate: 4.0,
                max_thrust_rate: 20.0,
                model: ModelVariant::Paper,
                inertia: [4.9e-3, 4.9e-3, 8.8e-3],
                rate_gain: 0.163,
                validation_substeps: 8,
            },
            domain: DomainConfig {
                alpha: [0.4, 1.6],
                delay: [0.0, 0.1],
                inner_fraction: 0.0,
                inner_alpha: table_i_alpha(),
                inner_delay: table_i_delay(),
            },
            task: TaskConfig {
                set_point: [0.75, 0.0, 0.0],
                min_distance: 0.4,
                lost_distance: 20.0,
                lost_terminal: true,
                history_len: 15,
                observe_command: true,
                thrust_washout: 0.5,
                observe_attitude: true,
                observe_filter: true,
                filter_jerk_std: default_filter_jerk_std(),
                filter_prior: [0.5, 10.0],
                error_clip: 0.0,
                thrust_rate_mapping: ThrustRateMapping::RelativeAboveHover,
                noise_std: 0.003,
                spawn_std: 0.1,
                far_spawn_fraction: 0.25,
                far_spawn_std: 2.0,
                spawn_box: 2.0,
                initial_yaw: [0.0, 0.0],
                episode_duration: 20.0,
            },
            reward: RewardConfig {
                beta: 1.0 / 3.0,
                k_v: 0.4,
                k_u: 0.4,
                collision_penalty: 10.0,
                lost_penalty: 10.0,
            },
            target: TargetConfig {
                weights: FamilyWeights {
                    fixed: 0.0,
                    sinusoid: 1.0,
                    ramp: 0.0,
                },
                amplitude_xy: [1.0, 30.0],
                amplitude_z: [1.0, 4.0],
                period_factor: [2.0944, 15.0],
                period_draw: PeriodDraw::Uniform,
                phase: [0.0, std::f64::consts::TAU],
                ramp_speed: [0.2, 1.2],
                stop_probability: 1.0,
                stop_duration: 5.0,
            },
            sac: SacConfig {
                actor_hidden: vec![128, 128],
                critic_hidden: vec![128, 128],
                learning_rate: 3e-4,
                learning_rate_final: 1.0,
                batch_size: 64,
                buffer_size: 2_000_000,
                gamma: 0.99,
                n_step: 1,
                tau: 0.005,
                target_entropy: -8.0,
                initial_temperature: 1.0,
                log_std_range: [-20.0, 2.0],
                initial_log_std: 0.0,
                actor_average_tau: 0.0001,
                action_scale: [0.25, 0.25, 0.25, 1.0],
                smooth_temporal: 2.5,
                smooth_spatial: 0.5,
                smooth_spatial_std: 0.01,
                smooth_rows: 64,
                critic_observes_command: true,
                critic_layer_norm: true,
            },
            train: TrainConfig {
                num_envs: 64,
                updates_per_step: 2,
                threads: 0,
                warmup_steps: 10_000,
                budget_env_steps: 0,
                budget_updates: 300_000,
                budget_minutes: 0.0,
                eval_every_updates: 10_000,
                eval_episodes: 32,
                eval_seed: 1_000_003,
                checkpoint_every_updates: 50_000,
                log_every_updates: 1_000,
                trim_policy: true,
                select_every_updates: 10_000,
                select_alphas: vec![0.4, 0.6, 0.8, 1.0, 1.2, 1.4, 1.6],
                select_delays: vec![0.0, 0.05, 0.1],
                select_runs: 8,
                select_seed: 11,
                select_rule: SelectRule::FewestDivergences,
                select_fast_alphas: vec![0.6, 1.0, 1.4],
                select_fast_delays: vec![0.0, 0.05],
                learner: Learner::Cpu,
                steps_per_submit: 16,
                members: 2,
            },
            lqg: LqgConfig {
                q_pos: 1.0,
                q_vel: 0.1,
                q_acc: 0.001,
                r_jerk: 0.003,
                accel_jerk_std: 1.0,
                meas_std: 0.003,
                initial_velocity_std: 0.5,
                initial_accel_std: 10.0,
                yaw_gain: 4.0,
            },
            eval: EvalConfig {
                alphas: vec![0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3, 1.4],
                delays: vec![0.0, 0.01, 0.02, 0.03, 0.04, 0.05],
                runs: 20,
                duration: 40.0,
                seed: 2023,
                weights: FamilyWeights {
                    fixed: 0.0,
                    sinusoid: 1.0,
                    ramp: 1.0,
                },
                stop_probability: 0.0,
                model: ModelVariant::Validation,
                start_thrust: StartThrust::Fixed,
                period_factor: [5.0, 15.0],
                period_draw: PeriodDraw::Uniform,
                ramp_speed: [0.2, 1.2],
                spawn_std: table_i_spawn_std(),
                lost_distance: authors_lost_distance(),
                amplitude_xy: table_i_amplitude(),
                amplitude_z: table_i_amplitude(),
            },
        }
    }
}

impl Config {
    /// Point the evaluation at the training distribution: the training model, families and
    /// target stops (the grid, runs, seed and start thrust stay the evaluation's).
    pub fn evaluate_on_training_distribution(&mut self) {
        self.copy_test_set_keys(false);
    }

    /// Give the training keys the test set's values (model, families, stops, target speeds and
    /// amplitudes, spawn noise, lost distance; no far spawn): what an evaluation cell flies.
    pub fn fly_the_test_set(&mut self) {
        self.copy_test_set_keys(true);
        self.task.far_spawn_fraction = 0.0;
    }

    /// The keys the test set holds apart from the training's, listed once for both directions:
    /// `into_training` copies `eval.*` onto them, otherwise they are copied into `eval.*`.
    fn copy_test_set_keys(&mut self, into_training: bool) {
        macro_rules! pair {
            ($training:expr, $test:expr) => {
                if into_training {
                    $training = $test.clone();
                } else {
                    $test = $training.clone();
                }
            };
        }
        pair!(self.dynamics.model, self.eval.model);
        pair!(self.target.weights, self.eval.weights);
        pair!(self.target.stop_probability, self.eval.stop_probability);
        pair!(self.target.period_factor, self.eval.period_factor);
        pair!(self.target.period_draw, self.eval.period_draw);
        pair!(self.target.ramp_speed, self.eval.ramp_speed);
        pair!(self.target.amplitude_xy, self.eval.amplitude_xy);
        pair!(self.target.amplitude_z, self.eval.amplitude_z);
        pair!(self.task.spawn_std, self.eval.spawn_std);
        pair!(self.task.lost_distance, self.eval.lost_distance);
    }

    /// Parse TOML text and validate it.
    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        let cfg: Config = toml::from_str(text).map_err(|e| ConfigError::Parse(e.to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Read, parse and validate a TOML file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| ConfigError::Parse(format!("cannot read {}: {e}", path.display())))?;
        Self::from_toml_str(&text).map_err(|e| match e {
            ConfigError::Parse(m) => ConfigError::Parse(format!("{}: {m}", path.display())),
            other => other,
        })
    }

    /// The keys whose values differ between `self` and `other`, dotted (`sac.actor_hidden`),
    /// each with both values as TOML, in the order of the config tree.
    pub fn diff(&self, other: &Config) -> Vec<KeyDiff> {
        fn walk(a: &toml::Value, b: &toml::Value, path: &str, out: &mut Vec<KeyDiff>) {
            match (a, b) {
                (toml::Value::Table(ta), toml::Value::Table(tb)) => {
                    for (k, va) in ta {
                        let key = if path.is_empty() {
                            k.clone()
                        } else {
                            format!("{path}.{k}")
                        };
                        match tb.get(k) {
                            Some(vb) => walk(va, vb, &key, out),
                            None => out.push(KeyDiff {
                                key,
                                ours: va.to_string(),
                                theirs: "(absent)".into(),
                            }),
                        }
                    }
                }
                _ if a != b => out.push(KeyDiff {
                    key: path.to_string(),
                    ours: a.to_string(),
                    theirs: b.to_string(),
                }),
                _ => {}
            }
        }
        let (a, b) = (toml::Value::try_from(self), toml::Value::try_from(other));
        let mut out = Vec::new();
        if let (Ok(a), Ok(b)) = (a, b) {
            walk(&a, &b, "", &mut out);
        }
        out
    }

    /// Steps per episode: `episode_duration / sampling_time`.
    pub fn max_episode_steps(&self) -> u32 {
        (self.task.episode_duration / self.dynamics.sampling_time).round() as u32
    }

    /// Check every field; the first violation is returned.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let d = &self.dynamics;
        positive("dynamics.gravity", d.gravity, 100.0, "m/s^2")?;
        positive("dynamics.nominal_mass", d.nominal_mass, 1e3, "kg")?;
        positive("dynamics.sampling_time", d.sampling_time, 1.0, "s")?;
        if !(1..=1000).contains(&d.substeps) {
            return Err(bad(
                "dynamics.substeps",
                d.substeps,
                "an integer in [1, 1000]",
            ));
        }
        positive("dynamics.thrust_min", d.thrust_min, 1e4, "N")?;
        if !(d.thrust_max > d.thrust_min && d.thrust_max <= 1e4) {
            return Err(bad(
                "dynamics.thrust_max",
                d.thrust_max,
                format!("in (thrust_min = {}, 1e4] N", d.thrust_min),
            ));
        }
        if !(d.initial_thrust >= d.thrust_min && d.initial_thrust <= d.thrust_max) {
            return Err(bad(
                "dynamics.initial_thrust",
                d.initial_thrust,
                format!(
                    "in [thrust_min, thrust_max] = [{}, {}] N",
                    d.thrust_min, d.thrust_max
                ),
            ));
        }
        positive("dynamics.max_body_rate", d.max_body_rate, 100.0, "rad/s")?;
        positive("dynamics.max_thrust_rate", d.max_thrust_rate, 1e4, "N/s")?;
        for (i, j) in d.inertia.iter().enumerate() {
            positive(&format!("dynamics.inertia[{i}]"), *j, 100.0, "kg m^2")?;
        }
        positive("dynamics.rate_gain", d.rate_gain, 1e3, "N m s/rad")?;
        if !(1..=1000).contains(&d.validation_substeps) {
            return Err(bad(
                "dynamics.validation_substeps",
                d.validation_substeps,
                "an integer in [1, 1000]",
            ));
        }

        interval("domain.alpha", self.domain.alpha, 0.0, 10.0, false, "")?;
        let max_delay = CMD_BUF_LEN as f64 * d.sampling_time;
        let delay_unit = " s (the command buffer holds CMD_BUF_LEN = 4 steps of t_s)";
        interval(
            "domain.delay",
            self.domain.delay,
            0.0,
            max_delay,
            true,
            delay_unit,
        )?;
        non_negative("domain.inner_fraction", self.domain.inner_fraction, 1.0, "")?; // a probability
        interval(
            "domain.inner_alpha",
            self.domain.inner_alpha,
            0.0,
            10.0,
            false,
            "",
        )?;
        interval(
            "domain.inner_delay",
            self.domain.inner_delay,
            0.0,
            max_delay,
            true,
            delay_unit,
        )?;

        let t = &self.task;
        for (i, v) in t.set_point.iter().enumerate() {
            if !v.is_finite() || v.abs() > 100.0 {
                return Err(bad(
                    &format!("task.set_point[{i}]"),
                    v,
                    "finite, in [-100, 100] m",
                ));
            }
        }
        positive("task.min_distance", t.min_distance, 100.0, "m")?;
        lost_distance("task.lost_distance", t.lost_distance, t.min_distance)?;
        let yr = t.set_point.iter().map(|x| x * x).sum::<f64>().sqrt();
        if !(yr > t.min_distance && yr < t.lost_distance) {
            return Err(bad(
                "task.set_point",
                format!("{:?} (|y_r| = {yr})", t.set_point),
                format!(
                    "of norm in (min_distance, lost_distance) = ({}, {}) m",
                    t.min_distance, t.lost_distance
                ),
            ));
        }
        if !(1..=MAX_HISTORY).contains(&t.history_len) {
            return Err(bad(
                "task.history_len",
                t.history_len,
                format!("an integer in [1, {MAX_HISTORY}]"),
            ));
        }
        non_negative("task.thrust_washout", t.thrust_washout, 1e3, "s")?;
        non_negative("task.error_clip", t.error_clip, 1e3, "m")?;
        non_negative("task.noise_std", t.noise_std, 10.0, "m")?;
        positive("task.filter_jerk_std", t.filter_jerk_std, 1e4, "m/s^3")?;
        let prior = t.filter_prior;
        let off = prior == [0.0, 0.0];
        if !(off || prior.iter().all(|x| *x > 0.0 && *x <= 1e3)) {
            return Err(bad(
                "task.filter_prior",
                format!("{prior:?}"),
                "[0, 0] (the steady-state gain from the start) or two stds in (0, 1000] (m/s, m/s^2)",
            ));
        }
        non_negative("task.spawn_std", t.spawn_std, 10.0, "m")?;
        non_negative("task.far_spawn_fraction", t.far_spawn_fraction, 1.0, "")?; // a probability: in [0, 1]
        non_negative("task.far_spawn_std", t.far_spawn_std, 10.0, "m")?;
        non_negative("task.spawn_box", t.spawn_box, 1e4, "m")?;
        interval(
            "task.initial_yaw",
            t.initial_yaw,
            -std::f64::consts::PI,
            std::f64::consts::PI,
            true,
            " rad",
        )?;
        positive("task.episode_duration", t.episode_duration, 1e5, "s")?;
        let steps = t.episode_duration / d.sampling_time;
        if (steps - steps.round()).abs() > 1e-6 || steps.round() < 1.0 {
            return Err(bad(
                "task.episode_duration",
                t.episode_duration,
                format!(
                    "a whole multiple of dynamics.sampling_time = {} s",
                    d.sampling_time
                ),
            ));
        }

        let r = &self.reward;
        positive("reward.beta", r.beta, 10.0, "")?;
        non_negative("reward.k_v", r.k_v, 100.0, "")?;
        non_negative("reward.k_u", r.k_u, 100.0, "")?;
        non_negative("reward.collision_penalty", r.collision_penalty, 1e6, "")?;
        non_negative("reward.lost_penalty", r.lost_penalty, 1e6, "")?;

        let g = &self.target;
        let w = &g.weights;
        for (name, v) in [
            ("fixed", w.fixed),
            ("sinusoid", w.sinusoid),
            ("ramp", w.ramp),
        ] {
            non_negative(&format!("target.weights.{name}"), v, 1e6, "")?;
        }
        if w.fixed + w.sinusoid + w.ramp <= 0.0 {
            return Err(bad("target.weights", "all zero", "at least one weight > 0"));
        }
        amplitudes("target", g.amplitude_xy, g.amplitude_z)?;
        interval("target.period_factor", g.period_factor, 1e-3, 1e4, true, "")?;
        interval("target.phase", g.phase, -10.0, 10.0, true, " rad")?;
        interval("target.ramp_speed", g.ramp_speed, 0.0, 100.0, true, " m/s")?;
        non_negative("target.stop_probability", g.stop_probability, 1.0, "")?; // a probability: in [0, 1]
        non_negative("target.stop_duration", g.stop_duration, 1e5, "s")?;

        let a = &self.sac;
        for (name, layers) in [
            ("sac.actor_hidden", &a.actor_hidden),
            ("sac.critic_hidden", &a.critic_hidden),
        ] {
            if layers.is_empty()
                || layers.len() > 16
                || layers.iter().any(|&w| !(1..=8192).contains(&w))
            {
                return Err(bad(
                    name,
                    format!("{layers:?}"),
                    "1 to 16 layer widths, each in [1, 8192]",
                ));
            }
        }
        positive("sac.learning_rate", a.learning_rate, 1.0, "")?;
        positive("sac.learning_rate_final", a.learning_rate_final, 1.0, "")?;
        if !(1..=65_536).contains(&a.batch_size) {
            return Err(bad("sac.batch_size", a.batch_size, "in [1, 65536]"));
        }
        if !(a.batch_size..=100_000_000).contains(&a.buffer_size) {
            return Err(bad(
                "sac.buffer_size",
                a.buffer_size,
                format!("in [batch_size = {}, 1e8]", a.batch_size),
            ));
        }
        if !(a.gamma >= 0.0 && a.gamma < 1.0) {
            return Err(bad("sac.gamma", a.gamma, "in [0, 1)"));
        }
        positive("sac.tau", a.tau, 1.0, "")?;
        positive("sac.actor_average_tau", a.actor_average_tau, 1.0, "")?;
        non_negative("sac.smooth_temporal", a.smooth_temporal, 1e3, "")?;
        non_negative("sac.smooth_spatial", a.smooth_spatial, 1e3, "")?;
        positive("sac.smooth_spatial_std", a.smooth_spatial_std, 10.0, "m")?;
        if !(1..=a.batch_size).contains(&a.smooth_rows) {
            return Err(bad(
                "sac.smooth_rows",
                a.smooth_rows,
                format!("in [1, batch_size = {}]", a.batch_size),
            ));
        }
        if self.task.observe_attitude && !self.task.observe_command {
            return Err(bad("task.observe_attitude", true, "false unless task.observe_command = true (the attitude is read with the command state)"));
        }
        if self.task.observe_filter && !self.task.observe_attitude {
            return Err(bad("task.observe_filter", true, "false unless task.observe_attitude = true (the filter reads the attitude and the thrust)"));
        }
        if self.task.observe_filter && self.task.noise_std <= 0.0 {
            return Err(bad(
                "task.noise_std",
                self.task.noise_std,
                "> 0 with task.observe_filter = true (the filter's measurement noise)",
            ));
        }
        if self.task.observe_filter {
            let t = &self.task;
            if let Err(e) = crate::env::filter::steady_state_gain(
                self.dynamics.sampling_time,
                t.filter_jerk_std,
                t.noise_std,
            ) {
                return Err(bad(
                    "task.filter_jerk_std",
                    t.filter_jerk_std,
                    format!("a value whose filter has a steady-state gain with task.noise_std = {} m ({e})", t.noise_std),
                ));
            }
        }
        if a.critic_observes_command && !self.task.observe_command {
            return Err(bad("sac.critic_observes_command", true, "false unless task.observe_command = true (the critics read the command state from the actor observation)"));
        }
        for x in a.action_scale {
            positive(
                "sac.action_scale",
                x,
                1.0,
                "(a fraction of the saturation range)",
            )?;
        }
        if !(a.target_entropy.is_finite() && a.target_entropy.abs() <= 100.0) {
            return Err(bad(
                "sac.target_entropy",
                a.target_entropy,
                "in [-100, 100]",
            ));
        }
        positive("sac.initial_temperature", a.initial_temperature, 1e3, "")?;
        interval("sac.log_std_range", a.log_std_range, -50.0, 10.0, true, "")?;
        if !(a.initial_log_std >= a.log_std_range[0] && a.initial_log_std <= a.log_std_range[1]) {
            return Err(bad(
                "sac.initial_log_std",
                a.initial_log_std,
                format!("inside sac.log_std_range = {:?}", a.log_std_range),
            ));
        }

        let tr = &self.train;
        if !(1..=16).contains(&tr.members) {
            return Err(bad("train.members", tr.members, "in [1, 16]"));
        }
        let last_member = MEMBER_SEED_STRIDE as u64 * (tr.members as u64 - 1);
        if self.seed as u64 + last_member > u32::MAX as u64 {
            return Err(bad(
                "seed",
                self.seed,
                format!(
                    "at most {} with train.members = {}: the last member trains with seed + {last_member}",
                    u32::MAX as u64 - last_member,
                    tr.members
                ),
            ));
        }
        if !(1..=1 << 22).contains(&tr.num_envs) {
            return Err(bad("train.num_envs", tr.num_envs, "in [1, 4194304]"));
        }
        if !(1..=4096).contains(&tr.steps_per_submit) {
            return Err(bad(
                "train.steps_per_submit",
                tr.steps_per_submit,
                "in [1, 4096]",
            ));
        }
        if !(1..=1024).contains(&tr.updates_per_step) {
            return Err(bad(
                "train.updates_per_step",
                tr.updates_per_step,
                "in [1, 1024]",
            ));
        }
        if tr.threads > 1024 {
            return Err(bad(
                "train.threads",
                tr.threads,
                "in [0, 1024] (0: every core)",
            ));
        }
        if tr.warmup_steps < a.batch_size as u64 || tr.warmup_steps > a.buffer_size as u64 {
            return Err(bad(
                "train.warmup_steps",
                tr.warmup_steps,
                format!(
                    "in [sac.batch_size = {}, sac.buffer_size = {}]",
                    a.batch_size, a.buffer_size
                ),
            ));
        }
        non_negative("train.budget_minutes", tr.budget_minutes, 1e6, "")?;
        if tr.budget_env_steps == 0 && tr.budget_updates == 0 && tr.budget_minutes == 0.0 {
            return Err(bad(
                "train.budget_env_steps / budget_updates / budget_minutes",
                "all 0",
                "at least one budget > 0",
            ));
        }
        if a.learning_rate_final != 1.0 && tr.budget_updates == 0 {
            return Err(bad(
                "sac.learning_rate_final",
                a.learning_rate_final,
                "1 without an update budget (train.budget_updates = 0): the schedule runs over it",
            ));
        }
        if !(1..=100).contains(&a.n_step) {
            return Err(bad("sac.n_step", a.n_step, "in [1, 100]"));
        }
        if a.n_step != 1 && tr.learner == Learner::Device {
            return Err(bad(
                "sac.n_step",
                a.n_step,
                "1 with train.learner = \"device\" (its minibatch is gathered on the device, one step each)",
            ));
        }
        if a.learning_rate_final != 1.0 && tr.learner == Learner::Device {
            return Err(bad(
                "sac.learning_rate_final",
                a.learning_rate_final,
                "1 with train.learner = \"device\" (its Adam steps at a constant rate)",
            ));
        }
        if !(1..=4096).contains(&tr.eval_episodes) {
            return Err(bad("train.eval_episodes", tr.eval_episodes, "in [1, 4096]"));
        }
        if tr.log_every_updates == 0 {
            return Err(bad("train.log_every_updates", 0, ">= 1"));
        }
        if tr.select_every_updates > 0 {
            grid_lists(
                "train.select",
                &tr.select_alphas,
                &tr.select_delays,
                max_delay,
            )?;
            if !(1..=100_000).contains(&tr.select_runs) {
                return Err(bad("train.select_runs", tr.select_runs, "in [1, 100000]"));
            }
            if !(tr.select_fast_alphas.is_empty() && tr.select_fast_delays.is_empty()) {
                grid_lists(
                    "train.select_fast",
                    &tr.select_fast_alphas,
                    &tr.select_fast_delays,
                    max_delay,
                )?;
            }
        }
        if tr.trim_policy && self.task.observe_command && self.task.thrust_washout == 0.0 {
            return Err(bad(
                "train.trim_policy",
                true,
                "false when the actor observes its absolute thrust (task.observe_command with task.thrust_washout = 0): its equilibrium action differs with the mass",
            ));
        }

        let l = &self.lqg;
        positive("lqg.q_pos", l.q_pos, 1e9, "")?;
        non_negative("lqg.q_vel", l.q_vel, 1e9, "")?;
        non_negative("lqg.q_acc", l.q_acc, 1e9, "")?;
        positive("lqg.r_jerk", l.r_jerk, 1e9, "")?;
        positive("lqg.accel_jerk_std", l.accel_jerk_std, 1e4, "m/s^3")?;
        positive("lqg.meas_std", l.meas_std, 10.0, "m")?;
        positive(
            "lqg.initial_velocity_std",
            l.initial_velocity_std,
            1e3,
            "m/s",
        )?;
        positive("lqg.initial_accel_std", l.initial_accel_std, 1e3, "m/s^2")?;
        non_negative("lqg.yaw_gain", l.yaw_gain, 1e3, "1/s")?;

        let e = &self.eval;
        grid_lists("eval", &e.alphas, &e.delays, max_delay)?;
        if !(1..=100_000).contains(&e.runs) {
            return Err(bad("eval.runs", e.runs, "in [1, 100000]"));
        }
        positive("eval.duration", e.duration, 1e5, "s")?;
        interval("eval.period_factor", e.period_factor, 1e-3, 1e4, true, "")?;
        interval("eval.ramp_speed", e.ramp_speed, 0.0, 100.0, true, " m/s")?;
        non_negative("eval.spawn_std", e.spawn_std, 10.0, "m")?;
        amplitudes("eval", e.amplitude_xy, e.amplitude_z)?;
        lost_distance(
            "eval.lost_distance",
            e.lost_distance,
            self.task.min_distance,
        )?;
        let steps = e.duration / d.sampling_time;
        if (steps - steps.round()).abs() > 1e-6 {
            return Err(bad(
                "eval.duration",
                e.duration,
                format!(
                    "a whole multiple of dynamics.sampling_time = {} s",
                    d.sampling_time
                ),
            ));
        }
        for (name, v) in [
            ("fixed", e.weights.fixed),
            ("sinusoid", e.weights.sinusoid),
            ("ramp", e.weights.ramp),
        ] {
            non_negative(&format!("eval.weights.{name}"), v, 1e6, "")?;
        }
        if e.weights.fixed + e.weights.sinusoid + e.weights.ramp <= 0.0 {
            return Err(bad("eval.weights", "all zero", "at least one weight > 0"));
        }
        non_negative("eval.stop_probability", e.stop_probability, 1.0, "")?; // a probability: in [0, 1]
        if e.start_thrust == StartThrust::Hover {
            if let Some(a) = e.alphas.iter().find(|a| {
                !(d.hover_thrust(**a) >= d.thrust_min && d.hover_thrust(**a) <= d.thrust_max)
            }) {
                return Err(bad(
                    "eval.alphas",
                    a,
                    format!(
                        "with eval.start_thrust = \"hover\": alpha m0 g inside [thrust_min, thrust_max] = [{}, {}] N",
                        d.thrust_min, d.thrust_max
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// The gains and delays of a grid (`eval` or `train.select`): non-empty lists of gains in
/// (0, 10] and of delays in [0, `max_delay`] s, named `{prefix}_alphas` / `{prefix}.alphas`.
fn grid_lists(
    prefix: &str,
    alphas: &[f64],
    delays: &[f64],
    max_delay: f64,
) -> Result<(), ConfigError> {
    let sep = if prefix.contains('.') { "_" } else { "." };
    if alphas.is_empty() || alphas.iter().any(|a| !(*a > 0.0 && *a <= 10.0)) {
        return Err(bad(
            &format!("{prefix}{sep}alphas"),
            format!("{alphas:?}"),
            "a non-empty list of values in (0, 10]",
        ));
    }
    if delays.is_empty() || delays.iter().any(|d| !(*d >= 0.0 && *d <= max_delay)) {
        return Err(bad(
            &format!("{prefix}{sep}delays"),
            format!("{delays:?}"),
            format!("a non-empty list of values in [0, {max_delay}] s"),
        ));
    }
    Ok(())
}

fn positive(field: &str, v: f64, max: f64, unit: &str) -> Result<(), ConfigError> {
    if v > 0.0 && v <= max {
        Ok(())
    } else {
        Err(bad(
            field,
            v,
            format!("in (0, {max}] {unit}").trim_end().to_string(),
        ))
    }
}

/// A section's sinusoid amplitude ranges: each an interval with a positive lower bound (the
/// frequency is f = 1 / (A k)).
fn amplitudes(section: &str, xy: [f64; 2], z: [f64; 2]) -> Result<(), ConfigError> {
    for (key, r) in [("amplitude_xy", xy), ("amplitude_z", z)] {
        let name = format!("{section}.{key}");
        interval(&name, r, 0.0, 1e4, true, " m")?;
        if r[0] <= 0.0 {
            return Err(bad(
                &name,
                format!("{r:?}"),
                "an interval [lo, hi] with lo > 0 m (f = 1 / (A k))",
            ));
        }
    }
    Ok(())
}

/// A lost-target distance `v` (field `name`): beyond the keep-out radius `y_m`, at most 10 km.
fn lost_distance(name: &str, v: f64, y_m: f64) -> Result<(), ConfigError> {
    if v > y_m && v <= 1e4 {
        Ok(())
    } else {
        Err(bad(name, v, format!("in (min_distance = {y_m}, 1e4] m")))
    }
}

fn non_negative(field: &str, v: f64, max: f64, unit: &str) -> Result<(), ConfigError> {
    if (0.0..=max).contains(&v) {
        Ok(())
    } else {
        Err(bad(
            field,
            v,
            format!("in [0, {max}] {unit}").trim_end().to_string(),
        ))
    }
}

/// `[lo, hi]` with `min <= lo <= hi <= max` (`min < lo` when `!lo_inclusive`).
fn interval(
    field: &str,
    r: [f64; 2],
    min: f64,
    max: f64,
    lo_inclusive: bool,
    unit: &str,
) -> Result<(), ConfigError> {
    let lo_ok = if lo_inclusive {
        r[0] >= min
    } else {
        r[0] > min
    };
    let open = if lo_inclusive { "[" } else { "(" };
    if !(lo_ok && r[1] <= max && r[0] <= r[1]) {
        return Err(bad(
            field,
            format!("[{}, {}]", r[0], r[1]),
            format!("[min, max] with min <= max inside {open}{min}, {max}]{unit}"),
        ));
    }
    Ok(())
}
