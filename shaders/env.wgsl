// The environment kernel on the GPU: one invocation per environment.
//
// Mirrors the CPU reference function by function and in the same order (src/rng.rs,
// src/math.rs, src/env/{dynamics,target,observe,reward,kernel}.rs). The shared structs and
// constants are not declared here: they are generated from the Rust definitions into
// shaders/shared.wgsl, which is compiled before this file (src/wgsl.rs,
// tests/integration/gpu_layout.rs), then shaders/rng.wgsl (the hash the learner's kernels use too).
// Entry points: `reset_main` (episode 0 of every environment) and `step_main` (K steps per
// dispatch, state kept in registers between them).

const TAU: f32 = 6.28318530717958647692;

@group(0) @binding(0) var<uniform> sim: SimParams;
@group(0) @binding(1) var<uniform> dp: DispatchParams;
@group(0) @binding(2) var<storage, read_write> states: array<EnvState>;
@group(0) @binding(3) var<storage, read_write> episodes: array<EpisodeParams>;
@group(0) @binding(4) var<storage, read_write> history: array<f32>;
@group(0) @binding(5) var<storage, read> actions: array<f32>;
// [actor_obs N*A | critic_obs N*9 | final_actor_obs N*A | final_critic_obs N*9], A = actor_dim()
@group(0) @binding(6) var<storage, read_write> obs_out: array<f32>;
@group(0) @binding(7) var<storage, read_write> infos: array<StepInfo>;

// ---- rng (src/rng.rs; the hash itself is shaders/rng.wgsl) ----

fn draw_bits(env: u32, episode: u32, step: u32, stream: u32, block: u32) -> vec4<u32> {
    let k = pcg4d(vec4<u32>(sim.seed, env, episode, step));
    return pcg4d(vec4<u32>(k.x ^ stream, k.y ^ block, k.z ^ RNG_C0, k.w ^ RNG_C1));
}

fn uniforms(env: u32, episode: u32, step: u32, stream: u32, block: u32) -> vec4<f32> {
    let b = draw_bits(env, episode, step, stream, block);
    return vec4<f32>(unit_uniform(b.x), unit_uniform(b.y), unit_uniform(b.z), unit_uniform(b.w));
}

fn box_muller(a: u32, b: u32) -> vec2<f32> {
    let u1 = f32((a >> 8u) + 1u) * (1.0 / 16777216.0);
    let u2 = unit_uniform(b);
    let r = sqrt(-2.0 * log(u1));
    let theta = TAU * u2;
    return vec2<f32>(r * cos(theta), r * sin(theta));
}

fn normals(env: u32, episode: u32, step: u32, stream: u32, block: u32) -> vec4<f32> {
    let b = draw_bits(env, episode, step, stream, block);
    return vec4<f32>(box_muller(b.x, b.y), box_muller(b.z, b.w));
}

fn lerp(lo: f32, hi: f32, u: f32) -> f32 {
    return lo + (hi - lo) * u;
}

// ---- math (src/math.rs) ----

fn quat_mul(a: vec4<f32>, b: vec4<f32>) -> vec4<f32> {
    return vec4<f32>(
        a.x * b.x - a.y * b.y - a.z * b.z - a.w * b.w,
        a.x * b.y + a.y * b.x + a.z * b.w - a.w * b.z,
        a.x * b.z - a.y * b.w + a.z * b.x + a.w * b.y,
        a.x * b.w + a.y * b.z - a.z * b.y + a.w * b.x,
    );
}

fn quat_normalize(q: vec4<f32>) -> vec4<f32> {
    let inv = 1.0 / sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w);
    return q * inv;
}

fn quat_exp_rate(w: vec3<f32>, dt: f32) -> vec4<f32> {
    let rate = sqrt(dot(w, w));
    let half_angle = 0.5 * rate * dt;
    var c: f32;
    var s: f32;
    if (half_angle < 1e-4) {
        c = 1.0 - 0.5 * half_angle * half_angle;
        s = 0.5 * dt * (1.0 - half_angle * half_angle / 6.0);
    } else {
        c = cos(half_angle);
        s = sin(half_angle) / rate;
    }
    return vec4<f32>(c, w * s);
}

fn quat_from_yaw(yaw: f32) -> vec4<f32> {
    let h = 0.5 * yaw;
    return vec4<f32>(cos(h), 0.0, 0.0, sin(h));
}

// quaternions are (w, x, y, z) in (x, y, z, w) of the vec4.
fn rotate(q: vec4<f32>, v: vec3<f32>) -> vec3<f32> {
    let u = q.yzw;
    let t = 2.0 * cross(u, v);
    return v + t * q.x + cross(u, t);
}

fn rotate_inv(q: vec4<f32>, v: vec3<f32>) -> vec3<f32> {
    return rotate(vec4<f32>(q.x, -q.y, -q.z, -q.w), v);
}

