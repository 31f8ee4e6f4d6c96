"""The PyBullet tabletop: a counter, a three-drawer cabinet, a Franka Panda and catalogue objects.

World frame: the Panda's base at the origin on the counter top (z = 0), +x away from the robot.
The cabinet stands on the far left of the counter with its drawers opening toward the robot.
Physics runs at 240 Hz; the robot is commanded at CONTROL_HZ (5 Hz, as RT-1) by end-effector
deltas turned into joint targets through PyBullet's IK; rendering happens only at control steps.

Assisted physics (as many sim benchmarks do): when the gripper closes and both fingers touch the
same object or drawer handle, a fixed constraint holds it in the hand until the gripper opens.
Friction alone is unreliable with TinyRenderer-scale primitives at 5 Hz control; the constraint
makes grasps as dependable as a real parallel gripper on these objects.
"""

from __future__ import annotations

import hashlib
import math
import os
import tempfile
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pybullet as p
import pybullet_data

from sketchify.sim.catalogue import Item

ASSETS = Path(__file__).parent / "assets"
PHYSICS_HZ = 240
CONTROL_HZ = 5
SUBSTEPS = PHYSICS_HZ // CONTROL_HZ

# Counter top rectangle (world x, y) and the cabinet's placement.
COUNTER_X = (-0.25, 0.85)
COUNTER_Y = (-0.55, 0.55)
CABINET_XY = (0.77, 0.30)  # carcass centre; its front face is at x = 0.62
CABINET_FRONT_X = CABINET_XY[0] - 0.15
CABINET_HALF_WIDTH = 0.16
DRAWERS = ("bottom", "middle", "top")
DRAWER_TRAVEL = 0.2
# Joint index of each drawer and of its handle link in cabinet.urdf.
DRAWER_JOINT = {"bottom": 0, "middle": 2, "top": 4}
HANDLE_LINK = {"bottom": 1, "middle": 3, "top": 5}
DRAWER_Z = {name: 0.08 + k * 0.11 + 0.015 + 0.0475 for k, name in enumerate(DRAWERS)}
DRAWER_FLOOR_DZ = -0.0475 + 0.010  # drawer floor top, relative to the drawer's joint origin

ARM_JOINTS = tuple(range(7))
FINGER_JOINTS = (9, 10)
EE_LINK = 11
JOINT_NAMES = (*tuple(f"panda_joint{i + 1}" for i in range(7)), "panda_finger_joint1", "panda_finger_joint2")
REST_POSE = (0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785)
ARM_FORCES = (87.0,) * 4 + (12.0,) * 3

# End-effector orientations: fingers pointing down (counter work) or forward (+x, for drawers).
DOWN = p.getQuaternionFromEuler((math.pi, 0.0, 0.0))
FORWARD = p.getQuaternionFromEuler((0.0, math.pi / 2, 0.0))

# Action limits per control step (RT-1 normalises its actions to [-1, 1]; ours are metric).
MAX_DPOS = 0.05  # m
MAX_DROT = 0.25  # rad
GRASP_WINDOW = 3  # control steps after the close command in which a grasp can be made

# The head camera: above and behind the robot, looking over the counter (RT-1's viewpoint).
CAMERA_EYE = (0.0, -0.55, 1.05)
CAMERA_TARGET = (0.48, 0.02, 0.05)
CAMERA_FOV = 52.0


@dataclass(frozen=True)
class Placement:
    """Where one object starts: on the counter (upright or lying) or inside a drawer."""

    name: str  # catalogue item name
    x: float
    y: float
    yaw: float
    pose: str = "upright"  # "upright" | "lying" | "drawer"
    drawer: str | None = None  # for pose == "drawer"; x, y are then relative to the drawer


@dataclass
class SimObject:
    uid: int
    item: Item
    instance: int  # several objects may share an item


