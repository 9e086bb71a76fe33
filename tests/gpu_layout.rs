//! Every GPU-shared struct has the same size and field offsets in Rust and in the WGSL the
//! kernel is compiled from (naga's layouter on `shaders/env.wgsl`).

use mavtrack::env::{EnvState, EpisodeParams, SimParams, StepInfo};
use mavtrack::gpu::DispatchParams;
use std::mem::{offset_of, size_of};

fn wgsl_layout(name: &str) -> (u32, Vec<(String, u32)>) {
    let module = naga::front::wgsl::parse_str(mavtrack::gpu::ENV_WGSL).expect("env.wgsl parses");
    let mut layouter = naga::proc::Layouter::default();
    layouter.update(module.to_ctx()).expect("layout");
    for (handle, ty) in module.types.iter() {
        if ty.name.as_deref() == Some(name) {
            if let naga::TypeInner::Struct { members, span } = &ty.inner {
                let _ = handle;
                return (
                    *span,
                    members
                        .iter()
                        .map(|m| (m.name.clone().unwrap_or_default(), m.offset))
                        .collect(),
                );
            }
        }
    }
    panic!("struct {name} not in env.wgsl");
}

macro_rules! check_layout {
    ($ty:ty, $wgsl:literal, [$($field:ident),* $(,)?]) => {{
        let (span, members) = wgsl_layout($wgsl);
        assert_eq!(span as usize, size_of::<$ty>(), "{}: WGSL size {} vs Rust {}", $wgsl, span, size_of::<$ty>());
        let rust: Vec<(String, u32)> = vec![$((stringify!($field).to_string(), offset_of!($ty, $field) as u32)),*];
        assert_eq!(members, rust, "{}: field names and offsets must match", $wgsl);
    }};
}

#[test]
fn shared_structs_have_identical_layouts() {
    check_layout!(
        EnvState,
        "EnvState",
        [
            p, v, q, thrust, step, episode, ep_return, ep_err_sum, cmd_hist, hist_head, w_s,
            thrust_lp
        ]
    );
    check_layout!(
        EpisodeParams,
        "EpisodeParams",
        [
            alpha,
            delay,
            family,
            stop_start,
            stop_duration,
            target_p0,
            amplitude,
            frequency,
            phase,
            ramp_velocity
        ]
    );
    check_layout!(
        StepInfo,
        "StepInfo",
        [
            reward,
            r_e,
            r_v,
            r_u,
            track_err,
            dist,
            flags,
            ep_len,
            ep_return,
            ep_mean_err,
            _pad
        ]
    );
    check_layout!(
        DispatchParams,
        "DispatchParams",
        [num_envs, k_steps, row_width, write_obs]
    );
    check_layout!(
        SimParams,
        "SimParams",
        [
            gravity,
            nominal_mass,
            ts,
            substeps,
            thrust_min,
            thrust_max,
            initial_thrust,
            max_body_rate,
            max_thrust_rate,
            model,
            set_point_x,
            set_point_y,
            set_point_z,
            min_distance,
            lost_distance,
            history_len,
            noise_std,
            spawn_std,
            spawn_box,
            yaw_min,
            yaw_max,
            max_steps,
            beta,
            k_v,
            k_u,
            collision_penalty,
            lost_penalty,
            alpha_min,
            alpha_max,
            delay_min,
            delay_max,
            cdf_fixed,
            cdf_sinusoid,
            amp_xy_min,
            amp_xy_max,
            amp_z_min,
            amp_z_max,
            k_min,
            k_max,
            phase_min,
            phase_max,
            ramp_speed_min,
            ramp_speed_max,
            stop_probability,
            stop_duration,
            seed,
            inertia_x,
            inertia_y,
            inertia_z,
            rate_gain,
            validation_substeps,
            lost_terminal,
            observe_command,
            thrust_washout_gain,
            thrust_rate_mapping,
            _pad0,
        ]
    );
    // Uniform buffers need a multiple of 16 bytes.
    assert_eq!(size_of::<SimParams>() % 16, 0);
    assert_eq!(size_of::<DispatchParams>() % 16, 0);
}

/// The WGSL constants that must equal Rust ones.
#[test]
fn shared_constants_agree() {
    let src = mavtrack::gpu::ENV_WGSL;
    let want = [
        format!(
            "const CMD_BUF_LEN: u32 = {}u;",
            mavtrack::limits::CMD_BUF_LEN
        ),
        format!(
            "const CRITIC_OBS_DIM: u32 = {}u;",
            mavtrack::env::CRITIC_OBS_DIM
        ),
        format!(
            "const COMMAND_OBS_DIM: u32 = {}u;",
            mavtrack::env::observe::COMMAND_OBS_DIM
        ),
        format!(
            "const MAX_SPAWN_ATTEMPTS: u32 = {}u;",
            mavtrack::env::kernel::MAX_SPAWN_ATTEMPTS
        ),
        format!(
            "const FLAG_TERMINATED: u32 = {}u;",
            mavtrack::env::flags::TERMINATED
        ),
        format!(
            "const FLAG_TRUNCATED: u32 = {}u;",
            mavtrack::env::flags::TRUNCATED
        ),
        format!(
            "const FLAG_COLLISION: u32 = {}u;",
            mavtrack::env::flags::COLLISION
        ),
        format!("const FLAG_LOST: u32 = {}u;", mavtrack::env::flags::LOST),
        format!(
            "const FAMILY_SINUSOID: u32 = {}u;",
            mavtrack::env::params::family::SINUSOID
        ),
        format!(
            "const FAMILY_RAMP: u32 = {}u;",
            mavtrack::env::params::family::RAMP
        ),
        format!(
            "const THRUST_RATE_RELATIVE_ABOVE_HOVER: u32 = {}u;",
            mavtrack::env::params::thrust_rate_mapping::RELATIVE_ABOVE_HOVER
        ),
        format!(
            "const STREAM_OBS_NOISE: u32 = {}u;",
            mavtrack::rng::Stream::ObsNoise as u32
        ),
        format!(
            "const STREAM_SPAWN: u32 = {}u;",
            mavtrack::rng::Stream::Spawn as u32
        ),
        format!(
            "const STREAM_TARGET_SHAPE: u32 = {}u;",
            mavtrack::rng::Stream::TargetShape as u32
        ),
    ];
    for w in want {
        assert!(src.contains(&w), "env.wgsl lacks `{w}`");
    }
}