fn body_z(q: vec4<f32>) -> vec3<f32> {
    return vec3<f32>(
        2.0 * (q.y * q.w + q.x * q.z),
        2.0 * (q.z * q.w - q.x * q.y),
        1.0 - 2.0 * (q.y * q.y + q.z * q.z),
    );
}

// ---- the state in registers ----

struct Phys {
    p: vec3<f32>,
    v: vec3<f32>,
    q: vec4<f32>,
    thrust: f32,
}

struct Episode {
    alpha: f32,
    delay: f32,
    family: u32,
    stop_start: f32,
    stop_duration: f32,
    target_p0: vec3<f32>,
    amplitude: vec3<f32>,
    frequency: vec3<f32>,
    phase: vec3<f32>,
    ramp_velocity: vec3<f32>,
}

fn load_episode(i: u32) -> Episode {
    let e = episodes[i];
    return Episode(e.alpha, e.delay, e.family, e.stop_start, e.stop_duration,
        vec3<f32>(e.target_p0[0], e.target_p0[1], e.target_p0[2]),
        vec3<f32>(e.amplitude[0], e.amplitude[1], e.amplitude[2]),
        vec3<f32>(e.frequency[0], e.frequency[1], e.frequency[2]),
        vec3<f32>(e.phase[0], e.phase[1], e.phase[2]),
        vec3<f32>(e.ramp_velocity[0], e.ramp_velocity[1], e.ramp_velocity[2]));
}

fn store_episode(i: u32, e: Episode) {
    episodes[i] = EpisodeParams(e.alpha, e.delay, e.family, e.stop_start, e.stop_duration,
        array<f32, 3>(e.target_p0.x, e.target_p0.y, e.target_p0.z),
        array<f32, 3>(e.amplitude.x, e.amplitude.y, e.amplitude.z),
        array<f32, 3>(e.frequency.x, e.frequency.y, e.frequency.z),
        array<f32, 3>(e.phase.x, e.phase.y, e.phase.z),
        array<f32, 3>(e.ramp_velocity.x, e.ramp_velocity.y, e.ramp_velocity.z));
}

fn set_point() -> vec3<f32> {
    return vec3<f32>(sim.set_point_x, sim.set_point_y, sim.set_point_z);
}

// ---- dynamics (src/env/dynamics.rs) ----

fn acceleration(alpha: f32, q: vec4<f32>, thrust: f32) -> vec3<f32> {
    return accel_inv_mass(1.0 / (alpha * sim.nominal_mass), q, thrust);
}

fn accel_inv_mass(inv_mass: f32, q: vec4<f32>, thrust: f32) -> vec3<f32> {
    let a = body_z(q) * (thrust * inv_mass);
    return vec3<f32>(a.x, a.y, a.z - sim.gravity);
}

// The nominal hover thrust m0 g, N (SimParams::nominal_hover_thrust).
fn nominal_hover_thrust() -> f32 {
    return sim.nominal_mass * sim.gravity;
}

fn thrust_after(f0: f32, lambda: f32, t: f32) -> f32 {
    return clamp(f0 + lambda * t, sim.thrust_min, sim.thrust_max);
}

fn action_to_command(action: vec4<f32>, thrust: f32) -> vec4<f32> {
    let a = clamp(action, vec4<f32>(-1.0), vec4<f32>(1.0));
    var lambda = a.w * sim.max_thrust_rate;
    // Above hover: scaled by max(f, m0 g) / (m0 g) and saturated (env::dynamics::action_to_command).
    if (sim.thrust_rate_mapping == THRUST_RATE_RELATIVE_ABOVE_HOVER) {
        let f_s = max(thrust, nominal_hover_thrust());
        lambda = clamp(lambda * f_s / nominal_hover_thrust(), -sim.max_thrust_rate, sim.max_thrust_rate);
    }
    return vec4<f32>(a.xyz * sim.max_body_rate, lambda);
}

fn integrate_segment(alpha: f32, s_in: Phys, cmd: vec4<f32>, dur: f32, hold_thrust: bool) -> Phys {
    var s = s_in;
    if (dur <= 0.0) {
        return s;
    }
    let w = cmd.xyz;
    var lambda = cmd.w;
    if (hold_thrust) {
        lambda = 0.0;
    }
    let h = dur / f32(sim.substeps);
    let dq_half = quat_exp_rate(w, 0.5 * h);
    let inv_mass = 1.0 / (alpha * sim.nominal_mass);
    var a0 = accel_inv_mass(inv_mass, s.q, s.thrust);
    for (var i = 0u; i < sim.substeps; i++) {
        let f0 = s.thrust;
        let f_mid = thrust_after(f0, lambda, 0.5 * h);
        let f1 = thrust_after(f0, lambda, h);
        let q_mid = quat_normalize(quat_mul(s.q, dq_half));
        let q1 = quat_normalize(quat_mul(q_mid, dq_half));
        let a_mid = accel_inv_mass(inv_mass, q_mid, f_mid);
        let a1 = accel_inv_mass(inv_mass, q1, f1);
        let dp = s.v * h + (a0 + a_mid * 2.0) * (h * h / 6.0);
        let dv = (a0 + a_mid * 4.0 + a1) * (h / 6.0);
        s.p = s.p + dp;
        s.v = s.v + dv;
        s.q = q1;
        s.thrust = f1;
        a0 = a1;
    }
    return s;
}

