//! The exported policy file: the actor alone, plus what it was trained with (observation
//! layout, action scaling, the config), checked at load so a policy is never silently run
//! against an environment it does not fit.

use super::checkpoint::{LoadedTensors, Tensors};
use super::squash::{mean_action, ACT};
use crate::env::dynamics::action_to_command;
use crate::env::observe::{actor_observation, own_state_dim};
use crate::env::params::thrust_rate_mapping;
use crate::env::SimParams;
use crate::nn::{Activations, Mlp};
use anyhow::{bail, ensure, Context, Result};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::Path;

/// Observation layout tag: the noisy error history e + w, oldest first, 3 values per step.
pub const OBS_LAYOUT: &str = "noisy-error-history-oldest-first/v1";
/// Observation layout tag with `task.observe_command`: [`OBS_LAYOUT`], then the thrust and the
/// last command (`env::observe::command_features`).
pub const OBS_LAYOUT_COMMAND: &str = "noisy-error-history-oldest-first+thrust+last-command/v1";
/// Observation layout tag with `task.observe_command` and `task.thrust_washout`: as
/// [`OBS_LAYOUT_COMMAND`], the thrust relative to its low-pass filter
/// ([`PolicyMeta::thrust_washout_gain`]).
pub const OBS_LAYOUT_COMMAND_WASHOUT: &str =
    "noisy-error-history-oldest-first+thrust-washout+last-command/v1";
/// Observation layout tag with `task.observe_attitude`: [`OBS_LAYOUT`], then R^T e3
/// (`env::observe::attitude_features`), then as [`OBS_LAYOUT_COMMAND`].
pub const OBS_LAYOUT_ATTITUDE_COMMAND: &str =
    "noisy-error-history-oldest-first+up-in-body+thrust+last-command/v1";
/// As [`OBS_LAYOUT_ATTITUDE_COMMAND`] with the thrust washout of [`OBS_LAYOUT_COMMAND_WASHOUT`].
pub const OBS_LAYOUT_ATTITUDE_COMMAND_WASHOUT: &str =
    "noisy-error-history-oldest-first+up-in-body+thrust-washout+last-command/v1";

/// With `task.observe_filter`: as [`OBS_LAYOUT_ATTITUDE_COMMAND`] with the filter's relative
/// velocity and acceleration (`env::filter::filter_features`) after the attitude.
pub const OBS_LAYOUT_ATTITUDE_FILTER_COMMAND: &str =
    "noisy-error-history-oldest-first+up-in-body+filtered-rates+thrust+last-command/v1";
/// As [`OBS_LAYOUT_ATTITUDE_FILTER_COMMAND`] with the thrust washout.
pub const OBS_LAYOUT_ATTITUDE_FILTER_COMMAND_WASHOUT: &str =
    "noisy-error-history-oldest-first+up-in-body+filtered-rates+thrust-washout+last-command/v1";

/// What an observation layout reads after the error history.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Sensors {
    /// The command state (`task.observe_command`).
    command: bool,
    /// The thrust relative to its low-pass (`task.thrust_washout` > 0).
    washout: bool,
    /// The attitude R^T e3 (`task.observe_attitude`).
    attitude: bool,
    /// The filter's estimates (`task.observe_filter`).
    filter: bool,
}

const fn sensors(command: bool, washout: bool, attitude: bool, filter: bool) -> Sensors {
    Sensors {
        command,
        washout,
        attitude,
        filter,
    }
}

/// Each observation layout: its tag and the sensors it implies.
const OBS_LAYOUTS: [(&str, Sensors); 7] = [
    (OBS_LAYOUT, sensors(false, false, false, false)),
    (OBS_LAYOUT_COMMAND, sensors(true, false, false, false)),
    (
        OBS_LAYOUT_COMMAND_WASHOUT,
        sensors(true, true, false, false),
    ),
    (
        OBS_LAYOUT_ATTITUDE_COMMAND,
        sensors(true, false, true, false),
    ),
    (
        OBS_LAYOUT_ATTITUDE_COMMAND_WASHOUT,
        sensors(true, true, true, false),
    ),
    (
        OBS_LAYOUT_ATTITUDE_FILTER_COMMAND,
        sensors(true, false, true, true),
    ),
    (
        OBS_LAYOUT_ATTITUDE_FILTER_COMMAND_WASHOUT,
        sensors(true, true, true, true),
    ),
];

