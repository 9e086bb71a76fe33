//! Gradient checks of the hand-written learner: the MLP against dfdx (an autodiff oracle),
//! finite differences on every layer type, the tanh-squashed Gaussian head, and the full
//! actor loss through min(Q1, Q2).

use dfdx::prelude::*;
use mavtrack::config::Config;
use mavtrack::nn::{Activations, Mlp};
use mavtrack::rng::CounterRng;
use mavtrack::sac::squash;
use mavtrack::sac::Sac;

fn rng_vec(rng: &mut CounterRng, n: usize, scale: f32) -> Vec<f32> {
    let mut v = vec![0.0; n];
    rng.fill_normal(&mut v);
    v.iter_mut().for_each(|x| *x *= scale);
    v
}

fn close(a: f32, b: f32, rel: f32, abs: f32) -> bool {
    (a - b).abs() <= abs + rel * a.abs().max(b.abs())
}

const B: usize = 5;
const I: usize = 6;
const H: usize = 16;
const O: usize = 3;

#[test]
fn mlp_gradients_equal_dfdx() {
    let mut rng = CounterRng::new(1, 1);
    let mut u = || rng.uniform();
    let mlp = Mlp::new(&[I, H, H, O], &mut u);
    let mut rng = CounterRng::new(1, 2);
    let x = rng_vec(&mut rng, B * I, 1.0);
    let c = rng_vec(&mut rng, B * O, 1.0);

    let (out, grad, d_x) = ours(&mlp, &x, &c);

    // dfdx: same weights (dfdx stores W as [out, in]; ours is [in, out]).
    let dev: Cpu = Default::default();
    type Net = (Linear<I, H>, ReLU, Linear<H, H>, ReLU, Linear<H, O>);
    let mut net = dev.build_module::<Net, f32>();
    net.0.weight.copy_from(&weight_out_in(&mlp, &mlp.params, 0));
    net.0.bias.copy_from(&bias_of(&mlp, &mlp.params, 0));
    net.2.weight.copy_from(&weight_out_in(&mlp, &mlp.params, 1));
    net.2.bias.copy_from(&bias_of(&mlp, &mlp.params, 1));
    net.4.weight.copy_from(&weight_out_in(&mlp, &mlp.params, 2));
    net.4.bias.copy_from(&bias_of(&mlp, &mlp.params, 2));
    let xt: Tensor<Rank2<B, I>, f32, _> = dev.tensor_from_vec(x.clone(), (Const::<B>, Const::<I>));
    let ct: Tensor<Rank2<B, O>, f32, _> = dev.tensor_from_vec(c.clone(), (Const::<B>, Const::<O>));
    let xg = xt.clone().leaky_traced();
    let y = net.forward(xg);
    let y_vals = y.as_vec();
    let g = (y * ct).sum().backward();

    // Naive forward as a referee.
    let mut hcur = x.clone();
    for l in 0..3 {
        let (w, bo) = mlp.layer_offsets(l);
        let (i, o) = (mlp.sizes[l], mlp.sizes[l + 1]);
        let mut z = vec![0.0f32; B * o];
        for r in 0..B {
            for j in 0..o {
                let mut acc = mlp.params[bo + j];
                for k in 0..i {
                    acc += hcur[r * i + k] * mlp.params[w + k * o + j];
                }
                z[r * o + j] = if l < 2 { acc.max(0.0) } else { acc };
            }
        }
        hcur = z;
    }
    for (a, b) in out.iter().zip(&hcur) {
        assert!(close(*a, *b, 1e-5, 1e-6), "forward {a} vs naive {b}");
    }
    for (a, b) in out.iter().zip(&y_vals) {
        assert!(close(*a, *b, 1e-5, 1e-6), "forward {a} vs dfdx {b}");
    }
    let w = |l| weight_out_in(&mlp, &grad, l);
    let b = |l| bias_of(&mlp, &grad, l);
    equal_to_dfdx(&w(0), g.get(&net.0.weight).as_vec(), "dW0");
    equal_to_dfdx(&b(0), g.get(&net.0.bias).as_vec(), "db0");
    equal_to_dfdx(&w(1), g.get(&net.2.weight).as_vec(), "dW1");
    equal_to_dfdx(&b(1), g.get(&net.2.bias).as_vec(), "db1");
    equal_to_dfdx(&w(2), g.get(&net.4.weight).as_vec(), "dW2");
    equal_to_dfdx(&b(2), g.get(&net.4.bias).as_vec(), "db2");
    equal_to_dfdx(&d_x, g.get(&xt).as_vec(), "dx");
}

