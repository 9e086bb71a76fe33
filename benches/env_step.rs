//! `cargo bench`: the CPU reference environment throughput table (same as
//! `mavtrack bench env`).

fn main() -> anyhow::Result<()> {
    let config = mavtrack::config::Config::default();
    mavtrack::bench::run_env_bench(&config, &[1, 1024, 16384], std::time::Duration::from_secs(2), true)?;
    Ok(())
}
