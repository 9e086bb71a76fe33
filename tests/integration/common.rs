//! Helpers shared by the integration tests.
#![allow(dead_code)]

use mavtrack::config::Config;
use mavtrack::env::params::family;
use mavtrack::env::{EnvState, EpisodeParams, SimParams};

/// The paper config with one deterministic episode: alpha 1, no delay, fixed target at the
/// set point, no noise, no stop.
pub fn easy_config() -> Config {
    let mut c = Config::default();
    c.domain.alpha = [1.0, 1.0];
    c.domain.delay = [0.0, 0.0];
    c.task.noise_std = 0.0;
    c.task.observe_filter = false; // no measurement noise to filter
    c.task.spawn_std = 0.0;
    c.task.far_spawn_fraction = 0.0;
    c.target.weights.fixed = 1.0;
    c.target.weights.sinusoid = 0.0;
    c.target.stop_probability = 0.0;
    c
}

/// Tracker at the origin in hover, identity attitude.
pub fn hover_state(sim: &SimParams) -> EnvState {
    EnvState::start(
        [0.0; 3],
        [0.0; 3],
        [1.0, 0.0, 0.0, 0.0],
        sim.gravity * sim.nominal_mass,
        0,
    )
}

/// Fixed target at `p0`, the given alpha and delay.
pub fn fixed_episode(p0: [f32; 3], alpha: f32, delay: f32) -> EpisodeParams {
    EpisodeParams {
        alpha,
        delay,
        family: family::FIXED,
        stop_start: 0.0,
        stop_duration: 0.0,
        target_p0: p0,
        amplitude: [0.0; 3],
        frequency: [0.0; 3],
        phase: [0.0; 3],
        ramp_velocity: [0.0; 3],
    }
}

/// A deterministic pseudo-random action sequence in [-1, 1]^4 (no RNG state).
pub fn wobble_actions(n: usize, amp: f32) -> Vec<[f32; 4]> {
    (0..n)
        .map(|k| {
            let t = k as f32;
            [
                amp * (0.7 * t).sin(),
                amp * (1.3 * t + 1.0).sin(),
                amp * (0.4 * t + 2.0).sin(),
                amp * (0.9 * t + 0.5).sin(),
            ]
        })
        .collect()
}

/// Max abs difference of two slices.
pub fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// A training run of about a second on the CPU reference (tests never depend on a GPU): small
/// networks, 4 environments, 2 s episodes, 300 updates, an evaluation and a checkpoint every
/// 100 updates, a metrics row every 50.
pub fn tiny_config() -> Config {
    let mut c = Config {
        backend: mavtrack::config::Backend::Cpu,
        ..Config::default()
    };
    c.sac.actor_hidden = vec![32, 32];
    c.sac.critic_hidden = vec![32, 32];
    c.train.members = 1; // one run (the ensemble's own tests set their members)
    c.sac.batch_size = 64;
    c.sac.buffer_size = 5_000;
    c.train.num_envs = 4;
    c.train.updates_per_step = 1;
    c.train.warmup_steps = 200;
    c.train.budget_minutes = 0.0;
    c.train.budget_updates = 300;
    c.train.eval_every_updates = 100;
    c.train.eval_episodes = 2;
    c.train.checkpoint_every_updates = 100;
    c.train.log_every_updates = 50;
    c.task.episode_duration = 2.0;
    c.target.stop_probability = 0.0;
    c.train.select_every_updates = 100;
    c.train.select_alphas = vec![0.8, 1.2];
    c.train.select_delays = vec![0.0, 0.05];
    c.train.select_runs = 2;
    c.eval.duration = 2.0;
    c
}

/// A run's `metrics.csv`, one string per line, without the columns that measure time or memory
/// (found by name): what two runs of the same seed share bit for bit.
pub fn metrics_without_timing(run: &std::path::Path) -> Vec<String> {
    let text = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let timing = ["wall_s", "env_steps_per_s", "updates_per_s", "peak_rss_mb"];
    let keep: Vec<bool> = header.iter().map(|h| !timing.contains(h)).collect();
    assert_eq!(
        keep.iter().filter(|k| !**k).count(),
        timing.len(),
        "every timing column is in the header"
    );
    text.lines()
        .map(|l| {
            l.split(',')
                .zip(&keep)
                .filter(|(_, k)| **k)
                .map(|(v, _)| v)
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect()
}

/// The preferred wgpu adapter's context, or `None` (and a notice naming `what` is skipped)
/// when there is none; with `CI` set a missing adapter fails instead.
pub fn gpu_context(what: &str) -> Option<mavtrack::gpu::GpuContext> {
    match mavtrack::gpu::GpuContext::open(None) {
        Ok(c) => {
            eprintln!("adapter: {} ({:?})", c.info.name, c.info.backend);
            Some(c)
        }
        Err(e) if std::env::var_os("CI").is_some() => {
            panic!("CI is set but no wgpu adapter is usable: {e:#}")
        }
        Err(e) => {
            eprintln!("skipping {what}: {e:#}");
            None
        }
    }
}

/// One environment stepped by the kernel's own functions (`env_reset`, `observe_step`), as the
/// evaluation steps it: its state, episode, history ring, actor observation, and the newest
/// noisy error reading (unclipped), what a controller measures.
pub struct OneEnv {
    pub env: u32,
    pub state: EnvState,
    pub ep: EpisodeParams,
    pub hist: Vec<f32>,
    pub obs: Vec<f32>,
    pub reading: [f32; 3],
}

impl OneEnv {
    /// Environment `env` reset into episode 0 of `sim`'s seed.
    pub fn reset(sim: &SimParams, env: u32) -> Self {
        use mavtrack::env::kernel::{env_reset, EnvSlot};
        let mut e = OneEnv {
            env,
            state: bytemuck::Zeroable::zeroed(),
            ep: bytemuck::Zeroable::zeroed(),
            hist: vec![0.0; sim.history_dim()],
            obs: vec![0.0; sim.actor_obs_dim()],
            reading: [0.0; 3],
        };
        let mut critic = [0.0f32; mavtrack::env::CRITIC_OBS_DIM];
        let mut slot = EnvSlot {
            state: &mut e.state,
            ep: &mut e.ep,
            hist: &mut e.hist,
        };
        env_reset(sim, env, 0, &mut slot, &mut e.obs, &mut critic);
        let hd = sim.history_dim();
        e.reading = [e.obs[hd - 3], e.obs[hd - 2], e.obs[hd - 1]];
        e
    }

    /// One step under the action `a`, without termination or reset.
    pub fn step(&mut self, sim: &SimParams, a: [f32; 4]) -> mavtrack::env::kernel::Stepped {
        use mavtrack::env::kernel::{observe_step, EnvSlot};
        let mut slot = EnvSlot {
            state: &mut self.state,
            ep: &mut self.ep,
            hist: &mut self.hist,
        };
        let stepped = observe_step(sim, self.env, &mut slot, a, &mut self.obs);
        self.reading = stepped.noisy_error;
        stepped
    }
}