/// `sac.critic_layer_norm`: the hidden layers normalised before the ReLU equal dfdx's
/// `LayerNorm1D` at its initial gain 1 and bias 0, forward and backward.
#[test]
fn layer_normalised_mlp_gradients_equal_dfdx() {
    let mut rng = CounterRng::new(4, 1);
    let mut u = || rng.uniform();
    let mlp = Mlp::new(&[I, H, H, O], &mut u).with_layer_norm(true);
    let mut rng = CounterRng::new(4, 2);
    let x = rng_vec(&mut rng, B * I, 1.0);
    let c = rng_vec(&mut rng, B * O, 1.0);
    let (out, grad, d_x) = ours(&mlp, &x, &c);
    // Without the normalisation the output differs: the test sees the layers.
    let mut plain_ws = Activations::default();
    let plain = mlp.clone().with_layer_norm(false);
    let plain_out = plain.forward(&x, B, &mut plain_ws);
    assert!(out
        .iter()
        .zip(plain_out)
        .any(|(a, b)| !close(*a, *b, 1e-3, 1e-4)));

    let dev: Cpu = Default::default();
    type Net = (
        (Linear<I, H>, LayerNorm1D<H>, ReLU),
        (Linear<H, H>, LayerNorm1D<H>, ReLU),
        Linear<H, O>,
    );
    let mut net = dev.build_module::<Net, f32>();
    net.0
         .0
        .weight
        .copy_from(&weight_out_in(&mlp, &mlp.params, 0));
    net.0 .0.bias.copy_from(&bias_of(&mlp, &mlp.params, 0));
    net.1
         .0
        .weight
        .copy_from(&weight_out_in(&mlp, &mlp.params, 1));
    net.1 .0.bias.copy_from(&bias_of(&mlp, &mlp.params, 1));
    net.2.weight.copy_from(&weight_out_in(&mlp, &mlp.params, 2));
    net.2.bias.copy_from(&bias_of(&mlp, &mlp.params, 2));
    assert_eq!(net.0 .1.epsilon as f32, mavtrack::nn::LAYER_NORM_EPS);
    let xt: Tensor<Rank2<B, I>, f32, _> = dev.tensor_from_vec(x.clone(), (Const::<B>, Const::<I>));
    let ct: Tensor<Rank2<B, O>, f32, _> = dev.tensor_from_vec(c.clone(), (Const::<B>, Const::<O>));
    let y = net.forward(xt.clone().leaky_traced());
    equal_to_dfdx(&out, y.as_vec(), "out");
    let g = (y * ct).sum().backward();
    let w = |l| weight_out_in(&mlp, &grad, l);
    let b = |l| bias_of(&mlp, &grad, l);
    equal_to_dfdx(&w(0), g.get(&net.0 .0.weight).as_vec(), "dW0");
    equal_to_dfdx(&b(0), g.get(&net.0 .0.bias).as_vec(), "db0");
    equal_to_dfdx(&w(1), g.get(&net.1 .0.weight).as_vec(), "dW1");
    equal_to_dfdx(&b(1), g.get(&net.1 .0.bias).as_vec(), "db1");
    equal_to_dfdx(&w(2), g.get(&net.2.weight).as_vec(), "dW2");
    equal_to_dfdx(&b(2), g.get(&net.2.bias).as_vec(), "db2");
    equal_to_dfdx(&d_x, g.get(&xt).as_vec(), "dx");
}

/// Our forward pass of `x` (`[B, I]`) and the gradients of loss = sum(out * c) (so d_out = c):
/// (out, dL/d(params), dL/dx).
fn ours(mlp: &Mlp, x: &[f32], c: &[f32]) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let mut ws = Activations::default();
    let out = mlp.forward(x, B, &mut ws).to_vec();
    let mut grad = vec![0.0; mlp.params.len()];
    let mut d_x = vec![0.0; B * I];
    mlp.backward(&mut ws, c, Some(&mut grad), Some(&mut d_x));
    (out, grad, d_x)
}

/// Layer `l`'s weights of the flat vector `v` (laid out as `mlp.params`) as dfdx stores
/// them, `[out, in]` (ours is `[in, out]`).
fn weight_out_in(mlp: &Mlp, v: &[f32], l: usize) -> Vec<f32> {
    let (w, _) = mlp.layer_offsets(l);
    let (i, o) = (mlp.sizes[l], mlp.sizes[l + 1]);
    (0..o)
        .flat_map(|r| (0..i).map(move |k| (r, k)))
        .map(|(r, k)| v[w + k * o + r])
        .collect()
}

/// Layer `l`'s biases of the flat vector `v`.
fn bias_of(mlp: &Mlp, v: &[f32], l: usize) -> Vec<f32> {
    let (_, b) = mlp.layer_offsets(l);
    v[b..b + mlp.sizes[l + 1]].to_vec()
}