fn delay_split(delay: f32) -> vec2<f32> {
    let x = delay / sim.ts;
    let n = min(u32(max(ceil(x - 1e-4), 0.0)), CMD_BUF_LEN);
    let tau = clamp(f32(n) * sim.ts - delay, 0.0, sim.ts);
    return vec2<f32>(f32(n), sim.ts - tau);
}

// ---- target (src/env/target.rs) ----

struct TargetKinematics {
    p: vec3<f32>,
    v: vec3<f32>,
    a: vec3<f32>,
}

fn target_at(ep: Episode, t: f32) -> TargetKinematics {
    var tau = t;
    var moving = 1.0;
    if (ep.stop_duration > 0.0 && t >= ep.stop_start) {
        if (t < ep.stop_start + ep.stop_duration) {
            tau = ep.stop_start;
            moving = 0.0;
        } else {
            tau = t - ep.stop_duration;
        }
    }
    var off = vec3<f32>(0.0);
    var v = vec3<f32>(0.0);
    var a = vec3<f32>(0.0);
    if (ep.family == FAMILY_SINUSOID) {
        // Component-wise, exactly as the CPU loop over the three axes.
        let omega = TAU * ep.frequency;
        let arg = omega * tau + ep.phase;
        let s = sin(arg);
        let c = cos(arg);
        off = ep.amplitude * s - ep.amplitude * sin(ep.phase);
        v = moving * ep.amplitude * omega * c;
        a = -moving * ep.amplitude * omega * omega * s;
    } else if (ep.family == FAMILY_RAMP) {
        off = ep.ramp_velocity * tau;
        v = moving * ep.ramp_velocity;
    }
    return TargetKinematics(ep.target_p0 + off, v, a);
}

// ---- observe (src/env/observe.rs) ----

struct Observation {
    y: vec3<f32>,
    e: vec3<f32>,
    y_dot: vec3<f32>,
    v_rel: vec3<f32>,
    a_rel: vec3<f32>,
}

fn observe(ep: Episode, s: Phys, step: u32, w: vec3<f32>) -> Observation {
    let t = f32(step) * sim.ts;
    let tgt = target_at(ep, t);
    let y = rotate_inv(s.q, tgt.p - s.p);
    let e = set_point() - y;
    let v_rel = rotate_inv(s.q, s.v - tgt.v);
    let a = acceleration(ep.alpha, s.q, s.thrust);
    let a_rel = rotate_inv(s.q, a - tgt.a);
    let y_dot = -cross(w, y) - v_rel;
    return Observation(y, e, y_dot, v_rel, a_rel);
}

fn noisy_error(env: u32, episode: u32, step: u32, e: vec3<f32>) -> vec3<f32> {
    let n = normals(env, episode, step, STREAM_OBS_NOISE, 0u);
    return e + sim.noise_std * n.xyz;
}

// clip_reading: the actor's reading of a measurement, scaled down to norm error_clip (0: none).
fn clip_reading(x: vec3<f32>) -> vec3<f32> {
    if (sim.error_clip == 0.0) {
        return x;
    }
    let n = sqrt(dot(x, x));
    if (n > sim.error_clip) {
        return x * (sim.error_clip / n);
    }
    return x;
}

// ---- filter (src/env/filter.rs): the relative position's steady-state Kalman filter ----

fn nominal_acceleration(q: vec4<f32>, thrust: f32) -> vec3<f32> {
    let up = rotate(q, vec3<f32>(0.0, 0.0, 1.0));
    let k = thrust / sim.nominal_mass;
    return vec3<f32>(k * up.x, k * up.y, k * up.z - sim.gravity);
}

fn measured_offset(q: vec4<f32>, x: vec3<f32>) -> vec3<f32> {
    return rotate(q, set_point() - x);
}

fn filter_start(env: ptr<function, Env>, x: vec3<f32>) {
    let z = measured_offset((*env).phys.q, x);
    for (var i = 0u; i < 3u; i++) {
        (*env).raw.kf[3u * i] = z[i];
        (*env).raw.kf[3u * i + 1u] = 0.0;
        (*env).raw.kf[3u * i + 2u] = 0.0;
    }
    let a = nominal_acceleration((*env).phys.q, (*env).phys.thrust);
    (*env).raw.kf_acc = array<f32, 3>(a.x, a.y, a.z);
    (*env).raw.kf_p = array<f32, 6>(sim.filter_meas_var, 0.0, 0.0, sim.filter_prior_v, 0.0, sim.filter_prior_b);
}