/// The observation layout tag of environments built from `sim`.
pub fn obs_layout(sim: &SimParams) -> &'static str {
    let command = sim.observe_command != 0;
    let attitude = command && sim.observe_attitude != 0;
    let key = sensors(
        command,
        command && sim.thrust_washout_gain > 0.0,
        attitude,
        attitude && sim.observe_filter != 0,
    );
    OBS_LAYOUTS
        .iter()
        .find(|l| l.1 == key)
        .expect("every sensor set has a layout")
        .0
}

/// The sensors of a layout tag; `None` for a tag this build does not know.
fn layout_sensors(tag: &str) -> Option<Sensors> {
    OBS_LAYOUTS.iter().find(|l| l.0 == tag).map(|l| l.1)
}

/// The time constant tau, s, of a low-pass gain `g` per step of `ts` s (inverts
/// `env::params::washout_gain`); 0 for no filter.
fn washout_tau(g: f32, ts: f32) -> f64 {
    if g > 0.0 {
        -f64::from(ts) / (1.0 - f64::from(g)).ln()
    } else {
        0.0
    }
}
/// Action layout tag: tanh(mu) in [-1, 1]^4, scaled to [w_x, w_y, w_z] rad/s and lambda N/s.
pub const ACTION_LAYOUT: &str = "tanh-normalised-[wx,wy,wz,lambda]/v1";
/// Action layout tag with `task.thrust_rate_mapping = "relative_above_hover"`: the thrust rate
/// scaled by max(f / (m0 g), 1).
pub const ACTION_LAYOUT_RELATIVE_ABOVE_HOVER: &str =
    "tanh-normalised-[wx,wy,wz,lambda*max(f/(m0g),1)]/v1";

/// Each thrust-rate mapping: its [`thrust_rate_mapping`] code, its action layout tag and its
/// name in `task.thrust_rate_mapping`.
const ACTION_LAYOUTS: [(u32, &str, &str); 2] = [
    (thrust_rate_mapping::ABSOLUTE, ACTION_LAYOUT, "absolute"),
    (
        thrust_rate_mapping::RELATIVE_ABOVE_HOVER,
        ACTION_LAYOUT_RELATIVE_ABOVE_HOVER,
        "relative_above_hover",
    ),
];

/// The `task.thrust_rate_mapping` name of a [`thrust_rate_mapping`] code.
fn mapping_name(code: u32) -> &'static str {
    ACTION_LAYOUTS
        .iter()
        .find(|l| l.0 == code)
        .map_or("unknown", |l| l.2)
}

/// The action layout tag of environments built from `sim`.
pub fn action_layout(sim: &SimParams) -> &'static str {
    ACTION_LAYOUTS
        .iter()
        .find(|l| l.0 == sim.thrust_rate_mapping)
        .map_or(ACTION_LAYOUT, |l| l.1)
}

/// The covariance model of `sim`'s filter as a policy file records it
/// ([`PolicyMeta::filter_covariance`]): zero without a prior.
fn filter_covariance(sim: &SimParams) -> [f32; 4] {
    if sim.filter_prior_v > 0.0 {
        [
            sim.filter_jerk_var,
            sim.filter_meas_var,
            sim.filter_prior_v,
            sim.filter_prior_b,
        ]
    } else {
        [0.0; 4]
    }
}

/// Version of the policy file format this build writes and reads (`PolicyMeta::format_version`).
pub const POLICY_FORMAT_VERSION: u32 = 1;