def _shape(client: int, item: Item) -> tuple[int, int]:
    """Collision and visual shape ids of a catalogue item."""
    kind, s, rgba = item.kind, item.size, item.rgba
    if kind in ("can",):
        col = p.createCollisionShape(p.GEOM_CYLINDER, radius=s[0], height=s[1], physicsClientId=client)
        vis = p.createVisualShape(p.GEOM_CYLINDER, radius=s[0], length=s[1], rgbaColor=rgba, physicsClientId=client)
    elif kind == "bottle":
        body_h, neck_h = s[1] * 0.72, s[1] * 0.28
        types = [p.GEOM_CYLINDER, p.GEOM_CYLINDER]
        radii = [s[0], s[0] * 0.4]
        lengths = [body_h, neck_h]
        offsets = [[0, 0, -s[1] / 2 + body_h / 2], [0, 0, s[1] / 2 - neck_h / 2]]
        col = p.createCollisionShapeArray(
            types, radii=radii, lengths=lengths, collisionFramePositions=offsets, physicsClientId=client
        )
        vis = p.createVisualShapeArray(
            types, radii=radii, lengths=lengths, visualFramePositions=offsets,
            rgbaColors=[rgba, [min(1.0, c * 0.8) for c in rgba[:3]] + [1.0]], physicsClientId=client,
        )
    elif kind == "fruit":
        col = p.createCollisionShape(p.GEOM_SPHERE, radius=s[0], physicsClientId=client)
        vis = p.createVisualShape(p.GEOM_SPHERE, radius=s[0], rgbaColor=rgba, physicsClientId=client)
    elif kind == "banana":
        # A capsule along x, lying on the counter.
        q = p.getQuaternionFromEuler((0, math.pi / 2, 0))
        col = p.createCollisionShape(p.GEOM_CAPSULE, radius=s[0], height=2 * s[1], collisionFrameOrientation=q, physicsClientId=client)
        vis = p.createVisualShape(p.GEOM_CAPSULE, radius=s[0], length=2 * s[1], visualFrameOrientation=q, rgbaColor=rgba, physicsClientId=client)
    else:  # chips, block, sponge: boxes
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=s, physicsClientId=client)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=s, rgbaColor=rgba, physicsClientId=client)
    return col, vis


@cache
def panda_urdf() -> Path:
    """pybullet_data's Panda with its collision meshes drawn in place of the visual ones.

    The visual meshes hold ~20x the triangles (10 MB of OBJ) and TinyRenderer's cost is the
    triangles: they made rendering 85% of a frame and loading 0.35 s a world. The collision
    meshes are the same shape, simplified; physics is unchanged (it always used them). The file
    is derived from the installed package at run time, keyed by its hash, written atomically.
    """
    root = Path(pybullet_data.getDataPath()) / "franka_panda"
    text = (root / "panda.urdf").read_text()
    text = text.replace("package://meshes/visual/", "package://meshes/collision/")
    text = text.replace("package://meshes/", f"{(root / 'meshes').as_posix()}/")
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    path = Path(tempfile.gettempdir()) / f"sketchify-panda-{digest}.urdf"
    if not path.exists():
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    return path


