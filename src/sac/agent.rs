//! Asymmetric Soft Actor-Critic (paper section III-C): the actor sees the noisy error
//! history (eq. 6), followed by its command state with `task.observe_command`: together o;
//! the twin critics see the privileged o_c (eq. 9) and the action, and with
//! `sac.critic_observes_command` also the tracker's own state at the end of o (the command
//! state, after the attitude with `task.observe_attitude`).
//!
//! [`Sac::update`] is the whole algorithm, top to bottom, in the order of CleanRL's
//! `sac_continuous_action.py`: soft Q target, twin-Q loss, actor loss, temperature, Polyak.
//! The two critics run on two threads. The actor loss back-propagates through the critics'
//! inputs only; no critic weight gradient is formed there.

use super::replay::Batch;
use super::squash::{self, Squashed, ACT};
use crate::config::SacConfig;
use crate::env::observe::COMMAND_OBS_DIM;
use crate::env::CRITIC_OBS_DIM;
use crate::nn::{Activations, Adam, Mlp};
use crate::rng::CounterRng;

/// The hyperparameters the update uses, as `f32`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SacHyper {
    /// Discount gamma.
    pub gamma: f32,
    /// Polyak coefficient.
    pub tau: f32,
    /// Target entropy.
    pub target_entropy: f32,
    /// Actor log-std clamp.
    pub log_std_range: [f32; 2],
    /// Polyak coefficient of the deployed (averaged) actor; 1 deploys the live actor.
    pub actor_avg_tau: f32,
    /// Smoothness weights lambda_T, lambda_S and the perturbation sigma_S (`sac.smooth_*`).
    pub smooth: Smoothness,
    /// Values at the end of each actor observation the critics also read (the command
    /// state with `sac.critic_observes_command`, else 0).
    pub critic_extra: usize,
}

/// The CAPS smoothness terms of the actor loss (Mysore et al. 2021), on the deterministic
/// action tanh(mu) of the first `rows` rows of each minibatch:
/// `L_T = lambda_T mean |tanh mu(o) - tanh mu(o_next)|^2` (consecutive observations) and
/// `L_S = lambda_S mean |tanh mu(o) - tanh mu(o + sigma_S n)|^2`, n ~ N(0, I).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Smoothness {
    /// lambda_T.
    pub temporal: f32,
    /// lambda_S.
    pub spatial: f32,
    /// sigma_S, m.
    pub spatial_std: f32,
    /// Rows per minibatch.
    pub rows: usize,
}

impl Smoothness {
    /// Whether either term is on.
    pub fn is_on(&self) -> bool {
        self.temporal > 0.0 || self.spatial > 0.0
    }
}

/// What one update measured.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct UpdateStats {
    /// Mean squared TD error of Q1.
    pub q1_loss: f32,
    /// Mean squared TD error of Q2.
    pub q2_loss: f32,
    /// Mean Q1(o_c, u) of the batch.
    pub q_mean: f32,
    /// Actor loss mean(alpha log pi - min Q) + L_T + L_S.
    pub actor_loss: f32,
    /// Its smoothness part L_T + L_S (0 when off).
    pub smooth_loss: f32,
    /// Temperature alpha used in this update.
    pub alpha: f32,
    /// Mean log pi of the fresh actions (minus the entropy estimate).
    pub log_pi: f32,
}

/// One critic: network, target copy, optimiser and buffers.
#[derive(Clone, Debug)]
pub struct Critic {
    /// Q network.
    pub net: Mlp,
    /// Target network Q'.
    pub target: Mlp,
    /// Adam state.
    pub opt: Adam,
    ws: Activations,
    ws_target: Activations,
    grad: Vec<f32>,
    d_out: Vec<f32>,
    d_in: Vec<f32>,
}

impl Critic {
    fn new(net: Mlp, lr: f32) -> Self {
        let opt = Adam::new(net.params.len(), lr);
        Self::from_parts(net.clone(), net, opt)
    }

    /// A critic from saved parts (checkpoint restore).
    pub fn from_parts(net: Mlp, target: Mlp, opt: Adam) -> Self {
        let n = net.params.len();
        Critic {
            net,
            target,
            opt,
            ws: Activations::default(),
            ws_target: Activations::default(),
            grad: vec![0.0; n],
            d_out: Vec::new(),
            d_in: Vec::new(),
        }
    }

