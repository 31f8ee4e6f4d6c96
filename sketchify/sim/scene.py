"""Seeded scene sampler: task, objects, drawer openings, robot start and the instruction.

A Scene is a plain, JSON-able description; ``build_world`` turns it into a PyBullet World. The
same (task, seed, options) always gives the same Scene. Sampling is bounded: every object gets a
fixed number of rejection tries, then the scene is refused with a SceneError naming the seed.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from sketchify.sim.catalogue import BY_NAME, CATALOGUE, Item
from sketchify.sim.errors import SceneError
from sketchify.sim.world import DOWN, DRAWER_TRAVEL, DRAWERS, FORWARD, Placement, World

TASKS = ("move_near", "knock_over", "place_upright", "open_drawer", "close_drawer", "pick_from_drawer")

# Free counter area for objects (world x, y): in front of the robot, left of the cabinet.
REGION_X = (0.27, 0.60)
REGION_Y = (-0.40, 0.08)
# Distractors may also stand nearer the robot and further right, still in view and clear of
# the drawers' travel (y > 0.1 in front of the cabinet).
DISTRACTOR_X = (0.20, 0.64)
DISTRACTOR_Y = (-0.48, 0.08)
ITEM_DRAWS = 4
GAP = 0.02  # minimum gap between object footprints
TRIES = 300


# The Panda's palm (the hand body's underside) is this far above the point between its
# fingertips (measured from the hand link's bounding box); its fingers reach 1 cm below it.
PALM_ABOVE_GRASP = 0.035


def grasp_height(it: Item) -> float:
    """Height above an upright item's base where a top grasp holds it: low enough for the
    fingers to hold, high enough that the palm clears the item's top (a bottle by its neck)."""
    if it.kind in ("can", "bottle"):
        return it.height - 0.03
    return max(it.height * 0.5, it.height - 0.03)


PLACE_CLEARANCE = 0.006  # m: the gap the expert leaves between the target and the reference


def contact_distance(moved: Item, reference: Item) -> float:
    """Centre distance at which ``moved`` touches ``reference`` (a block held face-on to it)."""
    half = moved.size[0] if moved.kind == "block" else moved.radius
    return half + reference.radius


def near_distance(moved: Item, reference: Item) -> float:
    """Centre distance at which the expert sets ``moved`` down beside ``reference``: just clear
    of it, well inside what move_near's predicate counts as near (``skills.NEAR_GAP_M``)."""
    return contact_distance(moved, reference) + PLACE_CLEARANCE


@dataclass(frozen=True)
class Scene:
    task: str
    seed: int
    placements: tuple[Placement, ...]
    drawers: tuple[tuple[str, float], ...]  # initial opening (m) of each drawer
    instruction: str
    ee_start: tuple[float, float, float]
    ee_forward: bool = False  # fingers forward (drawer work) rather than down
    target: int | None = None  # index in placements of the object the task is about
    reference: int | None = None  # move_near: the object to move near
    drawer: str | None = None  # drawer tasks
    direction: float = 0.0  # knock_over: push heading; move_near: side of the reference (rad)
    distractors: int = 0
    ambiguous: bool = False
    meta: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        d = asdict(self)
        d["placements"] = [asdict(pl) for pl in self.placements]
        d["drawers"] = dict(self.drawers)
        return d


@dataclass
class _Layout:
    """Footprints (x, y, r) already taken, plus zones kept free for the expert."""

    rng: np.random.Generator
    taken: list[tuple[float, float, float]] = field(default_factory=list)

    def free(self, x: float, y: float, r: float) -> bool:
        return all(math.hypot(x - ox, y - oy) >= r + orr + GAP for ox, oy, orr in self.taken)

    def place(self, r: float, x_range=REGION_X, y_range=REGION_Y) -> tuple[float, float] | None:
        for _ in range(TRIES):
            x = float(self.rng.uniform(x_range[0] + r, x_range[1] - r))
            y = float(self.rng.uniform(y_range[0] + r, y_range[1] - r))
            if self.free(x, y, r):
                self.taken.append((x, y, r))
                return x, y
        return None


def _pick(rng: np.random.Generator, items: list[Item]) -> Item:
    return items[int(rng.integers(len(items)))]