class World:
    """One PyBullet DIRECT connection holding a scene. Use as a context manager."""

    def __init__(self, image_size: int = 256) -> None:
        self.image_size = image_size
        self.client = p.connect(p.DIRECT)
        c = self.client
        p.resetSimulation(physicsClientId=c)
        p.setPhysicsEngineParameter(
            fixedTimeStep=1.0 / PHYSICS_HZ, numSolverIterations=80, deterministicOverlappingPairs=1, physicsClientId=c
        )
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        self.objects: list[SimObject] = []
        self.grasp: tuple[int, int, int] | None = None  # (constraint id, body, link)
        self.gripper_closed = False
        self._grasp_window = 0
        self._build_static()
        self.robot = p.loadURDF(
            str(panda_urdf()),
            basePosition=(0, 0, 0), useFixedBase=True, physicsClientId=c,
        )
        for j in FINGER_JOINTS:
            p.changeDynamics(self.robot, j, lateralFriction=1.5, physicsClientId=c)
        self._ll = [p.getJointInfo(self.robot, j, physicsClientId=c)[8] for j in ARM_JOINTS]
        self._ul = [p.getJointInfo(self.robot, j, physicsClientId=c)[9] for j in ARM_JOINTS]
        self.target_pos = np.zeros(3)
        self.target_orn = np.array(DOWN)
        self.set_camera(CAMERA_EYE, CAMERA_TARGET)

    # -- building -------------------------------------------------------------------------------
    def _build_static(self) -> None:
        c = self.client
        (x0, x1), (y0, y1) = COUNTER_X, COUNTER_Y
        half = ((x1 - x0) / 2, (y1 - y0) / 2, 0.45)
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=(0.86, 0.84, 0.80, 1), physicsClientId=c)
        self.counter = p.createMultiBody(0, col, vis, ((x0 + x1) / 2, (y0 + y1) / 2, -half[2]), physicsClientId=c)
        p.changeDynamics(self.counter, -1, lateralFriction=0.8, physicsClientId=c)
        fcol = p.createCollisionShape(p.GEOM_BOX, halfExtents=(3, 3, 0.01), physicsClientId=c)
        fvis = p.createVisualShape(p.GEOM_BOX, halfExtents=(3, 3, 0.01), rgbaColor=(0.45, 0.47, 0.50, 1), physicsClientId=c)
        self.floor = p.createMultiBody(0, fcol, fvis, (0, 0, -0.91), physicsClientId=c)
        self.cabinet = p.loadURDF(
            str(ASSETS / "cabinet.urdf"), basePosition=(*CABINET_XY, 0.0), useFixedBase=True, physicsClientId=c
        )
        for name in DRAWERS:
            # Drawer runners with a little friction so a drawer stays where the robot left it.
            p.setJointMotorControl2(
                self.cabinet, DRAWER_JOINT[name], p.VELOCITY_CONTROL, targetVelocity=0, force=4.0, physicsClientId=c
            )

    def set_drawer(self, name: str, opening: float) -> None:
        p.resetJointState(self.cabinet, DRAWER_JOINT[name], opening, physicsClientId=self.client)

    def drawer_opening(self, name: str) -> float:
        return float(p.getJointState(self.cabinet, DRAWER_JOINT[name], physicsClientId=self.client)[0])

    def drawer_floor(self, name: str) -> tuple[float, float, float]:
        """World point at the centre of a drawer's floor top, where it is now."""
        q = self.drawer_opening(name)
        return (CABINET_XY[0] - q, CABINET_XY[1], DRAWER_Z[name] + DRAWER_FLOOR_DZ)

    def handle_position(self, name: str) -> np.ndarray:
        """World centre of a drawer's handle bar."""
        q = self.drawer_opening(name)
        return np.array((CABINET_FRONT_X - 0.035 - q, CABINET_XY[1], DRAWER_Z[name]))

    def add_object(self, item: Item, placement: Placement, instance: int = 0) -> SimObject:
        c = self.client
        col, vis = _shape(c, item)
        if placement.pose == "drawer":
            fx, fy, fz = self.drawer_floor(placement.drawer or "top")
            x, y, base_z = fx + placement.x, fy + placement.y, fz
        else:
            x, y, base_z = placement.x, placement.y, 0.0
        if placement.pose == "lying":
            orn = p.getQuaternionFromEuler((math.pi / 2, 0, placement.yaw))
            z = base_z + item.size[0] + 0.001
        else:
            orn = p.getQuaternionFromEuler((0, 0, placement.yaw))
            z = base_z + item.height / 2 + 0.001
        uid = p.createMultiBody(item.mass, col, vis, (x, y, z), orn, physicsClientId=c)
        friction = dict(lateralFriction=1.0, rollingFriction=0.002, spinningFriction=0.002)
        if item.kind == "fruit":
            friction.update(rollingFriction=0.02, spinningFriction=0.01)
        p.changeDynamics(uid, -1, **friction, physicsClientId=c)
        obj = SimObject(uid, item, instance)
        self.objects.append(obj)
        return obj

    # -- the robot ------------------------------------------------------------------------------
    def reset_robot(self, ee_pos: tuple[float, float, float], ee_orn: tuple[float, ...] = DOWN) -> None:
        """Put the arm at an end-effector pose (IK from the rest pose), gripper open."""
        c = self.client
        for j, q in zip(ARM_JOINTS, REST_POSE, strict=True):
            p.resetJointState(self.robot, j, q, physicsClientId=c)
        for _ in range(4):  # IK is iterative from the current joints: refine a few times
            qs = self._ik(np.asarray(ee_pos), np.asarray(ee_orn))
            for j, q in zip(ARM_JOINTS, qs, strict=True):
                p.resetJointState(self.robot, j, q, physicsClientId=c)
        for j in FINGER_JOINTS:
            p.resetJointState(self.robot, j, 0.04, physicsClientId=c)
        self.target_pos = np.array(ee_pos, dtype=float)
        self.target_orn = np.array(ee_orn, dtype=float)
        self.gripper_closed = False
        self._command_arm()

    def set_joints(self, positions: tuple[float, ...] | list[float]) -> None:
        """Put the arm and fingers (9 joint positions) at rest there, drop any grasp, open the
        gripper and hold the reached end-effector pose (restoring a captured state)."""
        c = self.client
        self._release()
        self._grasp_window = 0
        self.gripper_closed = False
        for j, q in zip((*ARM_JOINTS, *FINGER_JOINTS), positions, strict=True):
            p.resetJointState(self.robot, j, q, targetVelocity=0.0, physicsClientId=c)
        pos, orn = self.ee_pose()
        self.target_pos, self.target_orn = pos, orn
        self._command_arm()

    def _ik(self, pos: np.ndarray, orn: np.ndarray) -> list[float]:
        ranges = [hi - lo for lo, hi in zip(self._ll, self._ul, strict=True)]
        full = p.calculateInverseKinematics(
            self.robot, EE_LINK, pos.tolist(), orn.tolist(),
            lowerLimits=[*self._ll, 0, 0], upperLimits=[*self._ul, 0.04, 0.04],
            jointRanges=[*ranges, 0.04, 0.04], restPoses=[*list(REST_POSE), 0.02, 0.02],
            maxNumIterations=60, residualThreshold=1e-5, physicsClientId=self.client,
        )
        return list(full[:7])

    def _command_arm(self) -> None:
        qs = self._ik(self.target_pos, self.target_orn)
        p.setJointMotorControlArray(
            self.robot, list(ARM_JOINTS), p.POSITION_CONTROL, targetPositions=qs,
            forces=list(ARM_FORCES), positionGains=[0.3] * 7, physicsClientId=self.client,
        )
        finger = 0.0 if self.gripper_closed else 0.04
        p.setJointMotorControlArray(
            self.robot, list(FINGER_JOINTS), p.POSITION_CONTROL, targetPositions=[finger, finger],
            forces=[30.0, 30.0], physicsClientId=self.client,
        )

    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        state = p.getLinkState(self.robot, EE_LINK, computeForwardKinematics=True, physicsClientId=self.client)
        return np.array(state[4]), np.array(state[5])

    def apply(self, action: np.ndarray) -> None:
        """One control step: action[:3] position delta (m), [3:6] rotation vector (rad, world
        frame), [6] gripper (+1 close, -1 open); then SUBSTEPS of physics."""
        dpos = np.clip(action[:3], -MAX_DPOS, MAX_DPOS)
        drot = np.asarray(action[3:6], dtype=float)
        norm = float(np.linalg.norm(drot))
        if norm > MAX_DROT:
            drot = drot * (MAX_DROT / norm)
        # Deltas are relative to the measured pose (as RT-1's), so nothing winds up while the
        # arm is blocked; a hold (zero delta) keeps the last target to avoid creeping sag.
        start_pos, start_orn = self.target_pos.copy(), self.target_orn.copy()
        pos, orn = self.ee_pose()
        if np.any(dpos != 0) or norm > 1e-9:
            start_pos, start_orn = pos, orn
            self.target_pos = pos + dpos
            self.target_orn = orn
        if norm > 1e-9:
            dq = p.getQuaternionFromAxisAngle((drot / norm).tolist(), norm)
            _, q = p.multiplyTransforms((0, 0, 0), dq, (0, 0, 0), self.target_orn.tolist())
            self.target_orn = np.array(q)
        close = bool(action[6] > 0)
        if close != self.gripper_closed:
            self.gripper_closed = close
            # A grasp is only made while the fingers are closing, not by pushing with a fist.
            self._grasp_window = GRASP_WINDOW if close else 0
            if not close:
                self._release()
        # The target moves smoothly through the control period (a real arm's trajectory
        # generator does the same); a jump would fling what the fingers touch.
        end_pos, end_orn = self.target_pos, self.target_orn
        chunks = 6
        for i in range(chunks):
            f = (i + 1) / chunks
            self.target_pos = start_pos + (end_pos - start_pos) * f
            self.target_orn = np.array(p.getQuaternionSlerp(start_orn.tolist(), end_orn.tolist(), f))
            self._command_arm()
            for k in range(SUBSTEPS // chunks):
                p.stepSimulation(physicsClientId=self.client)
                if self._grasp_window > 0 and self.grasp is None and k % 4 == 3:
                    self._try_grasp()
        self._grasp_window = max(0, self._grasp_window - 1)

    # -- assisted grasp ------------------------------------------------------------------------
    def _touching(self, finger: int) -> set[tuple[int, int]]:
        pts = p.getContactPoints(bodyA=self.robot, linkIndexA=finger, physicsClientId=self.client)
        return {(pt[2], pt[4]) for pt in pts if pt[2] not in (self.counter, self.floor)}

    def _try_grasp(self) -> None:
        both = self._touching(FINGER_JOINTS[0]) & self._touching(FINGER_JOINTS[1])
        if not both:
            return
        body, link = sorted(both)[0]
        c = self.client
        # Constraint frames are relative to centres of mass: put the joint at the child's CoM.
        ee = p.getLinkState(self.robot, EE_LINK, computeForwardKinematics=True, physicsClientId=c)
        if link == -1:
            obj_pos, obj_orn = p.getBasePositionAndOrientation(body, physicsClientId=c)
        else:
            st = p.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=c)
            obj_pos, obj_orn = st[0], st[1]
        inv_pos, inv_orn = p.invertTransform(ee[0], ee[1])
        rel_pos, rel_orn = p.multiplyTransforms(inv_pos, inv_orn, obj_pos, obj_orn)
        cid = p.createConstraint(
            self.robot, EE_LINK, body, link, p.JOINT_FIXED, (0, 0, 0), rel_pos, (0, 0, 0),
            parentFrameOrientation=rel_orn, childFrameOrientation=(0, 0, 0, 1), physicsClientId=c,
        )
        p.changeConstraint(cid, maxForce=300.0 if link == -1 else 400.0, physicsClientId=c)
        self.grasp = (cid, body, link)

    def _release(self) -> None:
        if self.grasp is not None:
            p.removeConstraint(self.grasp[0], physicsClientId=self.client)
            self.grasp = None

    def finger_opening(self) -> float:
        """Gap between the fingers (m), 0.08 fully open."""
        states = p.getJointStates(self.robot, list(FINGER_JOINTS), physicsClientId=self.client)
        return float(states[0][0] + states[1][0])

    def held(self) -> tuple[int, int] | None:
        return None if self.grasp is None else (self.grasp[1], self.grasp[2])

    def settle(self, steps: int = 120) -> None:
        for _ in range(steps):
            p.stepSimulation(physicsClientId=self.client)

    # -- state ------------------------------------------------------------------------------------
    def joint_state(self) -> tuple[list[float], list[float], list[float]]:
        joints = list(ARM_JOINTS) + list(FINGER_JOINTS)
        states = p.getJointStates(self.robot, joints, physicsClientId=self.client)
        return [s[0] for s in states], [s[1] for s in states], [s[3] for s in states]

    def object_pose(self, obj: SimObject) -> tuple[np.ndarray, np.ndarray]:
        pos, orn = p.getBasePositionAndOrientation(obj.uid, physicsClientId=self.client)
        return np.array(pos), np.array(orn)

    def tilt_deg(self, obj: SimObject) -> float:
        """Angle between the object's axis and world up (0 = upright)."""
        _, orn = self.object_pose(obj)
        m = np.array(p.getMatrixFromQuaternion(orn.tolist())).reshape(3, 3)
        return float(np.degrees(np.arccos(np.clip(m[2, 2], -1.0, 1.0))))

    def in_contact(self, a: int, b: int) -> bool:
        return bool(p.getContactPoints(bodyA=a, bodyB=b, physicsClientId=self.client))

    # -- camera ---------------------------------------------------------------------------------
    def set_camera(self, eye: tuple[float, float, float], target: tuple[float, float, float],
                   fov: float = CAMERA_FOV) -> None:
        """Place the head camera (moved for domain randomisation; ``project`` follows it)."""
        c = self.client
        self._view = p.computeViewMatrix(eye, target, (0, 0, 1), physicsClientId=c)
        self._proj = p.computeProjectionMatrixFOV(fov, 1.0, 0.05, 4.0, physicsClientId=c)

    def render(self, segmentation: bool = False, light: dict[str, Any] | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        """uint8 (H, W, 3) RGB from the head camera, and the int32 (H, W) segmentation buffer
        (objectUid + ((linkIndex + 1) << 24)) when asked. ``light``: getCameraImage's light
        arguments (lightDirection, lightColor, the coefficients, shadow) instead of the fixed
        ones."""
        n = self.image_size
        flags = p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX if segmentation else p.ER_NO_SEGMENTATION_MASK
        lighting = {"lightDirection": (0.4, -0.3, 1.0), "shadow": 0, **(light or {})}
        _, _, rgba, _, seg = p.getCameraImage(
            n, n, self._view, self._proj, renderer=p.ER_TINY_RENDERER, flags=flags,
            physicsClientId=self.client, **lighting,
        )
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(n, n, 4)[:, :, :3].copy()
        seg_out = np.asarray(seg, dtype=np.int32).reshape(n, n) if segmentation else None
        return rgb, seg_out

    def project(self, points_xyz: np.ndarray) -> np.ndarray:
        """Pixel coordinates (u right, v down; pixel i spans [i, i + 1)) of world points
        (N, 3) in the head camera's image, (N, 2) float64."""
        pts = np.asarray(points_xyz, dtype=np.float64).reshape(-1, 3)
        # PyBullet's matrices are column-major 4x4 tuples.
        view = np.asarray(self._view, dtype=np.float64).reshape(4, 4).T
        proj = np.asarray(self._proj, dtype=np.float64).reshape(4, 4).T
        clip = (proj @ view @ np.hstack([pts, np.ones((len(pts), 1))]).T).T  # (N, 4)
        ndc = clip[:, :2] / clip[:, 3:4]
        n = self.image_size
        return np.stack([(ndc[:, 0] + 1.0) * 0.5 * n, (1.0 - ndc[:, 1]) * 0.5 * n], axis=1)

    def close(self) -> None:
        if self.client >= 0:
            p.disconnect(physicsClientId=self.client)
            self.client = -1

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
