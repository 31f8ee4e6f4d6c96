"""Evaluation scenarios: a seeded catalogue per skill of start state, goal state, goal image,
ground-truth sketches and instruction.

A Scenario is made by sampling a scene, building it, recording the settled start state, then
running the scripted expert from there: its final frame is the goal image (and its segmentation
gives the sketches), the state at that frame the goal state. Only scenes the expert solved are
kept, so every goal is reachable. Variants:

  plain        the task's objects only
  distractors  5-9 extra catalogue objects on the counter
  ambiguous    2-3 instances of the named object (the paper's "the orange" among oranges); the
               drawer skills name no object and have no ambiguous variant

and, for move_near only, the variants of the paper's H3 and H4:

  distractors_after  (H3) the goal is made on the plain scene, then 5-9 distractors are added to
                     the start state, clear of the objects, the expert's path and the goal spots:
                     the goal image and sketches show none of them
  spatial            (H4 T2) 2-3 instances of the named object; the instruction picks the target
                     by a spatial word, as seen from the camera ("move the left apple near the
                     blue can": left / right / nearest / farthest)
  rainbow            (H4 T3) a row of blocks ordered by colour with one taken out; "complete the
                     rainbow": put it back in its slot (success: every block near its slot)

Scenario seeds are mapped into their own range (EVAL_SEED_BASE and up), so scenarios never
repeat a scene that ``sketchify sim record`` makes for training from its small seeds. The same
(skill, variant, seed, image size, styles) always gives the same Scenario.

Use::

    for sc in scenarios("move_near", n=5, variant="ambiguous"):
        world = make_world(sc)            # the start state, exactly
        ...                               # run a policy toward sc.goal_image / sc.sketches
        goal_reached = success(sc.scene, world)
        reset_world(world, sc)            # back to the start state for another try
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field, replace
from types import MappingProxyType

import numpy as np

from sketchify.sim.catalogue import BY_NAME
from sketchify.sim.errors import SimError
from sketchify.sim.scene import (
    TASKS,
    Scene,
    add_distractors,
    build_world,
    sample_rainbow,
    sample_scene,
)
from sketchify.sim.world import ARM_JOINTS, CAMERA_EYE, DRAWERS, FINGER_JOINTS, World

VARIANTS = ("plain", "distractors", "ambiguous", "distractors_after", "spatial", "rainbow")
# Variants made for move_near only (H3 and H4): their goal and instruction are move_near's.
MOVE_NEAR_VARIANTS = ("distractors_after", "spatial", "rainbow")
SPATIAL_MARGIN_U = 0.05  # of the image width: the target must be this much further left / right
SPATIAL_MARGIN_M = 0.04  # m: ... or this much nearer / farther from the camera than the others
PATH_CLEAR_M = 0.07  # m: distractors_after keeps this far from the hand's path (below CLEAR_Z)
PATH_CLEAR_Z = 0.35
DISTRACTORS = (5, 9)  # inclusive range of extra objects in the "distractors" variant
EVAL_SEED_BASE = 1_000_000
ATTEMPTS = 8  # scene draws per scenario before giving up (the sampler or the expert may fail)
NAMED_SKILLS = ("move_near", "knock_over", "place_upright", "pick_from_drawer")


@dataclass(frozen=True)
class ObjectState:
    name: str  # catalogue item name
    instance: int  # several objects may share an item
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]  # quaternion x, y, z, w


@dataclass(frozen=True)
class SimState:
    """Everything needed to put a World holding the scenario's objects back into this state."""

    objects: tuple[ObjectState, ...]  # in the World's object order
    drawers: tuple[tuple[str, float], ...]  # drawer name -> opening (m)
    arm: tuple[float, ...]  # 7 arm + 2 finger joint positions
    end_effector: tuple[float, ...]  # x, y, z, qx, qy, qz, qw

    def to_json(self) -> dict:
        d = asdict(self)
        d["drawers"] = dict(self.drawers)
        return d


def _readonly(image: np.ndarray) -> np.ndarray:
    image = np.ascontiguousarray(image)
    image.setflags(write=False)
    return image