def _instruction(task: str, target: str | None, reference: str | None, drawer: str | None) -> str:
    if task == "move_near":
        return f"move the {target} near the {reference}"
    if task == "knock_over":
        return f"knock the {target} over"
    if task == "place_upright":
        return f"place the {target} upright"
    if task == "open_drawer":
        return f"open the {drawer} drawer"
    if task == "close_drawer":
        return f"close the {drawer} drawer"
    return f"pick the {target} from the {drawer} drawer and place it on the counter"


def sample_scene(task: str, seed: int, distractors: int = 0, ambiguous: bool = False) -> Scene:
    """A random scene for ``task``; ``ambiguous`` adds 1-2 more instances of the named object."""
    if task not in TASKS:
        raise SceneError(f"unknown task {task!r} (known: {', '.join(TASKS)})")
    if not 0 <= distractors <= 9:
        raise SceneError(f"distractors = {distractors}: must be 0..9")
    # The task name is mixed into the seed so tasks with the same seed differ.
    rng = np.random.default_rng([seed, TASKS.index(task)])
    layout = _Layout(rng)
    placements: list[Placement] = []
    drawers = {name: 0.0 for name in DRAWERS}
    target = reference = drawer = None
    direction = 0.0
    forward = False
    named: Item | None = None

    def add(it: Item, x: float, y: float, pose: str = "upright", drawer_name: str | None = None) -> int:
        yaw = float(rng.uniform(-math.pi, math.pi)) if pose != "lying" else 0.0
        placements.append(Placement(it.name, x, y, yaw, pose, drawer_name))
        return len(placements) - 1

    if task == "move_near":
        movable = [i for i in CATALOGUE if i.kind in ("can", "bottle", "fruit", "block")]
        named = _pick(rng, movable)
        # The hand's palm must clear the reference while it sets the target down beside it.
        palm = grasp_height(named) + PALM_ABOVE_GRASP - 0.005
        refs = [i for i in movable if i.name != named.name and i.height < palm]
        ref_item = _pick(rng, refs)
        ry = layout.place(ref_item.radius)
        if ry is None:
            raise SceneError(f"seed {seed}: no room for the reference object")
        # The expert sets the target down on a random side of the reference that lies inside
        # the region; the spot and the hand's footprint around it are kept free.
        d = near_distance(named, ref_item)
        for _ in range(TRIES):
            direction = float(rng.uniform(-math.pi, math.pi))
            px, py = ry[0] + d * math.cos(direction), ry[1] + d * math.sin(direction)
            if REGION_X[0] + named.radius < px < REGION_X[1] - named.radius and REGION_Y[0] + named.radius < py < REGION_Y[1] - named.radius:
                break
        layout.taken.append((px, py, max(named.radius + 0.02, 0.05)))
        txy = None
        for _ in range(TRIES):
            txy = layout.place(named.radius + 0.04)  # room for the open fingers
            if txy is None or math.hypot(txy[0] - ry[0], txy[1] - ry[1]) > 0.14:
                break
            layout.taken.pop()  # too near the reference: give the spot back, draw again
        else:
            txy = None  # every spot was too near and was given back: none is reserved
        if txy is None:
            raise SceneError(f"seed {seed}: no room for the target object")
        target = add(named, *txy)
        reference = add(ref_item, *ry)
    elif task in ("knock_over", "place_upright"):
        named = _pick(rng, [i for i in CATALOGUE if i.uprightable])
        if task == "knock_over":
            txy = layout.place(named.radius + 0.05)
            if txy is None:
                raise SceneError(f"seed {seed}: no room for the target object")
            # Push away from the robot, give or take, and keep the fall zone free.
            direction = float(math.atan2(txy[1], txy[0]) + rng.uniform(-0.5, 0.5))
            fx, fy = txy[0] + 0.12 * math.cos(direction), txy[1] + 0.12 * math.sin(direction)
            layout.taken.append((fx, fy, 0.08))
            sx, sy = txy[0] - 0.09 * math.cos(direction), txy[1] - 0.09 * math.sin(direction)
            layout.taken.append((sx, sy, 0.09))  # the hand comes down here
            target = add(named, *txy)
        else:
            txy = layout.place(named.height / 2 + 0.03, x_range=(0.28, 0.60), y_range=(-0.36, 0.08))
            if txy is None:
                raise SceneError(f"seed {seed}: no room for the target object")
            # Lying with its top pointing away from the robot: the hand ends up pointing there.
            yaw = float(math.atan2(txy[1], txy[0]) + rng.uniform(-0.5, 0.5))
            placements.append(Placement(named.name, txy[0], txy[1], yaw, "lying"))
            target = len(placements) - 1
    else:
        forward = task in ("open_drawer", "close_drawer")
        choices = DRAWERS if forward else ("middle", "top")
        drawer = choices[int(rng.integers(len(choices)))]
        if task == "close_drawer":
            drawers[drawer] = float(rng.uniform(0.12, DRAWER_TRAVEL))
        elif task == "pick_from_drawer":
            drawers[drawer] = float(rng.uniform(0.17, DRAWER_TRAVEL))
            # Cans and fruit: tall enough that the hand stays above the drawer's walls (a block
            # would need the hand down among them).
            named = _pick(rng, [i for i in CATALOGUE if i.kind in ("can", "fruit")])
            # Relative to the drawer floor centre, in the part that sticks out: the hand (3.6 cm
            # either side of the object along x) must clear the front panel's inner face (13.5 cm
            # ahead of the centre) and stay in front of the closed drawer's handle above.
            opening = drawers[drawer]
            dx = float(min(-0.089 + rng.uniform(0.0, 0.015), opening - 0.241))
            dy = float(rng.uniform(-0.06, 0.06))
            target = add(named, dx, dy, "drawer", drawer)
            # Keep a landing spot on the counter in front of the cabinet free.
            layout.taken.append((0.40, 0.0, 0.07))
        # Other drawers: mostly closed, sometimes ajar (but never one above an open target).
        for name in DRAWERS:
            if name != drawer and rng.random() < 0.3 and task != "pick_from_drawer":
                drawers[name] = float(rng.uniform(0.0, 0.05))
    if ambiguous and named is not None:
        for _ in range(int(rng.integers(1, 3))):
            xy = layout.place(named.radius)
            if xy is not None:
                add(named, *xy)
    pool = [i for i in CATALOGUE if named is None or i.name != named.name]
    placed = 0
    for _ in range(distractors):
        # A crowded counter may have no room left for a chip bag but still for a block: a few
        # item draws per distractor, each in the wider distractor region.
        for _ in range(ITEM_DRAWS):
            it = _pick(rng, pool)
            xy = layout.place(it.radius, x_range=DISTRACTOR_X, y_range=DISTRACTOR_Y)
            if xy is not None:
                add(it, *xy)
                placed += 1
                break
    if placed < distractors:
        raise SceneError(f"seed {seed}: room for only {placed} of {distractors} distractors")
    if forward:
        ee = (float(rng.uniform(0.28, 0.36)), float(rng.uniform(0.12, 0.25)), float(rng.uniform(0.22, 0.32)))
    else:
        ee = (float(rng.uniform(0.28, 0.38)), float(rng.uniform(-0.2, 0.0)), float(rng.uniform(0.30, 0.38)))
    return Scene(
        task=task, seed=seed, placements=tuple(placements), drawers=tuple(drawers.items()),
        instruction=_instruction(task, named.name if named else None,
                                 placements[reference].name if reference is not None else None, drawer),
        ee_start=ee, ee_forward=forward, target=target, reference=reference, drawer=drawer,
        direction=direction, distractors=distractors, ambiguous=ambiguous,
    )


