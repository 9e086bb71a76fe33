//! `cargo bench --bench policy_latency`: microseconds per action, one observation at a time on
//! one core, for the Rust policy (`Policy::act`), the C99 export (compiled with the system C
//! compiler, called through FFI) and the ONNX export (run by tract), at the shipped network
//! size and the paper's 3 x 256. Prints the table of docs/BENCHMARKS.md.

use mavtrack::export::c::Native;
use mavtrack::sac::policy::Policy;
use std::hint::black_box;
use std::path::Path;
use std::time::Instant;
use tract_onnx::prelude::*;

/// Median over 7 blocks of the microseconds per call of `f`, each block `calls` calls.
fn micros_per_call(calls: usize, mut f: impl FnMut(usize)) -> f64 {
    for i in 0..calls {
        f(i); // warm-up
    }
    let mut blocks: Vec<f64> = (0..7)
        .map(|_| {
            let t = Instant::now();
            for i in 0..calls {
                f(i);
            }
            t.elapsed().as_secs_f64() * 1e6 / calls as f64
        })
        .collect();
    blocks.sort_by(f64::total_cmp);
    blocks[3]
}

fn main() -> anyhow::Result<()> {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let dir = std::env::temp_dir().join(format!("mavtrack-latency-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    println!(
        "| policy | actor | Rust `Policy::act` (us) | C99 export (us) | ONNX via tract (us) |"
    );
    println!("|---|---|---:|---:|---:|");
    for file in ["policies/default.safetensors", "policies/paper.safetensors"] {
        let mut policy = Policy::load(Path::new(file))?;
        let d = policy.actor.input_dim();
        // 64 observations of errors up to ~0.5 m, cycled through.
        let obs: Vec<f32> = (0..64 * d)
            .map(|i| 0.5 * ((i as f32 * 0.37).sin()))
            .collect();
        let row = |i: usize| &obs[(i % 64) * d..(i % 64 + 1) * d];
        let mut a = [0.0f32; 4];
        let rust = pool.install(|| {
            micros_per_call(20_000, |i| {
                policy.act(black_box(row(i)), &mut a);
                black_box(&a);
            })
        });
        let native = Native::compile(&policy, &dir.join(policy.actor.sizes.len().to_string()))?;
        let c = micros_per_call(20_000, |i| {
            native.act(black_box(row(i)), &mut a);
            black_box(&a);
        });
        let onnx_path = dir.join("policy.onnx");
        mavtrack::export::onnx::export_onnx(&policy, &onnx_path)?;
        let model = tract_onnx::onnx()
            .model_for_path(&onnx_path)?
            .with_input_fact(0, f32::fact([1, d]).into())?
            .into_optimized()?
            .into_runnable()?;
        let inputs: Vec<Tensor> = (0..64)
            .map(|i| Tensor::from_shape(&[1, d], row(i)))
            .collect::<TractResult<_>>()?;
        let onnx = pool.install(|| {
            micros_per_call(5_000, |i| {
                let out = model.run(tvec!(inputs[i % 64].clone().into())).unwrap();
                black_box(&out);
            })
        });
        println!(
            "| {file} | {:?} | {rust:.1} | {c:.1} | {onnx:.1} |",
            policy.actor.sizes
        );
    }
    Ok(())
}