/// What a policy file says about itself.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyMeta {
    /// [`POLICY_FORMAT_VERSION`] of the build that wrote the file.
    pub format_version: u32,
    /// [`OBS_LAYOUT`], [`OBS_LAYOUT_COMMAND`], [`OBS_LAYOUT_COMMAND_WASHOUT`] or one of them
    /// with the attitude ([`OBS_LAYOUT_ATTITUDE_COMMAND`], [`OBS_LAYOUT_ATTITUDE_COMMAND_WASHOUT`]):
    /// the training environment's.
    pub obs_layout: String,
    /// The observed thrust's low-pass gain per step (`SimParams::thrust_washout_gain`; 0: no
    /// washout).
    pub thrust_washout_gain: f32,
    /// With a filtered-rates layout: the filter's steady-state gain `[L_d, L_v, L_b]`
    /// (`env::filter`; absent from older files: zero, no filter).
    #[serde(default)]
    pub filter_gain: [f32; 3],
    /// Gravity g, m/s^2: with the filter, the own acceleration is `g (f / (m0 g)) R e3 - g e3`
    /// (absent from older files: 0, unused without the filter).
    #[serde(default)]
    pub gravity: f32,
    /// With the filter and a prior (`task.filter_prior`): its covariance model
    /// `[sigma_j^2, sigma_w^2, sigma_v^2, sigma_b^2]` (`SimParams::filter_jerk_var`,
    /// `filter_meas_var`, `filter_prior_v`, `filter_prior_b`); zero (and absent from older
    /// files): the steady-state `filter_gain` from the first reading on.
    #[serde(default)]
    pub filter_covariance: [f32; 4],
    /// The norm each error reading in the history is clipped to, m (`SimParams::error_clip`;
    /// 0, and absent from older files: no clip).
    #[serde(default)]
    pub error_clip: f32,
    /// [`ACTION_LAYOUT`] or [`ACTION_LAYOUT_RELATIVE_ABOVE_HOVER`]:
    /// the training environment's.
    pub action_layout: String,
    /// History length H.
    pub history_len: u32,
    /// Sampling time t_s the policy acts at, s (`dynamics.sampling_time`).
    pub sampling_time: f32,
    /// Nominal hover thrust m0 g, N: the observed thrust's and the thrust-rate mapping's unit.
    pub nominal_hover_thrust: f32,
    /// Set point y_r, m.
    pub set_point: [f32; 3],
    /// Body-rate scale of an action of 1, rad/s.
    pub max_body_rate: f32,
    /// Thrust-rate scale of an action of 1, N/s.
    pub max_thrust_rate: f32,
    /// The policy's output is `action_scale * tanh(mu)`.
    pub action_scale: [f32; ACT],
    /// Subtracted from every scaled action: the trim that makes the equilibrium observation's
    /// action zero ([`Policy::trimmed`]; zero: untrimmed).
    pub action_trim: [f32; ACT],
    /// Actor layer sizes.
    pub actor_sizes: Vec<usize>,
    /// Crate version that wrote the file.
    pub crate_version: String,
    /// Training provenance: seed, env steps, updates, wall-clock minutes, config (TOML).
    pub provenance: HashMap<String, String>,
}

