"""Offline evaluation on recorded shards: action error, token accuracy and the goal-swap score.

The policies are trained on the goal-use shards of tests/policy/goal_use.py (the same first frame,
two goals, opposite actions) and evaluated on held-out scenes written as shards.
"""

import json
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import torch
from policy.goal_use import (
    GoalUseScene,
    goal_use_sample,
    shared_goal_use_policies,
    write_goal_use_shards,
)

from sketchify.cli import main
from sketchify.eval.errors import EvalError
from sketchify.eval.offline import derangement, evaluate_offline
from sketchify.policy.checkpoint import load_policy_checkpoint, save_policy
from sketchify.policy.network import PolicyNetwork
from sketchify.shards import ShardSample, shard_name, write_manifest, write_shard

from .conftest import save_tiny_checkpoint

SCHEMA = Path(__file__).parents[2] / "sketchify" / "schemas" / "eval-metrics.schema.json"
HELD_OUT = range(1000, 1012)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    policies = shared_goal_use_policies(tmp_path_factory)  # shared with tests/policy/test_goal_use
    root = tmp_path_factory.mktemp("offline")
    ckpt = load_policy_checkpoint(policies["follows"])
    torch.manual_seed(1)
    untrained = root / "untrained.safetensors"
    save_policy(untrained, PolicyNetwork(ckpt.policy_config), ckpt.policy_config, ckpt.action_tokenizer,
                {"note": "untrained"}, 0)
    return {**policies, "untrained": untrained,
            "held_out": write_goal_use_shards(root / "held-out", HELD_OUT, per_shard=8),
            # The blind control trained on one blank goal and is shown it: all goals alike, so a
            # swap changes nothing for a policy that has no other way to the goal.
            "held_out_blank": write_goal_use_shards(root / "held-out-blank", HELD_OUT, constant_goal=True,
                                                    per_shard=8),
            "small": write_goal_use_shards(root / "small", range(3000, 3003))}


@pytest.fixture(scope="module")
def evaluated(trained):
    shards = {"follows": "held_out", "blind": "held_out_blank", "untrained": "held_out"}
    return {name: evaluate_offline(trained[name], [trained[shards[name]]], seed=0) for name in shards}


def _all(metrics):
    (row,) = [r for r in metrics["summary"] if r["goal_style"] == "all"]
    return row


def test_goal_swap_score_separates_a_goal_following_policy_from_a_goal_blind_one(evaluated):
    follows, blind = evaluated["follows"], evaluated["blind"]
    jsonschema.validate(follows, json.loads(SCHEMA.read_text()))
    assert follows["suite"] == "offline" and follows["policy"]["kind"] == "checkpoint"
    assert len(follows["episodes"]) == 2 * len(HELD_OUT)
    ep = follows["episodes"][0]
    assert set(ep["action_mae"]) == {"x", "y", "gripper", "mode"} and ep["goal_swap_with"] != ep["scenario"]
    a, b = _all(follows), _all(blind)
    # About half the swaps give the other target: a goal-following policy turns round on them.
    assert a["goal_swap_score_mean"] > 0.3 and a["goal_swap_token_change_mean"] > 0.1
    assert a["goal_swap_score_ci95"][0] > b["goal_swap_score_ci95"][1], (a, b)
    # Swapping one blank goal for another changes nothing: a policy given no goal information
    # scores exactly 0, whatever its actions.
    assert b["goal_swap_score_mean"] == 0.0 and b["goal_swap_token_change_mean"] == 0.0


def test_trained_policy_has_lower_action_error_than_an_untrained_one(evaluated):
    follows, untrained = _all(evaluated["follows"]), _all(evaluated["untrained"])
    assert follows["action_nmae_ci95"][1] < untrained["action_nmae_ci95"][0]
    assert follows["action_mae_mean"]["x"] < 0.5 * untrained["action_mae_mean"]["x"]
    assert follows["token_accuracy_mean"] > untrained["token_accuracy_mean"] + 0.2


