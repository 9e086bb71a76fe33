// resident.wgsl: the glue of a training iteration that stays on the device (src/gpu/resident.rs):
// the learner generator's draws as `rng::CounterRng` makes them, the environments' actions
// scaled from the policy's, the replay ring's rows pushed from the environment buffers, and
// the step infos recorded for the host's metrics. One invocation per element written.
//
// A draw of element j takes word j % 4 of block `counter + j / 4` of the generator (seed,
// stream): bits = pcg4d(pcg4d([seed, stream ^ SALT, c_hi, c_lo]) ^ [C0, 0, C1, 0]); a normal
// is Box-Muller on the block's words (0, 1) or (2, 3), cos for the even word, sin for the odd.
//
// Bindings (group 0): 0 `p: ResidentParams` (uniform); 1 `obs` (read: the environments'
// observation buffer: actor rows, critic rows, final actor rows, final critic rows); 2 `info`
// (read: their step infos); 3 `src` (read: the policy's actions); 4-6 `dst_a`, `dst_b`,
// `dst_c` (read_write f32); 7 `dst_info` (read_write: the step-info history). An entry point
// names in its comment the ones it uses; the others are bound to placeholders.

@group(0) @binding(0) var<uniform> p: ResidentParams;
@group(0) @binding(1) var<storage, read> obs: array<f32>;
@group(0) @binding(2) var<storage, read> info: array<StepInfo>;
@group(0) @binding(3) var<storage, read> src: array<f32>;
@group(0) @binding(4) var<storage, read_write> dst_a: array<f32>;
@group(0) @binding(5) var<storage, read_write> dst_b: array<f32>;
@group(0) @binding(6) var<storage, read_write> dst_c: array<f32>;
@group(0) @binding(7) var<storage, read_write> dst_info: array<StepInfo>;

const TAU: f32 = 6.283185307179586;

fn element(gid: vec3<u32>) -> u32 {
    return gid.x + gid.y * p.row_width;
}

// The generator's block for element j.
fn block_bits(j: u32) -> vec4<u32> {
    let add = j / 4u;
    let lo = p.counter_lo + add;
    let hi = p.counter_hi + select(0u, 1u, lo < add);
    let k = pcg4d(vec4<u32>(p.seed, p.stream ^ RNG_STREAM_SALT, hi, lo));
    return pcg4d(vec4<u32>(k.x ^ RNG_C0, k.y, k.z ^ RNG_C1, k.w));
}

// dst_a[j] = a standard normal, j < count (`CounterRng::fill_normal`).
@compute @workgroup_size(64)
fn normal_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j = element(gid);
    if (j >= p.count) {
        return;
    }
    let b = block_bits(j);
    let pair = (j % 4u) / 2u;
    let a = select(b.x, b.z, pair == 1u);
    let c = select(b.y, b.w, pair == 1u);
    // u1 in (0, 1] so the log is finite.
    let u1 = f32((a >> 8u) + 1u) * (1.0 / 16777216.0);
    let r = sqrt(-2.0 * log(u1));
    let theta = TAU * unit_uniform(c);
    dst_a[j] = select(r * sin(theta), r * cos(theta), j % 2u == 0u);
}

// dst_a[j] = lo + (hi - lo) u, u uniform in [0, 1), j < count (`CounterRng::fill_uniform`).
@compute @workgroup_size(64)
fn uniform_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j = element(gid);
    if (j >= p.count) {
        return;
    }
    let u = unit_uniform(block_bits(j)[j % 4u]);
    dst_a[j] = p.lo + (p.hi - p.lo) * u;
}

// dst_a[i, c] = src[i, c] s_c for the `envs` rows of 4 (`sac::policy::scale_actions`).
@compute @workgroup_size(64)
fn scale_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j = element(gid);
    if (j >= p.envs * 4u) {
        return;
    }
    let s = vec4<f32>(p.s0, p.s1, p.s2, p.s3);
    dst_a[j] = src[j] * s[j % 4u];
}

// The ring slot of environment i.
fn slot(i: u32) -> u32 {
    return (p.head + i) % p.capacity;
}

// Before the step: ring o (dst_a), o_c (dst_b), u (dst_c) of environment i's slot from the
// observation buffer's actor and critic rows and the actions (src).
@compute @workgroup_size(64)
fn push_obs_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j = element(gid);
    let width = p.obs_dim + p.critic_dim + 4u;
    if (j >= p.envs * width) {
        return;
    }
    let i = j / width;
    let col = j % width;
    let s = slot(i);
    if (col < p.obs_dim) {
        dst_a[s * p.obs_dim + col] = obs[i * p.obs_dim + col];
    } else if (col < p.obs_dim + p.critic_dim) {
        let c = col - p.obs_dim;
        dst_b[s * p.critic_dim + c] = obs[p.envs * p.obs_dim + i * p.critic_dim + c];
    } else {
        let c = col - p.obs_dim - p.critic_dim;
        dst_c[s * 4u + c] = src[i * 4u + c];
    }
}

// After the step: ring o' tail (dst_a: the final actor row's last `tail_dim` values), o_c'
// (dst_b: the final critic row), and r and terminated (dst_c: the ring's rewards, then from
// `capacity` on its terminations as 0/1) of environment i's slot.
@compute @workgroup_size(64)
fn push_next_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j = element(gid);
    let width = p.tail_dim + p.critic_dim + 1u;
    if (j >= p.envs * width) {
        return;
    }
    let i = j / width;
    let col = j % width;
    let s = slot(i);
    let final_actor = p.envs * (p.obs_dim + p.critic_dim);
    let final_critic = final_actor + p.envs * p.obs_dim;
    if (col < p.tail_dim) {
        let at = final_actor + i * p.obs_dim + p.obs_dim - p.tail_dim + col;
        dst_a[s * p.tail_dim + col] = obs[at];
    } else if (col < p.tail_dim + p.critic_dim) {
        let c = col - p.tail_dim;
        dst_b[s * p.critic_dim + c] = obs[final_critic + i * p.critic_dim + c];
    } else {
        dst_c[s] = info[i].reward;
        dst_c[p.capacity + s] = select(0.0, 1.0, (info[i].flags & FLAG_TERMINATED) != 0u);
    }
}

// dst_info[row * envs + i] = info[i]: the step's infos into row `row` of the history.
@compute @workgroup_size(64)
fn record_info_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = element(gid);
    if (i >= p.envs) {
        return;
    }
    dst_info[p.row * p.envs + i] = info[i];
}
