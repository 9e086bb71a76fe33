//! The `mavtrack` command line: one subcommand per job.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use mavtrack::config::Config;
use mavtrack::rollout::ScriptedPolicy;
use mavtrack::sac::policy::Policy;
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "mavtrack",
    version,
    about = "Robust MAV target tracking with deep RL (Dionigi et al., ICAR 2023)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// List the wgpu adapters, their limits, and which one each backend would use.
    Info,
    /// A policy's action at equilibrium (zero error history, no last command) for the hover
    /// thrust of each alpha of the config's grid: what it holds a steady offset against.
    Probe {
        /// Policy file.
        #[arg(long)]
        policy: PathBuf,
        /// Config file (TOML): its eval.alphas, m0 and g.
        #[arg(long, default_value = "configs/default.toml")]
        config: PathBuf,
    },
    /// Write a trimmed copy of a policy: its action at the equilibrium observation (zero error
    /// history, no last command, thrust settled) is subtracted from every action, so a still
    /// target at the set point is an equilibrium. For policies trained with
    /// task.observe_command = false or task.thrust_washout > 0.
    Trim {
        /// Policy file to trim.
        #[arg(long)]
        policy: PathBuf,
        /// Where to write the trimmed policy.
        #[arg(long)]
        out: PathBuf,
        /// Config file (TOML): its m0, g and the action saturation.
        #[arg(long, default_value = "configs/default.toml")]
        config: PathBuf,
    },
    /// Write the ensemble of policies with one contract as one policy file: an actor whose
    /// mean is the members' mean (the members side by side), trimmed when they are; exports
    /// and `eval` read it as any policy.
    Ensemble {
        /// The member policy files, two or more.
        #[arg(long = "policy", required = true, num_args = 1..)]
        policies: Vec<PathBuf>,
        /// Where to write the ensemble.
        #[arg(long)]
        out: PathBuf,
        /// Config file (TOML): its m0, g and the action saturation, for the trim.
        #[arg(long, default_value = "configs/default.toml")]
        config: PathBuf,
    },
    /// Write the policy a training checkpoint would have shipped (its averaged actor), e.g. to
    /// evaluate a run's intermediate checkpoints.
    Export {
        /// A checkpoint directory (runs/X/ckpt/latest-N) or its model.safetensors.
        #[arg(long)]
        checkpoint: PathBuf,
        /// Where to write the policy.
        #[arg(long)]
        out: PathBuf,
    },
    /// Write a policy as dependency-free C99 (mavtrack_policy.h / .c) for onboard use; the
    /// header documents the observation and action vectors.
    ExportC {
        /// Policy file.
        #[arg(long)]
        policy: PathBuf,
        /// Directory of the two files.
        #[arg(long)]
        out: PathBuf,
    },
    /// Write a policy as an ONNX graph (input "obs" [batch, obs_dim], output "action" [batch, 4]).
    ExportOnnx {
        /// Policy file.
        #[arg(long)]
        policy: PathBuf,
        /// The .onnx file.
        #[arg(long)]
        out: PathBuf,
    },
    /// A policy's actions, as the vehicle receives them, for observations given as CSV (one
    /// row each, the columns named in `export-c`'s comment block): the reference for a port.
    Act {
        /// Policy file.
        #[arg(long)]
        policy: PathBuf,
        /// Observations (CSV with a header).
        #[arg(long)]
        obs: PathBuf,
        /// Actions (CSV: u_wx, u_wy, u_wz, u_lambda).
        #[arg(long)]
        out: PathBuf,
    },
    /// Validate a config and print it fully resolved.
    Config {
        /// Config file (TOML).
        #[arg(long, default_value = "configs/default.toml")]
        config: PathBuf,
    },
    /// Replay actions from an initial state, or smoke-run a scripted policy on a batch.
    Rollout {
        /// Config file (TOML).
        #[arg(long, default_value = "configs/default.toml")]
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
    /// Train the asymmetric SAC agent (default recipe: configs/default.toml).
    Train {
        /// Config file (TOML; default configs/default.toml). With --resume the run continues
        /// with its own config, and a --config given must agree with it.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Run directory (default runs/<config name>).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Continue the run in this directory from its latest checkpoint.
        #[arg(long, conflicts_with = "out")]
        resume: Option<PathBuf>,
        /// Override the config's seed (with --resume: refused unless it is the run's).
        #[arg(long)]
        seed: Option<u32>,
        /// Override train.budget_minutes (with --resume: extend or change the run's budget).
        #[arg(long)]
        budget_minutes: Option<f64>,
        /// Override train.budget_updates.
        #[arg(long)]
        budget_updates: Option<u64>,
        /// Override train.budget_env_steps.
        #[arg(long)]
        budget_env_steps: Option<u64>,
        /// Where environments run (overrides the config's `backend`).
        #[arg(long, value_enum)]
        backend: Option<mavtrack::config::Backend>,
        /// wgpu adapter index or name substring (overrides the config's `adapter`).
        #[arg(long)]
        adapter: Option<String>,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Monte Carlo evaluation on the alpha x delay grid (paper Table II).
    Eval {
        /// Config file (TOML): its [eval] section is the grid.
        #[arg(long, default_value = "configs/default.toml")]
        config: PathBuf,
        #[command(flatten)]
        controllers: ControllerArgs,
        /// Runs per cell (overrides eval.runs).
        #[arg(long)]
        runs: Option<usize>,
        /// Seconds per run (overrides eval.duration).
        #[arg(long)]
        duration: Option<f64>,
        /// Grid gains, comma separated (overrides eval.alphas).
        #[arg(long, value_delimiter = ',')]
        alphas: Option<Vec<f64>>,
        /// Grid delays in seconds, comma separated (overrides eval.delays).
        #[arg(long, value_delimiter = ',')]
        delays: Option<Vec<f64>>,
        /// Start thrust of every run (overrides eval.start_thrust).
        #[arg(long, value_enum)]
        start_thrust: Option<mavtrack::config::StartThrust>,
        /// Seed of the runs' draws (overrides eval.seed).
        #[arg(long)]
        seed: Option<u32>,
        /// Evaluate on the training distribution instead of the test set: the training model
        /// (dynamics.model), the training families and target stops ([target]). With another
        /// --seed, a validation set for choosing between policies without the test grid.
        #[arg(long)]
        training_distribution: bool,
        /// Output directory (table.md, results.csv, results.json, heat maps).
        #[arg(long, default_value = "runs/eval")]
        out: PathBuf,
        /// Run a suite of grids instead of the config's: `stress` (masses, delays and target
        /// speeds outside the training box), `far-start` (the target spawned 0.5-2 m from the
        /// set point); one folder per block and summary.md.
        #[arg(long, value_enum, conflicts_with_all = ["alphas", "delays"])]
        suite: Option<Suite>,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Figures: one episode (3-D paths, error and distance), or a run's training curves.
    Plot {
        #[command(subcommand)]
        what: PlotWhat,
    },
    /// Throughput benchmarks.
    Bench {
        #[command(subcommand)]
        what: BenchWhat,
    },
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum Suite {
    /// `eval::suite::stress_blocks`.
    Stress,
    /// `eval::suite::far_start_blocks`.
    FarStart,
}

/// The device learner's matrix product (`gpu::learner::MatmulKind`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum MatmulChoice {
    /// The adapter's: direct on CPU adapters, tiled on GPUs.
    Auto,
    /// 16 x 16 tiles in workgroup memory.
    Tiled,
    /// Each output walks the shared dimension itself.
    Direct,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum BaselineKind {
    /// Feedback linearisation + LQG.
    Lqg,
}

#[derive(Subcommand)]
enum PlotWhat {
    /// One seeded evaluation episode for each controller given, overlaid.
    Episode {
        /// Config file (TOML).
        #[arg(long, default_value = "configs/default.toml")]
        config: PathBuf,
        #[command(flatten)]
        controllers: ControllerArgs,
        /// Gain alpha.
        #[arg(long, default_value_t = 1.0)]
        alpha: f64,
        /// Delay, s.
        #[arg(long, default_value_t = 0.0)]
        delay: f64,
        /// Which run of the evaluation seed (its target trajectory).
        #[arg(long, default_value_t = 0)]
        run: usize,
        /// A suite block's targets and spawn (`mavtrack eval --suite ...`): mass, delay,
        /// fast_targets, spawn_0.5m, spawn_1m or spawn_2m.
        #[arg(long)]
        block: Option<String>,
        /// Start thrust (overrides eval.start_thrust).
        #[arg(long, value_enum)]
        start_thrust: Option<mavtrack::config::StartThrust>,
        /// Output directory.
        #[arg(long, default_value = "runs/plots")]
        out: PathBuf,
    },
    /// Return and tracking error against environment steps from a run's metrics.csv.
    Training {
        /// Run directory.
        #[arg(long)]
        run: PathBuf,
        /// Output directory (default: the run directory).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Several runs' evaluation error against training wall-clock, in one figure
    /// (learning_curves.png and .svg)
    Curves {
        /// Run directories, each labelled by its folder name
        #[arg(long, required = true)]
        run: Vec<PathBuf>,
        /// Output directory
        #[arg(long)]
        out: PathBuf,
    },
}

/// The controllers an evaluation or a figure compares: a policy, the baseline, or both.
#[derive(clap::Args)]
struct ControllerArgs {
    /// Policy file.
    #[arg(long)]
    policy: Option<PathBuf>,
    /// Also (or only) the LQG baseline.
    #[arg(long, value_enum)]
    baseline: Option<BaselineKind>,
}

impl ControllerArgs {
    /// Load the policy and design the baseline for config `c`, in that order.
    fn build(&self, c: &Config) -> Result<Vec<mavtrack::eval::Controller>> {
        use mavtrack::eval::Controller;
        let mut v = Vec::new();
        if let Some(p) = &self.policy {
            let policy = mavtrack::sac::policy::Policy::load(p)?;
            // Its contract against the config, before any run starts.
            policy
                .fitted_sim(c)
                .with_context(|| format!("{} cannot run under this config", p.display()))?;
            v.push(Controller::Policy(Box::new(policy)));
        }
        if self.baseline.is_some() {
            let sim = mavtrack::env::SimParams::from_config(c);
            v.push(Controller::Lqg(Box::new(
                mavtrack::control::LqgDesign::new(&c.lqg, &sim)?,
            )));
        }
        anyhow::ensure!(
            !v.is_empty(),
            "nothing to evaluate: give --policy FILE and/or --baseline lqg"
        );
        Ok(v)
    }
}

#[derive(Subcommand)]
enum BenchWhat {
    /// End-to-end `train` throughput (transitions/s, gradient samples/s) across environment
    /// counts and batches, for the environments on the CPU or the device and the updates on
    /// the CPU or the device (short fresh runs, nothing evaluated or saved).
    Train {
        /// Config file (TOML): the recipe.
        #[arg(long, default_value = "configs/default.toml")]
        config: PathBuf,
        /// Environment counts, comma separated.
        #[arg(long, value_delimiter = ',', default_value = "16,256,4096")]
        envs: Vec<usize>,
        /// Batch sizes, comma separated.
        #[arg(long, value_delimiter = ',', default_value = "256,1024")]
        batches: Vec<usize>,
        /// Updates per cell.
        #[arg(long, default_value_t = 200)]
        updates: u64,
        /// Environments' backends to run, comma separated.
        #[arg(long, value_delimiter = ',', default_value = "cpu,wgpu")]
        backends: Vec<mavtrack::config::Backend>,
        /// Learners to run, comma separated.
        #[arg(long, value_delimiter = ',', default_value = "cpu,device")]
        learners: Vec<mavtrack::config::Learner>,
    },
    /// Whole SAC updates per second (and gradient samples per second) of a recipe: the CPU
    /// learner against the device update (`gpu::sac::GpuSac`).
    Update {
        /// Config file (TOML): its [sac] section is the recipe.
        #[arg(long, default_value = "configs/default.toml")]
        config: PathBuf,
        /// Batch sizes, comma separated.
        #[arg(long, value_delimiter = ',', default_value = "128,1024,4096")]
        batches: Vec<usize>,
        /// Updates recorded in one command buffer on the device.
        #[arg(long, default_value_t = 8)]
        per_submit: usize,
        /// Seconds per cell.
        #[arg(long, default_value_t = 1.0)]
        seconds: f64,
        /// wgpu adapter index or name substring (`mavtrack info`); default: the preferred one.
        #[arg(long)]
        adapter: Option<String>,
        /// The device's matrix-product kernel.
        #[arg(long, value_enum, default_value_t = MatmulChoice::Auto)]
        matmul: MatmulChoice,
    },
    /// Gradient samples per second of one network step (forward, backward, Adam) on the CPU
    /// and on the device learner's kernels, at the default and the paper's network sizes.
    Learner {
        /// Batch sizes, comma separated.
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "256,1024,4096,16384,32768"
        )]
        batches: Vec<usize>,
        /// Seconds per cell.
        #[arg(long, default_value_t = 1.0)]
        seconds: f64,
        /// wgpu adapter index or name substring (`mavtrack info`); default: the preferred one.
        #[arg(long)]
        adapter: Option<String>,
    },
    /// SAC updates per second at the config's batch and layer sizes, 1 and 2 threads.
    Sac {
        /// Config file (TOML).
        #[arg(long, default_value = "configs/default.toml")]
        config: PathBuf,
        /// Seconds per cell.
        #[arg(long, default_value_t = 5.0)]
        seconds: f64,
    },
    /// Environment steps per second of the CPU reference, 1 thread and all threads.
    Env {
        /// Config file (TOML).
        #[arg(long, default_value = "configs/default.toml")]
        config: PathBuf,
        /// Batch sizes, comma separated.
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "1,256,1024,4096,16384,65536,262144,524288"
        )]
        sizes: Vec<usize>,
        /// Seconds per cell.
        #[arg(long, default_value_t = 2.0)]
        seconds: f64,
        /// Steps per submission of the K-step GPU mode.
        #[arg(long, default_value_t = 100)]
        k: usize,
        /// CPU reference only.
        #[arg(long)]
        cpu_only: bool,
    },
}