impl PolicyMeta {
    /// Check every field against its range and the actor's shape against the layout; the first
    /// violation is returned, naming the field, its value and what is allowed.
    pub fn validate(&self) -> Result<()> {
        let known_obs = OBS_LAYOUTS.map(|l| l.0);
        if !known_obs.contains(&self.obs_layout.as_str()) {
            bail!(
                "obs_layout = {:?}: must be one of {known_obs:?}",
                self.obs_layout
            );
        }
        if !ACTION_LAYOUTS.iter().any(|l| l.1 == self.action_layout) {
            let known: Vec<&str> = ACTION_LAYOUTS.iter().map(|l| l.1).collect();
            bail!(
                "action_layout = {:?}: must be one of {known:?}",
                self.action_layout
            );
        }
        let in_range = |field: &str, v: f32, lo: f32, hi: f32, lo_open: bool| -> Result<()> {
            let ok = v.is_finite() && if lo_open { v > lo } else { v >= lo } && v <= hi;
            ensure!(
                ok,
                "{field} = {v}: must be in {}{lo}, {hi}]",
                if lo_open { "(" } else { "[" }
            );
            Ok(())
        };
        let max_h = crate::limits::MAX_HISTORY;
        ensure!(
            (1..=max_h).contains(&self.history_len),
            "history_len = {}: must be in [1, {max_h}]",
            self.history_len
        );
        in_range("sampling_time", self.sampling_time, 0.0, 1.0, true)?;
        in_range(
            "nominal_hover_thrust",
            self.nominal_hover_thrust,
            0.0,
            1e7,
            true,
        )?;
        in_range(
            "thrust_washout_gain",
            self.thrust_washout_gain,
            0.0,
            0.999_999,
            false,
        )?;
        in_range("error_clip", self.error_clip, 0.0, 1e3, false)?;
        for (i, v) in self.set_point.iter().enumerate() {
            in_range(&format!("set_point[{i}]"), *v, -100.0, 100.0, false)?;
        }
        in_range("max_body_rate", self.max_body_rate, 0.0, 100.0, true)?;
        in_range("max_thrust_rate", self.max_thrust_rate, 0.0, 1e4, true)?;
        for (i, s) in self.action_scale.iter().enumerate() {
            in_range(&format!("action_scale[{i}]"), *s, 0.0, 1.0, true)?;
        }
        for (i, (t, s)) in self.action_trim.iter().zip(self.action_scale).enumerate() {
            // The trim is an action of the untrimmed policy, so no larger than its scale.
            in_range(&format!("action_trim[{i}]"), *t, -s, s, false)?;
        }
        let sizes = &self.actor_sizes;
        super::checkpoint::check_layer_sizes("actor_sizes", sizes)?;
        let sensors = layout_sensors(&self.obs_layout).expect("checked above");
        let extra = own_state_dim(sensors.command, sensors.attitude, sensors.filter);
        if sensors.filter {
            for (i, name) in ["d", "v", "b"].iter().enumerate() {
                let hi = if i == 0 { 1.0 } else { 1e6 };
                in_range(
                    &format!("filter_gain[{i}] (L_{name})"),
                    self.filter_gain[i],
                    0.0,
                    hi,
                    true,
                )?;
            }
            in_range("gravity", self.gravity, 0.0, 100.0, true)?;
            if self.filter_covariance != [0.0; 4] {
                for (i, name) in [
                    "jerk",
                    "measurement",
                    "prior velocity",
                    "prior acceleration",
                ]
                .iter()
                .enumerate()
                {
                    in_range(
                        &format!("filter_covariance[{i}] ({name} variance)"),
                        self.filter_covariance[i],
                        0.0,
                        1e12,
                        true,
                    )?;
                }
            }
        }
        let width = 3 * self.history_len as usize + extra;
        ensure!(
            sizes[0] == width,
            "actor_sizes[0] = {}: must be the observation width 3 history_len + {extra} = {width} of layout {:?}",
            sizes[0],
            self.obs_layout
        );
        ensure!(
            *sizes.last().unwrap() == 2 * ACT,
            "actor_sizes = {sizes:?}: the last width must be {} (mean and log-std of 4 actions)",
            2 * ACT
        );
        Ok(())
    }
}

/// Policy units (tanh's range [-1, 1]) to environment units (fractions of the saturation):
/// `a_j = s_j t_j`. The critics and the replay buffer work in policy units.
pub fn scale_actions(actions: &mut [f32], scale: [f32; ACT]) {
    for row in actions.chunks_exact_mut(ACT) {
        row.iter_mut().zip(scale).for_each(|(a, s)| *a *= s);
    }
}

/// A deterministic policy: `u = s tanh(mu(o)) - trim`.
#[derive(Clone, Debug)]
pub struct Policy {
    /// The actor network.
    pub actor: Mlp,
    /// Its metadata.
    pub meta: PolicyMeta,
    ws: Activations,
}