    /// One Adam step on L_Q = mean_b (Q(o_c, u) - y)^2; returns (loss, mean Q).
    fn td_step(&mut self, input: &[f32], next_q_value: &[f32]) -> (f32, f32) {
        let b = next_q_value.len();
        let q = self.net.forward(input, b, &mut self.ws);
        self.d_out.resize(b, 0.0);
        let (mut loss, mut q_sum) = (0.0f32, 0.0f32);
        for i in 0..b {
            let td = q[i] - next_q_value[i];
            loss += td * td;
            q_sum += q[i];
            self.d_out[i] = 2.0 * td / b as f32;
        }
        self.net
            .backward(&mut self.ws, &self.d_out, Some(&mut self.grad), None);
        self.opt.step(&mut self.net.params, &self.grad);
        (loss / b as f32, q_sum / b as f32)
    }

    /// dQ/d(input) of the last forward pass for the rows where `use_row`, scaled by `scale`.
    fn input_grad(&mut self, use_row: &[bool], scale: f32) -> &[f32] {
        self.d_out.clear();
        self.d_out
            .extend(use_row.iter().map(|&u| if u { scale } else { 0.0 }));
        self.d_in.resize(use_row.len() * self.net.input_dim(), 0.0);
        self.net
            .backward(&mut self.ws, &self.d_out, None, Some(&mut self.d_in));
        &self.d_in
    }
}

/// The learner's state: actor, twin critics with targets, temperature, optimisers.
#[derive(Clone, Debug)]
pub struct Sac {
    /// Hyperparameters.
    pub hyper: SacHyper,
    /// Actor A-DNN: o (3H) -> [mu (4), log_std (4)].
    pub actor: Mlp,
    /// Polyak average of the actor's weights, pi_bar <- (1 - tau_pi) pi_bar + tau_pi pi after
    /// every update: the deployed policy (evaluation, policy files). Exploration uses `actor`.
    pub actor_avg: Mlp,
    /// Actor Adam state.
    pub actor_opt: Adam,
    /// Critic 1.
    pub q1: Critic,
    /// Critic 2.
    pub q2: Critic,
    /// log of the entropy temperature alpha.
    pub log_alpha: f32,
    /// Adam state of log alpha.
    pub alpha_opt: Adam,
    /// Updates done.
    pub updates: u64,
    ws: Workspace,
}

#[derive(Clone, Debug, Default)]
struct Workspace {
    actor: Activations,
    actor_halves: [Activations; 2],
    actor_grads: [Vec<f32>; 2],
    head: Vec<f32>,
    eps: Vec<f32>,
    pi: Squashed,
    critic_in: Vec<f32>,
    actor_in: Vec<f32>,
    smooth_in: Vec<f32>,
    next_q_value: Vec<f32>,
    use_q1: Vec<bool>,
    use_q2: Vec<bool>,
    d_a: Vec<f32>,
    d_log_pi: Vec<f32>,
    d_head: Vec<f32>,
    actor_grad: Vec<f32>,
}

/// Forward `x` (`[b, in]`) as two half-batches on two threads; the output goes to `out`.
/// The actor is data-parallel this way while the two critics are model-parallel.
fn forward_halves(net: &Mlp, x: &[f32], b: usize, ws: &mut [Activations; 2], out: &mut Vec<f32>) {
    let (b0, d) = (b / 2, net.input_dim());
    let [w0, w1] = ws;
    let (o0, o1) = crate::par::join(
        || net.forward(&x[..b0 * d], b0, w0).to_vec(),
        || net.forward(&x[b0 * d..], b - b0, w1).to_vec(),
    );
    out.clear();
    out.extend_from_slice(&o0);
    out.extend_from_slice(&o1);
}

