"""The six RT-1 skills: success predicates from sim state and closed-loop scripted experts.

Actions follow RT-1's layout, 11 dims: dx, dy, dz (m), droll, dpitch, dyaw (rad, a world-frame
rotation vector), gripper (+1 close, -1 open), base_x, base_y, base_yaw (always 0: the base is
fixed), mode (1 on the terminating step, else 0). Experts read privileged state (object and
handle poses) every control step and steer toward waypoints, so they correct their own errors.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pybullet as p

from sketchify.sim.errors import SimError
from sketchify.sim.scene import Scene, contact_distance, grasp_height, near_distance
from sketchify.sim.world import (
    CABINET_FRONT_X,
    CABINET_HALF_WIDTH,
    CABINET_XY,
    FORWARD,
    MAX_DPOS,
    MAX_DROT,
    SimObject,
    World,
)

ACTION_NAMES = (
    "x", "y", "z", "roll", "pitch", "yaw", "gripper", "base_x", "base_y", "base_yaw", "mode",
)
MAX_STEPS = 100  # 20 s at 5 Hz: an expert that has not finished by then has failed
# move_near: the target is near the reference when the gap between their footprints is under
# this (their centres under contact distance + 3 cm). A fixed centre radius would make "near"
# depend on size: the old 8 cm left two 3.5 cm-radius objects 1 cm of slack, two blocks 3.6 cm.
NEAR_GAP_M = 0.03
REFERENCE_STILL_M = 0.05  # move_near: how far the reference may be pushed and still count
UPRIGHT_DEG = 15.0
KNOCKED_DEG = 45.0
OPEN_M = 0.12
CLOSED_M = 0.03
CARRY_Z = 0.28
# Where every expert withdraws the arm at the end (as RT-1's episodes end with the arm drawn
# back), so the goal frame shows the counter and the cabinet rather than the hand.
HOME_Z = 0.48
HOME_DOWN = (0.18, 0.03, 0.52)
HOME_FORWARD = (0.25, 0.05, HOME_Z)
SLOW = 0.02  # m per step for the last few cm before contact
# move_near's approach funnel: the hand may be this many m above its pre-grasp point per m it
# still is away from it horizontally (beyond the first cm).
FUNNEL_SLOPE = 1.5


# -- success predicates ------------------------------------------------------------------------
def _on_counter(world: World, obj: SimObject) -> bool:
    pos, _ = world.object_pose(obj)
    in_cabinet = pos[0] > CABINET_FRONT_X - 0.01 and abs(pos[1] - CABINET_XY[1]) < CABINET_HALF_WIDTH
    return bool(pos[2] < 0.12 and not in_cabinet)


def _tilt(world: World, obj: SimObject) -> float:
    tilt = world.tilt_deg(obj)
    return min(tilt, 180.0 - tilt) if obj.item.kind == "can" else tilt  # a can is upright both ways


def _free(world: World, obj: SimObject) -> bool:
    held = world.held()
    return held is None or held[0] != obj.uid


def _slots_filled(scene: Scene, world: World) -> bool:
    """A scene-level goal (the rainbow, scenarios.py): the target within ``goal_tol`` of
    ``goal_xy`` and every object of ``row`` within it of its ``slots`` entry."""
    tol = float(scene.meta["goal_tol"])
    wanted = [(scene.target, scene.meta["goal_xy"])]
    wanted += list(zip(scene.meta.get("row", ()), scene.meta.get("slots", ()), strict=True))
    for index, (x, y) in wanted:
        pos = world.object_pose(world.objects[index])[0]
        if math.hypot(pos[0] - x, pos[1] - y) > tol:
            return False
    return True


def success(scene: Scene, world: World) -> bool:
    """The skill's success predicate on the current sim state."""
    task = scene.task
    if task == "open_drawer":
        return world.drawer_opening(scene.drawer) >= OPEN_M and world.held() is None
    if task == "close_drawer":
        return world.drawer_opening(scene.drawer) <= CLOSED_M and world.held() is None
    obj = world.objects[scene.target]
    if not _free(world, obj):
        return False
    if task == "move_near" and "goal_xy" in scene.meta:
        return _slots_filled(scene, world) and _on_counter(world, obj)
    if task == "move_near":
        ref = world.objects[scene.reference]
        a, b = world.object_pose(obj)[0], world.object_pose(ref)[0]
        # "Move X near Y" is not done by carrying Y to X: Y must stay (about) where it was.
        start = scene.placements[scene.reference]
        stayed = np.hypot(b[0] - start.x, b[1] - start.y) < REFERENCE_STILL_M
        near = np.hypot(*(a - b)[:2]) < contact_distance(obj.item, ref.item) + NEAR_GAP_M
        return bool(near and stayed and _on_counter(world, obj))
    if task == "knock_over":
        return _tilt(world, obj) > KNOCKED_DEG
    if task == "place_upright":
        return _tilt(world, obj) < UPRIGHT_DEG and _on_counter(world, obj)
    return _on_counter(world, obj)  # pick_from_drawer


