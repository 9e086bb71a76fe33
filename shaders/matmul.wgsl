// matmul.wgsl: the matrix products of the device learner, C = op(A) op(B) (+= C when
// `accumulate`), row-major, each operand at an element offset in its buffer. op(A) is A
// `[m, k]`, or A stored `[k, m]` read transposed (`trans_a`); op(B) is B `[k, n]`, or B stored
// `[n, k]` (`trans_b`): the same contract as `nn::linalg::matmul`.
//
// Bindings (group 0): 0 `p: MatmulParams` (uniform), 1 `a` (read), 2 `b` (read),
// 3 `c` (read_write). `matmul_main` (GPUs): one MATMUL_TILE^2 workgroup per tile of C, the
// shared dimension walked in tiles staged in workgroup memory. `matmul_direct_main` (CPU
// adapters): each invocation sums a MATMUL_BLOCK^2 block of C from A and B where they are.
// Both add the products of each output in the order of the shared dimension.

@group(0) @binding(0) var<uniform> p: MatmulParams;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read_write> c: array<f32>;

var<workgroup> tile_a: array<array<f32, MATMUL_TILE>, MATMUL_TILE>;
var<workgroup> tile_b: array<array<f32, MATMUL_TILE>, MATMUL_TILE>;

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

@compute @workgroup_size(MATMUL_TILE, MATMUL_TILE)
fn matmul_main(
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(workgroup_id) wid: vec3<u32>,
) {
    let row = wid.y * MATMUL_TILE + lid.y;
    let col = wid.x * MATMUL_TILE + lid.x;
    var acc = 0.0;
    let tiles = (p.k + MATMUL_TILE - 1u) / MATMUL_TILE;
    for (var t = 0u; t < tiles; t = t + 1u) {
        tile_a[lid.y][lid.x] = a_at(row, t * MATMUL_TILE + lid.x);
        tile_b[lid.y][lid.x] = b_at(t * MATMUL_TILE + lid.y, col);
        workgroupBarrier();
        for (var i = 0u; i < MATMUL_TILE; i = i + 1u) {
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
// itself for a 4 x 4 block of C (MATMUL_BLOCK = 4: one vec4 accumulator per row), reading A
// and B where they are, 8 loads per 16 products. For CPU adapters (lavapipe), where a
// workgroup barrier costs more than the memory traffic it saves; a workgroup covers
// (MATMUL_TILE MATMUL_BLOCK)^2 outputs.
@compute @workgroup_size(MATMUL_TILE, MATMUL_TILE)
fn matmul_direct_main(
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(workgroup_id) wid: vec3<u32>,
) {
    let row = (wid.y * MATMUL_TILE + lid.y) * MATMUL_BLOCK;
    let col = (wid.x * MATMUL_TILE + lid.x) * MATMUL_BLOCK;
    if (row >= p.m || col >= p.n) {
        return;
    }
    // op(A)[r, kk] = a[a_off + r * ar + kk * ak], op(B)[kk, c] = b[b_off + c * bc + kk * bk].
    var ar = p.k;
    var ak = 1u;
    if (p.trans_a != 0u) {
        ar = 1u;
        ak = p.m;
    }
    var bc = 1u;
    var bk = p.n;
    if (p.trans_b != 0u) {
        bc = p.k;
        bk = 1u;
    }
    // Rows and columns past the matrix read its last one; their sums are not stored.
    let r = min(vec4<u32>(row) + vec4<u32>(0u, 1u, 2u, 3u), vec4<u32>(p.m - 1u));
    let c4 = min(vec4<u32>(col) + vec4<u32>(0u, 1u, 2u, 3u), vec4<u32>(p.n - 1u));
    var ia = vec4<u32>(p.a_off) + r * ar;
    var ib = vec4<u32>(p.b_off) + c4 * bc;
    var acc0 = vec4<f32>(0.0);
    var acc1 = vec4<f32>(0.0);
    var acc2 = vec4<f32>(0.0);
    var acc3 = vec4<f32>(0.0);
    for (var kk = 0u; kk < p.k; kk = kk + 1u) {
        let bv = vec4<f32>(b[ib.x], b[ib.y], b[ib.z], b[ib.w]);
        acc0 = acc0 + a[ia.x] * bv;
        acc1 = acc1 + a[ia.y] * bv;
        acc2 = acc2 + a[ia.z] * bv;
        acc3 = acc3 + a[ia.w] * bv;
        ia = ia + ak;
        ib = ib + bk;
    }
    store_row(row, col, acc0);
    store_row(row + 1u, col, acc1);
    store_row(row + 2u, col, acc2);
    store_row(row + 3u, col, acc3);
}

// C[row, col..col + 4] = v (+= with `accumulate`), the columns and row inside the matrix.
fn store_row(row: u32, col: u32, v: vec4<f32>) {
    if (row >= p.m) {
        return;
    }
    for (var j = 0u; j < MATMUL_BLOCK; j = j + 1u) {
        if (col + j < p.n) {
            let idx = p.c_off + row * p.n + col + j;
            if (p.accumulate != 0u) {
                c[idx] = c[idx] + v[j];
            } else {
                c[idx] = v[j];
            }
        }
    }
}
