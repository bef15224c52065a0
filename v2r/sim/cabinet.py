"""A three-drawer cabinet (top / middle / bottom) built in code as one fixed-base multibody.

Each drawer is a prismatic link sliding towards the robot (−x in the world), with a vertical bar handle that
the gripper closes on from the front (fingers closing along world y, so the wide Panda hand stays clear of the
counter even at the bottom drawer). Joint position 0 = closed, ``TRAVEL`` = fully open.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

DRAWERS = ("top", "middle", "bottom")
TRAVEL = 0.24  # metres a drawer can slide out
DEPTH, WIDTH, HEIGHT = 0.30, 0.30, 0.36
WALL = 0.01
SLOT_Z = {"bottom": 0.01, "middle": 0.125, "top": 0.24}  # floor of each drawer's slot, cabinet frame
FRONT_H = 0.10
INNER_W = 0.25  # drawer interior width (y)
INNER_D = 0.26  # drawer interior depth (x)
WALL_H = 0.065  # drawer side walls
HANDLE_X = -0.045  # handle bar centre, in front of the drawer front
HANDLE_Z = 0.055  # above the drawer's own floor
HANDLE_HALF_LEN = 0.025


@dataclass(frozen=True)
class Cabinet:
    body: int
    base_pos: np.ndarray  # world position of the cabinet frame (front face, centre, counter level)
    links: dict[str, int]  # drawer name → link (= joint) index

    def q(self, client: int, drawer: str) -> float:
        return float(p.getJointState(self.body, self.links[drawer], physicsClientId=client)[0])

    def set_q(self, client: int, drawer: str, q: float) -> None:
        p.resetJointState(self.body, self.links[drawer], float(np.clip(q, 0.0, TRAVEL)), physicsClientId=client)

    def handle_pos(self, client: int, drawer: str) -> np.ndarray:
        """World position of the handle bar's centre at the drawer's current opening."""
        q = self.q(client, drawer)
        return self.base_pos + np.array([HANDLE_X - q, 0.0, SLOT_Z[drawer] + HANDLE_Z])

    def interior(self, client: int, drawer: str) -> tuple[np.ndarray, np.ndarray]:
        """World axis-aligned box (low, high) of the drawer's inside, floor to wall top."""
        q = self.q(client, drawer)
        x0 = self.base_pos[0] - q + 0.005
        z0 = self.base_pos[2] + SLOT_Z[drawer] + 0.008
        lo = np.array([x0, self.base_pos[1] - INNER_W / 2, z0])
        hi = np.array([x0 + INNER_D, self.base_pos[1] + INNER_W / 2, z0 + WALL_H + 0.06])
        return lo, hi

    def exposed_centre(self, client: int, drawer: str) -> np.ndarray:
        """World point on the floor of the part of the open drawer that sticks out of the cabinet."""
        q = self.q(client, drawer)
        lo, _ = self.interior(client, drawer)
        return np.array([self.base_pos[0] - q / 2, self.base_pos[1], lo[2]])


def _boxes(client: int, boxes: list[tuple[tuple, tuple]], rgba) -> tuple[int, int]:
    """(half extents, centre) boxes → one collision and one visual shape."""
    col = p.createCollisionShapeArray(
        shapeTypes=[p.GEOM_BOX] * len(boxes), halfExtents=[b[0] for b in boxes],
        collisionFramePositions=[b[1] for b in boxes], physicsClientId=client)
    vis = p.createVisualShapeArray(
        shapeTypes=[p.GEOM_BOX] * len(boxes), halfExtents=[b[0] for b in boxes],
        visualFramePositions=[b[1] for b in boxes], physicsClientId=client)
    return col, vis