/// Parameter gradient of the last [`forward_halves`] for `d_out`, summed over both halves.
fn backward_halves(
    net: &Mlp,
    ws: &mut [Activations; 2],
    d_out: &[f32],
    grads: &mut [Vec<f32>; 2],
    grad: &mut Vec<f32>,
) {
    let split = ws[0].batch * net.output_dim();
    let [w0, w1] = ws;
    let [g0, g1] = grads;
    g0.resize(net.params.len(), 0.0);
    g1.resize(net.params.len(), 0.0);
    crate::par::join(
        || net.backward(w0, &d_out[..split], Some(g0), None),
        || net.backward(w1, &d_out[split..], Some(g1), None),
    );
    grad.clear();
    grad.extend(g0.iter().zip(g1.iter()).map(|(a, b)| a + b));
}

/// Rows `[o_c, o[d - extra..d], u]` for the critics (`d`: the width of a row of `obs`).
fn critic_input(
    critic_obs: &[f32],
    obs: &[f32],
    extra: usize,
    actions: &[f32],
    out: &mut Vec<f32>,
) {
    out.clear();
    let b = actions.len() / ACT;
    let d = obs.len() / b;
    for (i, (oc, a)) in critic_obs
        .chunks_exact(CRITIC_OBS_DIM)
        .zip(actions.chunks_exact(ACT))
        .enumerate()
    {
        out.extend_from_slice(oc);
        out.extend_from_slice(&obs[(i + 1) * d - extra..(i + 1) * d]);
        out.extend_from_slice(a);
    }
}

/// Add `lambda mean_k |tanh mu(x_k) - tanh mu(y_k)|^2` over the head rows `x` paired with the
/// rows `y..` into `d_head` (its gradient); returns the term.
fn smoothness_term(
    head: &[f32],
    d_head: &mut [f32],
    x: std::ops::Range<usize>,
    y: usize,
    lambda: f32,
) -> f32 {
    let n = x.len() as f32;
    let mut loss = 0.0;
    for (k, i) in x.enumerate() {
        for j in 0..ACT {
            let (p, q) = (i * 2 * ACT + j, (y + k) * 2 * ACT + j);
            let (ta, tb) = (head[p].tanh(), head[q].tanh());
            let d = ta - tb;
            loss += lambda * d * d / n;
            let g = 2.0 * lambda * d / n;
            d_head[p] += g * (1.0 - ta * ta);
            d_head[q] -= g * (1.0 - tb * tb);
        }
    }
    loss
}

