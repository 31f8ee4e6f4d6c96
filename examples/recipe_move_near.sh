#!/usr/bin/env bash
# The loop that closes: simulator demonstrations -> relabel -> train-policy -> eval, for one skill
# (move_near), on 2 CPU cores in under 30 minutes. Usage: examples/recipe_move_near.sh OUT
#
# Choices (README "Closing the loop" has the figures):
#   - DART noise in the demonstrations (--noise 0.01): the executed moves are perturbed, the
#     recorded labels stay the expert's, so the policy sees how to get back on track;
#   - 96 px camera frames; the `sim` preset: the tiny RT-1 at 64 px looking at the workspace's
#     part of the fixed camera's image (view 0.2,0.2,0.75), coordinate channels, a 2-frame
#     history, action chunks of 4 with ACT's temporal ensemble at inference (the CPU's budget);
#   - the relabel goal mix as shipped (line, colour, Sobel, raw image), so eval's sketches and
#     goal images are both in the training distribution.
# Every knob can be overridden from the environment (EPISODES=..., STEPS=..., WORKERS=...).
set -euo pipefail
out="${1:?usage: $0 OUT}"
here="$(cd "$(dirname "$0")/.." && pwd)"
episodes="${EPISODES:-200}"
steps="${STEPS:-2000}"
workers="${WORKERS:-2}"
eval_episodes="${EVAL_EPISODES:-20}"
mkdir -p "$out"
start=$SECONDS
stage() { echo "== $1 ($(( SECONDS - start )) s so far)" >&2; }

stage "1/4 sim record: $episodes move_near demonstrations"
sketchify sim record --task move_near --episodes "$episodes" --seed 0 --image-size 96 \
    --noise 0.01 --workers "$workers" --format mcap --out "$out/demos"

stage "2/4 relabel"
sketchify relabel "$out/demos" "$out/shards" --pipeline "$here/pipelines/sim.toml" \
    --workers "$workers" --seed 0 --overwrite

stage "3/4 train-policy: the sim preset (tiny RT-1), $steps steps"
sketchify train-policy --shards "$out/shards" --out "$out/policy" --preset sim \
    --batch-size 32 --lr 2e-3 --steps "$steps" --checkpoint-every 500 --seed 0

stage "4/4 eval: $eval_episodes held-out move_near scenes, policy and baselines"
code=0
sketchify eval --policy "$out/policy/policy.safetensors" --suite h1 --skills move_near \
    --episodes "$eval_episodes" --image-size 96 --workers "$workers" --seed 0 --out "$out/eval" || code=$?
stage "done: policy at $out/policy/policy.safetensors, report at $out/eval/report.md"
exit "$code"
