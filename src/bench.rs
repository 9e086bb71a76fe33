//! Throughput benchmarks (`mavtrack bench env`, `mavtrack bench sac`, `cargo bench`).
//!
//! Figures are environment steps per second, measured side by side in one run so ratios
//! between rows are meaningful.

use crate::config::Config;
use crate::env::{BatchedEnv, CpuEnv, StepOut, ACT_DIM};
use crate::progress::progress_bar;
use anyhow::Result;
use std::time::{Duration, Instant};

/// Environment steps per second of the CPU reference with `num_envs` environments on
/// `threads` threads, stepping random actions for at least `min_time`.
pub fn cpu_env_steps_per_sec(
    config: &Config,
    num_envs: usize,
    threads: Option<usize>,
    min_time: Duration,
) -> Result<f64> {
    let mut env = CpuEnv::new(config, num_envs, threads)?;
    let mut out = StepOut::new(num_envs, env.sim());
    env.reset(config.seed, &mut out)?;
    // Fixed pseudo-random actions, cycled: the kernel's cost does not depend on their values.
    let actions: Vec<f32> = (0..num_envs * ACT_DIM * 8)
        .map(|i| ((i as f32 * 0.618_034).fract() * 2.0 - 1.0) * 0.5)
        .collect();
    let block = num_envs * ACT_DIM;
    for k in 0..3 {
        env.step(&actions[(k % 8) * block..(k % 8 + 1) * block], &mut out)?;
    }
    let t0 = Instant::now();
    let mut steps = 0usize;
    while t0.elapsed() < min_time || steps < 3 {
        let k = steps % 8;
        env.step(&actions[k * block..(k + 1) * block], &mut out)?;
        steps += 1;
    }
    Ok((steps * num_envs) as f64 / t0.elapsed().as_secs_f64())
}

/// One row of the environment benchmark.
#[derive(Clone, Debug)]
pub struct EnvBenchRow {
    /// What ran: `cpu-reference` or the adapter name.
    pub backend: String,
    /// Threads (CPU) or 0 (GPU).
    pub threads: usize,
    /// Mode: `per-step` (actions up, outputs down every step) or `K=..` (one submission).
    pub mode: String,
    /// Batch size.
    pub num_envs: usize,
    /// Environment steps per second (None: the configuration did not fit, see `note`).
    pub steps_per_sec: Option<f64>,
    /// Why a cell was skipped.
    pub note: String,
}

/// Environment steps per second of a GPU batch: per step (`k = None`), or `k` steps per
/// submission with no host round trip in between.
pub fn gpu_env_steps_per_sec(
    ctx: crate::gpu::GpuContext,
    config: &Config,
    num_envs: usize,
    k: Option<usize>,
    min_time: Duration,
) -> Result<f64> {
    let mut env = crate::gpu::GpuEnv::new(ctx, config, num_envs, 1)?;
    let mut out = StepOut::new(num_envs, env.sim());
    env.reset(config.seed, &mut out)?;
    let actions: Vec<f32> = (0..num_envs * ACT_DIM)
        .map(|i| ((i as f32 * 0.618_034).fract() * 2.0 - 1.0) * 0.5)
        .collect();
    let mut run = |env: &mut crate::gpu::GpuEnv| -> Result<usize> {
        match k {
            None => {
                env.step(&actions, &mut out)?;
                Ok(num_envs)
            }
            Some(k) => {
                env.step_k(&actions, k, None)?;
                Ok(num_envs * k)
            }
        }
    };
    run(&mut env)?;
    let t0 = Instant::now();
    let mut steps = 0usize;
    while t0.elapsed() < min_time {
        steps += run(&mut env)?;
    }
    Ok(steps as f64 / t0.elapsed().as_secs_f64())
}