def build_world(scene: Scene, image_size: int = 256) -> World:
    """A World holding ``scene``, settled, with the robot at its start pose."""
    world = World(image_size)
    try:
        for name, opening in scene.drawers:
            world.set_drawer(name, opening)
        seen: dict[str, int] = {}
        for pl in scene.placements:
            world.add_object(BY_NAME[pl.name], pl, instance=seen.get(pl.name, 0))
            seen[pl.name] = seen.get(pl.name, 0) + 1
        world.reset_robot(scene.ee_start, FORWARD if scene.ee_forward else DOWN)
        world.settle()
    except BaseException:
        world.close()
        raise
    return world


def add_distractors(scene: Scene, count: int, seed: tuple[int, ...],
                    keep_clear: list[tuple[float, float, float]]) -> Scene:
    """``scene`` with ``count`` catalogue objects added at the end of its placements, none of them
    an item the scene already holds (the instruction stays unambiguous), each clear of the scene's
    objects and of the footprints (x, y, r) in ``keep_clear`` (e.g. the expert's path and the goal
    spots of a run made without them). SceneError when the counter has no room for them all."""
    rng = np.random.default_rng(list(seed))
    layout = _Layout(rng, list(keep_clear))
    for pl in scene.placements:
        if pl.pose != "drawer":
            layout.taken.append((pl.x, pl.y, BY_NAME[pl.name].radius))
    names = {pl.name for pl in scene.placements}
    pool = [i for i in CATALOGUE if i.name not in names]
    added: list[Placement] = []
    for _ in range(count):
        for _ in range(ITEM_DRAWS):
            it = _pick(rng, pool)
            xy = layout.place(it.radius, x_range=DISTRACTOR_X, y_range=DISTRACTOR_Y)
            if xy is not None:
                added.append(Placement(it.name, *xy, float(rng.uniform(-math.pi, math.pi))))
                break
    if len(added) < count:
        raise SceneError(f"seed {scene.seed}: room for only {len(added)} of {count} distractors")
    return replace(scene, placements=scene.placements + tuple(added), distractors=count)


