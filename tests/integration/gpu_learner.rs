//! The device learner's kernels against their CPU references, on whatever adapter wgpu finds
//! (lavapipe in CI; with `CI` set a missing adapter fails instead of skipping): both matrix
//! products (tiled, direct) against `nn::linalg::matmul` in every transpose and accumulate
//! combination, an MLP's forward and backward passes against `nn::Mlp`, the squashed Gaussian
//! head against `sac::squash`, Adam against `nn::Adam` over several steps, the Polyak average
//! against `Mlp::polyak_from`, minibatch indices against `CounterRng::fill_index` (exactly),
//! the gather against the rows they name, the device ring against `ReplayBuffer::gather`, the
//! resident draws against `CounterRng`, and the whole update against `Sac::update`.
//!
//! Tolerance: the same f32 operations, summed in another order (tiles of 16) and possibly
//! fused: |gpu - cpu| <= TOL * (1 + |cpu|) with TOL = 1e-5 for products of up to a few hundred
//! terms of O(1); 5e-5 for the squashed head, whose transcendentals are the adapter's.

use mavtrack::gpu::learner::{
    buffer, buffer_from, read_f32, run, GpuMlp, LearnerKernels, MatmulParams, SquashBuffers,
};
use mavtrack::gpu::GpuContext;
use mavtrack::nn::linalg::matmul;
use mavtrack::nn::{Activations, Adam, Mlp};
use mavtrack::rng::CounterRng;

use crate::common::gpu_context;

const TOL: f32 = 1e-5;
/// The head's exp, tanh and log are the adapter's, not libm's (a few ulps): 5e-5.
const HEAD_TOL: f32 = 5e-5;

fn context() -> Option<GpuContext> {
    gpu_context("the device learner tests")
}

fn uniform(n: usize, seed: u32) -> Vec<f32> {
    let mut v = vec![0.0f32; n];
    CounterRng::new(seed, 9).fill_uniform(&mut v);
    v.iter().map(|x| 2.0 * x - 1.0).collect()
}

fn assert_close(gpu: &[f32], cpu: &[f32], what: &str) {
    assert_close_to(gpu, cpu, what, TOL);
}

/// [`assert_close`] with tolerance `tol`.
fn assert_close_to(gpu: &[f32], cpu: &[f32], what: &str, tol: f32) {
    assert_eq!(gpu.len(), cpu.len(), "{what}: lengths");
    let (worst, at) = gpu
        .iter()
        .zip(cpu)
        .enumerate()
        .map(|(i, (g, c))| ((g - c).abs() / (1.0 + c.abs()), i))
        .fold((0.0f32, 0), |a, b| if b.0 > a.0 { b } else { a });
    assert!(
        worst <= tol,
        "{what}: element {at} differs by {worst} (gpu {}, cpu {})",
        gpu[at],
        cpu[at]
    );
}

#[test]
fn both_products_equal_the_gemm_path_in_every_layout() {
    use mavtrack::gpu::learner::MatmulKind;
    let Some(ctx) = context() else { return };
    for kind in [MatmulKind::Tiled, MatmulKind::Direct] {
        products_equal_the_gemm_path(&ctx, &LearnerKernels::with_matmul(&ctx, kind).unwrap());
    }
}

