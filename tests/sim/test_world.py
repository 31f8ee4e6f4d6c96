from pathlib import Path

import pybullet as p
import pybullet_data

from sketchify.sim.world import panda_urdf


def _links(urdf: Path) -> list:
    client = p.connect(p.DIRECT)
    try:
        robot = p.loadURDF(str(urdf), useFixedBase=True, physicsClientId=client)
        links = range(-1, p.getNumJoints(robot, physicsClientId=client))
        collision = [p.getCollisionShapeData(robot, j, physicsClientId=client) for j in links]
        dynamics = [p.getDynamicsInfo(robot, j, physicsClientId=client)[:3] for j in links]
        visuals = p.getVisualShapeData(robot, physicsClientId=client)
        return [collision, dynamics, visuals]
    finally:
        p.disconnect(client)


def test_the_light_panda_draws_its_collision_meshes_and_keeps_its_physics():
    path = panda_urdf()
    text = path.read_text()
    assert "meshes/visual/" not in text and "package://" not in text
    assert path == panda_urdf()  # one file per installed pybullet_data
    stock = Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"
    (c0, d0, v0), (c1, d1, v1) = _links(stock), _links(path)
    assert [[shape[2:] for shape in link] for link in c0] == [[shape[2:] for shape in link] for link in c1]
    assert d0 == d1
    # Every link is still drawn, now with its collision mesh.
    assert len(v0) == len(v1) and all(b"collision" in shape[4] for shape in v1 if shape[2] == p.GEOM_MESH)
