// rng.wgsl: the counter-based hash of src/rng.rs, shared by the environment and the learner
// kernels (compiled after shared.wgsl, which holds its constants). No bindings.

fn pcg4d(v_in: vec4<u32>) -> vec4<u32> {
    var v = v_in * 1664525u + 1013904223u;
    v.x += v.y * v.w;
    v.y += v.z * v.x;
    v.z += v.x * v.y;
    v.w += v.y * v.z;
    v = v ^ (v >> vec4<u32>(16u));
    v.x += v.y * v.w;
    v.y += v.z * v.x;
    v.z += v.x * v.y;
    v.w += v.y * v.z;
    return v;
}

fn unit_uniform(x: u32) -> f32 {
    return f32(x >> 8u) * (1.0 / 16777216.0);
}