/// Run the environment benchmark: CPU reference on 1 and all threads, and every wgpu
/// adapter per step and with `k` steps per submission, for each size. Prints a markdown
/// table with ratios to the multi-threaded CPU reference when `print` is set.
pub fn run_env_bench(
    config: &Config,
    sizes: &[usize],
    min_time: Duration,
    k: usize,
    gpu: bool,
    print: bool,
) -> Result<Vec<EnvBenchRow>> {
    let all = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let adapters = if gpu {
        crate::gpu::summaries(&crate::gpu::enumerate().1)
    } else {
        Vec::new()
    };
    let cells = sizes.len() * (2 + 2 * adapters.len());
    let bar = progress_bar(cells as u64, "cells", print);
    let mut rows = Vec::new();
    for &n in sizes {
        for threads in [1, all] {
            let sps = cpu_env_steps_per_sec(config, n, Some(threads), min_time)?;
            rows.push(EnvBenchRow {
                backend: "cpu-reference".into(),
                threads,
                mode: "per-step".into(),
                num_envs: n,
                steps_per_sec: Some(sps),
                note: String::new(),
            });
            bar.inc(1);
        }
        for a in &adapters {
            for mode in [None, Some(k)] {
                let (_inst, list) = crate::gpu::enumerate();
                let adapter = list.into_iter().nth(a.index).expect("same adapter list");
                let r = crate::gpu::GpuContext::from_adapter(adapter)
                    .and_then(|ctx| gpu_env_steps_per_sec(ctx, config, n, mode, min_time));
                let (sps, note) = match r {
                    Ok(s) => (Some(s), String::new()),
                    Err(e) => (None, format!("{e:#}")),
                };
                let name = format!("{} ({:?})", a.info.name, a.info.backend);
                let mode = mode.map_or("per-step".to_string(), |k| format!("K={k}"));
                rows.push(EnvBenchRow {
                    backend: name,
                    threads: 0,
                    mode,
                    num_envs: n,
                    steps_per_sec: sps,
                    note,
                });
                bar.inc(1);
            }
        }
    }
    bar.finish_and_clear();
    if print {
        println!("| backend | threads | mode | N | env-steps/s | ratio to CPU {all} threads |");
        println!("|---|---:|---|---:|---:|---:|");
        for r in &rows {
            let base = rows
                .iter()
                .find(|b| {
                    b.num_envs == r.num_envs && b.backend == "cpu-reference" && b.threads == all
                })
                .and_then(|b| b.steps_per_sec);
            match (r.steps_per_sec, base) {
                (Some(s), Some(b)) => println!(
                    "| {} | {} | {} | {} | {:.3e} | {:.2} |",
                    r.backend,
                    r.threads,
                    r.mode,
                    r.num_envs,
                    s,
                    s / b
                ),
                _ => println!(
                    "| {} | {} | {} | {} | skipped | {} |",
                    r.backend,
                    r.threads,
                    r.mode,
                    r.num_envs,
                    r.note.lines().next().unwrap_or("")
                ),
            }
        }
    }
    Ok(rows)
}

/// A replay buffer of `n` random transitions (normal observations, each next history the
/// previous one shifted by a step) for `config`'s observation widths, drawn from `rng`.
pub fn random_replay(
    config: &Config,
    n: usize,
    rng: &mut crate::rng::CounterRng,
) -> crate::sac::ReplayBuffer {
    let sim = crate::env::SimParams::from_config(config);
    let h = sim.actor_obs_dim();
    let c = crate::env::CRITIC_OBS_DIM;
    let mut replay = crate::sac::ReplayBuffer::new(n, h, sim.command_obs_dim(), c);
    let mut obs = vec![0.0f32; h + 3];
    // [o_c, next o_c, u]
    let mut rest = vec![0.0f32; 2 * c + crate::env::ACT_DIM];
    for _ in 0..n {
        rng.fill_normal(&mut obs);
        rng.fill_normal(&mut rest);
        replay.push(
            &obs[..h],
            &rest[..c],
            &rest[2 * c..],
            rest[0],
            false,
            false,
            &obs[3..],
            &rest[c..2 * c],
        );
    }
    replay
}