# -- expert machinery --------------------------------------------------------------------------
def yaw_down(yaw: float) -> np.ndarray:
    """Fingers down, hand turned by ``yaw`` about world z (fingers close along (sin, -cos))."""
    return np.array(p.getQuaternionFromEuler((math.pi, 0.0, yaw)))


def _wrap_half(yaw: float) -> float:
    """A two-finger grasp is the same turned by pi: keep the wrist near its middle."""
    return (yaw + math.pi / 2) % math.pi - math.pi / 2


def rotation_error(current: np.ndarray, desired: np.ndarray) -> np.ndarray:
    """World-frame rotation vector taking ``current`` to ``desired``."""
    inv = p.invertTransform((0, 0, 0), current.tolist())[1]
    _, q = p.multiplyTransforms((0, 0, 0), desired.tolist(), (0, 0, 0), inv)
    axis, angle = p.getAxisAngleFromQuaternion(q)
    angle = (angle + math.pi) % (2 * math.pi) - math.pi
    return np.asarray(axis) * angle


@dataclass
class Waypoint:
    """Go to ``pos`` (a callable so it follows the scene) with ``orn`` and a gripper command."""

    pos: Callable[[], np.ndarray]
    orn: Callable[[], np.ndarray]
    gripper: float
    tol: float = 0.01
    wait: int = 0  # control steps to hold after arriving (gripper closing/opening)
    until: Callable[[], bool] | None = None  # alternative arrival test
    max_steps: int = 25
    speed: float = MAX_DPOS  # m per control step; slow near contact so fingers do not swing
    name: str = ""  # a phase a recording may start from ("carry": the object in hand, lifted)


class Expert:
    """Follows a list of waypoints; ``act`` gives one 11-dim action per control step."""

    def __init__(self, world: World, plan: list[Waypoint]) -> None:
        self.world = world
        self.plan = plan
        self.index = 0
        self.waited = 0
        self.spent = 0
        self.done = False
        self.failed = False

    def act(self) -> np.ndarray:
        action = np.zeros(len(ACTION_NAMES), dtype=np.float32)
        if self.index >= len(self.plan):
            self.done = True
            action[6] = self.plan[-1].gripper
            action[10] = 1.0
            return action
        wp = self.plan[self.index]
        pos, orn = self.world.ee_pose()
        dpos = wp.pos() - pos
        drot = rotation_error(orn, wp.orn())
        arrived = (np.linalg.norm(dpos) < wp.tol and np.linalg.norm(drot) < 0.05) if wp.until is None else wp.until()
        self.spent += 1
        if arrived:
            self.waited += 1
        if (arrived and self.waited > wp.wait) or self.spent > wp.max_steps:
            self.index += 1
            self.waited = self.spent = 0
            return self.act()
        action[:3] = np.clip(dpos, -wp.speed, wp.speed)
        n = float(np.linalg.norm(drot))
        action[3:6] = drot * (min(n, MAX_DROT) / n) if n > 1e-9 else 0.0
        action[6] = wp.gripper
        return action


# -- plans per skill ---------------------------------------------------------------------------
def _released(world: World) -> bool:
    """Gripper open wide enough that moving away drags nothing along."""
    return world.held() is None and world.finger_opening() > 0.07


def _pos(world: World, obj: SimObject) -> np.ndarray:
    return world.object_pose(obj)[0]