/// The actor loss for noise `ws.eps` and its gradient in `ws.actor_grad`; returns
/// `(L_pi, L_T + L_S)`, L_pi including the smoothness terms. Gradients flow into the critics'
/// action inputs only; the critics' weights are not differentiated. `smooth_in` holds the
/// rows paired with the first `n` observations, `[o_next (n rows); o_perturbed (n rows)]`,
/// empty when smoothness is off.
#[allow(clippy::too_many_arguments)]
fn actor_loss_grad(
    actor: &Mlp,
    q1: &mut Critic,
    q2: &mut Critic,
    ws: &mut Workspace,
    obs: &[f32],
    critic_obs: &[f32],
    smooth_in: &[f32],
    hyper: &SacHyper,
    alpha: f32,
) -> (f32, f32) {
    let (sm, log_std_range) = (hyper.smooth, hyper.log_std_range);
    let b = ws.eps.len() / ACT;
    let n = smooth_in.len() / (2 * actor.input_dim());
    // One forward pass over [o (B rows); o_next (n); o_perturbed (n)].
    ws.actor_in.clear();
    ws.actor_in.extend_from_slice(obs);
    ws.actor_in.extend_from_slice(smooth_in);
    let rows = b + 2 * n;
    forward_halves(
        actor,
        &ws.actor_in,
        rows,
        &mut ws.actor_halves,
        &mut ws.head,
    );
    squash::sample(&ws.head[..b * 2 * ACT], &ws.eps, log_std_range, &mut ws.pi);
    critic_input(
        critic_obs,
        obs,
        hyper.critic_extra,
        &ws.pi.a,
        &mut ws.critic_in,
    );
    let pi_in = &ws.critic_in;
    let (q1_pi, q2_pi) = crate::par::join(
        || q1.net.forward(pi_in, b, &mut q1.ws).to_vec(),
        || q2.net.forward(pi_in, b, &mut q2.ws).to_vec(),
    );
    ws.use_q1.clear();
    ws.use_q1.extend((0..b).map(|i| q1_pi[i] <= q2_pi[i]));
    ws.use_q2.clear();
    ws.use_q2.extend(ws.use_q1.iter().map(|u| !u));
    let mut actor_loss = 0.0f32;
    for i in 0..b {
        actor_loss += alpha * ws.pi.log_pi[i] - q1_pi[i].min(q2_pi[i]);
    }
    actor_loss /= b as f32;
    // dL/du = -(1/B) dQ_min/du, through whichever critic is the min for each row.
    let scale = -1.0 / b as f32;
    let (use_q1, use_q2) = (&ws.use_q1, &ws.use_q2);
    let (dq1, dq2) = crate::par::join(
        || q1.input_grad(use_q1, scale).to_vec(),
        || q2.input_grad(use_q2, scale).to_vec(),
    );
    ws.d_a.clear();
    let critic_in = q1.net.input_dim();
    for i in 0..b {
        for j in 0..ACT {
            let k = (i + 1) * critic_in - ACT + j;
            ws.d_a.push(dq1[k] + dq2[k]);
        }
    }
    // dL/dlog pi = alpha / B.
    ws.d_log_pi.clear();
    ws.d_log_pi.resize(b, alpha / b as f32);
    ws.d_head.clear();
    ws.d_head.resize(rows * 2 * ACT, 0.0);
    squash::backward(&ws.pi, &ws.d_a, &ws.d_log_pi, &mut ws.d_head[..b * 2 * ACT]);
    // CAPS terms on the deterministic actions: o against o_next (L_T), against o_perturbed (L_S).
    let mut smooth_loss = 0.0;
    if n > 0 {
        smooth_loss += smoothness_term(&ws.head, &mut ws.d_head, 0..n, b, sm.temporal);
        smooth_loss += smoothness_term(&ws.head, &mut ws.d_head, 0..n, b + n, sm.spatial);
    }
    backward_halves(
        actor,
        &mut ws.actor_halves,
        &ws.d_head,
        &mut ws.actor_grads,
        &mut ws.actor_grad,
    );
    (actor_loss + smooth_loss, smooth_loss)
}

impl Sac {
    /// The actor loss at fixed noise `eps` (`[B, 4]`) and its gradient with respect to the
    /// actor's parameters, without changing anything (gradient tests).
    /// `smooth_in` is `[o_next; o_perturbed]` for the first rows of `obs` (empty: no smoothness terms).
    pub fn actor_loss_and_grad(
        &mut self,
        obs: &[f32],
        critic_obs: &[f32],
        eps: &[f32],
        smooth_in: &[f32],
    ) -> (f32, Vec<f32>) {
        self.ws.eps.clear();
        self.ws.eps.extend_from_slice(eps);
        let alpha = self.log_alpha.exp();
        let (loss, _) = actor_loss_grad(
            &self.actor,
            &mut self.q1,
            &mut self.q2,
            &mut self.ws,
            obs,
            critic_obs,
            smooth_in,
            &self.hyper,
            alpha,
        );
        (loss, self.ws.actor_grad.clone())
    }

    /// Fresh networks for actor observations of width `obs_dim` ending in the
    /// [`COMMAND_OBS_DIM`] command-state values, initialised from `rng`.
    pub fn new(cfg: &SacConfig, obs_dim: usize, rng: &mut CounterRng) -> Self {
        Self::with_own_state(cfg, obs_dim, COMMAND_OBS_DIM, rng)
    }

