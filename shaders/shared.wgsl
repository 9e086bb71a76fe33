// Generated from the Rust definitions by `mavtrack::wgsl::shared_declarations` (src/wgsl.rs):
// do not edit. `UPDATE_WGSL=1 cargo test --release --test integration gpu_layout::` rewrites it.

const CMD_BUF_LEN: u32 = 4u;
const CRITIC_OBS_DIM: u32 = 9u;
const COMMAND_OBS_DIM: u32 = 5u;
const ATTITUDE_OBS_DIM: u32 = 3u;
const FILTER_OBS_DIM: u32 = 6u;
const MAX_SPAWN_ATTEMPTS: u32 = 16u;
const FAMILY_FIXED: u32 = 0u;
const FAMILY_SINUSOID: u32 = 1u;
const FAMILY_RAMP: u32 = 2u;
const THRUST_RATE_ABSOLUTE: u32 = 0u;
const THRUST_RATE_RELATIVE_ABOVE_HOVER: u32 = 1u;
const PERIOD_DRAW_UNIFORM: u32 = 0u;
const PERIOD_DRAW_LOG_UNIFORM: u32 = 1u;
const FLAG_TERMINATED: u32 = 1u;
const FLAG_TRUNCATED: u32 = 2u;
const FLAG_COLLISION: u32 = 4u;
const FLAG_LOST: u32 = 8u;
const STREAM_TRACKER_INIT: u32 = 0u;
const STREAM_DOMAIN: u32 = 1u;
const STREAM_TARGET_STOP: u32 = 2u;
const STREAM_TARGET_SHAPE: u32 = 3u;
const STREAM_SPAWN: u32 = 4u;
const STREAM_OBS_NOISE: u32 = 5u;
const RNG_C0: u32 = 2769414579u;
const RNG_C1: u32 = 1675113877u;
const RNG_STREAM_SALT: u32 = 1592590336u;
const STAT_ALPHA: u32 = 5u;
const MATMUL_TILE: u32 = 16u;
const MATMUL_BLOCK: u32 = 4u;
const SQUASH_LN_2PI_HALF: f32 = 0.9189385;
const SQUASH_GUARD: f32 = 1e-6;
const LAYER_NORM_EPS: f32 = 1e-5;

struct SimParams {
    gravity: f32,
    nominal_mass: f32,
    ts: f32,
    substeps: u32,
    thrust_min: f32,
    thrust_max: f32,
    initial_thrust: f32,
    max_body_rate: f32,
    max_thrust_rate: f32,
    model: u32,
    set_point_x: f32,
    set_point_y: f32,
    set_point_z: f32,
    min_distance: f32,
    lost_distance: f32,
    history_len: u32,
    noise_std: f32,
    spawn_std: f32,
    far_spawn_fraction: f32,
    far_spawn_std: f32,
    spawn_box: f32,
    yaw_min: f32,
    yaw_max: f32,
    max_steps: u32,
    beta: f32,
    k_v: f32,
    k_u: f32,
    collision_penalty: f32,
    lost_penalty: f32,
    alpha_min: f32,
    alpha_max: f32,
    delay_min: f32,
    delay_max: f32,
    inner_fraction: f32,
    inner_alpha_min: f32,
    inner_alpha_max: f32,
    inner_delay_min: f32,
    inner_delay_max: f32,
    cdf_fixed: f32,
    cdf_sinusoid: f32,
    amp_xy_min: f32,
    amp_xy_max: f32,
    amp_z_min: f32,
    amp_z_max: f32,
    k_min: f32,
    k_max: f32,
    phase_min: f32,
    phase_max: f32,
    ramp_speed_min: f32,
    ramp_speed_max: f32,
    stop_probability: f32,
    stop_duration: f32,
    seed: u32,
    inertia_x: f32,
    inertia_y: f32,
    inertia_z: f32,
    rate_gain: f32,
    validation_substeps: u32,
    lost_terminal: u32,
    observe_command: u32,
    thrust_washout_gain: f32,
    thrust_rate_mapping: u32,
    period_draw: u32,
    error_clip: f32,
    observe_attitude: u32,
    observe_filter: u32,
    filter_gain_d: f32,
    filter_gain_v: f32,
    filter_gain_b: f32,
    filter_jerk_var: f32,
    filter_meas_var: f32,
    filter_prior_v: f32,
    filter_prior_b: f32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
}

struct EnvState {
    p: array<f32, 3>,
    v: array<f32, 3>,
    q: array<f32, 4>,
    thrust: f32,
    step: u32,
    episode: u32,
    ep_return: f32,
    ep_err_sum: f32,
    cmd_hist: array<f32, 16>,
    hist_head: u32,
    w_s: array<f32, 3>,
    thrust_lp: f32,
    kf: array<f32, 9>,
    kf_acc: array<f32, 3>,
    kf_p: array<f32, 6>,
}

struct EpisodeParams {
    alpha: f32,
    delay: f32,
    family: u32,
    stop_start: f32,
    stop_duration: f32,
    target_p0: array<f32, 3>,
    amplitude: array<f32, 3>,
    frequency: array<f32, 3>,
    phase: array<f32, 3>,
    ramp_velocity: array<f32, 3>,
}

struct StepInfo {
    reward: f32,
    r_e: f32,
    r_v: f32,
    r_u: f32,
    track_err: f32,
    dist: f32,
    flags: u32,
    ep_len: u32,
    ep_return: f32,
    ep_mean_err: f32,
    _pad: array<u32, 2>,
}

struct DispatchParams {
    num_envs: u32,
    k_steps: u32,
    row_width: u32,
    write_obs: u32,
}

struct MatmulParams {
    m: u32,
    n: u32,
    k: u32,
    trans_a: u32,
    trans_b: u32,
    accumulate: u32,
    a_off: u32,
    b_off: u32,
    c_off: u32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
}

struct LayerParams {
    rows: u32,
    cols: u32,
    off: u32,
    relu: u32,
    row_width: u32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
}

struct AdamParams {
    n: u32,
    row_width: u32,
    lr: f32,
    pad0: f32,
    beta1: f32,
    beta2: f32,
    eps: f32,
    tau: f32,
}

struct SquashParams {
    rows: u32,
    row_width: u32,
    ls_min: f32,
    ls_max: f32,
}

struct ReplayParams {
    rows: u32,
    len: u32,
    width: u32,
    row_width: u32,
    seed: u32,
    stream: u32,
    counter_lo: u32,
    counter_hi: u32,
    src_stride: u32,
    src_col: u32,
    dst_stride: u32,
    dst_col: u32,
}

struct SacParams {
    rows: u32,
    row_width: u32,
    cols: u32,
    src_stride: u32,
    src_col: u32,
    dst_stride: u32,
    dst_col: u32,
    mode: u32,
    slot: u32,
    batch_rows: u32,
    lambda_t: f32,
    lambda_s: f32,
    gamma: f32,
    scale: f32,
    offset: f32,
    batch: f32,
}

struct ResidentParams {
    count: u32,
    row_width: u32,
    seed: u32,
    stream: u32,
    counter_lo: u32,
    counter_hi: u32,
    lo: f32,
    hi: f32,
    envs: u32,
    obs_dim: u32,
    tail_dim: u32,
    critic_dim: u32,
    head: u32,
    capacity: u32,
    row: u32,
    _pad: u32,
    s0: f32,
    s1: f32,
    s2: f32,
    s3: f32,
}