def _grasp_yaw(world: World, obj: SimObject) -> float:
    """Hand yaw for a top grasp: across a lying cylinder or a box's short side."""
    _, orn = world.object_pose(obj)
    m = np.array(p.getMatrixFromQuaternion(orn.tolist())).reshape(3, 3)
    if obj.item.kind in ("can", "bottle", "banana"):
        axis = m[:, 2] if obj.item.kind != "banana" else m[:, 0]
        if abs(axis[2]) < 0.7:  # lying: hand x along the axis, fingers across it
            return _wrap_half(math.atan2(axis[1], axis[0]))
        return 0.0
    if obj.item.kind in ("chips", "block", "sponge"):
        sx, sy = obj.item.size[0], obj.item.size[1]
        short = m[:, 0] if sx <= sy else m[:, 1]
        return _wrap_half(math.atan2(short[1], short[0]) + math.pi / 2)
    return 0.0


def _grasp_height(obj: SimObject, lying: bool = False) -> float:
    """Height of the grasp point above the object's base."""
    it = obj.item
    if lying:
        return it.size[0]
    return grasp_height(it)


def _fingers_across(world: World, obj: SimObject, heading: float) -> float:
    """Hand yaw whose fingers open across ``heading`` (so opening them beside a neighbour at
    that heading does not push it), among the yaws that grasp ``obj``."""
    want = _wrap_half(heading)
    if obj.item.kind in ("can", "fruit", "bottle"):
        return want
    if obj.item.kind == "block":  # a cube: either face pair
        base = _grasp_yaw(world, obj)
        options = [_wrap_half(base), _wrap_half(base + math.pi / 2)]
        return min(options, key=lambda y: abs(_wrap_half(y - want)))
    return _grasp_yaw(world, obj)


def _bottom(world: World, obj: SimObject) -> float:
    """Height of an upright object's underside (its centre is at half its height)."""
    return float(_pos(world, obj)[2] - obj.item.height / 2)


def _pick_and_place(
    world: World, obj: SimObject, base_z: float, place: Callable[[], np.ndarray], heading: float | None = None,
    funnel: bool = False,
) -> list[Waypoint]:
    """Top grasp ``obj`` (its base at ``base_z``), carry it high and set it down gently with its
    centre at ``place()`` (x, y, fixed once the carry starts) on the counter.

    ``funnel``: approach the pre-grasp point (5 cm above the grasp) down a cone, descending as
    the hand closes in, instead of going above the object first and then down. The expert's
    action is then a smooth function of where the hand is relative to the object, with no switch
    at an "aligned" threshold, which a policy imitating it from a camera cannot see to the cm
    (on a counter: a drawer's walls need the straight descent).

    Setting down follows the held object, not the hand: the hand is steered so the object (which
    may sit a few mm off-centre in the fingers) lands on the spot, lowered slowly until the
    object's underside is a few mm above the counter, and only then opened, so a sphere does
    not roll and a bottle does not tip.
    """
    yaw = _grasp_yaw(world, obj) if heading is None else _fingers_across(world, obj, heading)
    frozen: dict[str, np.ndarray] = {}
    where = place

    def place() -> np.ndarray:
        if "xy" not in frozen:
            frozen["xy"] = np.asarray(where(), dtype=float)
        return frozen["xy"]

    def orn() -> np.ndarray:
        return yaw_down(yaw)

    gh = _grasp_height(obj)
    # Carry height: the object's underside clears the drawer's front panel on the way out.
    top = max(CARRY_Z, base_z + obj.item.height + 0.1)

    def above():
        return _pos(world, obj) * (1, 1, 0) + (0, 0, top)

    def at():
        return _pos(world, obj) * (1, 1, 0) + (0, 0, base_z + gh)

    def held():
        return world.held() is not None

    def over_spot(dz: float) -> Callable[[], np.ndarray]:
        # Hand target that puts the held object's centre over the spot, its underside ``dz``
        # above the counter.
        def target() -> np.ndarray:
            ee = world.ee_pose()[0]
            offset = ee[:2] - _pos(world, obj)[:2]
            return np.array([*(place() + offset), ee[2] + dz - _bottom(world, obj)])
        return target

    def landed() -> bool:
        return _bottom(world, obj) < 0.005 or world.in_contact(obj.uid, world.counter)

    def carry() -> np.ndarray:
        ee = world.ee_pose()[0]
        return np.array([*(place() + ee[:2] - _pos(world, obj)[:2]), top])

    def pre_grasp() -> np.ndarray:
        return at() + np.array((0, 0, 0.05))

    def cone() -> np.ndarray:
        ee, low = world.ee_pose()[0], pre_grasp()
        away = float(np.hypot(*(ee[:2] - low[:2])))
        return np.array([low[0], low[1], min(top, low[2] + FUNNEL_SLOPE * max(0.0, away - 0.01))])

    spot_up: dict[str, np.ndarray] = {}
    approach = [Waypoint(cone, orn, -1, tol=0.01)] if funnel else [
        Waypoint(above, orn, -1, tol=0.02),
        Waypoint(pre_grasp, orn, -1, tol=0.01),
    ]

    def lift_off() -> np.ndarray:
        if "p" not in spot_up:
            spot_up["p"] = world.ee_pose()[0] + (0, 0, 0.06)
        return spot_up["p"]

    return [
        *approach,
        Waypoint(at, orn, -1, tol=0.006, speed=SLOW),
        Waypoint(at, orn, +1, until=held, wait=1, max_steps=6),
        Waypoint(lambda: _pos(world, obj) * (1, 1, 0) + (0, 0, top), orn, +1, tol=0.03),
        Waypoint(carry, orn, +1, tol=0.008, name="carry"),
        Waypoint(over_spot(0.04), orn, +1, tol=0.008),
        Waypoint(over_spot(0.002), orn, +1, until=landed, speed=0.012, max_steps=12),
        Waypoint(lambda: world.ee_pose()[0], orn, -1, until=lambda: _released(world), wait=1, max_steps=5),
        Waypoint(lift_off, orn, -1, tol=0.01, speed=SLOW),
        Waypoint(lambda: lift_off() * (1, 1, 0) + (0, 0, CARRY_Z), orn, -1, tol=0.03),
    ]