/// SAC updates per second on a replay buffer of random transitions, on `threads` threads.
pub fn sac_updates_per_sec(config: &Config, threads: usize, min_time: Duration) -> Result<f64> {
    use crate::rng::CounterRng;
    use crate::sac::{Batch, Sac};
    let sim = crate::env::SimParams::from_config(config);
    let mut rng = CounterRng::new(config.seed, 99);
    let replay = random_replay(config, 10_000, &mut rng);
    let mut sac = Sac::with_own_state(
        &config.sac,
        sim.actor_obs_dim(),
        sim.command_obs_dim(),
        &mut rng,
    );
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?;
    let (mut batch, mut idx) = (Batch::default(), Vec::new());
    pool.install(|| {
        for _ in 0..3 {
            replay.sample(config.sac.batch_size, &mut rng, &mut idx, &mut batch);
            sac.update(&batch, &mut rng);
        }
        let t0 = Instant::now();
        let mut n = 0usize;
        while t0.elapsed() < min_time || n < 3 {
            replay.sample(config.sac.batch_size, &mut rng, &mut idx, &mut batch);
            sac.update(&batch, &mut rng);
            n += 1;
        }
        Ok(n as f64 / t0.elapsed().as_secs_f64())
    })
}

/// Print SAC updates/s for 1 and all threads.
pub fn run_sac_bench(
    config: &Config,
    min_time: Duration,
    print: bool,
) -> Result<Vec<(usize, f64)>> {
    let all = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let mut rows = Vec::new();
    for threads in [1, all] {
        rows.push((threads, sac_updates_per_sec(config, threads, min_time)?));
    }
    if print {
        println!(
            "SAC update, batch {}, actor {:?}, critics {:?}",
            config.sac.batch_size, config.sac.actor_hidden, config.sac.critic_hidden
        );
        println!("| threads | updates/s | ms/update | ratio to 1 thread |");
        println!("|---:|---:|---:|---:|");
        for (t, u) in &rows {
            println!(
                "| {t} | {u:.1} | {:.2} | {:.2} |",
                1000.0 / u,
                u / rows[0].1
            );
        }
    }
    Ok(rows)
}

/// Calls of `f` per second over at least `min_time` and 3 calls, after one warm-up call.
fn calls_per_sec(min_time: Duration, f: &mut dyn FnMut() -> Result<()>) -> Result<f64> {
    f()?;
    let t0 = Instant::now();
    let mut n = 0usize;
    while t0.elapsed() < min_time || n < 3 {
        f()?;
        n += 1;
    }
    Ok(n as f64 / t0.elapsed().as_secs_f64())
}