fn equal_to_dfdx(ours: &[f32], theirs: Vec<f32>, what: &str) {
    assert_eq!(ours.len(), theirs.len());
    for (k, (a, b)) in ours.iter().zip(&theirs).enumerate() {
        assert!(
            close(*a, *b, 1e-5, 1e-6),
            "{what}[{k}]: ours {a} vs dfdx {b}"
        );
    }
}

#[test]
fn mlp_gradients_match_finite_differences_on_every_layer() {
    let mut rng = CounterRng::new(2, 1);
    let mut u = || rng.uniform();
    finite_difference_check(Mlp::new(&[I, H, H, O], &mut u));
}

/// Layer normalisation over a width that is not a multiple of its 8 summing lanes.
#[test]
fn layer_normalised_gradients_match_finite_differences_at_an_odd_width() {
    let mut rng = CounterRng::new(2, 3);
    let mut u = || rng.uniform();
    finite_difference_check(Mlp::new(&[I, 13, 13, O], &mut u).with_layer_norm(true));
}

/// A few weights and biases of each layer of `mlp`: the analytic gradient of
/// `sum(out * c)` against central differences.
fn finite_difference_check(mut mlp: Mlp) {
    let mut rng = CounterRng::new(2, 2);
    let x = rng_vec(&mut rng, B * I, 1.0);
    let c = rng_vec(&mut rng, B * O, 1.0);
    let loss = |m: &Mlp| -> f64 {
        let mut ws = Activations::default();
        m.forward(&x, B, &mut ws)
            .iter()
            .zip(&c)
            .map(|(o, c)| (*o as f64) * (*c as f64))
            .sum()
    };
    let mut ws = Activations::default();
    mlp.forward(&x, B, &mut ws);
    let mut grad = vec![0.0; mlp.params.len()];
    mlp.backward(&mut ws, &c, Some(&mut grad), None);
    let h = 1e-2f32;
    let mut checked = 0;
    for l in 0..3 {
        let (w, b) = mlp.layer_offsets(l);
        // A few weights and a few biases of each layer.
        for k in [w, w + 7, w + 31, b, b + 1] {
            let orig = mlp.params[k];
            mlp.params[k] = orig + h;
            let lp = loss(&mlp);
            mlp.params[k] = orig - h;
            let lm = loss(&mlp);
            mlp.params[k] = orig;
            let fd = ((lp - lm) / (2.0 * h as f64)) as f32;
            assert!(
                close(grad[k], fd, 2e-2, 2e-3),
                "layer {l}, param {k}: analytic {} vs FD {fd}",
                grad[k]
            );
            checked += 1;
        }
    }
    assert_eq!(checked, 15);
}

#[test]
fn squashed_gaussian_head_matches_finite_differences() {
    let b = 6;
    let mut rng = CounterRng::new(3, 1);
    let mut head = rng_vec(&mut rng, b * 8, 0.7);
    // Put some raw log-stds outside the clamp to check its zero gradient.
    head[4] = -25.0;
    head[8 + 5] = 3.0;
    let eps = rng_vec(&mut rng, b * 4, 1.0);
    let ca = rng_vec(&mut rng, b * 4, 1.0);
    let cl = rng_vec(&mut rng, b, 1.0);
    let range = [-20.0f32, 2.0];
    let loss = |hd: &[f32]| -> f64 {
        let mut s = squash::Squashed::default();
        squash::sample(hd, &eps, range, &mut s);
        s.a.iter()
            .zip(&ca)
            .map(|(a, c)| (*a * *c) as f64)
            .sum::<f64>()
            + s.log_pi
                .iter()
                .zip(&cl)
                .map(|(l, c)| (*l * *c) as f64)
                .sum::<f64>()
    };
    let mut s = squash::Squashed::default();
    squash::sample(&head, &eps, range, &mut s);
    let mut d_head = vec![0.0; b * 8];
    squash::backward(&s, &ca, &cl, &mut d_head);
    let h = 1e-3f32;
    for k in 0..b * 8 {
        let mut p = head.clone();
        p[k] += h;
        let lp = loss(&p);
        p[k] -= 2.0 * h;
        let lm = loss(&p);
        let fd = ((lp - lm) / (2.0 * h as f64)) as f32;
        assert!(
            close(d_head[k], fd, 2e-2, 2e-3),
            "head[{k}]: analytic {} vs FD {fd}",
            d_head[k]
        );
    }
    assert_eq!(d_head[4], 0.0);
    assert_eq!(d_head[8 + 5], 0.0);
}