/// The device a benchmark compares with the CPU, or none (said on stderr) without one.
fn bench_device(adapter: Option<&str>) -> Option<mavtrack::gpu::GpuContext> {
    match mavtrack::gpu::GpuContext::open(adapter) {
        Ok(c) => Some(c),
        Err(e) => {
            eprintln!("no device: {e:#}; CPU only");
            None
        }
    }
}

/// A CLI override: replace `slot` when the flag was given.
fn set<T>(slot: &mut T, flag: Option<T>) {
    if let Some(v) = flag {
        *slot = v;
    }
}

/// The config `train` uses when none is given.
const DEFAULT_CONFIG: &str = "configs/default.toml";

fn load(path: &std::path::Path) -> Result<Config> {
    Ok(Config::load(path)?)
}

fn main() {
    // A closed stdout (`mavtrack probe ... | head -2`) ends the process quietly, as it does
    // Unix tools, instead of a panic in println!.
    #[cfg(unix)]
    // SAFETY: restoring a signal's default disposition at start-up, before any thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    // Headless (no Wayland session, no XDG_RUNTIME_DIR): Mesa's Vulkan drivers probe for a
    // Wayland display at every wgpu enumeration and libwayland prints "XDG_RUNTIME_DIR is
    // invalid or not set" each time. An absolute WAYLAND_DISPLAY naming no socket makes that
    // probe fail quietly; a real session (either variable set) is left alone.
    #[cfg(target_os = "linux")]
    if std::env::var_os("XDG_RUNTIME_DIR").is_none()
        && std::env::var_os("WAYLAND_DISPLAY").is_none()
    {
        // SAFETY: at start-up, before any thread exists or reads the environment.
        unsafe { std::env::set_var("WAYLAND_DISPLAY", "/nonexistent/mavtrack-headless") };
    }
    if let Err(e) = run(Cli::parse()) {
        eprintln!("error: {e:#}");
        std::process::exit(2);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Info => {
            println!(
                "mavtrack {} ({} CPU threads)",
                env!("CARGO_PKG_VERSION"),
                rayon::current_num_threads()
            );
            print!("{}", mavtrack::gpu::info_text());
        }
        Command::Ensemble {
            policies,
            out,
            config,
        } => {
            let c = load(&config)?;
            let members = policies
                .iter()
                .map(|p| mavtrack::sac::policy::Policy::load(p))
                .collect::<Result<Vec<_>>>()?;
            let e = mavtrack::sac::policy::Policy::mean_of(&members)?;
            let e = if members.iter().all(|m| m.is_trimmed()) {
                e.trimmed(&e.fitted_sim(&c)?)?
            } else {
                e
            };
            e.save(&out)?;
            println!(
                "ensemble of {} policies, actor {:?}{}; wrote {}",
                members.len(),
                e.meta.actor_sizes,
                if e.is_trimmed() { ", trimmed" } else { "" },
                out.display()
            );
        }
        Command::Trim {
            policy,
            out,
            config,
        } => {
            let c = load(&config)?;
            let p = mavtrack::sac::policy::Policy::load(&policy)?;
            let sim = p.fitted_sim(&c)?;
            let mut t = p.trimmed(&sim)?;
            t.meta
                .provenance
                .insert("trimmed_from".into(), policy.display().to_string());
            t.save(&out)?;
            let u = mavtrack::env::dynamics::action_to_command(
                &sim,
                t.meta.action_trim,
                sim.nominal_hover_thrust(),
            );
            println!(
                "trim (the untrimmed action at equilibrium, at the nominal hover): w = [{:.4}, {:.4}, {:.4}] rad/s, lambda = {:.3} N/s; wrote {}",
                u[0], u[1], u[2], u[3], out.display()
            );
        }
        Command::ExportC { policy, out } => {
            let mut p = Policy::load(&policy)?;
            let [h, c] = mavtrack::export::c::export_c(&p, &out)?;
            // A worked example: the first 5 s of the nominal test cell's run 0.
            let (obs, actions) = (out.join("example_obs.csv"), out.join("example_actions.csv"));
            let steps = (5.0 / f64::from(p.meta.sampling_time)).round() as usize;
            let rec = mavtrack::export::record_episode(&p, &Config::default(), 1.0, 0.0, steps)?;
            mavtrack::export::write_observations(&p, &rec, &obs)?;
            mavtrack::export::act_csv(&mut p, &obs, &actions)?;
            println!(
                "wrote {} and {}; a recorded episode's first {steps} steps: {} -> {}",
                h.display(),
                c.display(),
                obs.display(),
                actions.display()
            );
        }
        Command::ExportOnnx { policy, out } => {
            let p = Policy::load(&policy)?;
            mavtrack::export::onnx::export_onnx(&p, &out)?;
            println!(
                "wrote {} (ONNX opset {})",
                out.display(),
                mavtrack::export::onnx::OPSET
            );
        }
        Command::Act { policy, obs, out } => {
            let mut p = Policy::load(&policy)?;
            let rows = mavtrack::export::act_csv(&mut p, &obs, &out)?;
            println!("{rows} actions -> {}", out.display());
        }
        Command::Export { checkpoint, out } => {
            let file = if checkpoint.is_dir() {
                checkpoint.join("model.safetensors")
            } else {
                checkpoint
            };
            let p = mavtrack::train::export_policy(&file)?;
            p.save(&out)?;
            let get = |k: &str| p.meta.provenance.get(k).map_or("?", String::as_str);
            println!(
                "policy of {} ({} updates, {} min, commit {}); wrote {}",
                file.display(),
                get("updates"),
                get("wall_minutes"),
                get("commit"),
                out.display()
            );
        }
        Command::Probe { policy, config } => {
            let c = load(&config)?;
            let mut p = mavtrack::sac::policy::Policy::load(&policy)?;
            println!("equilibrium action of {}:", policy.display());
            print!("{}", p.equilibrium_table(&c)?);
        }
        Command::Config { config } => {
            let c = load(&config)?;
            print!("{}", toml::to_string(&c).context("serialising config")?);
        }
        Command::Rollout {
            config,
            init,
            actions,
            out,
            policy,
            envs,
            steps,
        } => {
            let c = load(&config)?;
            if let Some(init) = init {
                let (actions, out) = (
                    actions.expect("clap requires --actions"),
                    out.expect("clap requires --out"),
                );
                let n = mavtrack::rollout::run_replay(&c, &init, &actions, &out)?;
                println!("replayed {n} steps -> {}", out.display());
            } else {
                let policy = policy.context(
                    "give either --init/--actions/--out (replay) or --policy (smoke run)",
                )?;
                anyhow::ensure!(envs >= 1, "--envs = 0: must be at least 1");
                let s = mavtrack::rollout::run_smoke(&c, policy, envs, steps, true)?;
                println!(
                    "policy {policy:?}: {envs} envs x {steps} steps, {:.3e} env-steps/s; episodes ended {} (collision {}, lost {}, time limit {}), mean return {:.2}, mean |e| {:.3} m",
                    s.steps_per_sec, s.episodes, s.collisions, s.lost, s.truncations, s.mean_return, s.mean_err
                );
            }
        }
        Command::Train {
            config,
            out,
            resume,
            seed,
            budget_minutes,
            budget_updates,
            budget_env_steps,
            backend,
            adapter,
            quiet,
        } => {
            let (mut c, dir, is_resume) = match resume {
                Some(dir) => {
                    // The run goes on as it was configured; a --config given is only checked.
                    let run = mavtrack::train::run_config(&dir)?;
                    if let Some(path) = &config {
                        mavtrack::train::check_resume_config(
                            &run,
                            &load(path)?,
                            &path.display().to_string(),
                        )?;
                    }
                    (run, dir, true)
                }
                None => {
                    let path = config.unwrap_or_else(|| PathBuf::from(DEFAULT_CONFIG));
                    let stem = path
                        .file_stem()
                        .and_then(|s| s.to_str())
                        .unwrap_or("run")
                        .to_string();
                    (
                        load(&path)?,
                        out.unwrap_or_else(|| PathBuf::from("runs").join(stem)),
                        false,
                    )
                }
            };
            set(&mut c.backend, backend);
            set(&mut c.adapter, adapter);
            set(&mut c.seed, seed);
            set(&mut c.train.budget_minutes, budget_minutes);
            set(&mut c.train.budget_updates, budget_updates);
            set(&mut c.train.budget_env_steps, budget_env_steps);
            c.validate()?;
            let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
            {
                let stop = stop.clone();
                ctrlc::set_handler(move || {
                    eprintln!("\ninterrupted: writing a final checkpoint");
                    stop.store(true, std::sync::atomic::Ordering::Relaxed);
                })
                .context("installing the Ctrl-C handler")?;
            }
            let opts = mavtrack::train::TrainOptions {
                out: dir.clone(),
                resume: is_resume,
                progress: !quiet,
                session_updates: None,
            };
            let s = mavtrack::train::train(&c, &opts, &stop)?;
            println!(
                "{}: {} env steps, {} updates, {} episodes, {:.1} min; policy {}",
                dir.display(),
                s.progress.env_steps,
                s.progress.updates,
                s.progress.episodes,
                s.progress.wall_secs / 60.0,
                dir.join("policy.safetensors").display()
            );
            if let Some(e) = s.last_eval {
                println!(
                    "last evaluation: return {:.2}, mean |e| {:.2} cm, {} collisions, {} lost",
                    e.mean_return,
                    100.0 * e.mean_err,
                    e.collisions,
                    e.lost
                );
            }
            println!("peak RSS {:.0} MiB", mavtrack::train::peak_rss_mb());
        }
        Command::Eval {
            config,
            controllers,
            runs,
            duration,
            alphas,
            delays,
            start_thrust,
            seed,
            training_distribution,
            out,
            quiet,
            suite,
        } => {
            let mut c = load(&config)?;
            set(&mut c.eval.start_thrust, start_thrust);
            set(&mut c.eval.seed, seed);
            if training_distribution {
                c.evaluate_on_training_distribution();
            }
            set(&mut c.eval.runs, runs);
            set(&mut c.eval.duration, duration);
            set(&mut c.eval.alphas, alphas);
            set(&mut c.eval.delays, delays);
            c.validate()?;
            let ctrls = controllers.build(&c)?;
            match suite {
                Some(suite) => {
                    let blocks = match suite {
                        Suite::Stress => mavtrack::eval::suite::stress_blocks(),
                        Suite::FarStart => mavtrack::eval::suite::far_start_blocks(),
                    };
                    println!(
                        "{}",
                        mavtrack::eval::suite::run_suite(&c, &blocks, &ctrls, &out, !quiet)?
                    )
                }
                None => println!(
                    "{}",
                    mavtrack::eval::report::evaluate_and_report(&c, &ctrls, &out, !quiet)?
                ),
            }
        }
        Command::Plot {
            what:
                PlotWhat::Episode {
                    config,
                    controllers,
                    alpha,
                    delay,
                    run,
                    block,
                    start_thrust,
                    out,
                },
        } => {
            let mut c = load(&config)?;
            if let Some(name) = block {
                c = mavtrack::eval::suite::block_named(&c, &name)?;
            }
            set(&mut c.eval.start_thrust, start_thrust);
            let ctrls = controllers.build(&c)?;
            for line in mavtrack::plot::episode_figures(&c, &ctrls, alpha, delay, run, &out)? {
                println!("{line}");
            }
        }
        Command::Plot {
            what: PlotWhat::Training { run, out },
        } => {
            let out = out.unwrap_or_else(|| run.clone());
            std::fs::create_dir_all(&out)?;
            mavtrack::plot::training_curves(
                &out.join("training_curves"),
                &run.join("metrics.csv"),
            )?;
            println!("{}", out.join("training_curves.png").display());
        }
        Command::Plot {
            what: PlotWhat::Curves { run, out },
        } => {
            std::fs::create_dir_all(&out)?;
            let runs: Vec<(String, PathBuf)> = run
                .into_iter()
                .map(|d| {
                    let name = d.file_name().map_or_else(
                        || d.display().to_string(),
                        |n| n.to_string_lossy().into_owned(),
                    );
                    (name, d)
                })
                .collect();
            mavtrack::plot::learning_curves(&out.join("learning_curves"), &runs)?;
            println!("{}", out.join("learning_curves.png").display());
        }
        Command::Bench {
            what:
                BenchWhat::Learner {
                    batches,
                    seconds,
                    adapter,
                },
        } => {
            let ctx = bench_device(adapter.as_deref());
            mavtrack::bench::run_learner_bench(
                ctx.as_ref(),
                &batches,
                std::time::Duration::from_secs_f64(seconds),
            )?;
        }
        Command::Bench {
            what:
                BenchWhat::Update {
                    config,
                    batches,
                    per_submit,
                    seconds,
                    adapter,
                    matmul,
                },
        } => {
            let c = load(&config)?;
            if per_submit == 0 {
                anyhow::bail!(
                    "--per-submit 0: at least one update per command buffer (allowed: 1 or more)"
                );
            }
            if let Some(b) = batches.iter().find(|&&b| b == 0) {
                anyhow::bail!(
                    "--batches {b}: a minibatch needs at least one row (allowed: 1 or more)"
                );
            }
            let ctx = bench_device(adapter.as_deref());
            use mavtrack::gpu::learner::MatmulKind;
            let matmul = match (matmul, &ctx) {
                (MatmulChoice::Tiled, _) => MatmulKind::Tiled,
                (MatmulChoice::Direct, _) => MatmulKind::Direct,
                (MatmulChoice::Auto, Some(g)) => MatmulKind::for_adapter(&g.info),
                (MatmulChoice::Auto, None) => MatmulKind::Tiled,
            };
            mavtrack::bench::run_update_bench(
                &c,
                ctx.as_ref().map(|g| (g, matmul)),
                &batches,
                per_submit,
                std::time::Duration::from_secs_f64(seconds),
            )?;
        }
        Command::Bench {
            what:
                BenchWhat::Train {
                    config,
                    envs,
                    batches,
                    updates,
                    backends,
                    learners,
                },
        } => {
            let c = load(&config)?;
            if let Some(n) = envs.iter().chain(&batches).find(|&&n| n == 0) {
                anyhow::bail!("--envs/--batches {n}: at least 1 (allowed: 1 or more)");
            }
            if updates == 0 {
                anyhow::bail!("--updates 0: at least one update per cell (allowed: 1 or more)");
            }
            let pairs: Vec<_> = backends
                .iter()
                .flat_map(|&b| learners.iter().map(move |&l| (b, l)))
                .collect();
            mavtrack::bench::run_train_bench(&c, &pairs, &envs, &batches, updates)?;
        }
        Command::Bench {
            what: BenchWhat::Sac { config, seconds },
        } => {
            let c = load(&config)?;
            mavtrack::bench::run_sac_bench(&c, std::time::Duration::from_secs_f64(seconds), true)?;
        }
        Command::Bench {
            what:
                BenchWhat::Env {
                    config,
                    sizes,
                    seconds,
                    k,
                    cpu_only,
                },
        } => {
            let c = load(&config)?;
            anyhow::ensure!(
                seconds > 0.0 && seconds.is_finite(),
                "--seconds = {seconds}: must be > 0"
            );
            anyhow::ensure!(
                sizes.iter().all(|&n| n >= 1),
                "--sizes: every size must be at least 1"
            );
            anyhow::ensure!(k >= 1, "--k = 0: must be at least 1");
            mavtrack::bench::run_env_bench(
                &c,
                &sizes,
                std::time::Duration::from_secs_f64(seconds),
                k,
                !cpu_only,
                true,
            )?;
        }
    }
    Ok(())
}