def build_cabinet(client: int, pos, body_rgba, front_rgba, handle_rgba) -> Cabinet:
    """Create the cabinet with its front face centred at ``pos`` (on the counter), drawers facing −x."""
    hw, hd = WIDTH / 2, DEPTH / 2
    shell = [
        ((hd, hw, WALL / 2), (hd, 0, WALL / 2)),  # floor
        ((hd, hw, WALL / 2), (hd, 0, HEIGHT - WALL / 2)),  # top
        ((hd, WALL / 2, HEIGHT / 2), (hd, hw - WALL / 2, HEIGHT / 2)),  # sides
        ((hd, WALL / 2, HEIGHT / 2), (hd, -hw + WALL / 2, HEIGHT / 2)),
        ((WALL / 2, hw, HEIGHT / 2), (DEPTH - WALL / 2, 0, HEIGHT / 2)),  # back
        ((hd, hw, 0.0025), (hd, 0, SLOT_Z["middle"] - 0.0025)),  # shelves between the slots
        ((hd, hw, 0.0025), (hd, 0, SLOT_Z["top"] - 0.0025)),
    ]
    base_col, base_vis = _boxes(client, shell, body_rgba)
    iw, idp = INNER_W / 2, INNER_D / 2
    drawer = [
        ((idp, iw, 0.004), (idp, 0, 0.004)),  # floor
        ((0.006, hw - 0.006, FRONT_H / 2), (-0.006, 0, FRONT_H / 2)),  # front plate
        ((0.005, iw, WALL_H / 2), (INNER_D + 0.005, 0, WALL_H / 2)),  # back wall
        ((idp, 0.005, WALL_H / 2), (idp, iw + 0.005, WALL_H / 2)),  # side walls
        ((idp, 0.005, WALL_H / 2), (idp, -iw - 0.005, WALL_H / 2)),
    ]
    handle = [
        ((0.006, 0.006, HANDLE_HALF_LEN), (HANDLE_X, 0, HANDLE_Z)),  # the vertical bar
        ((-HANDLE_X / 2 - 0.006, 0.005, 0.005), (HANDLE_X / 2 - 0.006, 0, HANDLE_Z + HANDLE_HALF_LEN - 0.005)),
        ((-HANDLE_X / 2 - 0.006, 0.005, 0.005), (HANDLE_X / 2 - 0.006, 0, HANDLE_Z - HANDLE_HALF_LEN + 0.005)),
    ]
    masses, cols, viss, poss, parents, types, axes = [], [], [], [], [], [], []
    links = {}
    for name in DRAWERS:
        dcol, dvis = _boxes(client, drawer, front_rgba)
        hcol, hvis = _boxes(client, handle, handle_rgba)
        links[name] = len(masses)
        masses += [0.5, 0.05]
        cols += [dcol, hcol]
        viss += [dvis, hvis]
        poss += [(0.0, 0.0, SLOT_Z[name] + 0.002), (0.0, 0.0, 0.0)]
        parents += [0, len(masses) - 1]  # drawer on the base; handle (1-based index) on its drawer
        types += [p.JOINT_PRISMATIC, p.JOINT_FIXED]
        axes += [(-1.0, 0.0, 0.0), (0.0, 0.0, 1.0)]
    n = len(masses)
    body = p.createMultiBody(
        baseMass=0.0, baseCollisionShapeIndex=base_col, baseVisualShapeIndex=base_vis,
        basePosition=pos, baseOrientation=(0, 0, 0, 1),
        linkMasses=masses, linkCollisionShapeIndices=cols, linkVisualShapeIndices=viss,
        linkPositions=poss, linkOrientations=[(0, 0, 0, 1)] * n,
        linkInertialFramePositions=[(0, 0, 0)] * n, linkInertialFrameOrientations=[(0, 0, 0, 1)] * n,
        linkParentIndices=parents, linkJointTypes=types, linkJointAxis=axes,
        useMaximalCoordinates=False, physicsClientId=client,
    )
    p.changeVisualShape(body, -1, rgbaColor=body_rgba, physicsClientId=client)
    for name, j in links.items():
        p.changeVisualShape(body, j, rgbaColor=front_rgba, physicsClientId=client)
        p.changeVisualShape(body, j + 1, rgbaColor=handle_rgba, physicsClientId=client)
        p.changeDynamics(body, j, lateralFriction=1.0, jointLowerLimit=0.0, jointUpperLimit=TRAVEL,
                         physicsClientId=client)
        p.changeDynamics(body, j + 1, lateralFriction=1.2, physicsClientId=client)
        # a weak velocity motor acts as sliding friction: a drawer stays where it was left
        p.setJointMotorControl2(body, j, p.VELOCITY_CONTROL, targetVelocity=0.0, force=3.0, physicsClientId=client)
    return Cabinet(body=body, base_pos=np.asarray(pos, dtype=np.float64), links=links)