def _plan_move_near(scene: Scene, world: World) -> list[Waypoint]:
    obj, ref = world.objects[scene.target], world.objects[scene.reference]
    # Held with its fingers across the heading, a block shows its face (not its corner) to the
    # reference.
    off = np.array([math.cos(scene.direction), math.sin(scene.direction)]) * near_distance(obj.item, ref.item)
    return _pick_and_place(world, obj, 0.0, lambda: _pos(world, ref)[:2] + off, heading=scene.direction,
                           funnel=True)


def _plan_pick_from_drawer(scene: Scene, world: World) -> list[Waypoint]:
    obj = world.objects[scene.target]
    base_z = world.drawer_floor(scene.drawer)[2]
    # Fingers across the drawer (along y), away from its front panel and rear wall.
    return _pick_and_place(world, obj, base_z, lambda: np.array([0.40, 0.0]), heading=0.0)


def _plan_knock_over(scene: Scene, world: World) -> list[Waypoint]:
    obj = world.objects[scene.target]
    d = np.array([math.cos(scene.direction), math.sin(scene.direction), 0.0])
    # Hand across the push direction so its broad side pushes, high on the object so it tips
    # rather than slides (a bottle at the top of its body, below the thin neck), and far enough
    # that a sliding object still goes over; the push stops as soon as it has.
    orn = yaw_down(_wrap_half(scene.direction))
    z = obj.item.height * (0.85 if obj.item.kind == "can" else 0.75)
    start = _pos(world, obj) * (1, 1, 0) - d * (obj.item.radius + 0.06)
    high = start + np.array((0, 0, obj.item.height + 0.1))
    return [
        Waypoint(lambda: high, lambda: orn, +1, tol=0.02),
        Waypoint(lambda: start + np.array((0, 0, z)), lambda: orn, +1, tol=0.01),
        Waypoint(lambda: start + d * 0.32 + (0, 0, z), lambda: orn, +1, tol=0.02,
                 until=lambda: world.tilt_deg(obj) > 60),
        Waypoint(lambda: world.ee_pose()[0] * (1, 1, 0) + (0, 0, CARRY_Z), lambda: orn, +1, tol=0.03),
    ]


