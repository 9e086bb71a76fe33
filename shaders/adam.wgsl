// adam.wgsl: the optimiser steps of the device learner over flat parameter vectors, as
// `nn::Adam::step` and `nn::Mlp::polyak_from`. The bias corrections come from the step count
// t, kept on the device (an f32, exact to 2^24 steps) and advanced by `tick_main` before each
// step, so that many updates can be recorded in one command buffer and a resumed run counts
// as an uninterrupted one.
//
// Bindings (group 0): 0 `p: AdamParams` (uniform), 1 `params` (read_write; the step count for
// `tick_main`), 2 `grad` (read: the gradient for `adam_main`, the source parameters for
// `polyak_main`), 3 `m`, 4 `v` (read_write: the moments), 5 `step` (read: the step count t),
// the last three `adam_main` only.

@group(0) @binding(0) var<uniform> p: AdamParams;
@group(0) @binding(1) var<storage, read_write> params: array<f32>;
@group(0) @binding(2) var<storage, read> grad: array<f32>;
@group(0) @binding(3) var<storage, read_write> m: array<f32>;
@group(0) @binding(4) var<storage, read_write> v: array<f32>;
@group(0) @binding(5) var<storage, read> step: array<f32>;

// t <- t + 1 in `params[0]`. One invocation.
@compute @workgroup_size(1)
fn tick_main() {
    params[0] = params[0] + 1.0;
}

// params -= lr / bc1 m / (sqrt(v / bc2) + eps), bc_i = 1 - beta_i^t, moments below 1e-30
// flushed to zero.
@compute @workgroup_size(64)
fn adam_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * p.row_width;
    if (i >= p.n) {
        return;
    }
    let g = grad[i];
    let m_new = p.beta1 * m[i] + (1.0 - p.beta1) * g;
    let v_new = p.beta2 * v[i] + (1.0 - p.beta2) * g * g;
    let m_k = select(m_new, 0.0, abs(m_new) < 1e-30);
    let v_k = select(v_new, 0.0, v_new < 1e-30);
    m[i] = m_k;
    v[i] = v_k;
    let t = step[0];
    let bc1 = 1.0 - pow(p.beta1, t);
    let bc2 = 1.0 - pow(p.beta2, t);
    params[i] = params[i] - p.lr / bc1 * m_k / (sqrt(v_k / bc2) + p.eps);
}

// params += tau (src - params): the Polyak average (target networks, the deployed actor).
@compute @workgroup_size(64)
fn polyak_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * p.row_width;
    if (i >= p.n) {
        return;
    }
    params[i] = params[i] + p.tau * (grad[i] - params[i]);
}