impl Policy {
    /// Wrap an actor trained on `sim` with action scale `action_scale`.
    pub fn new(
        actor: Mlp,
        sim: &SimParams,
        action_scale: [f32; ACT],
        provenance: HashMap<String, String>,
    ) -> Self {
        let meta = PolicyMeta {
            format_version: POLICY_FORMAT_VERSION,
            obs_layout: obs_layout(sim).into(),
            thrust_washout_gain: sim.thrust_washout_gain,
            filter_gain: if sim.observe_filter != 0 {
                [sim.filter_gain_d, sim.filter_gain_v, sim.filter_gain_b]
            } else {
                [0.0; 3]
            },
            gravity: sim.gravity,
            filter_covariance: if sim.observe_filter != 0 {
                filter_covariance(sim)
            } else {
                [0.0; 4]
            },
            error_clip: sim.error_clip,
            action_layout: action_layout(sim).into(),
            history_len: sim.history_len,
            sampling_time: sim.ts,
            nominal_hover_thrust: sim.nominal_hover_thrust(),
            set_point: sim.set_point(),
            max_body_rate: sim.max_body_rate,
            max_thrust_rate: sim.max_thrust_rate,
            action_scale,
            action_trim: [0.0; ACT],
            actor_sizes: actor.sizes.clone(),
            crate_version: env!("CARGO_PKG_VERSION").into(),
            provenance,
        };
        Policy {
            actor,
            meta,
            ws: Activations::default(),
        }
    }