// covariance_step: the time-varying filter's gain for this step and the covariance after it.
struct CovarianceStep {
    gain: vec3<f32>,
    p: array<f32, 6>,
}

fn covariance_step(p: array<f32, 6>) -> CovarianceStep {
    let t = sim.ts;
    let h = 0.5 * t * t;
    let dd = p[0];
    let dv = p[1];
    let db = p[2];
    let vv = p[3];
    let vb = p[4];
    let bb = p[5];
    let r0 = vec3<f32>(dd + t * dv + h * db, dv + t * vv + h * vb, db + t * vb + h * bb);
    let r1 = vec3<f32>(dv + t * db, vv + t * vb, vb + t * bb);
    let g = vec3<f32>(t * t * t / 6.0, h, t);
    let q = sim.filter_jerk_var;
    let m0 = r0.x + t * r0.y + h * r0.z + q * g.x * g.x;
    let m1 = r0.y + t * r0.z + q * g.x * g.y;
    let m2 = r0.z + q * g.x * g.z;
    let m3 = r1.y + t * r1.z + q * g.y * g.y;
    let m4 = r1.z + q * g.y * g.z;
    let m5 = bb + q * g.z * g.z;
    let s = m0 + sim.filter_meas_var;
    let l = vec3<f32>(m0 / s, m1 / s, m2 / s);
    return CovarianceStep(l, array<f32, 6>(m0 - l.x * m0, m1 - l.x * m1, m2 - l.x * m2, m3 - l.y * m1, m4 - l.y * m2, m5 - l.z * m2));
}

fn filter_update(env: ptr<function, Env>, x: vec3<f32>) {
    let t = sim.ts;
    let z = measured_offset((*env).phys.q, x);
    let a1 = nominal_acceleration((*env).phys.q, (*env).phys.thrust);
    var gain = vec3<f32>(sim.filter_gain_d, sim.filter_gain_v, sim.filter_gain_b);
    if (sim.filter_prior_v > 0.0) {
        let c = covariance_step((*env).raw.kf_p);
        (*env).raw.kf_p = c.p;
        gain = c.gain;
    }
    for (var i = 0u; i < 3u; i++) {
        let d = (*env).raw.kf[3u * i];
        let v = (*env).raw.kf[3u * i + 1u];
        let b = (*env).raw.kf[3u * i + 2u];
        let a0 = (*env).raw.kf_acc[i];
        let d_pred = d + t * v + t * t * (0.5 * b - a0 / 3.0 - a1[i] / 6.0);
        let v_pred = v + t * (b - 0.5 * (a0 + a1[i]));
        let innovation = z[i] - d_pred;
        (*env).raw.kf[3u * i] = d_pred + gain.x * innovation;
        (*env).raw.kf[3u * i + 1u] = v_pred + gain.y * innovation;
        (*env).raw.kf[3u * i + 2u] = b + gain.z * innovation;
    }
    (*env).raw.kf_acc = array<f32, 3>(a1.x, a1.y, a1.z);
}

// ---- reward (src/env/reward.rs) ----

struct RewardTerms {
    reward: f32,
    r_e: f32,
    r_v: f32,
    r_u: f32,
    dist: f32,
    flags: u32,
}

fn reward(obs: Observation, a: vec4<f32>, step: u32) -> RewardTerms {
    let r_x = max(1.0 - abs(obs.e.x), 0.0);
    let r_y = max(1.0 - abs(obs.e.y), 0.0);
    let r_z = max(1.0 - abs(obs.e.z), 0.0);
    let prod = r_x * r_y * r_z;
    var r_e = 0.0;
    if (prod > 0.0) {
        r_e = pow(prod, sim.beta);
    }
    let yd = sqrt(dot(obs.y_dot, obs.y_dot));
    let r_v = yd / (1.0 + yd);
    let un = sqrt(a.x * a.x + a.y * a.y + a.z * a.z + a.w * a.w);
    let r_u = un / (1.0 + un);
    let dist = sqrt(dot(obs.y, obs.y));
    var f = 0u;
    var r = 0.0;
    if (dist < sim.min_distance) {
        f = FLAG_COLLISION | FLAG_TERMINATED;
        r = -sim.collision_penalty;
    } else if (dist > sim.lost_distance && sim.lost_terminal != 0u) {
        f = FLAG_LOST | FLAG_TERMINATED;
        r = -sim.lost_penalty;
    } else {
        r = r_e - sim.k_v * r_v - sim.k_u * r_u;
        if (dist > sim.lost_distance) {
            f = FLAG_LOST | FLAG_TRUNCATED;
        }
    }
    if ((f & FLAG_TERMINATED) == 0u && step >= sim.max_steps) {
        f = f | FLAG_TRUNCATED;
    }
    return RewardTerms(r, r_e, r_v, r_u, dist, f);
}

// ---- kernel (src/env/kernel.rs) ----

