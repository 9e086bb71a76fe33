// mlp.wgsl: the element-wise and reduction steps of an MLP layer on the device, around the
// products of matmul.wgsl: the bias, the optional per-row normalisation and the ReLU of the
// forward pass, the ReLU mask, the normalisation's backward step and the bias gradient of
// the backward pass. Layouts as `nn::Mlp`: activations `[rows, cols]` row-major, a layer's
// bias at element `p.off` of the parameter (or gradient) buffer.
//
// Bindings (group 0): 0 `p: LayerParams` (uniform), 1 `x` (read_write: the activations, or the
// gradient flowing back), 2 `v` (read_write: the parameters for `bias_act_main`, the layer's
// input for `relu_mask_main`, the gradient for `bias_grad_main`, the normalised rows and their
// inverse standard deviations for the two normalisation kernels).

@group(0) @binding(0) var<uniform> p: LayerParams;
@group(0) @binding(1) var<storage, read_write> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> v: array<f32>;

// x[r, c] += bias[c]; then max(x, 0) when `p.relu`. One invocation per element.
@compute @workgroup_size(64)
fn bias_act_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * p.row_width;
    if (i >= p.rows * p.cols) {
        return;
    }
    var z = x[i] + v[p.off + i % p.cols];
    if (p.relu != 0u) {
        z = max(z, 0.0);
    }
    x[i] = z;
}

// x[i] = 0 where the ReLU output v[p.off + i] was not positive: the backward pass through it.
@compute @workgroup_size(64)
fn relu_mask_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * p.row_width;
    if (i >= p.rows * p.cols) {
        return;
    }
    if (!(v[p.off + i] > 0.0)) {
        x[i] = 0.0;
    }
}

// v[p.off + c] = sum over rows of x[r, c]: the bias gradient. One invocation per column, rows
// summed in order (as the CPU reference does).
@compute @workgroup_size(64)
fn bias_grad_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let col = gid.x + gid.y * p.row_width;
    if (col >= p.cols) {
        return;
    }
    var s = 0.0;
    for (var r = 0u; r < p.rows; r = r + 1u) {
        s = s + x[r * p.cols + col];
    }
    v[p.off + col] = s;
}

// The sum of x[base + j] (`which` 0), x[base + j]^2 (1) or x[base + j] v[base + j] (2) over
// j < n, in `nn::mlp::dot_lanes`' order: 8 partial sums over the first n / 8 * 8 elements,
// the rest summed in order, then the partial sums added to it.
fn lane_sum(base: u32, n: u32, which: u32) -> f32 {
    var acc = array<f32, 8>(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    let head = n / 8u * 8u;
    for (var j = 0u; j < head; j = j + 8u) {
        for (var k = 0u; k < 8u; k = k + 1u) {
            acc[k] = acc[k] + lane_term(base + j + k, which);
        }
    }
    var rest = 0.0;
    for (var j = head; j < n; j = j + 1u) {
        rest = rest + lane_term(base + j, which);
    }
    var total = 0.0;
    for (var k = 0u; k < 8u; k = k + 1u) {
        total = total + acc[k];
    }
    return rest + total;
}

fn lane_term(i: u32, which: u32) -> f32 {
    if (which == 0u) {
        return x[i];
    }
    if (which == 1u) {
        return x[i] * x[i];
    }
    return x[i] * v[i];
}

// `nn::mlp::normalise_rows`, then the ReLU: row r of x (a pre-activation with its bias)
// becomes y = (z - mean z) s with s = 1 / sqrt(var z + LAYER_NORM_EPS); y is kept at
// v[r * cols + c] and s at v[p.off + r] for the backward pass, and x becomes max(y, 0). One
// invocation per row.
@compute @workgroup_size(64)
fn layer_norm_relu_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let r = gid.x + gid.y * p.row_width;
    if (r >= p.rows) {
        return;
    }
    let n = p.cols;
    let base = r * n;
    let mean = lane_sum(base, n, 0u) / f32(n);
    for (var c = 0u; c < n; c = c + 1u) {
        x[base + c] = x[base + c] - mean;
    }
    let var_z = lane_sum(base, n, 1u) / f32(n);
    let s = 1.0 / sqrt(var_z + LAYER_NORM_EPS);
    for (var c = 0u; c < n; c = c + 1u) {
        let y = x[base + c] * s;
        v[base + c] = y;
        x[base + c] = max(y, 0.0);
    }
    v[p.off + r] = s;
}

// `nn::mlp::normalise_rows_backward`: row r of x, dL/dy, becomes dL/dz =
// s (g - mean g - y mean(g y)) with y and s as `layer_norm_relu_main` kept them in v. One
// invocation per row.
@compute @workgroup_size(64)
fn layer_norm_backward_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let r = gid.x + gid.y * p.row_width;
    if (r >= p.rows) {
        return;
    }
    let n = p.cols;
    let base = r * n;
    let mean_g = lane_sum(base, n, 0u) / f32(n);
    let mean_gy = lane_sum(base, n, 2u) / f32(n);
    let s = v[p.off + r];
    for (var c = 0u; c < n; c = c + 1u) {
        x[base + c] = s * (x[base + c] - mean_g - v[base + c] * mean_gy);
    }
}
