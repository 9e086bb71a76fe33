//! The `mavtrack` command line: one subcommand per job.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use mavtrack::config::Config;
use mavtrack::rollout::ScriptedPolicy;
use std::path::PathBuf;

#[derive(Parser)]
#[command(name = "mavtrack", version, about = "Robust MAV target tracking with deep RL (Dionigi et al., ICAR 2023)")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Validate a config and print it fully resolved.
    Config {
        /// Config file (TOML).
        #[arg(long, default_value = "configs/paper.toml")]
        config: PathBuf,
    },
    /// Replay actions from an initial state, or smoke-run a scripted policy on a batch.
    Rollout {
        /// Config file (TOML).
        #[arg(long, default_value = "configs/paper.toml")]
        config: PathBuf,
        /// Initial state (JSON): tracker p, v, quaternion or rotation, thrust, alpha, delay, target.
        #[arg(long, requires_all = ["actions", "out"], conflicts_with = "policy")]
        init: Option<PathBuf>,
        /// Actions (CSV with a header, 4 normalised columns a0..a3 in [-1, 1]).
        #[arg(long)]
        actions: Option<PathBuf>,
        /// Per-step states, outputs, rewards and flags (CSV).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Scripted policy for a smoke run.
        #[arg(long, value_enum)]
        policy: Option<ScriptedPolicy>,
        /// Environments of the smoke run.
        #[arg(long, default_value_t = 1024)]
        envs: usize,
        /// Batched steps of the smoke run.
        #[arg(long, default_value_t = 800)]
        steps: usize,
    },
    /// Throughput benchmarks.
    Bench {
        #[command(subcommand)]
        what: BenchWhat,
    },
}

#[derive(Subcommand)]
enum BenchWhat {
    /// Environment steps per second of the CPU reference, 1 thread and all threads.
    Env {
        /// Config file (TOML).
        #[arg(long, default_value = "configs/paper.toml")]
        config: PathBuf,
        /// Batch sizes, comma separated.
        #[arg(long, value_delimiter = ',', default_value = "1,1024,16384")]
        sizes: Vec<usize>,
        /// Seconds per cell.
        #[arg(long, default_value_t = 2.0)]
        seconds: f64,
    },
}

fn load(path: &PathBuf) -> Result<Config> {
    Ok(Config::load(path)?)
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Config { config } => {
            let c = load(&config)?;
            print!("{}", toml::to_string(&c).context("serialising config")?);
        }
        Command::Rollout { config, init, actions, out, policy, envs, steps } => {
            let c = load(&config)?;
            if let Some(init) = init {
                let (actions, out) = (actions.expect("clap requires --actions"), out.expect("clap requires --out"));
                let n = mavtrack::rollout::run_replay(&c, &init, &actions, &out)?;
                println!("replayed {n} steps -> {}", out.display());
            } else {
                let policy = policy.context("give either --init/--actions/--out (replay) or --policy (smoke run)")?;
                anyhow::ensure!(envs >= 1, "--envs = 0: must be at least 1");
                let s = mavtrack::rollout::run_smoke(&c, policy, envs, steps, true)?;
                println!(
                    "policy {policy:?}: {envs} envs x {steps} steps, {:.3e} env-steps/s; episodes ended {} (collision {}, lost {}, time limit {}), mean return {:.2}, mean |e| {:.3} m",
                    s.steps_per_sec, s.episodes, s.collisions, s.lost, s.truncations, s.mean_return, s.mean_err
                );
            }
        }
        Command::Bench { what: BenchWhat::Env { config, sizes, seconds } } => {
            let c = load(&config)?;
            anyhow::ensure!(seconds > 0.0 && seconds.is_finite(), "--seconds = {seconds}: must be > 0");
            anyhow::ensure!(sizes.iter().all(|&n| n >= 1), "--sizes: every size must be at least 1");
            mavtrack::bench::run_env_bench(&c, &sizes, std::time::Duration::from_secs_f64(seconds), true)?;
        }
    }
    Ok(())
}
