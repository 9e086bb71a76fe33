//! Sizes fixed at compile time that the config's validation and both kernels obey (a leaf
//! module: `config` and `env` both import it, neither imports the other for it).

/// Past commands each environment keeps for the control delay: delays up to
/// `CMD_BUF_LEN * t_s` are representable. Generated into `shaders/shared.wgsl`.
pub const CMD_BUF_LEN: usize = 4;
/// Largest history length H the kernels support.
pub const MAX_HISTORY: u32 = 256;