#[test]
fn full_actor_loss_gradient_matches_finite_differences() {
    full_actor_loss_gradient(false);
}

/// With `sac.critic_observes_command` the critics' input is `[o_c, command state, u]`: the
/// actor's gradient must come through the action columns at their new place.
#[test]
fn actor_loss_gradient_with_the_critics_reading_the_command_state_matches_finite_differences() {
    full_actor_loss_gradient(true);
}

fn full_actor_loss_gradient(critic_observes_command: bool) {
    let mut c = Config::default();
    c.sac.actor_hidden = vec![24, 24];
    c.sac.critic_hidden = vec![24, 24];
    c.sac.initial_temperature = 0.3;
    c.sac.critic_observes_command = critic_observes_command;
    let obs_dim = if critic_observes_command { 45 + 5 } else { 45 };
    let b = 8;
    let mut sac = Sac::new(&c.sac, obs_dim, &mut CounterRng::new(4, 1));
    assert_eq!(sac.q1.net.input_dim(), obs_dim - 45 + 9 + 4);
    let mut rng = CounterRng::new(4, 2);
    let obs = rng_vec(&mut rng, b * obs_dim, 0.3);
    let critic_obs = rng_vec(&mut rng, b * 9, 0.5);
    let eps = rng_vec(&mut rng, b * 4, 1.0);
    let (_, grad) = sac.actor_loss_and_grad(&obs, &critic_obs, &eps, &[]);
    let n = sac.actor.params.len();
    // Small enough not to cross ReLU kinks or a min(Q1, Q2) switch (1e-2 does, for one param).
    let h = 1e-3f32;
    let mut rel_err = Vec::new();
    for k in (0..n).step_by(n / 40) {
        let orig = sac.actor.params[k];
        sac.actor.params[k] = orig + h;
        let (lp, _) = sac.actor_loss_and_grad(&obs, &critic_obs, &eps, &[]);
        sac.actor.params[k] = orig - h;
        let (lm, _) = sac.actor_loss_and_grad(&obs, &critic_obs, &eps, &[]);
        sac.actor.params[k] = orig;
        let fd = (lp - lm) / (2.0 * h);
        assert!(
            close(grad[k], fd, 5e-2, 2e-3),
            "actor param {k}: analytic {} vs FD {fd}",
            grad[k]
        );
        rel_err.push((grad[k] - fd).abs());
    }
    assert!(rel_err.len() >= 40);
    // The gradient is not trivially zero.
    assert!(grad.iter().map(|g| g.abs()).sum::<f32>() > 1e-3);
}

/// The CAPS smoothness terms (`sac.smooth_*`) are part of the actor loss and of its gradient.
#[test]
fn actor_loss_gradient_with_smoothness_matches_finite_differences() {
    let mut c = Config::default();
    c.sac.actor_hidden = vec![24, 24];
    c.sac.critic_hidden = vec![24, 24];
    (c.sac.smooth_temporal, c.sac.smooth_spatial) = (0.7, 1.3);
    let (obs_dim, b, n) = (45, 8, 3);
    let mut sac = Sac::new(&c.sac, obs_dim, &mut CounterRng::new(5, 1));
    let mut rng = CounterRng::new(5, 2);
    let obs = rng_vec(&mut rng, b * obs_dim, 0.3);
    let critic_obs = rng_vec(&mut rng, b * 9, 0.5);
    let eps = rng_vec(&mut rng, b * 4, 1.0);
    let smooth_in = rng_vec(&mut rng, 2 * n * obs_dim, 0.3);
    let (with, grad) = sac.actor_loss_and_grad(&obs, &critic_obs, &eps, &smooth_in);
    let (without, grad0) = sac.actor_loss_and_grad(&obs, &critic_obs, &eps, &[]);
    assert!(
        with > without,
        "the terms add a positive loss: {with} vs {without}"
    );
    assert_ne!(grad, grad0);
    let n_params = sac.actor.params.len();
    let h = 1e-3f32;
    for k in (0..n_params).step_by(n_params / 40) {
        let orig = sac.actor.params[k];
        sac.actor.params[k] = orig + h;
        let (lp, _) = sac.actor_loss_and_grad(&obs, &critic_obs, &eps, &smooth_in);
        sac.actor.params[k] = orig - h;
        let (lm, _) = sac.actor_loss_and_grad(&obs, &critic_obs, &eps, &smooth_in);
        sac.actor.params[k] = orig;
        let fd = (lp - lm) / (2.0 * h);
        assert!(
            close(grad[k], fd, 5e-2, 2e-3),
            "actor param {k}: analytic {} vs FD {fd}",
            grad[k]
        );
    }
}
