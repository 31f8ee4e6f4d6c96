"""sample_scene never places an object on a spot it has given back (issue 9, item 11b).

move_near's target must stand more than 14 cm from the reference; a candidate spot that is too
near is popped from the layout's reservations and another is drawn. When every draw is too near,
the scene is refused (SceneError), as a crowded seed is; it must not fall back to the last popped
spot, which nothing reserves any more and a distractor could then overlap.
"""

import math

import pytest

from sketchify.sim import scene as scene_mod
from sketchify.sim.catalogue import BY_NAME
from sketchify.sim.errors import SceneError
from sketchify.sim.scene import GAP, sample_scene


def _overlaps(sc) -> list[tuple[str, str]]:
    pls = [(pl, BY_NAME[pl.name].radius) for pl in sc.placements if pl.pose == "upright"]
    return [(a.name, b.name) for i, (a, ra) in enumerate(pls) for b, rb in pls[i + 1:]
            if math.hypot(a.x - b.x, a.y - b.y) < ra + rb + GAP - 1e-9]


def _near_layout(monkeypatch):
    """Make every spot the layout offers for the target lie 13 cm from the reference (free, but
    too near), while the reference itself is placed as usual."""
    real = scene_mod._Layout.place
    offered = []

    def place(self, r, x_range=scene_mod.REGION_X, y_range=scene_mod.REGION_Y):
        if not self.taken:  # the reference: the first object placed
            return real(self, r, x_range, y_range)
        rx, ry, _ = self.taken[0]
        spot = (rx, ry + 0.13)
        self.taken.append((*spot, r))
        offered.append(spot)
        return spot

    monkeypatch.setattr(scene_mod._Layout, "place", place)
    return offered


def test_target_never_falls_back_to_a_popped_spot(monkeypatch):
    offered = _near_layout(monkeypatch)
    with pytest.raises(SceneError, match="seed 3: no room for the target object"):
        sc = sample_scene("move_near", 3)
        # What the old fallback did: the target stands on the last spot it gave back.
        target = sc.placements[sc.target]
        pytest.fail(f"target placed at ({target.x:.3f}, {target.y:.3f}), a popped spot")
    assert len(offered) == scene_mod.TRIES  # every try was made before refusing


@pytest.mark.parametrize("seed", range(8))
def test_ordinary_scenes_are_unchanged(seed):
    # The fix only refuses scenes the old code got wrong: with the normal number of tries every
    # seed still samples, target clear of the reference.
    sc = sample_scene("move_near", seed, distractors=5)
    target, ref = sc.placements[sc.target], sc.placements[sc.reference]
    assert math.hypot(target.x - ref.x, target.y - ref.y) > 0.14 and not _overlaps(sc)