@dataclass(frozen=True)
class Scenario:
    """One evaluation episode: start here, reach the goal the image and sketches show."""

    id: str  # "<skill>-<variant>-<seed>"
    skill: str
    variant: str
    seed: int  # the scenario seed asked for
    scene_seed: int  # the sample_scene seed it was made from
    instruction: str
    scene: Scene
    initial: SimState
    goal: SimState
    image_size: int
    goal_image: np.ndarray = field(compare=False, repr=False)  # uint8 (H, W, 3) RGB, read-only
    # style -> uint8 (H, W) gray line sketch, or (H, W, 3) RGB for infilled styles; read-only
    sketches: Mapping[str, np.ndarray] = field(compare=False, repr=False)
    expert_steps: int = 0  # control steps the expert took, a yardstick for a policy's budget

    @property
    def target(self) -> str | None:
        """Name of the object the instruction is about (None for the drawer skills)."""
        return None if self.scene.target is None else self.scene.placements[self.scene.target].name

    def digest(self) -> str:
        """SHA-256 over the state, the instruction, the goal image and every sketch."""
        h = hashlib.sha256(json.dumps(self.to_json(), sort_keys=True).encode())
        h.update(self.goal_image.tobytes())
        for name in sorted(self.sketches):
            h.update(name.encode())
            h.update(self.sketches[name].tobytes())
        return h.hexdigest()

    def to_json(self) -> dict:
        """The scenario without its images, JSON-able (for an evaluator's report)."""
        return {
            "id": self.id, "skill": self.skill, "variant": self.variant, "seed": self.seed,
            "scene_seed": self.scene_seed, "instruction": self.instruction, "image_size": self.image_size,
            "scene": self.scene.to_json(), "initial": self.initial.to_json(), "goal": self.goal.to_json(),
            "expert_steps": self.expert_steps, "styles": sorted(self.sketches),
        }


# -- world state -------------------------------------------------------------------------------
def capture_state(world: World) -> SimState:
    import pybullet as p

    c = world.client
    objects = []
    for obj in world.objects:
        pos, orn = p.getBasePositionAndOrientation(obj.uid, physicsClientId=c)
        objects.append(ObjectState(obj.item.name, obj.instance, tuple(map(float, pos)), tuple(map(float, orn))))
    joints = p.getJointStates(world.robot, [*ARM_JOINTS, *FINGER_JOINTS], physicsClientId=c)
    ee_pos, ee_orn = world.ee_pose()
    return SimState(
        objects=tuple(objects),
        drawers=tuple((name, world.drawer_opening(name)) for name in DRAWERS),
        arm=tuple(float(s[0]) for s in joints),
        end_effector=tuple(float(v) for v in (*ee_pos, *ee_orn)),
    )


def restore_state(world: World, state: SimState) -> None:
    """Put ``world`` into ``state``: poses, drawer joints and arm joints set, every velocity zero,
    any grasp released and the gripper open, the arm holding its pose."""
    import pybullet as p

    c = world.client
    if [(o.item.name, o.instance) for o in world.objects] != [(o.name, o.instance) for o in state.objects]:
        raise SimError("reset: the world does not hold this scenario's objects (build it with make_world)")
    for obj, st in zip(world.objects, state.objects, strict=True):
        p.resetBasePositionAndOrientation(obj.uid, st.position, st.orientation, physicsClientId=c)
        p.resetBaseVelocity(obj.uid, (0, 0, 0), (0, 0, 0), physicsClientId=c)
    for name, opening in state.drawers:
        world.set_drawer(name, opening)
    world.set_joints(state.arm)


def make_world(scenario: Scenario, image_size: int | None = None) -> World:
    """A new World in the scenario's start state (the caller closes it)."""
    world = build_world(scenario.scene, scenario.image_size if image_size is None else image_size)
    try:
        restore_state(world, scenario.initial)
    except BaseException:
        world.close()
        raise
    return world


def reset_world(world: World, scenario: Scenario) -> None:
    """Back to the scenario's start state (``world`` from ``make_world``)."""
    restore_state(world, scenario.initial)


# -- the catalogue -----------------------------------------------------------------------------
def _scene_for(skill: str, variant: str, seed: int, attempt: int) -> Scene:
    scene_seed = EVAL_SEED_BASE + seed * ATTEMPTS + attempt
    if variant == "distractors":
        k = int(np.random.default_rng([seed, TASKS.index(skill), attempt, 1]).integers(DISTRACTORS[0], DISTRACTORS[1] + 1))
        return sample_scene(skill, scene_seed, distractors=k)
    if variant == "rainbow":
        return sample_rainbow(scene_seed)
    return sample_scene(skill, scene_seed, ambiguous=variant in ("ambiguous", "spatial"))


