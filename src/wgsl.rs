//! One source for what the CPU kernel and the WGSL kernel share. Every GPU-shared struct is
//! declared once in Rust through [`gpu_shared!`], which also records its fields; the WGSL
//! declarations of those structs and of the shared constants are generated from them
//! ([`shared_declarations`]) into `shaders/shared.wgsl`, which the kernel is compiled with
//! (`gpu::ENV_WGSL` = `shared.wgsl` + `env.wgsl`). A test compares the checked-in file with the
//! generator's output (`UPDATE_WGSL=1 cargo test --release --test integration gpu_layout::`
//! rewrites it) and the layouts through naga.

use std::fmt::Write as _;

/// A Rust field type and its WGSL spelling (storage layout: `array<T, N>` for `[T; N]`).
pub trait WgslType {
    /// The WGSL type.
    fn wgsl() -> String;
}

impl WgslType for f32 {
    fn wgsl() -> String {
        "f32".into()
    }
}

impl WgslType for u32 {
    fn wgsl() -> String {
        "u32".into()
    }
}

impl<T: WgslType, const N: usize> WgslType for [T; N] {
    fn wgsl() -> String {
        format!("array<{}, {N}>", T::wgsl())
    }
}

/// A struct shared with WGSL: its name, and its fields in order with their WGSL types and
/// Rust byte offsets.
pub trait WgslStruct {
    /// The struct's name, the same in both languages.
    const NAME: &'static str;
    /// `(field, WGSL type, Rust offset)` in declaration order.
    fn fields() -> Vec<(&'static str, String, usize)>;
    /// The WGSL declaration.
    fn declaration() -> String {
        let mut s = format!("struct {} {{\n", Self::NAME);
        for (name, ty, _) in Self::fields() {
            let _ = writeln!(s, "    {name}: {ty},");
        }
        s.push_str("}\n");
        s
    }
}

/// Declare a `#[repr(C)]` struct shared with WGSL: the struct as written, plus its
/// [`WgslStruct`] implementation. Fields must be `pub` and of [`WgslType`]s.
#[macro_export]
macro_rules! gpu_shared {
    ($(#[$meta:meta])* pub struct $name:ident { $($(#[$fmeta:meta])* pub $field:ident : $ty:ty),* $(,)? }) => {
        $(#[$meta])*
        pub struct $name { $($(#[$fmeta])* pub $field: $ty),* }

        impl $crate::wgsl::WgslStruct for $name {
            const NAME: &'static str = stringify!($name);
            fn fields() -> Vec<(&'static str, String, usize)> {
                vec![$((
                    stringify!($field),
                    <$ty as $crate::wgsl::WgslType>::wgsl(),
                    std::mem::offset_of!($name, $field),
                )),*]
            }
        }
    };
}

/// The constants both kernels use, with their Rust values: name in WGSL, value.
pub fn shared_constants() -> Vec<(&'static str, u32)> {
    use crate::env::params::{family, period_draw, thrust_rate_mapping};
    use crate::env::{flags, observe, CRITIC_OBS_DIM};
    use crate::rng::Stream;
    vec![
        ("CMD_BUF_LEN", crate::limits::CMD_BUF_LEN as u32),
        ("CRITIC_OBS_DIM", CRITIC_OBS_DIM as u32),
        ("COMMAND_OBS_DIM", observe::COMMAND_OBS_DIM as u32),
        ("ATTITUDE_OBS_DIM", observe::ATTITUDE_OBS_DIM as u32),
        ("FILTER_OBS_DIM", crate::env::filter::FILTER_OBS_DIM as u32),
        ("MAX_SPAWN_ATTEMPTS", crate::env::kernel::MAX_SPAWN_ATTEMPTS),
        ("FAMILY_FIXED", family::FIXED),
        ("FAMILY_SINUSOID", family::SINUSOID),
        ("FAMILY_RAMP", family::RAMP),
        ("THRUST_RATE_ABSOLUTE", thrust_rate_mapping::ABSOLUTE),
        (
            "THRUST_RATE_RELATIVE_ABOVE_HOVER",
            thrust_rate_mapping::RELATIVE_ABOVE_HOVER,
        ),
        ("PERIOD_DRAW_UNIFORM", period_draw::UNIFORM),
        ("PERIOD_DRAW_LOG_UNIFORM", period_draw::LOG_UNIFORM),
        ("FLAG_TERMINATED", flags::TERMINATED),
        ("FLAG_TRUNCATED", flags::TRUNCATED),
        ("FLAG_COLLISION", flags::COLLISION),
        ("FLAG_LOST", flags::LOST),
        ("STREAM_TRACKER_INIT", Stream::TrackerInit as u32),
        ("STREAM_DOMAIN", Stream::Domain as u32),
        ("STREAM_TARGET_STOP", Stream::TargetStop as u32),
        ("STREAM_TARGET_SHAPE", Stream::TargetShape as u32),
        ("STREAM_SPAWN", Stream::Spawn as u32),
        ("STREAM_OBS_NOISE", Stream::ObsNoise as u32),
        ("RNG_C0", crate::rng::C0),
        ("RNG_C1", crate::rng::C1),
        ("RNG_STREAM_SALT", crate::rng::STREAM_SALT),
        ("STAT_ALPHA", crate::gpu::sac::stat::ALPHA),
        ("MATMUL_TILE", crate::gpu::learner::MATMUL_TILE),
        ("MATMUL_BLOCK", crate::gpu::learner::MATMUL_BLOCK),
    ]
}

/// The f32 constants both the CPU and the WGSL learner use, with their Rust values.
pub fn shared_f32_constants() -> Vec<(&'static str, f32)> {
    use crate::sac::squash::{GUARD, LN_2PI_HALF};
    vec![
        ("SQUASH_LN_2PI_HALF", LN_2PI_HALF),
        ("SQUASH_GUARD", GUARD),
        ("LAYER_NORM_EPS", crate::nn::LAYER_NORM_EPS),
    ]
}

/// The text of `shaders/shared.wgsl`: the shared constants and struct declarations.
pub fn shared_declarations() -> String {
    use crate::env::{EnvState, EpisodeParams, SimParams, StepInfo};
    use crate::gpu::learner::{AdamParams, LayerParams, MatmulParams, ReplayParams, SquashParams};
    use crate::gpu::resident::ResidentParams;
    use crate::gpu::sac::SacParams;
    use crate::gpu::DispatchParams;
    let mut s = String::from(
        "// Generated from the Rust definitions by `mavtrack::wgsl::shared_declarations` (src/wgsl.rs):\n\
         // do not edit. `UPDATE_WGSL=1 cargo test --release --test integration gpu_layout::` rewrites it.\n\n",
    );
    for (name, value) in shared_constants() {
        let _ = writeln!(s, "const {name}: u32 = {value}u;");
    }
    for (name, value) in shared_f32_constants() {
        let _ = writeln!(s, "const {name}: f32 = {value:?};");
    }
    for decl in [
        SimParams::declaration(),
        EnvState::declaration(),
        EpisodeParams::declaration(),
        StepInfo::declaration(),
        DispatchParams::declaration(),
        MatmulParams::declaration(),
        LayerParams::declaration(),
        AdamParams::declaration(),
        SquashParams::declaration(),
        ReplayParams::declaration(),
        SacParams::declaration(),
        ResidentParams::declaration(),
    ] {
        s.push('\n');
        s.push_str(&decl);
    }
    s
}