// One environment in registers: `raw`, the state as stored, whose scalar fields the kernel
// reads and writes in place (a new EnvState field is `env.raw.<field>`, with no edit here),
// and vector copies of the fields the arithmetic uses as vectors: position, velocity,
// attitude and thrust (`phys`), the command history (`c1`..`c4`), the episode (`ep`).
struct Env {
    raw: EnvState,
    phys: Phys,
    // u(k-1) .. u(k-4): named slots, not an array, so they stay in registers.
    c1: vec4<f32>,
    c2: vec4<f32>,
    c3: vec4<f32>,
    c4: vec4<f32>,
    ep: Episode,
}

// The command issued j steps ago (j = 0: the current one).
fn command_at(env: Env, cmd: vec4<f32>, j: u32) -> vec4<f32> {
    var c = cmd;
    c = select(c, env.c1, j == 1u);
    c = select(c, env.c2, j == 2u);
    c = select(c, env.c3, j == 3u);
    c = select(c, env.c4, j == 4u);
    return c;
}

fn load_env(i: u32) -> Env {
    let s = states[i];
    var env: Env;
    env.raw = s;
    env.phys = Phys(vec3<f32>(s.p[0], s.p[1], s.p[2]), vec3<f32>(s.v[0], s.v[1], s.v[2]),
        vec4<f32>(s.q[0], s.q[1], s.q[2], s.q[3]), s.thrust);
    env.c1 = vec4<f32>(s.cmd_hist[0], s.cmd_hist[1], s.cmd_hist[2], s.cmd_hist[3]);
    env.c2 = vec4<f32>(s.cmd_hist[4], s.cmd_hist[5], s.cmd_hist[6], s.cmd_hist[7]);
    env.c3 = vec4<f32>(s.cmd_hist[8], s.cmd_hist[9], s.cmd_hist[10], s.cmd_hist[11]);
    env.c4 = vec4<f32>(s.cmd_hist[12], s.cmd_hist[13], s.cmd_hist[14], s.cmd_hist[15]);
    env.ep = load_episode(i);
    return env;
}

fn store_env(i: u32, env: Env) {
    var s = env.raw;
    s.p = array<f32, 3>(env.phys.p.x, env.phys.p.y, env.phys.p.z);
    s.v = array<f32, 3>(env.phys.v.x, env.phys.v.y, env.phys.v.z);
    s.q = array<f32, 4>(env.phys.q.x, env.phys.q.y, env.phys.q.z, env.phys.q.w);
    s.thrust = env.phys.thrust;
    s.cmd_hist = array<f32, 16>(env.c1.x, env.c1.y, env.c1.z, env.c1.w, env.c2.x, env.c2.y, env.c2.z, env.c2.w,
        env.c3.x, env.c3.y, env.c3.z, env.c3.w, env.c4.x, env.c4.y, env.c4.z, env.c4.w);
    states[i] = s;
    store_episode(i, env.ep);
}