def _plan_place_upright(scene: Scene, world: World) -> list[Waypoint]:
    obj = world.objects[scene.target]
    yaw = _grasp_yaw(world, obj)
    orn0 = yaw_down(yaw)
    gh = _grasp_height(obj, lying=True)
    start = _pos(world, obj).copy()
    m0 = np.array(p.getMatrixFromQuaternion(world.object_pose(obj)[1].tolist())).reshape(3, 3)
    # The end that will be the top: a bottle's neck; for a can (upright either way) the end
    # pointing away from the robot. Chosen once, so the turn never changes its mind midway.
    sign = 1.0 if obj.item.kind != "can" or float(m0[:2, 2] @ start[:2]) >= 0 else -1.0
    # Grasp off-centre toward that end: once upright the hand is higher, and the forearm stays
    # clear of the counter while the object is set down.
    shift = (0.03 if obj.item.kind == "can" else 0.02) * sign * m0[:, 2] * (1, 1, 0)

    def grasp_at() -> np.ndarray:
        return _pos(world, obj) * (1, 1, 0) + shift + (0, 0, gh)

    def held():
        return world.held() is not None

    def upright_orn() -> np.ndarray:
        # Rotate the hand (and the object it holds) so the chosen end points up.
        _, orn = world.object_pose(obj)
        m = np.array(p.getMatrixFromQuaternion(orn.tolist())).reshape(3, 3)
        up = m[:, 2] * sign
        axis = np.cross(up, (0, 0, 1))
        s = np.linalg.norm(axis)
        angle = math.atan2(s, up[2])
        if s < 1e-6:
            return world.ee_pose()[1]
        dq = p.getQuaternionFromAxisAngle((axis / s).tolist(), angle)
        return np.array(p.multiplyTransforms((0, 0, 0), dq, (0, 0, 0), world.ee_pose()[1].tolist())[1])

    def tilt_ok() -> bool:
        return _tilt(world, obj) < 4.0

    spot: dict[str, np.ndarray] = {}

    def set_down() -> np.ndarray:
        # Straight down (x, y fixed where the descent began) until the object's centre is at
        # half its height above the counter.
        ee = world.ee_pose()[0]
        if "xy" not in spot:
            spot["xy"] = ee[:2].copy()
        return np.array([*spot["xy"], ee[2] + obj.item.height / 2 + 0.004 - _pos(world, obj)[2]])

    def landed() -> bool:
        return _pos(world, obj)[2] - obj.item.height / 2 < 0.006 or world.in_contact(obj.uid, world.counter)

    back = {}

    def retreat() -> np.ndarray:
        if "p" not in back:
            pos, orn = world.ee_pose()
            m = np.array(p.getMatrixFromQuaternion(orn.tolist())).reshape(3, 3)
            back["p"] = pos - m[:, 2] * 0.10 + (0, 0, 0.02)
        return back["p"]

    hold_orn = {}

    def frozen_orn() -> np.ndarray:
        if "q" not in hold_orn:
            hold_orn["q"] = world.ee_pose()[1]
        return hold_orn["q"]

    lift = start * (1, 1, 0) + (0, 0, 0.22)
    return [
        Waypoint(lambda: grasp_at() * (1, 1, 0) + (0, 0, 0.15), lambda: orn0, -1, tol=0.02),
        Waypoint(grasp_at, lambda: orn0, -1, tol=0.006),
        Waypoint(grasp_at, lambda: orn0, +1, until=held, wait=1, max_steps=6),
        Waypoint(lambda: lift, lambda: orn0, +1, tol=0.03),
        Waypoint(lambda: lift, upright_orn, +1, until=tilt_ok, max_steps=20),
        Waypoint(set_down, frozen_orn, +1, until=landed, speed=0.03, max_steps=20),
        Waypoint(set_down, frozen_orn, -1, until=lambda: _released(world), wait=1, max_steps=5),
        Waypoint(retreat, frozen_orn, -1, tol=0.02, max_steps=8),
    ]


