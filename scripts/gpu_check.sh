#!/usr/bin/env bash
# The device checks of a session that is lent a GPU (docs/BENCHMARKS.md, issue "GPU-resident
# training"), as one script: the adapter, environment steps per second up to 524288
# environments, whole SAC updates at the default and the paper's network sizes over large
# batches, end-to-end `train` throughput of the resident loop, and one training run of
# configs/gpu.toml with its test-grid evaluation. Every output goes to $OUT (or ./gpu-check).
#
# It needs the release binary built on this machine (`cargo build --release`), carried as
# target/release/mavtrack; on a machine without the Vulkan loader, the loaders carried and
# unpacked first (see the device library's README). `--smoke` runs every step at sizes a CPU
# adapter (lavapipe) finishes in a few minutes, to check the script itself.
set -uo pipefail
cd "$(dirname "$0")/.."
out="${OUT:-gpu-check}"
mkdir -p "$out"
bin=target/release/mavtrack
smoke=false
[[ "${1:-}" == "--smoke" ]] && smoke=true

if $smoke; then
    env_sizes=1024,16384
    update_batches=64
    train_envs=256
    train_batches=256
    train_updates=4
    gpu_budget=8
    seconds=1
else
    env_sizes=4096,65536,262144,524288
    update_batches=256,4096,32768
    train_envs=1024,4096,16384
    train_batches=8192,32768
    train_updates=200
    gpu_budget=20000
    seconds=2
fi
# The smoke run's recipe: a replay ring within lavapipe's 128 MiB bindings, small batches.
gpu_config=configs/gpu.toml
if $smoke; then
    sed -e 's/^buffer_size = 1000000 /buffer_size = 200000  /' \
        -e 's/^batch_size = 8192 /batch_size = 256  /' -e 's/^smooth_rows = 1024 /smooth_rows = 64   /' \
        -e 's/^num_envs = 4096 /num_envs = 256  /' -e 's/^warmup_steps = 65536 /warmup_steps = 1024  /' \
        -e 's/^eval_every_updates = 1000 /eval_every_updates = 4    /' \
        -e 's/^select_every_updates = 1000 /select_every_updates = 4    /' \
        configs/gpu.toml >"$out/gpu_smoke.toml"
    gpu_config="$out/gpu_smoke.toml"
fi

step() {
    echo "== $*" | tee -a "$out/summary.log"
    local t0=$SECONDS
    "$@" 2>&1 | tee -a "$out/summary.log"
    echo "== $(($SECONDS - t0)) s" | tee -a "$out/summary.log"
}

step "$bin" info
step "$bin" bench env --sizes "$env_sizes" --seconds "$seconds"
step "$bin" bench update --batches "$update_batches" --per-submit 16 --seconds "$seconds"
step "$bin" bench update --config configs/paper.toml --batches "$update_batches" --per-submit 16 --seconds "$seconds"
step "$bin" bench train --config "$gpu_config" --envs "$train_envs" --batches "$train_batches" \
    --updates "$train_updates" --backends wgpu --learners device
rm -rf "$out/run"
step "$bin" train --config "$gpu_config" --budget-updates "$gpu_budget" --out "$out/run" --quiet
step "$bin" eval --policy "$out/run/policy.safetensors" --out "$out/grid" --quiet
cp "$out/run/metrics.csv" "$out/metrics.csv" 2>/dev/null
cp "$out/grid/table.md" "$out/table2.md" 2>/dev/null
rm -rf "$out/run/ckpt"