    /// Fresh networks for actor observations of width `obs_dim` whose last `own_dim` values
    /// are the tracker's own state (`SimParams::command_obs_dim`: the attitude and the command
    /// state), which the critics read with `sac.critic_observes_command`.
    pub fn with_own_state(
        cfg: &SacConfig,
        obs_dim: usize,
        own_dim: usize,
        rng: &mut CounterRng,
    ) -> Self {
        let mut uniform = || rng.uniform();
        let actor_sizes: Vec<usize> = std::iter::once(obs_dim)
            .chain(cfg.actor_hidden.iter().copied())
            .chain([2 * ACT])
            .collect();
        let critic_extra = if cfg.critic_observes_command {
            own_dim
        } else {
            0
        };
        assert!(
            obs_dim >= critic_extra + 3,
            "the actor observation ({obs_dim}) must hold the critics' {critic_extra} extra values"
        );
        let critic_sizes: Vec<usize> = std::iter::once(CRITIC_OBS_DIM + critic_extra + ACT)
            .chain(cfg.critic_hidden.iter().copied())
            .chain([1])
            .collect();
        let mut actor = Mlp::new(&actor_sizes, &mut uniform);
        // Output layer: log-std weights zero and bias = initial log-std, so exploration
        // starts at that std everywhere.
        let last = actor.num_layers() - 1;
        let (w, b) = actor.layer_offsets(last);
        for row in actor.params[w..b].chunks_exact_mut(2 * ACT) {
            row[ACT..].fill(0.0);
        }
        for j in 0..ACT {
            actor.params[b + ACT + j] = cfg.initial_log_std as f32;
        }
        let q1 = Mlp::new(&critic_sizes, &mut uniform).with_layer_norm(cfg.critic_layer_norm);
        let q2 = Mlp::new(&critic_sizes, &mut uniform).with_layer_norm(cfg.critic_layer_norm);
        let lr = cfg.learning_rate as f32;
        Sac {
            hyper: SacHyper {
                gamma: cfg.gamma as f32,
                tau: cfg.tau as f32,
                target_entropy: cfg.target_entropy as f32,
                log_std_range: [cfg.log_std_range[0] as f32, cfg.log_std_range[1] as f32],
                actor_avg_tau: cfg.actor_average_tau as f32,
                smooth: Smoothness {
                    temporal: cfg.smooth_temporal as f32,
                    spatial: cfg.smooth_spatial as f32,
                    spatial_std: cfg.smooth_spatial_std as f32,
                    rows: cfg.smooth_rows,
                },
                critic_extra,
            },
            actor_opt: Adam::new(actor.params.len(), lr),
            actor_avg: actor.clone(),
            actor,
            q1: Critic::new(q1, lr),
            q2: Critic::new(q2, lr),
            log_alpha: (cfg.initial_temperature as f32).ln(),
            alpha_opt: Adam::new(1, lr),
            updates: 0,
            ws: Workspace::default(),
        }
    }

    /// Stochastic actions for a batch of observations (exploration during training).
    pub fn sample_actions(&mut self, obs: &[f32], rng: &mut CounterRng, actions: &mut [f32]) {
        let b = actions.len() / ACT;
        let ws = &mut self.ws;
        ws.eps.resize(b * ACT, 0.0);
        rng.fill_normal(&mut ws.eps);
        let head = self.actor.forward(obs, b, &mut ws.actor);
        squash::sample(head, &ws.eps, self.hyper.log_std_range, &mut ws.pi);
        actions.copy_from_slice(&ws.pi.a);
    }

    /// Deterministic actions `tanh(mu)` of the deployed (averaged) actor: evaluation.
    pub fn mean_actions(&mut self, obs: &[f32], actions: &mut [f32]) {
        let b = actions.len() / ACT;
        let head = self.actor_avg.forward(obs, b, &mut self.ws.actor);
        squash::mean_action(head, actions);
    }

    /// Set the Adam learning rate of the actor, both critics and the temperature.
    pub fn set_learning_rate(&mut self, lr: f32) {
        self.actor_opt.lr = lr;
        self.q1.opt.lr = lr;
        self.q2.opt.lr = lr;
        self.alpha_opt.lr = lr;
    }