def _plan_drawer(scene: Scene, world: World, opening: float) -> list[Waypoint]:
    name = scene.drawer
    closed_handle = world.handle_position(name) + np.array((world.drawer_opening(name), 0, 0))
    def orn():
        return np.array(FORWARD)
    def handle():
        return world.handle_position(name)
    def pre():
        return handle() - (0.10, 0, 0)
    goal = closed_handle - (opening, 0, 0)
    def held():
        return world.held() is not None
    def at_goal():
        return abs(world.drawer_opening(name) - opening) < 0.01
    away = {}

    def retreat() -> np.ndarray:
        if "p" not in away:
            away["p"] = world.ee_pose()[0] - (0.10, 0, 0)
        return away["p"]

    return [
        Waypoint(pre, orn, -1, tol=0.015),
        Waypoint(handle, orn, -1, tol=0.006),
        Waypoint(handle, orn, +1, until=held, wait=1, max_steps=6),
        Waypoint(lambda: goal, orn, +1, tol=0.01, until=at_goal, max_steps=30),
        Waypoint(lambda: world.ee_pose()[0], orn, -1, until=lambda: _released(world), wait=1, max_steps=5),
        Waypoint(retreat, orn, -1, tol=0.02),
    ]


def _withdraw(world: World, forward: bool, gripper: float) -> list[Waypoint]:
    """Rise straight up from wherever the hand is, then go to the home pose (the gripper as
    the plan left it)."""
    up: dict[str, np.ndarray] = {}

    def rise() -> np.ndarray:
        if "p" not in up:
            pos, orn = world.ee_pose()
            up["p"], up["q"] = np.array([pos[0], pos[1], max(pos[2], HOME_Z)]), orn
        return up["p"]

    home = np.array(HOME_FORWARD if forward else HOME_DOWN)
    home_orn = np.array(FORWARD) if forward else yaw_down(0.0)
    return [
        Waypoint(rise, lambda: up["q"], gripper, tol=0.03, max_steps=8),
        Waypoint(lambda: home, lambda: home_orn, gripper, tol=0.03, max_steps=12),
    ]


# The counter's x, y bounds for a hand put somewhere on purpose (record.WIDE_START, near starts,
# a carry start's detour).
COUNTER_XY = ((0.22, 0.58), (-0.42, 0.06))
# A carry start's detour: a few full-speed steps in a seeded direction at carry height, kept over
# the counter, before the recording begins.
DETOUR_STEPS = (2, 7)


def over_counter(x: float, y: float) -> bool:
    (x0, x1), (y0, y1) = COUNTER_XY
    return x0 <= x <= x1 and y0 <= y <= y1


def carry_start(seed: int) -> Callable[[World, Expert], bool]:
    """A prelude for ``rollout``: the expert grasps and lifts the object unrecorded, then the hand
    (holding it) is moved a few steps in a seeded direction. The recording starts there, with
    the object in hand away from the expert's own path: demonstrations of carrying it to its
    spot from anywhere and setting it down, which an episode from the start shows only once
    and from one side. False when the expert did not reach its carry phase holding the object."""
    rng = np.random.default_rng([seed, 0xCA77])

    def prelude(world: World, expert: Expert) -> bool:
        for _ in range(MAX_STEPS):
            if expert.index < len(expert.plan) and expert.plan[expert.index].name == "carry":
                break
            action = expert.act()
            if expert.done:
                return False
            world.apply(action)
        else:
            return False
        heading = float(rng.uniform(-math.pi, math.pi))
        step = np.array([math.cos(heading), math.sin(heading), 0.0]) * MAX_DPOS
        for _ in range(int(rng.integers(*DETOUR_STEPS))):
            nxt = world.ee_pose()[0] + step
            if not over_counter(nxt[0], nxt[1]):
                break
            action = np.zeros(len(ACTION_NAMES), np.float32)
            action[:3], action[6] = step, 1.0
            world.apply(action)
        expert.spent = expert.waited = 0  # the carry waypoint's step budget starts now
        return world.held() is not None

    return prelude


def make_expert(scene: Scene, world: World) -> Expert:
    """The skill's scripted plan, ending with the arm withdrawn to its home pose."""
    task = scene.task
    if task == "move_near":
        plan = _plan_move_near(scene, world)
    elif task == "knock_over":
        plan = _plan_knock_over(scene, world)
    elif task == "place_upright":
        plan = _plan_place_upright(scene, world)
    elif task == "open_drawer":
        plan = _plan_drawer(scene, world, 0.17)
    elif task == "close_drawer":
        plan = _plan_drawer(scene, world, 0.0)
    else:
        plan = _plan_pick_from_drawer(scene, world)
    return Expert(world, plan + _withdraw(world, scene.ee_forward, plan[-1].gripper))