/// `k`'s matrix product against `nn::linalg::matmul` in every transpose and accumulate case.
fn products_equal_the_gemm_path(ctx: &GpuContext, k: &LearnerKernels) {
    // Shapes that are not multiples of the tile, operands at offsets in their buffers.
    let (m, n, kk) = (37usize, 45usize, 70usize);
    let (a_off, b_off, c_off) = (3usize, 5usize, 7usize);
    for (ta, tb, acc) in [
        (false, false, false),
        (true, false, false),
        (false, true, false),
        (true, true, false),
        (false, false, true),
        (true, false, true),
    ] {
        let a = uniform(a_off + m * kk, 1);
        let b = uniform(b_off + kk * n, 2);
        let c0 = uniform(c_off + m * n, 3);
        let mut want = c0.clone();
        matmul(
            &mut want[c_off..],
            &a[a_off..],
            &b[b_off..],
            m,
            n,
            kk,
            ta,
            tb,
            acc,
        );
        let (ga, gb, gc) = (
            buffer_from(ctx, "a", &a),
            buffer_from(ctx, "b", &b),
            buffer_from(ctx, "c", &c0),
        );
        let p = MatmulParams {
            m: m as u32,
            n: n as u32,
            k: kk as u32,
            trans_a: u32::from(ta),
            trans_b: u32::from(tb),
            accumulate: u32::from(acc),
            a_off: a_off as u32,
            b_off: b_off as u32,
            c_off: c_off as u32,
            ..Default::default()
        };
        let op = k.matmul(ctx, p, &ga, &gb, &gc).unwrap();
        run(ctx, &[&op]).unwrap();
        let got = read_f32(ctx, &gc, c0.len()).unwrap();
        assert_close(
            &got,
            &want,
            &format!("matmul a_t {ta} b_t {tb} accumulate {acc}"),
        );
        assert_eq!(got[..c_off], c0[..c_off], "nothing before c is touched");
    }
}

#[test]
fn an_mlp_forward_and_backward_on_the_device_equal_the_cpu_passes() {
    mlp_passes_equal_the_cpu_passes(&[50, 128, 128, 8], false);
}

/// With `layer_norm` (the default recipe's critics), at a width that is not a multiple of the
/// 8 summation lanes too.
#[test]
fn a_layer_normalised_mlp_on_the_device_equals_the_cpu_passes() {
    mlp_passes_equal_the_cpu_passes(&[50, 128, 128, 8], true);
    mlp_passes_equal_the_cpu_passes(&[21, 37, 13, 1], true);
}

fn mlp_passes_equal_the_cpu_passes(sizes: &[usize], layer_norm: bool) {
    let Some(ctx) = context() else { return };
    let k = LearnerKernels::new(&ctx).unwrap();
    let mut rng = CounterRng::new(4, 1);
    let mlp = Mlp::new(sizes, &mut || rng.uniform()).with_layer_norm(layer_norm);
    let (n_in, n_out) = (sizes[0], sizes[sizes.len() - 1]);
    let batch = 70;
    let x = uniform(batch * n_in, 5);
    let d_out = uniform(batch * n_out, 6);
    let mut ws = Activations::default();
    let want_out = mlp.forward(&x, batch, &mut ws).to_vec();
    let mut want_grad = vec![0.0f32; mlp.params.len()];
    let mut want_d_in = vec![0.0f32; batch * n_in];
    mlp.backward(&mut ws, &d_out, Some(&mut want_grad), Some(&mut want_d_in));

    let opts = mavtrack::gpu::learner::PassOptions {
        param_grad: true,
        input_grad: true,
    };
    let params = mavtrack::gpu::learner::buffer_from(&ctx, "params", &mlp.params);
    let grad = mavtrack::gpu::learner::buffer(&ctx, "grad", mlp.params.len());
    let g = GpuMlp::over(&ctx, &k, &mlp, (params, grad), None, batch, opts).unwrap();
    assert_eq!(g.num_params(), mlp.params.len());
    assert_eq!(g.ln.len(), if layer_norm { sizes.len() - 2 } else { 0 });
    ctx.queue.write_buffer(&g.h[0], 0, bytemuck::cast_slice(&x));
    run(&ctx, &g.forward_ops()).unwrap();
    let out = read_f32(&ctx, &g.out, batch * n_out).unwrap();
    assert_close(&out, &want_out, &format!("{sizes:?} forward output"));
    for l in 1..sizes.len() - 1 {
        let h = read_f32(&ctx, &g.h[l], batch * sizes[l]).unwrap();
        assert_close(&h, &ws.h[l], &format!("{sizes:?} hidden layer {l}"));
        // A normalised layer's ReLU output is zero in about half of its entries.
        let zeros = h.iter().filter(|&&v| v == 0.0).count();
        assert!(
            zeros > 0 && zeros < h.len(),
            "{sizes:?} layer {l}: {zeros} zeros"
        );
    }
    ctx.queue
        .write_buffer(&g.d_out, 0, bytemuck::cast_slice(&d_out));
    run(&ctx, &g.backward_ops()).unwrap();
    let got_grad = read_f32(&ctx, &g.grad, mlp.params.len()).unwrap();
    assert_close(
        &got_grad,
        &want_grad,
        &format!("{sizes:?} parameter gradient"),
    );
    assert!(want_grad.iter().any(|&x| x != 0.0));
    let d_in = read_f32(&ctx, &g.d_in, batch * n_in).unwrap();
    assert_close(&d_in, &want_d_in, &format!("{sizes:?} input gradient"));
}

