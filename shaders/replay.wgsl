// replay.wgsl: minibatch sampling on the device, as `rng::CounterRng::fill_index` and a
// row gather. Slot j of a minibatch takes word j % 4 of block `counter + j / 4` of the
// learner generator (seed, stream), bits = pcg4d(pcg4d([seed, stream ^ SALT, c_hi, c_lo]) ^
// [C0, 0, C1, 0]), and the index is the high word of bits * len (multiply-shift).
//
// Bindings (group 0): 0 `p: ReplayParams` (uniform), 1 `idx` (read_write: `rows` indices),
// 2 `src` (read: rows of `src_stride` floats), 3 `dst` (read_write: rows of `dst_stride`);
// `sample_index_main` uses the first two only.

@group(0) @binding(0) var<uniform> p: ReplayParams;
@group(0) @binding(1) var<storage, read_write> idx: array<u32>;
@group(0) @binding(2) var<storage, read> src: array<f32>;
@group(0) @binding(3) var<storage, read_write> dst: array<f32>;

// The high 32 bits of the 64-bit product a b.
fn mul_hi(a: u32, b: u32) -> u32 {
    let a_lo = a & 0xFFFFu;
    let a_hi = a >> 16u;
    let b_lo = b & 0xFFFFu;
    let b_hi = b >> 16u;
    let lo_lo = a_lo * b_lo;
    let mid1 = a_hi * b_lo;
    let mid2 = a_lo * b_hi;
    let carry = ((lo_lo >> 16u) + (mid1 & 0xFFFFu) + (mid2 & 0xFFFFu)) >> 16u;
    return a_hi * b_hi + (mid1 >> 16u) + (mid2 >> 16u) + carry;
}

// idx[j] for each slot j < rows.
@compute @workgroup_size(64)
fn sample_index_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j = gid.x + gid.y * p.row_width;
    if (j >= p.rows) {
        return;
    }
    // The block's 64-bit counter: counter + j / 4, with the carry.
    let add = j / 4u;
    let lo = p.counter_lo + add;
    let hi = p.counter_hi + select(0u, 1u, lo < add);
    let k = pcg4d(vec4<u32>(p.seed, p.stream ^ RNG_STREAM_SALT, hi, lo));
    let bits = pcg4d(vec4<u32>(k.x ^ RNG_C0, k.y, k.z ^ RNG_C1, k.w));
    idx[j] = mul_hi(bits[j % 4u], p.len);
}

// dst[r, dst_col + j] = src[idx[r], src_col + j] for j < width (row strides src_stride,
// dst_stride); one invocation per element.
@compute @workgroup_size(64)
fn gather_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * p.row_width;
    if (i >= p.rows * p.width) {
        return;
    }
    let r = i / p.width;
    let j = i % p.width;
    dst[r * p.dst_stride + p.dst_col + j] = src[idx[r] * p.src_stride + p.src_col + j];
}
