//! One source for what Rust and WGSL share: `shaders/shared.wgsl` is exactly what the
//! generator writes from the Rust definitions (`mavtrack::wgsl`), and every shared struct has
//! the same size and field offsets in Rust and in the WGSL the kernel is compiled from (naga's
//! layouter on the whole kernel source). `UPDATE_WGSL=1` rewrites the checked-in file.

use mavtrack::env::{EnvState, EpisodeParams, SimParams, StepInfo};
use mavtrack::gpu::learner::{AdamParams, LayerParams, MatmulParams, ReplayParams, SquashParams};
use mavtrack::gpu::DispatchParams;
use mavtrack::wgsl::WgslStruct;
use std::mem::size_of;

fn wgsl_layout(module: &naga::Module, name: &str) -> (u32, Vec<(String, u32)>) {
    let mut layouter = naga::proc::Layouter::default();
    layouter.update(module.to_ctx()).expect("layout");
    for (_, ty) in module.types.iter() {
        if ty.name.as_deref() == Some(name) {
            if let naga::TypeInner::Struct { members, span } = &ty.inner {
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
    panic!("struct {name} not in the kernel source");
}

fn check<T: WgslStruct>(module: &naga::Module) {
    let (span, members) = wgsl_layout(module, T::NAME);
    assert_eq!(
        span as usize,
        size_of::<T>(),
        "{}: WGSL size {span} vs Rust {}",
        T::NAME,
        size_of::<T>()
    );
    let rust: Vec<(String, u32)> = T::fields()
        .into_iter()
        .map(|(n, _, off)| (n.to_string(), off as u32))
        .collect();
    assert_eq!(
        members,
        rust,
        "{}: field names and offsets must match",
        T::NAME
    );
}

#[test]
fn the_checked_in_shared_wgsl_is_the_generators_output() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders/shared.wgsl");
    let want = mavtrack::wgsl::shared_declarations();
    if std::env::var_os("UPDATE_WGSL").is_some() {
        std::fs::write(&path, &want).unwrap();
    }
    let have = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        have == want,
        "shaders/shared.wgsl is stale: run `UPDATE_WGSL=1 cargo test --release --test integration gpu_layout::`\n--- generated ---\n{want}"
    );
    assert!(
        mavtrack::gpu::ENV_WGSL.starts_with(&want),
        "the kernel is compiled with the shared declarations first"
    );
}

#[test]
fn shared_structs_have_identical_layouts() {
    let module = naga::front::wgsl::parse_str(mavtrack::gpu::ENV_WGSL).expect("the kernel parses");
    check::<SimParams>(&module);
    check::<EnvState>(&module);
    check::<EpisodeParams>(&module);
    check::<StepInfo>(&module);
    check::<DispatchParams>(&module);
    // Uniform buffers need a multiple of 16 bytes.
    assert_eq!(size_of::<SimParams>() % 16, 0);
    assert_eq!(size_of::<DispatchParams>() % 16, 0);
}

/// The learner kernels are compiled with the same shared declarations, and their parameter
/// structs have the Rust layouts in the kernels that use them.
#[test]
fn learner_kernels_share_the_declarations_and_layouts() {
    use mavtrack::gpu::learner::{ADAM_WGSL, MATMUL_WGSL, MLP_WGSL, REPLAY_WGSL, SQUASH_WGSL};
    use mavtrack::gpu::resident::{ResidentParams, RESIDENT_WGSL};
    use mavtrack::gpu::sac::{SacParams, SAC_WGSL};
    let shared = mavtrack::wgsl::shared_declarations();
    for src in [
        MATMUL_WGSL,
        MLP_WGSL,
        ADAM_WGSL,
        SQUASH_WGSL,
        REPLAY_WGSL,
        SAC_WGSL,
        RESIDENT_WGSL,
    ] {
        assert!(src.starts_with(&shared));
    }
    let parse = |s: &str| naga::front::wgsl::parse_str(s).expect("the kernel parses");
    check::<MatmulParams>(&parse(MATMUL_WGSL));
    check::<LayerParams>(&parse(MLP_WGSL));
    check::<AdamParams>(&parse(ADAM_WGSL));
    check::<SquashParams>(&parse(SQUASH_WGSL));
    check::<ReplayParams>(&parse(REPLAY_WGSL));
    check::<SacParams>(&parse(SAC_WGSL));
    check::<ResidentParams>(&parse(RESIDENT_WGSL));
    for size in [
        size_of::<ResidentParams>(),
        size_of::<SacParams>(),
        size_of::<ReplayParams>(),
        size_of::<SquashParams>(),
        size_of::<MatmulParams>(),
        size_of::<LayerParams>(),
        size_of::<AdamParams>(),
    ] {
        assert_eq!(
            size % 16,
            0,
            "a uniform buffer needs a multiple of 16 bytes"
        );
    }
}
