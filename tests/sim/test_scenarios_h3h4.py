"""The H3 / H4 scenario variants of move_near: distractors added after the goal was made, spatial
words, and the rainbow. Each is made by the scripted expert and reset exactly by make_world."""

import math
import re

import numpy as np
import pybullet as p
import pytest

from sketchify.sim.catalogue import BY_NAME
from sketchify.sim.errors import SimError
from sketchify.sim.scenarios import (
    DISTRACTORS,
    MOVE_NEAR_VARIANTS,
    make_scenario,
    make_world,
    reset_world,
)
from sketchify.sim.skills import rollout, success
from sketchify.sim.world import CAMERA_EYE

SIZE = 32
STYLES = ("clean",)


def _make(variant, seed=0):
    return make_scenario("move_near", variant, seed, SIZE, STYLES)


def _solve(sc):
    """Replay the expert from the scenario's start state: (solved, not solved before)."""
    world = make_world(sc)
    try:
        assert len(world.objects) == len(sc.scene.placements)
        before = success(sc.scene, world)
        return rollout(sc.scene, world), before
    finally:
        world.close()


@pytest.fixture(scope="module")
def after():
    return _make("distractors_after")


def test_distractors_after_are_in_the_start_state_and_not_in_the_goal(after):
    plain = _make("plain")
    assert after.scene_seed == plain.scene_seed  # the same draw: the same task objects
    extra = after.scene.placements[2:]
    assert DISTRACTORS[0] <= len(extra) <= DISTRACTORS[1] and after.scene.distractors == len(extra)
    assert after.scene.placements[:2] == plain.scene.placements[:2]
    assert len(after.initial.objects) == len(after.goal.objects) == len(after.scene.placements)
    # The goal was made without them: the same goal image and goal poses as the plain scenario.
    assert np.array_equal(after.goal_image, plain.goal_image)
    assert after.goal.objects[:2] == plain.goal.objects
    # In the goal state the distractors stand where they start, clear of the goal spots.
    assert after.goal.objects[2:] == after.initial.objects[2:]
    names = {pl.name for pl in after.scene.placements[:2]}
    for pl in extra:
        assert pl.name not in names  # the instruction stays unambiguous
        for goal in plain.goal.objects:
            clearance = BY_NAME[pl.name].radius + BY_NAME[goal.name].radius
            assert math.hypot(pl.x - goal.position[0], pl.y - goal.position[1]) > clearance


def test_distractors_after_are_built_and_solved(after):
    solved, before = _solve(after)
    assert solved and not before


def _spatial_word(sc):
    m = re.fullmatch(r"move the (left|right|nearest|farthest) (.+) near the (.+)", sc.instruction)
    assert m, sc.instruction
    return m.group(1), m.group(2), m.group(3)


@pytest.mark.parametrize("seed", [0, 1])
def test_spatial_word_picks_the_target_as_the_camera_sees_it(seed):
    sc = _make("spatial", seed)
    word, named, reference = _spatial_word(sc)
    assert named == sc.target and reference == sc.scene.placements[sc.scene.reference].name
    same = [i for i, pl in enumerate(sc.scene.placements) if pl.name == named]
    assert len(same) >= 2 and sc.scene.target in same
    world = make_world(sc)
    try:
        pos = np.array([p.getBasePositionAndOrientation(world.objects[i].uid,
                                                        physicsClientId=world.client)[0] for i in same])
        u = world.project(pos)[:, 0]
    finally:
        world.close()
    dist = np.linalg.norm(pos - np.asarray(CAMERA_EYE), axis=1)
    pick = {"left": np.argmin(u), "right": np.argmax(u), "nearest": np.argmin(dist),
            "farthest": np.argmax(dist)}[word]
    assert same[int(pick)] == sc.scene.target
    assert sc.scene.meta["spatial"] == word


def test_rainbow_is_completed_by_the_expert_and_judged_on_the_slots():
    sc = _make("rainbow")
    assert sc.instruction == "complete the rainbow"
    meta = sc.scene.meta
    target = sc.scene.placements[sc.scene.target]
    gx, gy = meta["goal_xy"]
    assert math.hypot(target.x - gx, target.y - gy) > 0.14  # out of its place at the start
    goal_pos = next(o.position for o in sc.goal.objects if o.name == target.name)
    assert math.hypot(goal_pos[0] - gx, goal_pos[1] - gy) < meta["goal_tol"]
    world = make_world(sc)
    try:
        assert not success(sc.scene, world)
        assert rollout(sc.scene, world) and success(sc.scene, world)
        # Knock a row block out of its slot: the row is no longer complete.
        row_block = world.objects[meta["row"][0]]
        pos, orn = p.getBasePositionAndOrientation(row_block.uid, physicsClientId=world.client)
        p.resetBasePositionAndOrientation(row_block.uid, (pos[0] + 0.06, pos[1], pos[2]), orn,
                                          physicsClientId=world.client)
        assert not success(sc.scene, world)
        reset_world(world, sc)
        assert not success(sc.scene, world)
    finally:
        world.close()


def test_variant_names_are_checked():
    for variant in MOVE_NEAR_VARIANTS:
        with pytest.raises(SimError, match="made for move_near only"):
            make_scenario("knock_over", variant, 0, SIZE, STYLES)
    with pytest.raises(SimError, match="distractors_after, spatial, rainbow"):
        make_scenario("move_near", "rainbows", 0, SIZE, STYLES)