#[test]
fn adam_and_polyak_on_the_device_equal_the_cpu_steps() {
    let Some(ctx) = context() else { return };
    let k = LearnerKernels::new(&ctx).unwrap();
    let n = 1000;
    let mut params = uniform(n, 7);
    let mut opt = Adam::new(n, 3e-4);
    let gp = buffer_from(&ctx, "params", &params);
    let (gm, gv, gg) = (
        buffer(&ctx, "m", n),
        buffer(&ctx, "v", n),
        buffer(&ctx, "grad", n),
    );
    let powers = k.adam_step_count(&ctx, &opt).unwrap();
    let tick = k.adam_tick(&ctx, &powers);
    let op = k
        .adam(&ctx, &opt, (&gp, &gg), (&gm, &gv), &powers, n as u32)
        .unwrap();
    for step in 1..=5u32 {
        // Gradients of every size, zeros included (the flush of dead moments).
        let mut grad = uniform(n, 10 + step);
        grad.iter_mut().step_by(7).for_each(|x| *x = 0.0);
        grad.iter_mut().skip(3).step_by(11).for_each(|x| *x *= 1e-3);
        opt.step(&mut params, &grad);
        ctx.queue.write_buffer(&gg, 0, bytemuck::cast_slice(&grad));
        run(&ctx, &[&tick, &op]).unwrap();
    }
    assert_close(&read_f32(&ctx, &gp, n).unwrap(), &params, "Adam parameters");
    assert_close(
        &read_f32(&ctx, &gm, n).unwrap(),
        &opt.m,
        "Adam first moments",
    );
    assert_close(
        &read_f32(&ctx, &gv, n).unwrap(),
        &opt.v,
        "Adam second moments",
    );

    let mut rng = CounterRng::new(8, 1);
    let src = Mlp::new(&[5, 7, 3], &mut || rng.uniform());
    let mut dst = Mlp::new(&[5, 7, 3], &mut || rng.uniform());
    let (gd, gs) = (
        buffer_from(&ctx, "target", &dst.params),
        buffer_from(&ctx, "source", &src.params),
    );
    let len = dst.params.len() as u32;
    let op = k.polyak(&ctx, &gd, &gs, len, 0.005).unwrap();
    run(&ctx, &[&op]).unwrap();
    dst.polyak_from(&src, 0.005);
    assert_close(
        &read_f32(&ctx, &gd, dst.params.len()).unwrap(),
        &dst.params,
        "Polyak average",
    );
}