/// Whole SAC updates per second of `config`'s recipe at `batch` rows: `Sac::update` on the CPU
/// (every core) and `gpu::sac::GpuSac` on the device, `per_submit` updates recorded in one
/// command buffer (the same minibatch and noise each time: the kernels' cost, not sampling's), and
/// the dispatches one device update records.
pub fn update_steps_per_sec(
    config: &Config,
    device: Option<(&crate::gpu::GpuContext, crate::gpu::learner::MatmulKind)>,
    batch: usize,
    per_submit: usize,
    min_time: Duration,
) -> Result<(f64, Option<(f64, usize)>)> {
    use crate::gpu::learner::{run, LearnerKernels};
    use crate::gpu::sac::GpuSac;
    use crate::rng::CounterRng;
    use crate::sac::{Batch, Sac};
    let sim = crate::env::SimParams::from_config(config);
    let d = sim.actor_obs_dim();
    let mut rng = CounterRng::new(config.seed, 97);
    let mut normal = |n: usize| {
        let mut v = vec![0.0f32; n];
        rng.fill_normal(&mut v);
        v
    };
    let c = crate::env::CRITIC_OBS_DIM;
    let minibatch = Batch {
        len: batch,
        obs: normal(batch * d),
        critic_obs: normal(batch * c),
        actions: normal(batch * 4).iter().map(|x| x.tanh()).collect(),
        rewards: normal(batch),
        terminated: vec![0.0; batch],
        next_obs: normal(batch * d),
        next_critic_obs: normal(batch * c),
        steps: vec![1; batch],
        bootstrap_obs: Vec::new(),
        bootstrap_critic_obs: Vec::new(),
    };
    let mut sac = Sac::with_own_state(&config.sac, d, sim.command_obs_dim(), &mut rng);
    let timed = |f: &mut dyn FnMut() -> Result<()>, per_call: usize| -> Result<f64> {
        Ok(calls_per_sec(min_time, f)? * per_call as f64)
    };
    let cpu = timed(
        &mut || {
            sac.update(&minibatch, &mut rng);
            Ok(())
        },
        1,
    )?;
    let Some((ctx, matmul)) = device else {
        return Ok((cpu, None));
    };
    let k = LearnerKernels::with_matmul(ctx, matmul)?;
    let g = GpuSac::new(ctx, &k, &sac, batch)?;
    g.write_batch(ctx, &minibatch);
    let mut noise = CounterRng::new(config.seed, 96);
    let mut draw = |n: usize| {
        let mut v = vec![0.0f32; n];
        noise.fill_normal(&mut v);
        v
    };
    let (next, pi, smooth) = (draw(batch * 4), draw(batch * 4), draw(g.smooth_noise_len()));
    g.write_noise(ctx, &next, &pi, &smooth);
    let one = g.update_ops();
    let ops: Vec<&crate::gpu::learner::Op> =
        (0..per_submit).flat_map(|_| one.iter().copied()).collect();
    let device = timed(&mut || run(ctx, &ops), per_submit)?;
    Ok((cpu, Some((device, one.len()))))
}

/// Print whole SAC updates per second and gradient samples per second (updates/s x batch) of
/// `config`'s recipe on the CPU and the device over `batches`.
pub fn run_update_bench(
    config: &Config,
    device: Option<(&crate::gpu::GpuContext, crate::gpu::learner::MatmulKind)>,
    batches: &[usize],
    per_submit: usize,
    min_time: Duration,
) -> Result<()> {
    let adapter = device.map_or("none".to_string(), |(c, m)| {
        format!("{} ({:?}), {m:?} matmul", c.info.name, c.info.backend)
    });
    println!(
        "one SAC update (actor {:?}, critics {:?}); CPU: Sac::update on every core; device: {adapter}, {per_submit} per command buffer",
        config.sac.actor_hidden, config.sac.critic_hidden
    );
    println!("| batch | CPU updates/s | CPU samples/s | device updates/s | device samples/s | device / CPU | dispatches per update |");
    println!("|---:|---:|---:|---:|---:|---:|---:|");
    for &b in batches {
        let (cpu, dev) = update_steps_per_sec(config, device, b, per_submit, min_time)?;
        println!(
            "| {b} | {cpu:.1} | {:.3e} | {} | {} | {} | {} |",
            cpu * b as f64,
            dev.map_or("-".into(), |(d, _)| format!("{d:.2}")),
            dev.map_or("-".into(), |(d, _)| format!("{:.3e}", d * b as f64)),
            dev.map_or("-".into(), |(d, _)| format!("{:.1e}", d / cpu)),
            dev.map_or("-".into(), |(_, n)| n.to_string())
        );
    }
    Ok(())
}