def _ambiguous_ok(scene: Scene) -> bool:
    named = scene.placements[scene.target].name
    return sum(pl.name == named for pl in scene.placements) >= 2


def make_scenario(skill: str, variant: str = "plain", seed: int = 0, image_size: int = 128,
                  styles: tuple[str, ...] | None = None) -> Scenario:
    """The scenario ``seed`` of ``skill``/``variant``: the first of its scene draws that can be
    sampled and that the expert solves."""
    from sketchify.sim.errors import SceneError
    from sketchify.sim.sketches import STYLES

    _check(skill, variant)
    styles = tuple(STYLES) if styles is None else tuple(styles)
    unknown = [s for s in styles if s not in STYLES]
    if unknown:
        raise SimError(f"unknown sketch style {unknown[0]!r} (known: {', '.join(STYLES)})")
    for attempt in range(ATTEMPTS):
        try:
            scene = _scene_for(skill, variant, seed, attempt)
        except SceneError:
            continue
        if variant in ("ambiguous", "spatial") and not _ambiguous_ok(scene):
            continue
        if variant == "distractors_after":
            made = _run_distractors_after(scene, skill, seed, attempt, image_size, styles)
        elif variant == "spatial":
            rng = np.random.default_rng([seed, TASKS.index(skill), attempt, 2])
            made = _run(scene, skill, variant, seed, image_size, styles,
                        adjust=lambda sc, world, rng=rng: _spatial_instruction(sc, world, rng))
        else:
            made = _run(scene, skill, variant, seed, image_size, styles)
        if made is not None:
            return made
    raise SimError(f"{skill}/{variant} seed {seed}: no solvable scene in {ATTEMPTS} draws")


def _run(scene: Scene, skill: str, variant: str, seed: int, image_size: int,
         styles: tuple[str, ...], adjust: Callable[[Scene, World], Scene | None] | None = None,
         path: list[tuple[float, float, float]] | None = None) -> Scenario | None:
    """The scenario of ``scene`` if the expert solves it (else None). ``adjust(scene, world)``
    may rewrite the scene once the world is built (None: refuse it); ``path`` collects the hand's
    and the task objects' (x, y, z) at every control step."""
    from sketchify.sim.sketches import STYLES, draw_sketch, scene_parts
    from sketchify.sim.skills import rollout

    world = build_world(scene, image_size)
    final: dict = {}
    try:
        initial = capture_state(world)
        if adjust is not None:
            scene = adjust(scene, world)
            if scene is None:
                return None
        task_objects = [world.objects[i] for i in (scene.target, scene.reference) if i is not None]

        def on_step(t: int, action: np.ndarray) -> None:
            if path is not None:
                path.append(tuple(map(float, world.ee_pose()[0])))
                path.extend(tuple(map(float, world.object_pose(o)[0])) for o in task_objects)
            if action[10] == 1.0:  # the terminating step: the frame a recording ends with
                final["rgb"], final["seg"] = world.render(segmentation=True)
                final["state"], final["steps"] = capture_state(world), t + 1

        ok = rollout(scene, world, on_step)
        task_uids = {world.objects[i].uid for i in (scene.target, scene.reference) if i is not None}
        parts, robot = scene_parts(world, task_uids)
    finally:
        world.close()
    if not ok or "rgb" not in final:
        return None
    sketches = {}
    for k, name in enumerate(styles):
        rng = np.random.default_rng([scene.seed, k])
        sketches[name] = _readonly(draw_sketch(final["rgb"], final["seg"], parts, robot, STYLES[name], rng))
    return Scenario(
        id=f"{skill}-{variant}-{seed}", skill=skill, variant=variant, seed=seed, scene_seed=scene.seed,
        instruction=scene.instruction, scene=scene, initial=initial, goal=final["state"],
        image_size=image_size, goal_image=_readonly(final["rgb"]), sketches=MappingProxyType(sketches),
        expert_steps=final["steps"],
    )