#[test]
fn the_squashed_head_on_the_device_equals_the_cpu_head() {
    let Some(ctx) = context() else { return };
    let k = LearnerKernels::new(&ctx).unwrap();
    let rows = 300;
    let ls_range = [-20.0f32, 2.0];
    // Means to +-3 (saturating tanh), raw log-stds from -25 to 5 (both clamps hit).
    let mut head = uniform(rows * 8, 11);
    for (i, h) in head.iter_mut().enumerate() {
        *h = if i % 8 < 4 {
            3.0 * *h
        } else {
            -10.0 + 15.0 * *h
        };
    }
    let mut eps = vec![0.0f32; rows * 4];
    CounterRng::new(12, 9).fill_normal(&mut eps);
    let d_a = uniform(rows * 4, 13);
    let d_log_pi = uniform(rows, 14);
    let mut s = mavtrack::sac::squash::Squashed::default();
    mavtrack::sac::squash::sample(&head, &eps, ls_range, &mut s);
    let mut want_d_head = vec![0.0f32; rows * 8];
    mavtrack::sac::squash::backward(&s, &d_a, &d_log_pi, &mut want_d_head);
    assert!(head.iter().skip(4).step_by(8).any(|&r| r < -20.0));
    assert!(head.iter().skip(4).step_by(8).any(|&r| r > 2.0));

    let (gh, ge, gda, gdl) = (
        buffer_from(&ctx, "head", &head),
        buffer_from(&ctx, "eps", &eps),
        buffer_from(&ctx, "d_a", &d_a),
        buffer_from(&ctx, "d_log_pi", &d_log_pi),
    );
    let (ga, gl, gdh) = (
        buffer(&ctx, "a", rows * 4),
        buffer(&ctx, "log_pi", rows),
        buffer(&ctx, "d_head", rows * 8),
    );
    let bufs = SquashBuffers {
        head: &gh,
        eps: &ge,
        a: &ga,
        log_pi: &gl,
        d_a: &gda,
        d_log_pi: &gdl,
        d_head: &gdh,
    };
    let (sample, backward) = k.squash(&ctx, &bufs, rows as u32, ls_range).unwrap();
    run(&ctx, &[&sample, &backward]).unwrap();
    assert_close(&read_f32(&ctx, &ga, rows * 4).unwrap(), &s.a, "actions");
    // Where tanh saturates (|u| >= 4: 1 - a^2 < 1.4e-3) an f32 ulp of a moves the correction
    // term ln(1 - a^2 + 1e-6) by up to ~0.1, and the adapter's tanh is not libm's: those rows
    // are held to that; every other row to TOL.
    let gl_host = read_f32(&ctx, &gl, rows).unwrap();
    let unsaturated: Vec<bool> = (0..rows)
        .map(|i| {
            (0..4).all(|j| {
                let ls = head[i * 8 + 4 + j].clamp(ls_range[0], ls_range[1]);
                (head[i * 8 + j] + ls.exp() * eps[i * 4 + j]).abs() < 4.0
            })
        })
        .collect();
    let pick = |v: &[f32], keep: bool| -> Vec<f32> {
        v.iter()
            .zip(&unsaturated)
            .filter(|(_, &u)| u == keep)
            .map(|(x, _)| *x)
            .collect()
    };
    assert!(unsaturated.iter().filter(|&&u| u).count() > rows / 3);
    assert_close_to(
        &pick(&gl_host, true),
        &pick(&s.log_pi, true),
        "log pi",
        HEAD_TOL,
    );
    for (g, c) in pick(&gl_host, false).iter().zip(pick(&s.log_pi, false)) {
        assert!(
            (g - c).abs() <= 0.2 * 4.0,
            "saturated log pi: gpu {g}, cpu {c}"
        );
    }
    // The gradient through the correction term, 2 a (1 - a^2) / (1 - a^2 + 1e-6), jumps from
    // ~0.2 to 0 as 1 - a^2 rounds to 0: saturated rows are held to |difference| <= 2 |dL/dlog pi|.
    let gdh_host = read_f32(&ctx, &gdh, rows * 8).unwrap();
    let (mut strict_gpu, mut strict_cpu) = (Vec::new(), Vec::new());
    for i in 0..rows {
        let (g, c) = (&gdh_host[i * 8..i * 8 + 8], &want_d_head[i * 8..i * 8 + 8]);
        if unsaturated[i] {
            strict_gpu.extend_from_slice(g);
            strict_cpu.extend_from_slice(c);
        } else {
            for (x, y) in g.iter().zip(c) {
                assert!(
                    (x - y).abs() <= 2.0 * d_log_pi[i].abs() + TOL,
                    "row {i}: {x} vs {y}"
                );
            }
        }
    }
    assert_close_to(&strict_gpu, &strict_cpu, "head gradient", HEAD_TOL);
}