/// One network step, forward + backward + Adam, per second for an MLP `sizes` at `batch` rows:
/// on the CPU (`nn::Mlp`, one thread, as the learner runs each network) and on the device
/// (`gpu::learner::GpuMlp`, one command buffer per step, waited for).
pub fn mlp_steps_per_sec(
    ctx: Option<&crate::gpu::GpuContext>,
    sizes: &[usize],
    batch: usize,
    min_time: Duration,
) -> Result<(f64, Option<f64>)> {
    use crate::gpu::learner::{run, GpuMlp, LearnerKernels};
    use crate::nn::{Activations, Adam, Mlp};
    use crate::rng::CounterRng;
    let mut rng = CounterRng::new(1, 98);
    let mut mlp = Mlp::new(sizes, &mut || rng.uniform());
    let mut x = vec![0.0f32; batch * sizes[0]];
    let mut d_out = vec![0.0f32; batch * sizes[sizes.len() - 1]];
    rng.fill_normal(&mut x);
    rng.fill_normal(&mut d_out);
    let timed = |f: &mut dyn FnMut() -> Result<()>| calls_per_sec(min_time, f);
    let mut opt = Adam::new(mlp.params.len(), 3e-4);
    let (mut ws, mut grad) = (Activations::default(), vec![0.0f32; mlp.params.len()]);
    let cpu = timed(&mut || {
        mlp.forward(&x, batch, &mut ws);
        mlp.backward(&mut ws, &d_out, Some(&mut grad), None);
        opt.step(&mut mlp.params, &grad);
        Ok(())
    })?;
    let Some(ctx) = ctx else {
        return Ok((cpu, None));
    };
    let k = LearnerKernels::new(ctx)?;
    let g = GpuMlp::new(ctx, &k, &mlp, batch)?;
    ctx.queue.write_buffer(&g.h[0], 0, bytemuck::cast_slice(&x));
    ctx.queue
        .write_buffer(&g.d_out, 0, bytemuck::cast_slice(&d_out));
    let n = g.num_params();
    let (m, v) = (
        crate::gpu::learner::buffer(ctx, "m", n),
        crate::gpu::learner::buffer(ctx, "v", n),
    );
    let powers = k.adam_step_count(ctx, &opt)?;
    let tick = k.adam_tick(ctx, &powers);
    let adam = k.adam(ctx, &opt, (&g.params, &g.grad), (&m, &v), &powers, n as u32)?;
    let device = timed(&mut || {
        let mut ops = g.forward_ops();
        ops.extend(g.backward_ops());
        ops.push(&tick);
        ops.push(&adam);
        run(ctx, &ops)
    })?;
    Ok((cpu, Some(device)))
}

/// Print gradient samples per second (steps/s x batch) of one network step on the CPU and the
/// device for the default and the paper's network sizes over `batches`.
pub fn run_learner_bench(
    ctx: Option<&crate::gpu::GpuContext>,
    batches: &[usize],
    min_time: Duration,
) -> Result<()> {
    let adapter = ctx.map_or("none".to_string(), |c| {
        format!("{} ({:?})", c.info.name, c.info.backend)
    });
    println!("one MLP step (forward, backward, Adam); device: {adapter}");
    println!("| network | batch | CPU samples/s (1 thread) | device samples/s | device / CPU |");
    println!("|---|---:|---:|---:|---:|");
    for sizes in [vec![50, 128, 128, 8], vec![45, 256, 256, 256, 8]] {
        for &b in batches {
            let (cpu, dev) = mlp_steps_per_sec(ctx, &sizes, b, min_time)?;
            let (cs, ds) = (cpu * b as f64, dev.map(|d| d * b as f64));
            println!(
                "| {sizes:?} | {b} | {cs:.3e} | {} | {} |",
                ds.map_or("-".into(), |d| format!("{d:.3e}")),
                ds.map_or("-".into(), |d| format!("{:.1e}", d / cs))
            );
        }
    }
    Ok(())
}

/// One cell of [`run_train_bench`]: what ran and how fast.
#[derive(Clone, Debug)]
pub struct TrainRate {
    /// `backend` of the environments.
    pub backend: crate::config::Backend,
    /// `train.learner`.
    pub learner: crate::config::Learner,
    /// Environments.
    pub num_envs: usize,
    /// Minibatch rows.
    pub batch: usize,
    /// Transitions collected per second, warm-up included.
    pub transitions_per_s: f64,
    /// Gradient samples per second (updates/s x batch).
    pub samples_per_s: f64,
}

