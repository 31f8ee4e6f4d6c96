#!/usr/bin/env bash
# The loop that closes: simulator demonstrations -> relabel -> train-policy -> eval, for one skill
# (move_near), on 2 CPU cores in under 30 minutes. Usage: examples/recipe_move_near.sh OUT
#
# Choices (docs/experiments/recipe_move_near.md has the figures):
#   - 500 demonstrations at 128 px with DART noise (--noise 0.01: the executed moves are
#     perturbed, the recorded labels stay the expert's); 40% with the hand starting anywhere
#     over the counter (--wide-start 0.4), so the way in is shown from where a policy drifts to,
#     and 20% recorded from the carry on (--carry-start 0.2: grasped and lifted unrecorded, moved
#     aside, then carried to the spot and set down), more ways to the spot for as many frames as
#     ~12% more full episodes;
#   - pipelines/sim-recipe.toml: goals mostly T's line sketch (what eval feeds a sketch policy),
#     with Sobel edges and the raw image, and no geometric distortion of the goal;
#   - the `sim` preset: the tiny RT-1 with coordinate channels and action chunks of 4 with ACT's
#     temporal ensemble; here with one frame of history (--history 1: the joint state already
#     says where the hand is and how it moves, and a step costs half as much, so the same
#     minutes buy 7000 steps instead of 4000), at 80 px looking only at the square of the
#     fixed camera's image where move_near's objects stand (--view 0.28,0.33,0.62: an object is
#     then ~5 px across, not 3-4), with 16 spatial-softmax keypoints of the 1/8-scale features
#     as one more token (--keypoints 16: where the hand and the object are, to a fraction of
#     the 3 x 3 map RT-1's tokens pool); plus the robot's joint state (--state: where the hand is,
#     also when it leaves the view), no random crop (--crop-scale 1: with a fixed camera a pixel
#     is then a place on the counter), and a shuffle buffer that holds every step (batches mix
#     the whole data set, not ~10 episodes);
#   - one single-threaded training process per core (torchrun, gloo), 32 windows a step, in fp32
#     (--precision fp32: on AMX CPUs `auto` would pick bf16 autocast, which for a network this
#     small is 1.5x slower per step there, and fp32 gives the same numbers on every CPU).
# Every knob can be overridden from the environment (EPISODES=..., STEPS=..., WORKERS=...,
# WIDE_START=..., NEAR_START=..., CARRY_START=...).
set -euo pipefail
out="${1:?usage: $0 OUT}"
here="$(cd "$(dirname "$0")/.." && pwd)"
episodes="${EPISODES:-500}"
steps="${STEPS:-7000}"
workers="${WORKERS:-2}"
wide="${WIDE_START:-0.4}"
near="${NEAR_START:-0}"
carry="${CARRY_START:-0.2}"
eval_episodes="${EVAL_EPISODES:-40}"
mkdir -p "$out"
start=$SECONDS
stage() { echo "== $1 ($(( SECONDS - start )) s so far)" >&2; }

stage "1/4 sim record: $episodes move_near demonstrations"
sketchify sim record --task move_near --episodes "$episodes" --seed 0 --image-size 128 \
    --noise 0.01 --wide-start "$wide" --near-start "$near" --carry-start "$carry" --workers "$workers" --format mcap --out "$out/demos"

stage "2/4 relabel"
sketchify relabel "$out/demos" "$out/shards" --pipeline "$here/pipelines/sim-recipe.toml" \
    --workers "$workers" --seed 0 --overwrite

stage "3/4 train-policy: the sim preset (tiny RT-1), $steps steps on $workers data-parallel CPU ranks"
# A network this small gains little from a second thread and a lot from a second process
# (about 1.5x the samples per second on 2 cores).
OMP_NUM_THREADS=1 torchrun --standalone --nproc-per-node "$workers" -m sketchify train-policy \
    --shards "$out/shards" --out "$out/policy" --preset sim --history 1 --state --crop-scale 1.0 \
    --image-size 80 --view 0.28,0.33,0.62 --keypoints 16 --precision fp32 \
    --batch-size $(( 32 / workers )) --lr 2e-3 --shuffle-buffer 50000 --steps "$steps" \
    --ema 0.999 --shift-px 2 --checkpoint-every 500 --seed 0

stage "4/4 eval: $eval_episodes held-out move_near scenes, policy and baselines"
code=0
sketchify eval --policy "$out/policy/policy.safetensors" --suite h1 --skills move_near \
    --episodes "$eval_episodes" --workers "$workers" --seed 0 --out "$out/eval" || code=$?
stage "done: policy at $out/policy/policy.safetensors, report at $out/eval/report.md"
exit "$code"