# The rainbow row (H4 T3): the blocks of the catalogue in spectral order (red, yellow, violet).
RAINBOW = ("red block", "yellow block", "purple block")
RAINBOW_TOL = 0.03  # m: how near its slot each block of a completed row must stand


def sample_rainbow(seed: int) -> Scene:
    """A row of the RAINBOW blocks along +y, one of them taken out and standing elsewhere on the
    counter; the task is move_near with that block as the target, its row neighbour as the
    reference, and the empty slot as a scene-level goal (``meta``: goal_xy, goal_tol, row, slots),
    which ``skills.success`` checks: the row is complete when every block is near its slot."""
    rng = np.random.default_rng([seed, 7301])
    items = [BY_NAME[n] for n in RAINBOW]
    pitch = near_distance(items[0], items[0])  # the expert sets a block down this far from another
    missing = int(rng.integers(len(items)))
    x = float(rng.uniform(REGION_X[0] + 0.05, REGION_X[1] - 0.05))
    span = pitch * (len(items) - 1)
    y0 = float(rng.uniform(REGION_Y[0] + 0.05, REGION_Y[1] - 0.05 - span))
    slots = [(x, y0 + k * pitch) for k in range(len(items))]
    layout = _Layout(rng, [(sx, sy, 0.05) for sx, sy in slots])  # the row and the hand around it
    txy = None
    for _ in range(TRIES):
        txy = layout.place(items[missing].radius + 0.04)
        if txy is None or min(math.hypot(txy[0] - sx, txy[1] - sy) for sx, sy in slots) > 0.14:
            break
        layout.taken.pop()
    else:
        txy = None
    if txy is None:
        raise SceneError(f"seed {seed}: no room for the rainbow's missing block")
    row = [k for k in range(len(items)) if k != missing]
    placements = [Placement(items[k].name, *slots[k], 0.0) for k in row]
    placements.append(Placement(items[missing].name, *txy, float(rng.uniform(-math.pi, math.pi))))
    ref = missing - 1 if missing > 0 else 1  # the neighbour on the slot's lower-y side, else above
    direction = math.pi / 2 if missing > 0 else -math.pi / 2
    ee = (float(rng.uniform(0.28, 0.38)), float(rng.uniform(-0.2, 0.0)), float(rng.uniform(0.30, 0.38)))
    return Scene(
        task="move_near", seed=seed, placements=tuple(placements),
        drawers=tuple((name, 0.0) for name in DRAWERS), instruction="complete the rainbow",
        ee_start=ee, target=len(placements) - 1, reference=row.index(ref), direction=direction,
        meta={"goal_xy": list(slots[missing]), "goal_tol": RAINBOW_TOL,
              "row": list(range(len(row))), "slots": [list(slots[k]) for k in row]},
    )
