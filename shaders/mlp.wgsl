// mlp.wgsl: the element-wise and reduction steps of an MLP layer on the device, around the
// products of matmul.wgsl: the bias and ReLU of the forward pass, the ReLU mask and the bias
// gradient of the backward pass. Layouts as `nn::Mlp`: activations `[rows, cols]` row-major,
// a layer's bias at element `p.off` of the parameter (or gradient) buffer.
//
// Bindings (group 0): 0 `p: LayerParams` (uniform), 1 `x` (read_write: the activations, or the
// gradient flowing back), 2 `v` (read_write: the parameters for `bias_act_main`, the layer's
// input for `relu_mask_main`, the gradient for `bias_grad_main`).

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
