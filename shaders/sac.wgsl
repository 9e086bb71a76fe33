// sac.wgsl: the steps of the SAC update (`sac::Sac::update`) that are not matrix products,
// MLP layers, the squashed head or Adam: assembling network inputs, the soft Q target, the
// twin-Q and actor loss gradients, the CAPS smoothness terms and the reductions behind the
// temperature step and the update's statistics. `gpu::sac::GpuSac` records them in the
// order of the CPU update. Every binding is an f32 array; what each entry point reads and
// writes (group 0: 0 `p: SacParams` uniform, then `s1`..`s8`):
//
// | entry point        | s1        | s2      | s3         | s4    | s5    | s6     | s7       | s8    |
// |--------------------|-----------|---------|------------|-------|-------|--------|----------|-------|
// | copy_cols_main     | src       | dst     |            |       |       |        |          |       |
// | td_target_main     | log_alpha | r       | terminated | Q1'   | Q2'   | log pi'| y (out)  | stats |
// | td_grad_main       | Q         | y       | dL/dQ (out)|       |       |        |          |       |
// | min_q_grad_main    | log_alpha | Q1(pi)  | Q2(pi)     | log pi| dQ1   | dQ2    | dlog pi  | row   |
// | smooth_main        | head      | d_head  | row loss   |       |       |        |          |       |
// | reduce_main        | a         | b       | out        |       |       |        |          |       |

@group(0) @binding(0) var<uniform> p: SacParams;
@group(0) @binding(1) var<storage, read_write> s1: array<f32>;
@group(0) @binding(2) var<storage, read_write> s2: array<f32>;
@group(0) @binding(3) var<storage, read_write> s3: array<f32>;
@group(0) @binding(4) var<storage, read_write> s4: array<f32>;
@group(0) @binding(5) var<storage, read_write> s5: array<f32>;
@group(0) @binding(6) var<storage, read_write> s6: array<f32>;
@group(0) @binding(7) var<storage, read_write> s7: array<f32>;
@group(0) @binding(8) var<storage, read_write> s8: array<f32>;

fn index(gid: vec3<u32>) -> u32 {
    return gid.x + gid.y * p.row_width;
}

// dst[r, dst_col + j] = (dst[r, dst_col + j] if p.mode == 1, else 0) + scale src[r, src_col + j]
// for r < rows, j < cols (row strides src_stride, dst_stride): the columns of one input
// placed into a wider row, or added there.
@compute @workgroup_size(64)
fn copy_cols_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = index(gid);
    if (i >= p.rows * p.cols) {
        return;
    }
    let r = i / p.cols;
    let j = i % p.cols;
    let d = r * p.dst_stride + p.dst_col + j;
    let x = p.scale * s1[r * p.src_stride + p.src_col + j];
    s2[d] = select(x, s2[d] + x, p.mode == 1u);
}

// Eq. of step 1: y = r + gamma (1 - terminated) (min(Q1', Q2') - alpha log pi'), alpha =
// exp(log alpha); the first invocation records alpha in stats[STAT_ALPHA].
@compute @workgroup_size(64)
fn td_target_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = index(gid);
    if (i >= p.rows) {
        return;
    }
    let alpha = exp(s1[0]);
    let min_q_next_target = min(s4[i], s5[i]) - alpha * s6[i];
    s7[i] = s2[i] + p.gamma * (1.0 - s3[i]) * min_q_next_target;
    if (i == 0u) {
        s8[STAT_ALPHA] = alpha;
    }
}

// dL_Q/dQ = 2 (Q - y) / B: the gradient of the mean squared TD error.
@compute @workgroup_size(64)
fn td_grad_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = index(gid);
    if (i >= p.rows) {
        return;
    }
    s3[i] = 2.0 * (s1[i] - s2[i]) / p.batch;
}

// The actor loss mean(alpha log pi - min(Q1, Q2)): its gradient into whichever critic is the
// smaller for each row (p.scale = -1 / B), dL/dlog pi = alpha / B, and each row's term.
@compute @workgroup_size(64)
fn min_q_grad_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = index(gid);
    if (i >= p.rows) {
        return;
    }
    let alpha = exp(s1[0]);
    let use_q1 = s2[i] <= s3[i];
    s5[i] = select(0.0, p.scale, use_q1);
    s6[i] = select(p.scale, 0.0, use_q1);
    s7[i] = alpha / p.batch;
    s8[i] = alpha * s4[i] - min(s2[i], s3[i]);
}

// The CAPS terms on the deterministic actions tanh(mu) of the head rows [o (B); o_next (n);
// o_perturbed (n)] (B = p.batch_rows, n = p.rows): for row k < n,
// lambda_T |tanh mu(o_k) - tanh mu(o_next_k)|^2 / n + lambda_S |tanh mu(o_k) - tanh mu(o_pert_k)|^2 / n,
// its gradient added to row k of d_head (already holding the squashed head's) and written to
// rows B + k and B + n + k (their log-std entries zero); the row's loss into s3[k]. One
// invocation per k.
@compute @workgroup_size(64)
fn smooth_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let k = index(gid);
    if (k >= p.rows) {
        return;
    }
    let n = f32(p.rows);
    let qt = p.batch_rows + k;
    let qs = p.batch_rows + p.rows + k;
    var loss = 0.0;
    for (var j = 0u; j < 4u; j = j + 1u) {
        let ta = tanh(s1[k * 8u + j]);
        let tt = tanh(s1[qt * 8u + j]);
        let ts = tanh(s1[qs * 8u + j]);
        let dt = ta - tt;
        let ds = ta - ts;
        loss = loss + p.lambda_t * dt * dt / n;
        loss = loss + p.lambda_s * ds * ds / n;
        let gt = 2.0 * p.lambda_t * dt / n;
        let gs = 2.0 * p.lambda_s * ds / n;
        let da = 1.0 - ta * ta;
        s2[k * 8u + j] = s2[k * 8u + j] + gt * da + gs * da;
        s2[qt * 8u + j] = -(gt * (1.0 - tt * tt));
        s2[qs * 8u + j] = -(gs * (1.0 - ts * ts));
        // No log-std gradient in the CAPS rows (the terms read tanh mu only).
        s2[qt * 8u + 4u + j] = 0.0;
        s2[qs * 8u + 4u + j] = 0.0;
    }
    s3[k] = loss;
}

var<workgroup> partial: array<f32, 256>;

// out[p.slot] = p.scale sum_{i < rows} f_i + p.offset, f_i = (a_i - b_i)^2 with p.mode == 1,
// else a_i. One workgroup.
@compute @workgroup_size(256)
fn reduce_main(@builtin(local_invocation_index) t: u32) {
    var acc = 0.0;
    for (var i = t; i < p.rows; i = i + 256u) {
        let d = s1[i] - s2[i];
        acc = acc + select(s1[i], d * d, p.mode == 1u);
    }
    partial[t] = acc;
    workgroupBarrier();
    for (var w = 128u; w > 0u; w = w / 2u) {
        if (t < w) {
            partial[t] = partial[t] + partial[t + w];
        }
        workgroupBarrier();
    }
    if (t == 0u) {
        s3[p.slot] = p.scale * partial[0] + p.offset;
    }
}