@dataclass(frozen=True)
class Step:
    """What happened at one control step: the state before the action, and the action."""

    t: int
    action: np.ndarray  # float32 (11,)


@dataclass(frozen=True)
class Perturbation:
    """DART-style noise (Laskey et al. 2017) injected into the executed expert actions.

    With probability ``rate`` a control step's position delta gets Gaussian noise of ``sigma_m``
    metres per axis; the expert, which is closed-loop, corrects it on the next steps. A recorder
    labels each frame with the expert's *clean* action, so a policy trained on it sees states off
    the expert's path together with the action that leads back: the recovery data plain
    behavioural cloning lacks. Steps that change the gripper command are never perturbed.

    ``false_close``: the same idea for the gripper. In that fraction of episodes the executed
    gripper closes for ``false_close_steps`` steps during the approach (the expert's first
    waypoint, the hand still away from the object), starting at a seeded approach step, while
    the labels say "open". A closed-loop policy that closes too early (the recipe's most common
    failure: it learned roughly *when* the expert closes) then has seen closed, empty fingers
    labelled "open and go on", instead of carrying nothing to the goal.
    """

    sigma_m: float = 0.0
    rate: float = 0.5
    seed: int = 0
    false_close: float = 0.0
    false_close_steps: int = 3

    def __post_init__(self) -> None:
        if not 0.0 <= self.sigma_m <= MAX_DPOS:
            raise SimError(f"noise {self.sigma_m} m: must be in [0, {MAX_DPOS}] (the largest step)")
        if not 0.0 <= self.rate <= 1.0:
            raise SimError(f"noise rate {self.rate}: must be in [0, 1]")
        if not 0.0 <= self.false_close <= 1.0:
            raise SimError(f"false close {self.false_close}: must be a fraction in [0, 1]")
        if self.false_close_steps < 1:
            raise SimError(f"false close steps {self.false_close_steps}: must be >= 1")

    def executor(self) -> Callable[..., np.ndarray]:
        """``execute(action, previous_action, approaching=False) -> the action to apply``, with
        private generators (``approaching``: the expert is on its first waypoint)."""
        rng = np.random.default_rng([self.seed, 0xDA27])
        closing = np.random.default_rng([self.seed, 0xC105E])  # its own stream: DART's is unchanged
        close_from = int(closing.integers(1, 10)) if closing.random() < self.false_close else -1
        approach_steps = 0

        def execute(action: np.ndarray, previous: np.ndarray | None, approaching: bool = False) -> np.ndarray:
            nonlocal approach_steps
            draw, noise = rng.random(), rng.normal(0.0, 1.0, 3)  # drawn every step: a fixed stream
            out = action
            if self.sigma_m > 0.0 and draw < self.rate and (
                previous is None or np.sign(action[6]) == np.sign(previous[6])
            ):
                out = action.copy()
                out[:3] = np.clip(out[:3] + self.sigma_m * noise, -MAX_DPOS, MAX_DPOS)
            if approaching:
                approach_steps += 1
                if close_from <= approach_steps < close_from + self.false_close_steps and action[6] < 0:
                    out = out.copy()
                    out[6] = 1.0  # closed, labelled open
            return out

        return execute


def rollout(scene: Scene, world: World, on_step: Callable[[int, np.ndarray], None] | None = None,
            perturbation: Perturbation | None = None,
            prelude: Callable[[World, Expert], bool] | None = None) -> bool:
    """Run the expert to its terminating step (or MAX_STEPS); True when the skill succeeded.

    ``on_step(t, action)`` is called before each action is applied, while the world shows the
    observation the action was chosen from (the recorder renders there); ``action`` is the
    expert's own, also when ``perturbation`` changes what is executed. ``prelude(world, expert)``
    runs first, unrecorded (``carry_start``); False from it fails the episode.
    """
    expert = make_expert(scene, world)
    if prelude is not None and not prelude(world, expert):
        return False
    execute = None if perturbation is None else perturbation.executor()
    previous = None
    for t in range(MAX_STEPS):
        action = expert.act()
        if on_step is not None:
            on_step(t, action)
        if expert.done:
            break
        world.apply(action if execute is None else execute(action, previous, expert.index == 0))
        previous = action
    else:
        return False
    world.settle(60)
    return success(scene, world)