def test_same_inputs_give_the_same_bytes_and_the_cli_writes_them(trained, tmp_path):
    args = (trained["follows"], [trained["small"]])
    first = json.dumps(evaluate_offline(*args, seed=3), indent=1)
    assert first == json.dumps(evaluate_offline(*args, seed=3), indent=1)
    assert len(evaluate_offline(*args, seed=3, max_episodes=2)["episodes"]) == 2
    out = tmp_path / "e"
    code = main(["eval", "--policy", str(trained["follows"]), "--shards", str(trained["small"]),
                 "--seed", "3", "--out", str(out)])
    assert code == 0
    assert json.loads((out / "metrics.json").read_text()) == json.loads(first)


def test_derangement_never_keeps_an_episodes_own_goal():
    for n in range(2, 12):
        other = derangement(n, seed=n)
        assert sorted(other) == list(range(n)) and all(other[i] != i for i in range(n))
    assert derangement(1, 0) is None
    assert derangement(7, 5) == derangement(7, 5) and derangement(7, 5) != derangement(7, 6)


def _write(out: Path, samples: list[ShardSample]) -> Path:
    out.mkdir(parents=True)
    info = write_shard(out / shard_name(0), samples)
    write_manifest(out, {
        "version": 1, "tool": "tests/eval", "seed": 0, "inputs": [], "complete": True,
        "config": {"pipeline": {}, "seed": 0, "episodes_per_shard": len(samples), "precision": "fp32"},
        "translator": {"path": None, "sha256": None}, "planned_shards": 1,
        "shards": [{**info.to_dict(), "recordings": [], "failures": []}],
    })
    return out


def test_a_frame_that_does_not_decode_fails_its_episode_only(trained, tmp_path, capsys):
    good = [goal_use_sample(GoalUseScene.sample(s), "left") for s in (2000, 2001)]
    bad = goal_use_sample(GoalUseScene.sample(2002), "right")
    obs = list(bad.obs)
    obs[2] = ("jpg", b"not a jpeg")
    bad = ShardSample(key=bad.key, meta=bad.meta, goal=bad.goal, sketch=bad.sketch, actions=bad.actions,
                      timestamps=bad.timestamps, obs=tuple(obs))
    shards = _write(tmp_path / "s", [good[0], bad, good[1]])
    metrics = evaluate_offline(trained["follows"], [shards])
    errors = [e["error"] for e in metrics["episodes"]]
    assert errors[0] is None and errors[2] is None
    assert errors[1].startswith(f"{shards / shard_name(0)}: {bad.key}: ") and "\n" not in errors[1]
    assert _all(metrics)["n"] == 3 and _all(metrics)["errors"] == 1
    assert np.isfinite(_all(metrics)["token_accuracy_mean"])
    code = main(["eval", "--policy", str(trained["follows"]), "--shards", str(shards),
                 "--out", str(tmp_path / "e")])
    assert code == 3  # finished, but one episode failed
    capsys.readouterr()


def test_bad_inputs_are_one_line_errors(trained, tmp_path, capsys):
    with pytest.raises(EvalError, match="no such shard directory"):
        evaluate_offline(trained["follows"], [tmp_path / "nope"])
    sim_policy = save_tiny_checkpoint(  # an 11-dim simulator policy
        tmp_path / "sim.safetensors", "sketch"
    )
    with pytest.raises(EvalError, match=r"shard-000000.tar: sample .* the policy acts in \('x', 'y', 'z'"):
        evaluate_offline(sim_policy, [trained["held_out"]])
    (tmp_path / "junk.safetensors").write_bytes(b"junk")
    code = main(["eval", "--policy", str(tmp_path / "junk.safetensors"), "--shards",
                 str(trained["held_out"]), "--out", str(tmp_path / "e")])
    errors = [line for line in capsys.readouterr().err.splitlines() if "error:" in line]
    assert code == 1 and len(errors) == 1 and "junk.safetensors: not a readable" in errors[0]