/// The device draws the minibatch indices the host's generator would, bit for bit, across a
/// counter whose low word wraps, and gathers the rows they name.
#[test]
fn minibatch_indices_and_gather_on_the_device_equal_the_host_draws() {
    let Some(ctx) = context() else { return };
    let k = LearnerKernels::new(&ctx).unwrap();
    let (rows, width) = (1001usize, 7usize);
    for (len, counter) in [
        (1_000_000u32, 0u64),
        (37, (1u64 << 32) - 100),
        (u32::MAX, 12345),
    ] {
        let mut rng = CounterRng::new(77, 3);
        rng.counter = counter;
        let mut want = vec![0usize; rows];
        let mut host = rng;
        host.fill_index(len as usize, &mut want);
        let idx = buffer(&ctx, "idx", rows);
        let op = k.sample_index(&ctx, &idx, rows as u32, len, &rng).unwrap();
        run(&ctx, &[&op]).unwrap();
        let got: Vec<usize> = read_f32(&ctx, &idx, rows)
            .unwrap()
            .iter()
            .map(|x| x.to_bits() as usize)
            .collect();
        assert_eq!(got, want, "len {len}, counter {counter}");
        assert_eq!(host.counter, counter + rows.div_ceil(4) as u64);
    }
    // Gather rows of a small table by indices drawn into it.
    let n = 50usize;
    let table = uniform(n * width, 15);
    let rng = CounterRng::new(78, 3);
    let mut idx_host = vec![0usize; rows];
    let mut host = rng;
    host.fill_index(n, &mut idx_host);
    let (src, idx, dst) = (
        buffer_from(&ctx, "table", &table),
        buffer(&ctx, "idx", rows),
        buffer(&ctx, "batch", rows * width),
    );
    let sample = k
        .sample_index(&ctx, &idx, rows as u32, n as u32, &rng)
        .unwrap();
    let gather = k
        .gather(
            &ctx,
            (&idx, &src, &dst),
            rows as u32,
            (width as u32, 0, width as u32),
            (width as u32, 0),
        )
        .unwrap();
    run(&ctx, &[&sample, &gather]).unwrap();
    let want: Vec<f32> = idx_host
        .iter()
        .flat_map(|&i| table[i * width..(i + 1) * width].iter().copied())
        .collect();
    assert_eq!(read_f32(&ctx, &dst, rows * width).unwrap(), want);
}

/// A minibatch of `b` rows with observations of width `d`: values of every sign, about a
/// quarter of the transitions terminated.
fn sac_batch(b: usize, d: usize, seed: u32) -> mavtrack::sac::replay::Batch {
    use mavtrack::env::CRITIC_OBS_DIM;
    let half = |n: usize, s: u32| -> Vec<f32> { uniform(n, s).iter().map(|x| 0.5 * x).collect() };
    mavtrack::sac::replay::Batch {
        len: b,
        obs: half(b * d, seed),
        critic_obs: half(b * CRITIC_OBS_DIM, seed + 1),
        actions: uniform(b * 4, seed + 2).iter().map(|x| 0.9 * x).collect(),
        rewards: uniform(b, seed + 3),
        terminated: uniform(b, seed + 4)
            .iter()
            .map(|&x| f32::from(x > 0.5))
            .collect(),
        next_obs: half(b * d, seed + 5),
        next_critic_obs: half(b * CRITIC_OBS_DIM, seed + 6),
        steps: vec![1; b],
        bootstrap_obs: Vec::new(),
        bootstrap_critic_obs: Vec::new(),
    }
}

