#!/usr/bin/env bash
# The cuda backend, run for real on a machine with an NVIDIA GPU, in a few minutes: the build
# (unless PIXEL_PERFECT_BIN names one built with `--no-default-features --features cuda`),
# `bench`, and 2 minutes of PPO training on each gradient path and with the convolutional
# network (experiments/ppo-conv.toml), with the frames/s of each.
# Everything it measures goes to $OUT (default artifacts/cuda-check): nvidia-smi.txt,
# bench.json, bench.txt, the three runs and summary.txt.
#
#   scripts/cuda-check.sh                      # build here, then measure
#   PIXEL_PERFECT_BIN=path/to/pixel-perfect scripts/cuda-check.sh
#
# A machine with no network (or no Rust toolchain) takes a binary built elsewhere:
#   cargo build --release --no-default-features --features cuda
# builds without CUDA installed; the GPU's driver and CUDA's runtime are needed where it runs.
set -euo pipefail
cd "$(dirname "$0")/.."

out=${OUT:-artifacts/cuda-check}
minutes=${MINUTES:-2}
mkdir -p "$out"

if ! command -v nvidia-smi >/dev/null 2>&1 || ! nvidia-smi >"$out/nvidia-smi.txt" 2>&1; then
  echo "cuda-check: no NVIDIA GPU here (nvidia-smi is missing or found no device)" >&2
  exit 1
fi

bin=${PIXEL_PERFECT_BIN:-}
if [ -z "$bin" ]; then
  export CMAKE_POLICY_VERSION_MINIMUM=3.5
  cargo build --release --no-default-features --features cuda
  bin=target/release/pixel-perfect
fi
"$bin" --version

# Every figure of `bench` (on this backend: the update of a 1,000- and a 5,000-step episode on
# both gradient paths, training frames/s of each algorithm), as a table and as JSON.
"$bin" bench --seconds 3 | tee "$out/bench.txt"
"$bin" bench --seconds 3 --json >"$out/bench.json"

# PPO (experiments/ppo.toml) on the written gradient and on Burn's autodiff, on the GPU.
for gradient in written autodiff; do
  "$bin" train --from ppo --gradient "$gradient" --seed 0 --max-minutes "$minutes" \
    --out "$out/ppo-$gradient" --force
done
# The Atari papers' convolutional network on 84 x 84 pixels, which only autodiff trains.
"$bin" train --from ppo-conv --seed 0 --max-minutes "$minutes" --out "$out/ppo-conv" --force

{
  echo "$("$bin" --version), $(grep -o '"backend":"[^"]*"' "$out/bench.json")"
  head -n 12 "$out/nvidia-smi.txt"
  for run in ppo-written ppo-autodiff ppo-conv; do
    # Each update plays num_envs x rollout_steps steps of frameskip frames, whether or not an
    # episode ends in it (a short run of the convolutional network may finish none), so the
    # frames are counted from updates.csv (update: column 1, wall_clock_s: column 4).
    setting() { grep -o "\"$1\": *[0-9]*" "$out/$run/config.json" | grep -o '[0-9]*$'; }
    frames_per_update=$(($(setting num_envs) * $(setting rollout_steps) * $(setting frameskip)))
    tail -n +2 "$out/$run/updates.csv" | tail -n 1 | awk -F, -v r="$run" -v f="$frames_per_update" '
      $4 > 0 { printf "%s: %d updates, %d frames in %.0f s of training, %.0f frames/s\n",
                      r, $1, $1 * f, $4, $1 * f / $4 }
      END { if (NR == 0) printf "%s: no update finished\n", r }'
  done
} | tee "$out/summary.txt"