fn reset_env(i: u32, episode: u32) -> Env {
    var env: Env;
    let u = uniforms(i, episode, 0u, STREAM_TRACKER_INIT, 0u);
    let p = vec3<f32>(sim.spawn_box * (2.0 * u.x - 1.0), sim.spawn_box * (2.0 * u.y - 1.0), sim.spawn_box * (2.0 * u.z - 1.0));
    let q = quat_from_yaw(lerp(sim.yaw_min, sim.yaw_max, u.w));
    env.phys = Phys(p, vec3<f32>(0.0), q, sim.initial_thrust);
    env.raw.step = 0u;
    env.raw.episode = episode;
    env.raw.ep_return = 0.0;
    env.raw.ep_err_sum = 0.0;
    env.c1 = vec4<f32>(0.0);
    env.c2 = vec4<f32>(0.0);
    env.c3 = vec4<f32>(0.0);
    env.c4 = vec4<f32>(0.0);
    env.raw.hist_head = 0u;
    env.raw.thrust_lp = sim.initial_thrust;

    let d = uniforms(i, episode, 0u, STREAM_DOMAIN, 0u);
    let d1 = uniforms(i, episode, 0u, STREAM_DOMAIN, 1u);
    // The box of this episode's alpha and delay: the inner one with probability inner_fraction.
    var box = vec4<f32>(sim.alpha_min, sim.alpha_max, sim.delay_min, sim.delay_max);
    if (d1.y < sim.inner_fraction) {
        box = vec4<f32>(sim.inner_alpha_min, sim.inner_alpha_max, sim.inner_delay_min, sim.inner_delay_max);
    }
    var ep: Episode;
    ep.alpha = lerp(box.x, box.y, d.x);
    if (sim.model != 1u) {
        ep.delay = lerp(box.z, box.w, d.y);
    } else {
        let lo = ceil(box.z / sim.ts);
        let hi = floor(box.w / sim.ts);
        let n = min(lo + floor(d.y * (hi - lo + 1.0)), hi);
        ep.delay = n * sim.ts;
    }
    if (d.z < sim.cdf_fixed) {
        ep.family = FAMILY_FIXED;
    } else if (d.z < sim.cdf_sinusoid) {
        ep.family = FAMILY_SINUSOID;
    } else {
        ep.family = FAMILY_RAMP;
    }
    ep.stop_start = 0.0;
    ep.stop_duration = 0.0;
    ep.amplitude = vec3<f32>(0.0);
    ep.frequency = vec3<f32>(0.0);
    ep.phase = vec3<f32>(0.0);
    ep.ramp_velocity = vec3<f32>(0.0);
    if (d.w < sim.stop_probability && sim.stop_duration > 0.0) {
        let horizon = f32(sim.max_steps) * sim.ts;
        ep.stop_start = uniforms(i, episode, 0u, STREAM_TARGET_STOP, 0u).x * max(horizon - sim.stop_duration, 0.0);
        ep.stop_duration = sim.stop_duration;
    }
    if (ep.family == FAMILY_SINUSOID) {
        let ua = uniforms(i, episode, 0u, STREAM_TARGET_SHAPE, 0u).xyz;
        let uk = uniforms(i, episode, 0u, STREAM_TARGET_SHAPE, 1u).xyz;
        let up = uniforms(i, episode, 0u, STREAM_TARGET_SHAPE, 2u).xyz;
        let lo = vec3<f32>(sim.amp_xy_min, sim.amp_xy_min, sim.amp_z_min);
        let hi = vec3<f32>(sim.amp_xy_max, sim.amp_xy_max, sim.amp_z_max);
        ep.amplitude = lo + (hi - lo) * ua;
        var k = sim.k_min + (sim.k_max - sim.k_min) * uk;
        if (sim.period_draw == PERIOD_DRAW_LOG_UNIFORM) {
            k = sim.k_min * exp(log(sim.k_max / sim.k_min) * uk);
        }
        ep.frequency = 1.0 / (ep.amplitude * k);
        ep.phase = sim.phase_min + (sim.phase_max - sim.phase_min) * up;
    } else if (ep.family == FAMILY_RAMP) {
        let n = normals(i, episode, 0u, STREAM_TARGET_SHAPE, 3u);
        let speed = lerp(sim.ramp_speed_min, sim.ramp_speed_max, uniforms(i, episode, 0u, STREAM_TARGET_SHAPE, 4u).x);
        let dir = n.xyz;
        let len = sqrt(dot(dir, dir));
        var unit_dir = vec3<f32>(1.0, 0.0, 0.0);
        if (len > 1e-6) {
            unit_dir = dir * (1.0 / len);
        }
        ep.ramp_velocity = unit_dir * speed;
    }

    let nominal = rotate(q, set_point());
    var spawn_std = sim.spawn_std;
    if (d1.x < sim.far_spawn_fraction) {
        spawn_std = sim.far_spawn_std;
    }
    var offset = nominal;
    for (var attempt = 0u; attempt < MAX_SPAWN_ATTEMPTS; attempt++) {
        let w = normals(i, episode, 0u, STREAM_SPAWN, attempt);
        let cand = nominal + w.xyz * spawn_std;
        let r = sqrt(dot(cand, cand));
        if (r > sim.min_distance && r < sim.lost_distance) {
            offset = cand;
            break;
        }
    }
    ep.target_p0 = p + offset;
    env.ep = ep;
    return env;
}

fn hist_base(i: u32) -> u32 {
    return i * 3u * sim.history_len;
}

fn fill_history(i: u32, x: vec3<f32>) {
    let b = hist_base(i);
    for (var j = 0u; j < sim.history_len; j++) {
        history[b + 3u * j] = x.x;
        history[b + 3u * j + 1u] = x.y;
        history[b + 3u * j + 2u] = x.z;
    }
}

fn push_history(i: u32, head: u32, x: vec3<f32>) -> u32 {
    let b = hist_base(i) + 3u * head;
    history[b] = x.x;
    history[b + 1u] = x.y;
    history[b + 2u] = x.z;
    return (head + 1u) % sim.history_len;
}

// Unroll the ring oldest first into obs_out at `base`.
fn unroll_history(i: u32, head: u32, base: u32) {
    let b = hist_base(i);
    let h = sim.history_len;
    for (var j = 0u; j < h; j++) {
        let slot = (head + j) % h;
        obs_out[base + 3u * j] = history[b + 3u * slot];
        obs_out[base + 3u * j + 1u] = history[b + 3u * slot + 1u];
        obs_out[base + 3u * j + 2u] = history[b + 3u * slot + 2u];
    }
}

