"""Each skill's scripted expert succeeds on seeded scenes (few seeds here; benchmarks/RESULTS.md's
`sketchify sim experts --episodes 20` is the full >= 90% measurement)."""

import pytest

pytest.importorskip("pybullet")

import numpy as np

from sketchify.sim.scene import TASKS, build_world, sample_scene
from sketchify.sim.skills import ACTION_NAMES, HOME_DOWN, HOME_FORWARD, rollout

SEEDS = range(3)


@pytest.mark.parametrize("task", TASKS)
def test_expert_succeeds_on_seeded_scenes(task):
    wins = 0
    for seed in SEEDS:
        scene = sample_scene(task, seed)
        world = build_world(scene, image_size=32)
        actions = []
        try:
            ref_start = world.object_pose(world.objects[scene.reference])[0] if scene.reference is not None else None
            ok = rollout(scene, world, lambda t, a, seen=actions: seen.append(a))
            # The arm ends withdrawn so the goal frame shows the scene.
            home = HOME_FORWARD if scene.ee_forward else HOME_DOWN
            assert np.linalg.norm(world.ee_pose()[0] - home) < 0.05
            if ref_start is not None:  # the hand sets the object down without shoving the reference
                moved = world.object_pose(world.objects[scene.reference])[0] - ref_start
                assert np.linalg.norm(moved[:2]) < 0.01
        finally:
            world.close()
        wins += ok
        assert actions[-1].shape == (len(ACTION_NAMES),)
        assert all(a[10] == 0.0 for a in actions[:-1])
        if ok:  # mode is 1 on the terminating step only
            assert actions[-1][10] == 1.0
        assert all(abs(a[7:10]).sum() == 0 for a in actions)  # the base never moves
    assert wins == len(SEEDS), f"{task}: {wins}/{len(SEEDS)}"


def test_scene_sampler_is_seeded_and_bounded():
    a = sample_scene("move_near", 3, distractors=5)
    b = sample_scene("move_near", 3, distractors=5)
    assert a == b
    assert len(a.placements) == 2 + 5
    assert a.instruction.startswith("move the ") and " near the " in a.instruction
    assert sample_scene("move_near", 4) != a
    amb = sample_scene("pick_from_drawer", 1, ambiguous=True)
    named = amb.placements[amb.target].name
    assert sum(p.name == named for p in amb.placements) >= 2


def test_experts_command_reports_rates(capsys):
    from sketchify.cli import main

    code = main(["sim", "experts", "--tasks", "close_drawer", "--episodes", "1", "--no-render"])
    out = capsys.readouterr().out
    assert code == 0 and "close_drawer" in out and "1/1" in out and "100%" in out


def test_move_near_is_not_done_by_carrying_the_reference():
    import pybullet as p

    from sketchify.sim.skills import success

    scene = sample_scene("move_near", 3)
    world = build_world(scene, image_size=32)
    try:
        target, ref = world.objects[scene.target], world.objects[scene.reference]

        def put(obj, beside):
            x, y, _ = world.object_pose(beside)[0]
            orn = world.object_pose(obj)[1]
            p.resetBasePositionAndOrientation(obj.uid, (x + 0.06, y, world.object_pose(obj)[0][2]),
                                              orn.tolist(), physicsClientId=world.client)

        assert not success(scene, world)
        put(ref, target)  # the reference carried to the target: near, but not what was asked
        assert not success(scene, world)
        start = scene.placements[scene.reference]
        p.resetBasePositionAndOrientation(ref.uid, (start.x, start.y, world.object_pose(ref)[0][2]),
                                          world.object_pose(ref)[1].tolist(), physicsClientId=world.client)
        put(target, ref)
        assert success(scene, world)
    finally:
        world.close()


def test_move_near_approach_descends_while_it_closes_in():
    """The approach funnel: the hand is sent below carry height while still several cm off the
    object, instead of stopping above it and dropping (a switch a policy cannot see from the
    camera to the cm). The old plan's first waypoint held the hand at carry height until it was
    within 2 cm."""
    from sketchify.sim.skills import CARRY_Z

    scene = sample_scene("move_near", 1)
    world = build_world(scene, image_size=32)
    rows = []

    def seen(t, action):
        ee = world.ee_pose()[0]
        obj = world.object_pose(world.objects[scene.target])[0]
        rows.append((float(np.hypot(*(ee[:2] - obj[:2]))), float(ee[2]), float(action[2]), float(action[6])))

    try:
        assert rollout(scene, world, seen)
    finally:
        world.close()
    grasp = next(i for i, r in enumerate(rows) if r[3] > 0)
    approach = rows[:grasp]
    assert any(away > 0.02 and z + dz < CARRY_Z - 0.005 for away, z, dz, _ in approach)
    assert all(dz <= 1e-6 for _, _, dz, _ in approach)  # never back up on the way in

def _with_gap(scene, world, gap: float) -> bool:
    """Success with the target set down ``gap`` from the reference's footprint (along x)."""
    import pybullet as p

    from sketchify.sim.scene import contact_distance
    from sketchify.sim.skills import success

    target, ref = world.objects[scene.target], world.objects[scene.reference]
    x, y, _ = world.object_pose(ref)[0]
    pos, orn = world.object_pose(target)
    p.resetBasePositionAndOrientation(target.uid, (x + contact_distance(target.item, ref.item) + gap, y, pos[2]),
                                      orn.tolist(), physicsClientId=world.client)
    return success(scene, world)


def test_move_near_counts_the_gap_between_footprints_not_a_fixed_radius():
    """Near is the same 3 cm of gap for large and small objects (a fixed 8 cm between centres left
    two large objects about 1 cm beyond where the expert sets them down)."""
    from sketchify.sim.scene import contact_distance
    from sketchify.sim.skills import NEAR_GAP_M

    sizes = set()
    for seed in range(12):
        scene = sample_scene("move_near", seed)
        world = build_world(scene, image_size=32)
        try:
            sizes.add(round(contact_distance(world.objects[scene.target].item,
                                             world.objects[scene.reference].item), 3))
            assert _with_gap(scene, world, NEAR_GAP_M - 0.005), scene.instruction
            assert not _with_gap(scene, world, NEAR_GAP_M + 0.005), scene.instruction
        finally:
            world.close()
    assert max(sizes) - min(sizes) > 0.005  # pairs of different sizes were checked
