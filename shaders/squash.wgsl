// squash.wgsl: the tanh-squashed Gaussian head of the device learner, as `sac::squash`: the
// reparameterised sample with its log-probability, and the chain rule back to the head. For
// each row `[mu(4), log_std_raw(4)]` and channel j:
//   ls = clamp(raw, ls_min, ls_max), sigma = exp(ls), a = tanh(mu + sigma eps),
//   log pi = sum_j -eps^2 / 2 - ls - ln(2 pi) / 2 - ln(1 - a^2 + GUARD).
//
// Bindings (group 0): 0 `p: SquashParams` (uniform), 1 `head` [rows, 8] (read), 2 `eps`
// [rows, 4] (read), 3 `a` [rows, 4] (read_write), 4 `log_pi` [rows] (read_write), 5 `d_a`
// [rows, 4] (read), 6 `d_log_pi` [rows] (read), 7 `d_head` [rows, 8] (read_write). One
// invocation per row.

@group(0) @binding(0) var<uniform> p: SquashParams;
@group(0) @binding(1) var<storage, read> head: array<f32>;
@group(0) @binding(2) var<storage, read> eps: array<f32>;
@group(0) @binding(3) var<storage, read_write> a: array<f32>;
@group(0) @binding(4) var<storage, read_write> log_pi: array<f32>;
@group(0) @binding(5) var<storage, read> d_a: array<f32>;
@group(0) @binding(6) var<storage, read> d_log_pi: array<f32>;
@group(0) @binding(7) var<storage, read_write> d_head: array<f32>;

// a and log pi of row i.
@compute @workgroup_size(64)
fn sample_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * p.row_width;
    if (i >= p.rows) {
        return;
    }
    var lp = 0.0;
    for (var j = 0u; j < 4u; j = j + 1u) {
        let mu = head[i * 8u + j];
        let ls = clamp(head[i * 8u + 4u + j], p.ls_min, p.ls_max);
        let e = eps[i * 4u + j];
        let act = tanh(mu + exp(ls) * e);
        lp = lp + (-0.5 * e * e - ls - SQUASH_LN_2PI_HALF - log(1.0 - act * act + SQUASH_GUARD));
        a[i * 4u + j] = act;
    }
    log_pi[i] = lp;
}

// d_head of row i from d_a and d_log_pi, with the a of `sample_main`.
@compute @workgroup_size(64)
fn backward_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * p.row_width;
    if (i >= p.rows) {
        return;
    }
    for (var j = 0u; j < 4u; j = j + 1u) {
        let k = i * 4u + j;
        let raw = head[i * 8u + 4u + j];
        let sigma = exp(clamp(raw, p.ls_min, p.ls_max));
        let act = a[k];
        let one_m_a2 = 1.0 - act * act;
        let dlogpi_du = 2.0 * act * one_m_a2 / (one_m_a2 + SQUASH_GUARD);
        let d_u = d_a[k] * one_m_a2 + d_log_pi[i] * dlogpi_du;
        let d_ls = d_u * sigma * eps[k] - d_log_pi[i];
        let in_range = raw >= p.ls_min && raw <= p.ls_max;
        d_head[i * 8u + j] = d_u;
        d_head[i * 8u + 4u + j] = select(0.0, d_ls, in_range);
    }
}