    /// Write the policy file (atomically).
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut t = Tensors::default();
        t.add_mlp("actor", &self.actor);
        t.write(
            path,
            HashMap::from([(
                "mavtrack_policy".to_string(),
                serde_json::to_string(&self.meta)?,
            )]),
        )
    }

    /// Read a policy file: its format version, metadata (every value in its range) and actor
    /// (F32 tensors of the recorded shapes, finite) are checked, and a bad one is refused
    /// naming the field and the allowed range.
    pub fn load(path: &Path) -> Result<Self> {
        let t = LoadedTensors::read(path)?;
        let text = t.meta.get("mavtrack_policy").with_context(|| {
            format!(
                "{}: not a mavtrack policy file (no metadata)",
                path.display()
            )
        })?;
        let version = serde_json::from_str::<serde_json::Value>(text)
            .ok()
            .and_then(|v| v.get("format_version").and_then(|f| f.as_u64()));
        if version != Some(u64::from(POLICY_FORMAT_VERSION)) {
            let found = version.map_or(
                "none (a file from before format versions)".to_string(),
                |v| v.to_string(),
            );
            bail!("{}: policy format version {found}; this build reads version {POLICY_FORMAT_VERSION}", path.display());
        }
        let meta: PolicyMeta = serde_json::from_str(text)
            .with_context(|| format!("{}: policy metadata unreadable", path.display()))?;
        meta.validate()
            .with_context(|| format!("{}: invalid policy metadata", path.display()))?;
        let actor = t.mlp("actor", &meta.actor_sizes)?;
        Ok(Policy {
            actor,
            meta,
            ws: Activations::default(),
        })
    }

    /// Whether the policy reads the command state after the history (`task.observe_command`).
    pub fn observes_command(&self) -> bool {
        layout_sensors(&self.meta.obs_layout).is_some_and(|l| l.command)
    }

    /// Whether the policy reads its thrust washed out, `(f - f_lp) / (m0 g)`
    /// (`task.thrust_washout` > 0), rather than `f / (m0 g) - 1`; false without the command state.
    pub fn observes_thrust_washout(&self) -> bool {
        layout_sensors(&self.meta.obs_layout).is_some_and(|l| l.washout)
    }

    /// Whether the policy reads its attitude before the command state (`task.observe_attitude`).
    pub fn observes_attitude(&self) -> bool {
        layout_sensors(&self.meta.obs_layout).is_some_and(|l| l.attitude)
    }

    /// Whether the policy reads the filter's relative velocity and acceleration after the
    /// attitude (`task.observe_filter`).
    pub fn observes_filter(&self) -> bool {
        layout_sensors(&self.meta.obs_layout).is_some_and(|l| l.filter)
    }

    /// The [`thrust_rate_mapping`] code of the policy's thrust-rate action
    /// (`task.thrust_rate_mapping`); `None` for a layout this build does not know.
    pub fn thrust_rate_mapping(&self) -> Option<u32> {
        ACTION_LAYOUTS
            .iter()
            .find(|l| l.1 == self.meta.action_layout)
            .map(|l| l.0)
    }

    /// Give `sim` the sensor set and the action mapping this policy was trained with: whether
    /// the actor observes its command state, the thrust washout, the attitude, the filter (and its
    /// gains), the error clip, and how its thrust-rate action
    /// maps to N/s (an unknown layout leaves the mapping for [`Self::check_compatible`] to
    /// refuse). The plant's parameters stay as they are.
    pub fn fit_sensors(&self, sim: &mut SimParams) {
        sim.observe_command = u32::from(self.observes_command());
        sim.observe_attitude = u32::from(self.observes_attitude());
        sim.observe_filter = u32::from(self.observes_filter());
        [sim.filter_gain_d, sim.filter_gain_v, sim.filter_gain_b] = self.meta.filter_gain;
        if self.observes_filter() {
            [
                sim.filter_jerk_var,
                sim.filter_meas_var,
                sim.filter_prior_v,
                sim.filter_prior_b,
            ] = self.meta.filter_covariance;
        }
        sim.thrust_washout_gain = self.meta.thrust_washout_gain;
        sim.error_clip = self.meta.error_clip;
        if let Some(code) = self.thrust_rate_mapping() {
            sim.thrust_rate_mapping = code;
        }
    }

    /// The environment parameters of `cfg` with this policy's sensors ([`Self::fit_sensors`]),
    /// checked against its contract ([`Self::check_compatible`]): what every caller that runs
    /// a policy on a config's plant starts from.
    pub fn fitted_sim(&self, cfg: &crate::config::Config) -> Result<SimParams> {
        let mut sim = SimParams::from_config(cfg);
        self.fit_sensors(&mut sim);
        self.check_compatible(&sim)?;
        Ok(sim)
    }

    /// Refuse to run against an environment whose observation or action contract differs:
    /// the error names the config key and both values.
    pub fn check_compatible(&self, sim: &SimParams) -> Result<()> {
        self.meta.validate()?;
        let m = &self.meta;
        // One scalar of the contract: its config key, the policy's value, the config's, the unit.
        let same = |key: &str, policy: f32, config: f32, unit: &str| -> Result<()> {
            ensure!(policy == config, "policy was trained with {key} = {policy} {unit} but the config has {config} {unit}");
            Ok(())
        };
        if self.observes_command() != (sim.observe_command != 0) {
            bail!(
                "policy was trained with task.observe_command = {} but the environment has {} (observation layout {:?})",
                self.observes_command(), sim.observe_command != 0, m.obs_layout
            );
        }
        if self.observes_attitude() != (sim.observe_attitude != 0) {
            bail!(
                "policy was trained with task.observe_attitude = {} but the environment has {} (observation layout {:?})",
                self.observes_attitude(), sim.observe_attitude != 0, m.obs_layout
            );
        }
        if self.observes_filter() != (sim.observe_filter != 0) {
            bail!(
                "policy was trained with task.observe_filter = {} but the environment has {} (observation layout {:?})",
                self.observes_filter(), sim.observe_filter != 0, m.obs_layout
            );
        }
        if self.observes_filter() {
            let config = [sim.filter_gain_d, sim.filter_gain_v, sim.filter_gain_b];
            ensure!(
                m.filter_gain == config,
                "policy was trained with the filter gain {:?} but the config's task.filter_jerk_std and task.noise_std give {config:?}",
                m.filter_gain
            );
            same("dynamics.gravity", m.gravity, sim.gravity, "m/s^2")?;
            let config = filter_covariance(sim);
            ensure!(
                m.filter_covariance == config,
                "policy was trained with the filter covariance model {:?} but the config's task.filter_prior, task.filter_jerk_std and task.noise_std give {config:?}",
                m.filter_covariance
            );
        }
        if m.thrust_washout_gain != sim.thrust_washout_gain {
            bail!(
                "policy was trained with task.thrust_washout = {:.4} s but the environment has {:.4} s (observation layout {:?})",
                washout_tau(m.thrust_washout_gain, sim.ts), washout_tau(sim.thrust_washout_gain, sim.ts), m.obs_layout
            );
        }
        if m.obs_layout != obs_layout(sim) {
            bail!(
                "policy observation layout {:?} is not the environment's {:?}",
                m.obs_layout,
                obs_layout(sim)
            );
        }
        let mapping = self
            .thrust_rate_mapping()
            .expect("checked at load and construction");
        if mapping != sim.thrust_rate_mapping {
            bail!(
                "policy was trained with task.thrust_rate_mapping = {:?} but the environment has {:?} (action layout {:?})",
                mapping_name(mapping), mapping_name(sim.thrust_rate_mapping), m.action_layout
            );
        }
        same("dynamics.sampling_time", m.sampling_time, sim.ts, "s")?;
        if m.history_len != sim.history_len {
            bail!(
                "policy was trained with task.history_len = {} but the config has {}",
                m.history_len,
                sim.history_len
            );
        }
        if m.actor_sizes[0] != sim.actor_obs_dim() {
            bail!(
                "policy reads {} values but the config's observation has {} (3 task.history_len + the command state)",
                m.actor_sizes[0],
                sim.actor_obs_dim()
            );
        }
        if m.set_point != sim.set_point() {
            bail!(
                "policy was trained with task.set_point = {:?} m but the config has {:?} m",
                m.set_point,
                sim.set_point()
            );
        }
        same(
            "dynamics.max_body_rate",
            m.max_body_rate,
            sim.max_body_rate,
            "rad/s",
        )?;
        same(
            "dynamics.max_thrust_rate",
            m.max_thrust_rate,
            sim.max_thrust_rate,
            "N/s",
        )?;
        same(
            "m0 g (dynamics.nominal_mass x dynamics.gravity)",
            m.nominal_hover_thrust,
            sim.nominal_hover_thrust(),
            "N",
        )?;
        Ok(())
    }

    /// The observation of an equilibrium: an all-zero error history (the target held at the set
    /// point, noise-free), level flight, no last command, and with the command state the thrust
    /// `thrust` N (hover is alpha m0 g), its low-pass filter settled there, read through the policy's own
    /// sensors ([`Self::fit_sensors`]) whatever `sim`'s.
    pub fn equilibrium_observation(&self, sim: &SimParams, thrust: f32) -> Vec<f32> {
        let mut sensors = *sim;
        self.fit_sensors(&mut sensors);
        let mut obs = vec![0.0f32; self.actor.input_dim()];
        let history = vec![0.0f32; 3 * self.meta.history_len as usize];
        let level =
            crate::env::EnvState::start([0.0; 3], [0.0; 3], [1.0, 0.0, 0.0, 0.0], thrust, 0);
        actor_observation(&sensors, &history, &level, &mut obs);
        obs
    }

    /// The action at the equilibrium observation (trim included), in rad/s and N/s. A
    /// rate-commanded vehicle in equilibrium needs zero in every channel; what the policy
    /// outputs instead is what it holds an error against.
    pub fn equilibrium_action(&mut self, sim: &SimParams, thrust: f32) -> [f32; ACT] {
        let obs = self.equilibrium_observation(sim, thrust);
        let mut a = [0.0f32; ACT];
        self.act(&obs, &mut a);
        let mut actuator = *sim;
        self.fit_sensors(&mut actuator);
        action_to_command(&actuator, a, thrust)
    }

    /// The equilibrium action for the hover thrust of each alpha of `c`'s evaluation grid, as
    /// a markdown table (`mavtrack probe`): what the policy holds a steady offset against.
    pub fn equilibrium_table(&mut self, c: &crate::config::Config) -> Result<String> {
        let sim = self.fitted_sim(c)?;
        let mut t = format!("observation layout {}\n", self.meta.obs_layout);
        t.push_str("| alpha | hover thrust (N) | w_x (rad/s) | w_y (rad/s) | w_z (rad/s) | lambda (N/s) |\n|---:|---:|---:|---:|---:|---:|\n");
        for &alpha in &c.eval.alphas {
            let f = c.dynamics.hover_thrust(alpha);
            let u = self.equilibrium_action(&sim, f as f32);
            t.push_str(&format!(
                "| {alpha:.2} | {f:.2} | {:.3} | {:.3} | {:.3} | {:.2} |\n",
                u[0], u[1], u[2], u[3]
            ));
        }
        Ok(t)
    }

    /// This policy trimmed: `action_trim` is set to its untrimmed action at the equilibrium
    /// observation, so that the trimmed policy outputs exactly zero there and, being an
    /// equilibrium of the closed loop, holds a still target at zero error instead of at the
    /// offset where its feedback cancels that action. The feedback (the derivative of the
    /// action in the observation) is unchanged. Only for layouts whose equilibrium
    /// observation is the same at every mass: the paper's and the washed-out thrust; with the
    /// absolute thrust it is not, and one trim would suit one mass (a clear error).
    pub fn trimmed(&self, sim: &SimParams) -> Result<Policy> {
        if self.observes_command() && !self.observes_thrust_washout() {
            bail!(
                "a policy that observes its absolute thrust (layout {:?}) has a different equilibrium action at every mass; \
                 only policies trained with task.observe_command = false or task.thrust_washout > 0 can be trimmed",
                self.meta.obs_layout
            );
        }
        let mut p = self.clone();
        p.meta.action_trim = [0.0; ACT];
        let obs = p.equilibrium_observation(sim, sim.nominal_hover_thrust());
        let mut trim = [0.0f32; ACT];
        p.act(&obs, &mut trim);
        p.meta.action_trim = trim;
        Ok(p)
    }

    /// Whether the file's actions are trimmed ([`Policy::trimmed`]).
    pub fn is_trimmed(&self) -> bool {
        self.meta.action_trim != [0.0; ACT]
    }

    /// The ensemble of `members` (policies with one contract and one actor shape): one actor
    /// whose mean and log-std are the members' means ([`Mlp::mean_of`]), so its action is
    /// `s tanh(mean_k mu_k)`, untrimmed; trim it with [`Policy::trimmed`] for trimmed members.
    /// Every metadata field but the trim, the actor's shape and the provenance must agree, and
    /// the first that does not is named. The provenance is member 0's, with `members` (their
    /// number) and, where the members record them, each member's `member<k>_seed`,
    /// `member<k>_updates` and `member<k>_selected` (its own choice, so `selected` is dropped).
    pub fn mean_of(members: &[Policy]) -> Result<Policy> {
        ensure!(
            !members.is_empty(),
            "an ensemble needs at least one member policy"
        );
        let contract = |p: &Policy| -> Result<serde_json::Map<String, serde_json::Value>> {
            let mut v = match serde_json::to_value(&p.meta)? {
                serde_json::Value::Object(o) => o,
                _ => bail!("policy metadata is not an object"),
            };
            for k in ["action_trim", "actor_sizes", "provenance", "crate_version"] {
                v.remove(k);
            }
            Ok(v)
        };
        let first = contract(&members[0])?;
        for (k, m) in members.iter().enumerate().skip(1) {
            let other = contract(m)?;
            for (field, value) in &first {
                let theirs = other.get(field).unwrap_or(&serde_json::Value::Null);
                ensure!(
                    theirs == value,
                    "ensemble member {k} has {field} = {theirs}, member 0 {value}: the members must share one contract"
                );
            }
        }
        let actors: Vec<Mlp> = members.iter().map(|m| m.actor.clone()).collect();
        let actor = Mlp::mean_of(&actors).map_err(anyhow::Error::msg)?;
        let mut meta = members[0].meta.clone();
        meta.actor_sizes = actor.sizes.clone();
        meta.action_trim = [0.0; ACT];
        meta.crate_version = env!("CARGO_PKG_VERSION").into();
        meta.provenance
            .insert("members".into(), members.len().to_string());
        meta.provenance.remove("selected");
        for (k, m) in members.iter().enumerate() {
            for key in ["seed", "updates", "selected"] {
                if let Some(v) = m.meta.provenance.get(key) {
                    meta.provenance
                        .insert(format!("member{k}_{key}"), v.clone());
                }
            }
        }
        Ok(Policy {
            actor,
            meta,
            ws: Activations::default(),
        })
    }

    /// Deterministic actions for a batch of actor observations.
    pub fn act(&mut self, obs: &[f32], actions: &mut [f32]) {
        let b = actions.len() / ACT;
        let head = self.actor.forward(obs, b, &mut self.ws);
        mean_action(head, actions);
        scale_actions(actions, self.meta.action_scale);
        let trim = self.meta.action_trim;
        for row in actions.chunks_exact_mut(ACT) {
            row.iter_mut().zip(trim).for_each(|(a, t)| *a -= t);
        }
    }
}