/// The device update (`gpu::sac::GpuSac`) against `Sac::update` over three updates from a
/// learner that has already taken two CPU steps (moments, step counts and targets not at
/// their initial values), the same minibatches and the same noise: every network, target,
/// averaged actor, Adam moment, log alpha, step count and the last update's statistics.
/// Twice: the default recipe's options (the CAPS terms on, the critics reading the command
/// state) at batch 70, and both off (the paper's) at batch 33 with three hidden layers.
#[test]
fn the_device_sac_update_equals_sac_update() {
    let Some(ctx) = context() else { return };
    let k = LearnerKernels::new(&ctx).unwrap();
    let mut cfg = mavtrack::config::Config::default().sac;
    assert!(
        cfg.critic_layer_norm,
        "the default recipe's critics are normalised"
    );
    cfg.actor_hidden = vec![64, 48];
    cfg.critic_hidden = vec![64, 48];
    cfg.smooth_rows = 24;
    assert!(cfg.critic_observes_command && cfg.smooth_temporal > 0.0 && cfg.smooth_spatial > 0.0);
    check_device_update(&ctx, &k, &cfg, 50, 70);
    cfg.actor_hidden = vec![32, 40, 24];
    cfg.critic_hidden = vec![40, 32, 24];
    cfg.smooth_temporal = 0.0;
    cfg.smooth_spatial = 0.0;
    cfg.critic_observes_command = false;
    cfg.critic_layer_norm = false;
    check_device_update(&ctx, &k, &cfg, 45, 33);
}

fn check_device_update(
    ctx: &GpuContext,
    k: &LearnerKernels,
    cfg: &mavtrack::config::SacConfig,
    d: usize,
    b: usize,
) {
    use mavtrack::gpu::sac::GpuSac;
    use mavtrack::sac::agent::Sac;
    let mut rng = CounterRng::new(3, 5);
    let mut cpu = Sac::new(cfg, d, &mut rng);
    for u in 0..2 {
        cpu.update(&sac_batch(b, d, 100 + 10 * u), &mut rng);
    }
    let start = cpu.clone();
    let g = GpuSac::new(ctx, k, &cpu, b).unwrap();
    let mut want = Default::default();
    for u in 0..3 {
        let batch = sac_batch(b, d, 200 + 10 * u);
        // The noise `Sac::update` draws, in its order: u', the actor's u, the CAPS perturbation.
        let mut draw = rng;
        let mut eps_next = vec![0.0f32; b * 4];
        let mut eps_pi = vec![0.0f32; b * 4];
        let mut smooth = vec![0.0f32; g.smooth_noise_len()];
        draw.fill_normal(&mut eps_next);
        draw.fill_normal(&mut eps_pi);
        draw.fill_normal(&mut smooth);
        want = cpu.update(&batch, &mut rng);
        assert_eq!(draw, rng, "the update draws exactly this noise");
        g.write_noise(ctx, &eps_next, &eps_pi, &smooth);
        g.write_batch(ctx, &batch);
        run(ctx, &g.update_ops()).unwrap();
    }
    let got_stats = g.stats(ctx).unwrap();
    let mut got = start.clone();
    g.download(ctx, &mut got, 3).unwrap();
    assert_eq!(got.updates, cpu.updates);
    let pairs: [(&str, &[f32], &[f32]); 15] = [
        ("actor", &got.actor.params, &cpu.actor.params),
        (
            "averaged actor",
            &got.actor_avg.params,
            &cpu.actor_avg.params,
        ),
        ("actor Adam m", &got.actor_opt.m, &cpu.actor_opt.m),
        ("actor Adam v", &got.actor_opt.v, &cpu.actor_opt.v),
        ("Q1", &got.q1.net.params, &cpu.q1.net.params),
        ("Q1 target", &got.q1.target.params, &cpu.q1.target.params),
        ("Q1 Adam m", &got.q1.opt.m, &cpu.q1.opt.m),
        ("Q1 Adam v", &got.q1.opt.v, &cpu.q1.opt.v),
        ("Q2", &got.q2.net.params, &cpu.q2.net.params),
        ("Q2 target", &got.q2.target.params, &cpu.q2.target.params),
        ("Q2 Adam m", &got.q2.opt.m, &cpu.q2.opt.m),
        ("Q2 Adam v", &got.q2.opt.v, &cpu.q2.opt.v),
        ("log alpha", &[got.log_alpha], &[cpu.log_alpha]),
        ("log alpha Adam m", &got.alpha_opt.m, &cpu.alpha_opt.m),
        ("log alpha Adam v", &got.alpha_opt.v, &cpu.alpha_opt.v),
    ];
    for (what, g, c) in pairs {
        assert_close(g, c, what);
    }
    assert_eq!(
        (got.actor_opt.t, got.q1.opt.t, got.q2.opt.t, got.alpha_opt.t),
        (5, 5, 5, 5)
    );
    // The update moved every network: the comparison is not of untouched copies.
    assert!(cpu.actor.params != start.actor.params && cpu.q1.net.params != start.q1.net.params);
    let s = |u: &mavtrack::sac::agent::UpdateStats| {
        [
            u.q1_loss,
            u.q2_loss,
            u.q_mean,
            u.actor_loss,
            u.smooth_loss,
            u.alpha,
            u.log_pi,
        ]
    };
    assert_close_to(&s(&got_stats), &s(&want), "update statistics", HEAD_TOL);
    assert_eq!(want.smooth_loss > 0.0, cfg.smooth_temporal > 0.0);
}