// actor_observation: the unrolled history, then with observe_command the attitude R^T e3
// (with observe_attitude), the filter's R^T (v - v_r), R^T (a - a_r) (with observe_filter too)
// and the command state (thrust over nominal hover, or over its
// low-pass with a washout; u(k-1) over the saturation).
fn write_actor(i: u32, env: Env, base: u32) {
    unroll_history(i, env.raw.hist_head, base);
    if (sim.observe_command != 0u) {
        var b = base + 3u * sim.history_len;
        if (sim.observe_attitude != 0u) {
            let up = rotate_inv(env.phys.q, vec3<f32>(0.0, 0.0, 1.0));
            obs_out[b] = up.x;
            obs_out[b + 1u] = up.y;
            obs_out[b + 2u] = up.z;
            b += ATTITUDE_OBS_DIM;
            if (sim.observe_filter != 0u) {
                let kf = env.raw.kf;
                let v_rel = rotate_inv(env.phys.q, vec3<f32>(-kf[1], -kf[4], -kf[7]));
                let acc = env.raw.kf_acc;
                let a_rel = rotate_inv(env.phys.q, vec3<f32>(acc[0] - kf[2], acc[1] - kf[5], acc[2] - kf[8]));
                obs_out[b] = v_rel.x;
                obs_out[b + 1u] = v_rel.y;
                obs_out[b + 2u] = v_rel.z;
                obs_out[b + 3u] = a_rel.x;
                obs_out[b + 4u] = a_rel.y;
                obs_out[b + 5u] = a_rel.z;
                b += FILTER_OBS_DIM;
            }
        }
        let hover = nominal_hover_thrust();
        obs_out[b] = select(env.phys.thrust / hover - 1.0, (env.phys.thrust - env.raw.thrust_lp) / hover, sim.thrust_washout_gain > 0.0);
        obs_out[b + 1u] = env.c1.x / sim.max_body_rate;
        obs_out[b + 2u] = env.c1.y / sim.max_body_rate;
        obs_out[b + 3u] = env.c1.z / sim.max_body_rate;
        obs_out[b + 4u] = env.c1.w / sim.max_thrust_rate;
    }
}

fn write_critic(base: u32, obs: Observation) {
    obs_out[base] = obs.e.x;
    obs_out[base + 1u] = obs.e.y;
    obs_out[base + 2u] = obs.e.z;
    obs_out[base + 3u] = obs.v_rel.x;
    obs_out[base + 4u] = obs.v_rel.y;
    obs_out[base + 5u] = obs.v_rel.z;
    obs_out[base + 6u] = obs.a_rel.x;
    obs_out[base + 7u] = obs.a_rel.y;
    obs_out[base + 8u] = obs.a_rel.z;
}

// Offsets of the four regions of obs_out.
fn actor_dim() -> u32 {
    let rates = select(0u, FILTER_OBS_DIM, sim.observe_filter != 0u);
    let attitude = select(0u, ATTITUDE_OBS_DIM + rates, sim.observe_attitude != 0u);
    return 3u * sim.history_len + select(0u, COMMAND_OBS_DIM + attitude, sim.observe_command != 0u);
}
fn actor_base(i: u32) -> u32 {
    return i * actor_dim();
}
fn critic_base(i: u32) -> u32 {
    return dp.num_envs * actor_dim() + i * CRITIC_OBS_DIM;
}
fn final_actor_base(i: u32) -> u32 {
    return dp.num_envs * (actor_dim() + CRITIC_OBS_DIM) + i * actor_dim();
}
fn final_critic_base(i: u32) -> u32 {
    return dp.num_envs * (2u * actor_dim() + CRITIC_OBS_DIM) + i * CRITIC_OBS_DIM;
}

// env_reset: a fresh episode with its history filled by the first noisy error, and the first
// observation.
struct Reset {
    env: Env,
    obs: Observation,
}

fn env_reset(i: u32, episode: u32) -> Reset {
    var env = reset_env(i, episode);
    let obs = observe(env.ep, env.phys, 0u, vec3<f32>(0.0));
    let first = noisy_error(i, episode, 0u, obs.e);
    fill_history(i, clip_reading(first));
    if (sim.observe_filter != 0u) {
        filter_start(&env, first);
    }
    return Reset(env, obs);
}

fn env_index(gid: vec3<u32>) -> u32 {
    return gid.y * dp.row_width + gid.x;
}

@compute @workgroup_size(64)
fn reset_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = env_index(gid);
    if (i >= dp.num_envs) {
        return;
    }
    let r = env_reset(i, 0u);
    let obs = r.obs;
    store_env(i, r.env);
    write_actor(i, r.env, actor_base(i));
    write_actor(i, r.env, final_actor_base(i));
    write_critic(critic_base(i), obs);
    write_critic(final_critic_base(i), obs);
    infos[i] = StepInfo(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0u, 0u, 0.0, 0.0, array<u32, 2>(0u, 0u));
}