def _spatial_instruction(scene: Scene, world: World, rng: np.random.Generator) -> Scene | None:
    """The scene with an instruction whose spatial word picks its target among the instances of
    the named object, as the head camera sees them; None when no word picks it clearly."""
    named = scene.placements[scene.target].name
    same = [i for i, pl in enumerate(scene.placements) if pl.name == named]
    pos = np.array([world.object_pose(world.objects[i])[0] for i in same])  # (K, 3)
    u = world.project(pos)[:, 0] / world.image_size  # image x, 0 (left) .. 1 (right)
    dist = np.linalg.norm(pos - np.asarray(CAMERA_EYE), axis=1)
    t = same.index(scene.target)
    others_u, others_d = np.delete(u, t), np.delete(dist, t)
    words = [w for w, ok in (("left", u[t] < others_u.min() - SPATIAL_MARGIN_U),
                             ("right", u[t] > others_u.max() + SPATIAL_MARGIN_U),
                             ("nearest", dist[t] < others_d.min() - SPATIAL_MARGIN_M),
                             ("farthest", dist[t] > others_d.max() + SPATIAL_MARGIN_M)) if ok]
    if not words:
        return None
    word = words[int(rng.integers(len(words)))]
    reference = scene.placements[scene.reference].name
    return replace(scene, instruction=f"move the {word} {named} near the {reference}",
                   meta={**scene.meta, "spatial": word})


def _path_footprints(path: list[tuple[float, float, float]]) -> list[tuple[float, float, float]]:
    """Footprints (x, y, r) the hand and what it carries sweep low over the counter."""
    return [(x, y, PATH_CLEAR_M) for x, y, z in path if z < PATH_CLEAR_Z]


def _run_distractors_after(scene: Scene, skill: str, seed: int, attempt: int, image_size: int,
                           styles: tuple[str, ...]) -> Scenario | None:
    """H3: the goal from the expert on the plain ``scene``; the start state with 5-9 distractors
    added away from the expert's path and the goal spots, and still solved by the expert."""
    from sketchify.sim.errors import SceneError
    from sketchify.sim.skills import rollout

    path: list[tuple[float, float, float]] = []
    made = _run(scene, skill, "distractors_after", seed, image_size, styles, path=path)
    if made is None:
        return None
    rng_key = (seed, TASKS.index(skill), attempt, 3)
    k = int(np.random.default_rng(list(rng_key)).integers(DISTRACTORS[0], DISTRACTORS[1] + 1))
    goal_spots = [(o.position[0], o.position[1], BY_NAME[o.name].radius + 0.02) for o in made.goal.objects]
    try:
        crowded = add_distractors(scene, k, rng_key, _path_footprints(path) + goal_spots)
    except SceneError:
        return None
    world = build_world(crowded, image_size)
    try:
        initial = capture_state(world)
        solved = rollout(crowded, world)  # the distractors leave the task solvable
    finally:
        world.close()
    if not solved:
        return None
    extra = initial.objects[len(scene.placements):]  # the distractors stand still in the goal
    goal = replace(made.goal, objects=made.goal.objects + extra)
    return replace(made, scene=crowded, initial=initial, goal=goal)


def _check(skill: str, variant: str) -> None:
    if skill not in TASKS:
        raise SimError(f"unknown skill {skill!r} (known: {', '.join(TASKS)})")
    if variant not in VARIANTS:
        raise SimError(f"unknown variant {variant!r} (known: {', '.join(VARIANTS)})")
    if variant in MOVE_NEAR_VARIANTS and skill != "move_near":
        raise SimError(f"variant {variant!r} is made for move_near only, not {skill}")
    if variant == "ambiguous" and skill not in NAMED_SKILLS:
        raise SimError(f"{skill} names no object: it has no ambiguous variant (skills that do: {', '.join(NAMED_SKILLS)})")


def scenarios(skill: str | None = None, n: int = 10, variant: str = "plain", seed: int = 0,
              image_size: int = 128, styles: tuple[str, ...] | None = None) -> list[Scenario]:
    """``n`` scenarios (seeds ``seed`` .. ``seed + n - 1``) per skill, or for every skill that
    has ``variant`` when ``skill`` is None; skill-major order."""
    if n < 0:
        raise SimError(f"n = {n}: must be >= 0")
    if skill is None:
        skills = [s for s in TASKS if (variant != "ambiguous" or s in NAMED_SKILLS)
                  and (variant not in MOVE_NEAR_VARIANTS or s == "move_near")]
    else:
        skills = [skill]
    return [make_scenario(s, variant, seed + i, image_size, styles) for s in skills for i in range(n)]
