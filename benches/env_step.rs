//! `cargo bench`: the environment throughput table, CPU reference and every wgpu adapter
//! (the same as `mavtrack bench env`).

fn main() -> anyhow::Result<()> {
    let config = mavtrack::config::Config::default();
    mavtrack::bench::run_env_bench(
        &config,
        &[1, 1024, 16384, 262144],
        std::time::Duration::from_secs(2),
        100,
        true,
        true,
    )?;
    Ok(())
}
