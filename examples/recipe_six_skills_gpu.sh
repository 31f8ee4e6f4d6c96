#!/usr/bin/env bash
# The six-skill loop on one CUDA GPU: demonstrations of every skill -> relabel (T on the GPU) ->
# the `small` RT-1 (128 px) -> eval H1 and H2. Usage: examples/recipe_six_skills_gpu.sh OUT
# Not yet run by us (no GPU was lent to the session that wrote it): the sizes are a starting point.
set -euo pipefail
out="${1:?usage: $0 OUT}"
here="$(cd "$(dirname "$0")/.." && pwd)"
episodes="${EPISODES:-1200}"   # 200 per skill
steps="${STEPS:-30000}"
workers="${WORKERS:-$(nproc)}"
sketchify sim record --task all --episodes "$episodes" --seed 0 --image-size 128 --noise 0.01 \
    --workers "$workers" --format mcap --out "$out/demos"
sketchify relabel "$out/demos" "$out/shards" --pipeline "$here/pipelines/sim.toml" \
    --workers "$workers" --seed 0 --overwrite
sketchify train-policy --shards "$out/shards" --out "$out/policy" --preset small --chunk 4 --keypoints 16 \
    --device cuda --steps "$steps" --checkpoint-every 2000 --seed 0
sketchify eval --policy "$out/policy/policy.safetensors" --suite h1,h2 --episodes 15 \
    --image-size 128 --workers "$workers" --seed 0 --out "$out/eval"