/// The device ring holds what the host buffer holds (built from a buffer that has wrapped,
/// then mirrored as more rows are pushed) and gathers a minibatch equal to
/// `ReplayBuffer::gather`'s, the next observation rebuilt from the stored one, bit for bit.
#[test]
fn the_device_ring_gathers_the_host_buffers_minibatch() {
    use mavtrack::gpu::ring::GpuRing;
    use mavtrack::gpu::sac::GpuSac;
    use mavtrack::sac::agent::Sac;
    use mavtrack::sac::{Batch, ReplayBuffer};
    let Some(ctx) = context() else { return };
    let k = LearnerKernels::new(&ctx).unwrap();
    // 15 history entries and 5 extra values, as the default recipe's actor observation.
    let (h, extra, c) = (50, 5, 9);
    let mut host = ReplayBuffer::new(40, h, extra, c);
    let mut rng = CounterRng::new(21, 2);
    let mut push = |host: &mut ReplayBuffer, i: usize| {
        let mut obs = vec![0.0f32; h];
        rng.fill_normal(&mut obs);
        let mut next = obs[3..].to_vec();
        next.truncate(h - extra - 3);
        let mut tail = vec![0.0f32; 3 + extra];
        rng.fill_normal(&mut tail);
        next.extend_from_slice(&tail);
        let mut rest = vec![0.0f32; 2 * c + 4 + 1];
        rng.fill_normal(&mut rest);
        host.push(
            &obs,
            &rest[..c],
            &rest[c..c + 4],
            rest[c + 4],
            i.is_multiple_of(3),
            i.is_multiple_of(5),
            &next,
            &rest[c + 5..2 * c + 5],
        );
    };
    for i in 0..57 {
        push(&mut host, i);
    }
    let ring = GpuRing::new(&ctx, &host).unwrap();
    let first = host.head;
    for i in 57..70 {
        push(&mut host, i);
    }
    ring.mirror(&ctx, &host, first, 13);
    let rows = 33;
    let mut idx = vec![0usize; rows];
    CounterRng::new(5, 5).fill_index(host.len, &mut idx);
    let mut want = Batch::default();
    host.gather(&idx, &mut want);
    // A learner's minibatch buffers as the destination.
    let mut cfg = mavtrack::config::Config::default().sac;
    cfg.actor_hidden = vec![8];
    cfg.critic_hidden = vec![8];
    let sac = Sac::new(&cfg, h, &mut CounterRng::new(1, 1));
    let g = GpuSac::new(&ctx, &k, &sac, rows).unwrap();
    let words: Vec<u32> = idx.iter().map(|&i| i as u32).collect();
    let idx_buf = buffer(&ctx, "idx", rows);
    ctx.queue
        .write_buffer(&idx_buf, 0, bytemuck::cast_slice(&words));
    let ops = ring
        .gather_ops(&ctx, &k, &idx_buf, &g.inputs, rows)
        .unwrap();
    run(&ctx, &ops.iter().collect::<Vec<_>>()).unwrap();
    let i = &g.inputs;
    for (what, buf, want) in [
        ("o", &i.obs, &want.obs),
        ("o_c", &i.critic_obs, &want.critic_obs),
        ("u", &i.actions, &want.actions),
        ("r", &i.rewards, &want.rewards),
        ("terminated", &i.terminated, &want.terminated),
        ("o'", &i.next_obs, &want.next_obs),
        ("o_c'", &i.next_critic_obs, &want.next_critic_obs),
    ] {
        assert_eq!(&read_f32(&ctx, buf, want.len()).unwrap(), want, "{what}");
    }
    assert!(want.terminated.contains(&1.0) && want.terminated.contains(&0.0));
}