// advance (src/env/dynamics.rs): the delay picks which commands act; integrate them, shift the
// command history, count the step. Returns the command acting at the end of the step. The
// paper's continuous delay (model 0) and the authors' whole-step delay with thrust lag
// (model 1); the host refuses the validation model (CPU reference only).
fn advance(env: ptr<function, Env>, cmd: vec4<f32>) -> vec4<f32> {
    let prev_thrust = (*env).phys.thrust;
    var acting: vec4<f32>;
    if (sim.model == 0u) {
        let split = delay_split((*env).ep.delay);
        let n = u32(split.x);
        let first_dur = split.y;
        let first = command_at(*env, cmd, n);
        (*env).phys = integrate_segment((*env).ep.alpha, (*env).phys, first, first_dur, false);
        let rest = sim.ts - first_dur;
        acting = first;
        if (n > 0u && rest > 0.0) {
            let second = command_at(*env, cmd, n - 1u);
            (*env).phys = integrate_segment((*env).ep.alpha, (*env).phys, second, rest, false);
            acting = second;
        }
    } else {
        let n = min(u32(floor((*env).ep.delay / sim.ts + 0.5)), CMD_BUF_LEN);
        let c = command_at(*env, cmd, n);
        (*env).phys = integrate_segment((*env).ep.alpha, (*env).phys, c, sim.ts, true);
        (*env).phys.thrust = thrust_after(prev_thrust, c.w, sim.ts);
        acting = c;
    }
    (*env).c4 = (*env).c3;
    (*env).c3 = (*env).c2;
    (*env).c2 = (*env).c1;
    (*env).c1 = cmd;
    (*env).raw.step += 1u;
    return acting;
}

// step_env (src/env/kernel.rs): the command of action `a`, the physics, the thrust's low-pass.
// Returns the body rate acting at the end of the step.
fn step_env(env: ptr<function, Env>, a: vec4<f32>) -> vec3<f32> {
    let acting = advance(env, action_to_command(a, (*env).phys.thrust));
    (*env).raw.thrust_lp += sim.thrust_washout_gain * ((*env).phys.thrust - (*env).raw.thrust_lp);
    return acting.xyz;
}

struct Stepped {
    obs: Observation,
    terms: RewardTerms,
}

// observe_step (src/env/kernel.rs): one step without termination or reset: the physics, the
// observation, the reward, the noisy error pushed into the history (and into the filter). (The
// actor observation is written once after the last of the dispatch's K steps, not after every
// step.)
fn observe_step(i: u32, env: ptr<function, Env>, a: vec4<f32>) -> Stepped {
    let w = step_env(env, a);
    let obs = observe((*env).ep, (*env).phys, (*env).raw.step, w);
    let terms = reward(obs, a, (*env).raw.step);
    let noisy = noisy_error(i, (*env).raw.episode, (*env).raw.step, obs.e);
    (*env).raw.hist_head = push_history(i, (*env).raw.hist_head, clip_reading(noisy));
    if (sim.observe_filter != 0u) {
        filter_update(env, noisy);
    }
    return Stepped(obs, terms);
}

@compute @workgroup_size(64)
fn step_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = env_index(gid);
    if (i >= dp.num_envs) {
        return;
    }
    var env = load_env(i);
    var info: StepInfo;
    var last_obs: Observation;
    var reset_obs: Observation;
    var done = false;
    for (var k = 0u; k < dp.k_steps; k++) {
        let ab = 4u * (k * dp.num_envs + i);
        let a = clamp(vec4<f32>(actions[ab], actions[ab + 1u], actions[ab + 2u], actions[ab + 3u]), vec4<f32>(-1.0), vec4<f32>(1.0));
        let stepped = observe_step(i, &env, a);
        let obs = stepped.obs;
        let terms = stepped.terms;
        let err = sqrt(dot(obs.e, obs.e));
        env.raw.ep_return += terms.reward;
        env.raw.ep_err_sum += err;
        info = StepInfo(terms.reward, terms.r_e, terms.r_v, terms.r_u, err, terms.dist, terms.flags, 0u, 0.0, 0.0, array<u32, 2>(0u, 0u));
        last_obs = obs;
        done = (terms.flags & (FLAG_TERMINATED | FLAG_TRUNCATED)) != 0u;
        if (done) {
            info.ep_len = env.raw.step;
            info.ep_return = env.raw.ep_return;
            info.ep_mean_err = env.raw.ep_err_sum / f32(env.raw.step);
            if (dp.write_obs == 1u && k + 1u == dp.k_steps) {
                write_actor(i, env, final_actor_base(i));
                write_critic(final_critic_base(i), obs);
            }
            let r = env_reset(i, env.raw.episode + 1u);
            env = r.env;
            reset_obs = r.obs;
        }
    }
    store_env(i, env);
    if (dp.write_obs == 1u) {
        if (done) {
            write_actor(i, env, actor_base(i));
            write_critic(critic_base(i), reset_obs);
        } else {
            write_actor(i, env, final_actor_base(i));
            write_actor(i, env, actor_base(i));
            write_critic(final_critic_base(i), last_obs);
            write_critic(critic_base(i), last_obs);
        }
    }
    infos[i] = info;
}
