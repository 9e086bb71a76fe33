// matmul.wgsl: the tiled matrix product of the device learner, C = op(A) op(B) (+= C when
// `accumulate`), row-major, each operand at an element offset in its buffer. op(A) is A
// `[m, k]`, or A stored `[k, m]` read transposed (`trans_a`); op(B) is B `[k, n]`, or B stored
// `[n, k]` (`trans_b`): the same contract as `nn::linalg::matmul`.
//
// Bindings (group 0): 0 `p: MatmulParams` (uniform), 1 `a` (read), 2 `b` (read),
// 3 `c` (read_write). One 16 x 16 workgroup per 16 x 16 tile of C; the shared dimension is
// walked in 16-wide tiles staged in workgroup memory.

@group(0) @binding(0) var<uniform> p: MatmulParams;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read_write> c: array<f32>;

const TILE: u32 = 16u;
var<workgroup> tile_a: array<array<f32, 16>, 16>;
var<workgroup> tile_b: array<array<f32, 16>, 16>;

// op(A)[row, kk], zero outside the matrix.
fn a_at(row: u32, kk: u32) -> f32 {
    if (row >= p.m || kk >= p.k) {
        return 0.0;
    }
    if (p.trans_a != 0u) {
        return a[p.a_off + kk * p.m + row];
    }
    return a[p.a_off + row * p.k + kk];
}

// op(B)[kk, col], zero outside the matrix.
fn b_at(kk: u32, col: u32) -> f32 {
    if (kk >= p.k || col >= p.n) {
        return 0.0;
    }
    if (p.trans_b != 0u) {
        return b[p.b_off + col * p.k + kk];
    }
    return b[p.b_off + kk * p.n + col];
}

@compute @workgroup_size(16, 16)
fn matmul_main(
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(workgroup_id) wid: vec3<u32>,
) {
    let row = wid.y * TILE + lid.y;
    let col = wid.x * TILE + lid.x;
    var acc = 0.0;
    let tiles = (p.k + TILE - 1u) / TILE;
    for (var t = 0u; t < tiles; t = t + 1u) {
        tile_a[lid.y][lid.x] = a_at(row, t * TILE + lid.x);
        tile_b[lid.y][lid.x] = b_at(t * TILE + lid.y, col);
        workgroupBarrier();
        for (var i = 0u; i < TILE; i = i + 1u) {
            acc = acc + tile_a[lid.y][i] * tile_b[i][lid.x];
        }
        workgroupBarrier();
    }
    if (row < p.m && col < p.n) {
        let idx = p.c_off + row * p.n + col;
        if (p.accumulate != 0u) {
            c[idx] = c[idx] + acc;
        } else {
            c[idx] = acc;
        }
    }
}

// The same product without workgroup memory: each invocation walks the shared dimension
// itself, reading A and B where they are. For CPU adapters (lavapipe), where a workgroup
// barrier costs more than the memory traffic it saves; the same grid as `matmul_main`.
@compute @workgroup_size(16, 16)
fn matmul_direct_main(
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(workgroup_id) wid: vec3<u32>,
) {
    let row = wid.y * TILE + lid.y;
    let col = wid.x * TILE + lid.x;
    if (row >= p.m || col >= p.n) {
        return;
    }
    var acc = 0.0;
    for (var kk = 0u; kk < p.k; kk = kk + 1u) {
        acc = acc + a_at(row, kk) * b_at(kk, col);
    }
    let idx = p.c_off + row * p.n + col;
    if (p.accumulate != 0u) {
        c[idx] = c[idx] + acc;
    } else {
        c[idx] = acc;
    }
}