    /// One SAC update from a minibatch.
    pub fn update(&mut self, batch: &Batch, rng: &mut CounterRng) -> UpdateStats {
        let b = batch.len;
        let hyper = self.hyper;
        let SacHyper {
            gamma,
            tau,
            target_entropy,
            log_std_range,
            actor_avg_tau,
            smooth,
            critic_extra,
        } = hyper;
        let alpha = self.log_alpha.exp();
        let Sac {
            actor,
            actor_avg,
            actor_opt,
            q1,
            q2,
            log_alpha,
            alpha_opt,
            ws,
            ..
        } = self;

        // 1. Soft Q target, no gradients:
        //    y = r + gamma (1 - terminated) (min_k Q'_k(o_c', u') - alpha log pi(u' | o')), u' ~ pi(. | o');
        //    with n-step returns r sums K rewards, o' is the observation after the K-th
        //    transition (`Batch::bootstrap`) and the discount is gamma^K.
        ws.eps.resize(b * ACT, 0.0);
        rng.fill_normal(&mut ws.eps);
        let (target_obs, target_critic_obs) = batch.bootstrap();
        forward_halves(actor, target_obs, b, &mut ws.actor_halves, &mut ws.head);
        squash::sample(&ws.head, &ws.eps, log_std_range, &mut ws.pi);
        critic_input(
            target_critic_obs,
            target_obs,
            critic_extra,
            &ws.pi.a,
            &mut ws.critic_in,
        );
        let next_in = &ws.critic_in;
        let (q1_next_target, q2_next_target) = crate::par::join(
            || q1.target.forward(next_in, b, &mut q1.ws_target).to_vec(),
            || q2.target.forward(next_in, b, &mut q2.ws_target).to_vec(),
        );
        ws.next_q_value.clear();
        for i in 0..b {
            let min_q_next_target =
                q1_next_target[i].min(q2_next_target[i]) - alpha * ws.pi.log_pi[i];
            let discount = gamma.powi(batch.steps[i] as i32); // gamma itself for K = 1
            ws.next_q_value.push(
                batch.rewards[i] + discount * (1.0 - batch.terminated[i]) * min_q_next_target,
            );
        }

        // 2. Twin-Q loss L_Q = mean (Q_k(o_c, u) - y)^2 for k = 1, 2, one Adam step each, in parallel.
        critic_input(
            &batch.critic_obs,
            &batch.obs,
            critic_extra,
            &batch.actions,
            &mut ws.critic_in,
        );
        let (input, y) = (&ws.critic_in, &ws.next_q_value);
        let ((q1_loss, q_mean), (q2_loss, _)) =
            crate::par::join(|| q1.td_step(input, y), || q2.td_step(input, y));

        // 3. Actor loss L_pi = mean (alpha log pi(u|o) - min_k Q_k(o_c, u)), u = tanh(mu + sigma eps),
        //    + L_T + L_S on the first n rows: o_next from the batch, o_perturbed = o + sigma_S n.
        rng.fill_normal(&mut ws.eps);
        let mut smooth_in = std::mem::take(&mut ws.smooth_in);
        smooth_in.clear();
        if smooth.is_on() {
            let d = actor.input_dim() * smooth.rows.min(b);
            smooth_in.extend_from_slice(&batch.next_obs[..d]);
            smooth_in.resize(2 * d, 0.0);
            rng.fill_normal(&mut smooth_in[d..]);
            for (x, o) in smooth_in[d..].iter_mut().zip(&batch.obs[..d]) {
                *x = o + smooth.spatial_std * *x;
            }
        }
        let (actor_loss, smooth_loss) = actor_loss_grad(
            actor,
            q1,
            q2,
            ws,
            &batch.obs,
            &batch.critic_obs,
            &smooth_in,
            &hyper,
            alpha,
        );
        ws.smooth_in = smooth_in;
        actor_opt.step(&mut actor.params, &ws.actor_grad);

        // 4. Temperature: L_alpha = -log(alpha) mean(log pi + target_entropy).
        let mean_log_pi = ws.pi.log_pi.iter().sum::<f32>() / b as f32;
        let d_log_alpha = -(mean_log_pi + target_entropy);
        let mut la = [*log_alpha];
        alpha_opt.step(&mut la, &[d_log_alpha]);
        *log_alpha = la[0];

        // 5. Polyak averaging of the target critics, and of the deployed actor.
        q1.target.polyak_from(&q1.net, tau);
        q2.target.polyak_from(&q2.net, tau);
        actor_avg.polyak_from(actor, actor_avg_tau);

        self.updates += 1;
        UpdateStats {
            q1_loss,
            q2_loss,
            q_mean,
            actor_loss,
            smooth_loss,
            alpha,
            log_pi: mean_log_pi,
        }
    }
}