/// End-to-end `train` throughput of `config`'s recipe with `num_envs` environments, minibatches
/// of `batch`, the environments on `backend` and the updates on `learner`: a fresh run of
/// `updates` updates after the shortest warm-up the config allows (one batched step, at least
/// a minibatch of transitions), into a temporary directory, no
/// evaluation, selection or checkpoint on the way.
pub fn train_rate(
    config: &Config,
    (backend, learner): (crate::config::Backend, crate::config::Learner),
    num_envs: usize,
    batch: usize,
    updates: u64,
) -> Result<TrainRate> {
    let mut c = config.clone();
    c.backend = backend;
    c.train.learner = learner;
    c.train.num_envs = num_envs;
    c.sac.batch_size = batch;
    c.sac.buffer_size = c.sac.buffer_size.max(batch);
    c.train.warmup_steps = num_envs.max(batch) as u64;
    c.train.budget_updates = updates;
    c.train.budget_env_steps = 0;
    c.train.budget_minutes = 0.0;
    c.train.eval_every_updates = 0;
    c.train.select_every_updates = 0;
    c.train.checkpoint_every_updates = 0;
    c.train.log_every_updates = updates.max(1);
    c.train.members = 1; // the rate of one run
    let dir = std::env::temp_dir().join(format!(
        "mavtrack-bench-train-{}-{num_envs}-{batch}-{backend:?}-{learner:?}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    let opts = crate::train::TrainOptions {
        out: dir.clone(),
        resume: false,
        progress: false,
        session_updates: None,
    };
    let t0 = Instant::now();
    let summary = crate::train::train(&c, &opts, &std::sync::atomic::AtomicBool::new(false));
    let secs = t0.elapsed().as_secs_f64();
    let _ = std::fs::remove_dir_all(&dir);
    let p = summary?.progress;
    Ok(TrainRate {
        backend,
        learner,
        num_envs,
        batch,
        transitions_per_s: p.env_steps as f64 / secs,
        samples_per_s: (p.updates * batch as u64) as f64 / secs,
    })
}

/// Print [`train_rate`] over `envs` x `batches` for each (backend, learner) pair.
pub fn run_train_bench(
    config: &Config,
    pairs: &[(crate::config::Backend, crate::config::Learner)],
    envs: &[usize],
    batches: &[usize],
    updates: u64,
) -> Result<()> {
    println!(
        "end-to-end `train`, {updates} updates per cell (actor {:?}, critics {:?}, {} updates per batched step)",
        config.sac.actor_hidden, config.sac.critic_hidden, config.train.updates_per_step
    );
    use crate::config::{Backend, Learner};
    if pairs
        .iter()
        .any(|&(b, l)| b == Backend::Wgpu || l == Learner::Device)
    {
        let selector = Some(config.adapter.as_str()).filter(|s| !s.is_empty());
        let list = crate::gpu::summaries(&crate::gpu::enumerate().1);
        let a = &list[crate::gpu::choose(&list, selector)?];
        println!("device: {}", a.line());
    }
    println!("| environments | learner | envs | batch | transitions/s | gradient samples/s |");
    println!("|---|---|---:|---:|---:|---:|");
    for &pair in pairs {
        // The device learner with the environments on its device runs the resident loop.
        let learner = match pair {
            (Backend::Wgpu, Learner::Device) => "device, resident",
            (_, Learner::Device) => "device, mirrored",
            (_, Learner::Cpu) => "CPU",
        };
        for &n in envs {
            for &b in batches {
                let r = train_rate(config, pair, n, b, updates)?;
                println!(
                    "| {:?} | {learner} | {} | {} | {:.3e} | {:.3e} |",
                    r.backend, r.num_envs, r.batch, r.transitions_per_s, r.samples_per_s
                );
            }
        }
    }
    Ok(())
}