/// The resident iteration's draws (`gpu::resident`) equal `CounterRng`'s from the same
/// counter: uniforms exactly (integer hash, one exact scaling), normals within the adapter's
/// log, sin and cos (a few ulps); over a count that is not a multiple of 4 and a counter that
/// carries into its high word. Pointing a draw at another counter redraws.
#[test]
fn the_device_draws_equal_the_counter_generator() {
    use mavtrack::gpu::resident::{Draw, ResidentKernels};
    let Some(ctx) = context() else { return };
    let k = LearnerKernels::new(&ctx).unwrap();
    let rk = ResidentKernels::new(&ctx).unwrap();
    let count = 4099usize;
    for counter in [0u64, (1u64 << 32) - 7] {
        let mut rng = CounterRng::new(5, 2);
        rng.counter = counter;
        let out = buffer(&ctx, "draws", count);
        let normal = rk.draw(&ctx, &k, Draw::Normal, &out, count, &rng).unwrap();
        run(&ctx, &[&normal.op]).unwrap();
        let mut want = vec![0.0f32; count];
        let mut host = rng;
        host.fill_normal(&mut want);
        let got = read_f32(&ctx, &out, count).unwrap();
        let worst = got
            .iter()
            .zip(&want)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        eprintln!("normals: worst absolute difference {worst:.3e}");
        assert_close_to(&got, &want, "normals", HEAD_TOL);
        let mut uniform = rk
            .draw(&ctx, &k, Draw::Uniform(-1.0, 1.0), &out, count, &rng)
            .unwrap();
        run(&ctx, &[&uniform.op]).unwrap();
        let mut u = vec![0.0f32; count];
        rng.fill_uniform(&mut u);
        let want: Vec<f32> = u.iter().map(|x| 2.0 * x - 1.0).collect();
        assert_eq!(read_f32(&ctx, &out, count).unwrap(), want, "uniforms");
        // Pointed at another generator (seed, stream and counter): its draws.
        let mut rng = CounterRng::new(6, 4);
        rng.counter = counter + 3;
        uniform.set_counter(&ctx, &rng);
        run(&ctx, &[&uniform.op]).unwrap();
        rng.fill_uniform(&mut u);
        let want: Vec<f32> = u.iter().map(|x| 2.0 * x - 1.0).collect();
        assert_eq!(
            read_f32(&ctx, &out, count).unwrap(),
            want,
            "uniforms, another generator"
        );
    }
}
