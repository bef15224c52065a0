"""The benchmark's objects, built from primitives in code (no meshes to ship or download).

Each object's body frame has z = "up" in its natural resting pose and x along its longest side, so a top-down
grasp closes across body y. Distinct colours and silhouettes matter more than realism: the policy sees them
at 64×64 px.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

# Objects of the paper's evaluation tasks.
MAIN_OBJECTS = ("coke can", "water bottle", "rxbar chocolate", "green rice chip bag", "green jalapeno chip bag", "apple")
# Out-of-distribution objects for cross-object motion transfer (paper §IV-D), also used as distractors.
TRANSFER_OBJECTS = ("orange", "green can", "banana", "pink soft toy", "wrist watch", "stapler")
# Distractor-only objects.
EXTRA_OBJECTS = ("blue cup",)


@dataclass(frozen=True)
class Part:
    shape: str  # box | cylinder | sphere
    size: tuple[float, ...]  # box: half extents; cylinder: (radius, length); sphere: (radius,)
    rgba: tuple[float, float, float, float]
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    collide: bool = True


@dataclass(frozen=True)
class ObjectSpec:
    name: str
    parts: tuple[Part, ...]
    half_height: float  # body origin above the table when resting upright
    radius: float  # footprint radius, for placing objects apart
    grip_width: float  # width across body y, what the fingers close on
    mass: float = 0.15
    round: bool = False  # rolls: keep lying objects from spinning away with extra rolling friction


def _cyl(r, h, rgba, z=0.0, collide=True):
    return Part("cylinder", (r, h), rgba, (0.0, 0.0, z), collide)


def _box(hx, hy, hz, rgba, pos=(0.0, 0.0, 0.0), collide=True):
    return Part("box", (hx, hy, hz), rgba, pos, collide)


def _sph(r, rgba, pos=(0.0, 0.0, 0.0), collide=True):
    return Part("sphere", (r,), rgba, pos, collide)


WHITE = (0.95, 0.95, 0.95, 1)
SILVER = (0.75, 0.75, 0.78, 1)
BLACK = (0.08, 0.08, 0.08, 1)

OBJECTS: dict[str, ObjectSpec] = {o.name: o for o in [
    # Its top is told from its bottom from the side (the white band and the silver neck at the top end): laid on
    # its side, which way it must turn to stand up is otherwise a coin flip no camera sees (version 3).
    ObjectSpec("coke can", (
        _cyl(0.033, 0.12, (0.85, 0.04, 0.04, 1)),
        _cyl(0.0335, 0.025, WHITE, z=0.033, collide=False),
        _cyl(0.0335, 0.014, SILVER, z=0.053, collide=False),
        _cyl(0.028, 0.004, SILVER, z=0.06, collide=False),
    ), half_height=0.06, radius=0.04, grip_width=0.066, round=True),
    ObjectSpec("water bottle", (
        _cyl(0.032, 0.19, (0.45, 0.75, 1.0, 1)),
        _cyl(0.0325, 0.05, (0.1, 0.35, 0.9, 1), z=0.0, collide=False),
        _cyl(0.016, 0.03, WHITE, z=0.105, collide=False),
    ), half_height=0.095, radius=0.04, grip_width=0.064, mass=0.2, round=True),
    ObjectSpec("rxbar chocolate", (
        _box(0.06, 0.0225, 0.015, (0.32, 0.17, 0.07, 1)),
        _box(0.025, 0.0228, 0.0152, (0.95, 0.85, 0.2, 1), collide=False),
    ), half_height=0.015, radius=0.065, grip_width=0.045, mass=0.1),
    ObjectSpec("green rice chip bag", (
        _box(0.07, 0.03, 0.0225, (0.55, 0.88, 0.35, 1)),
        _box(0.02, 0.0303, 0.0228, WHITE, collide=False),
    ), half_height=0.0225, radius=0.075, grip_width=0.06, mass=0.08),
    ObjectSpec("green jalapeno chip bag", (
        _box(0.07, 0.03, 0.0225, (0.05, 0.4, 0.12, 1)),
        _box(0.02, 0.0303, 0.0228, (0.9, 0.15, 0.08, 1), collide=False),
    ), half_height=0.0225, radius=0.075, grip_width=0.06, mass=0.08),
    ObjectSpec("apple", (
        _sph(0.036, (0.6, 0.03, 0.1, 1)),
        _cyl(0.004, 0.02, (0.35, 0.2, 0.05, 1), z=0.042, collide=False),
        _box(0.01, 0.005, 0.002, (0.2, 0.7, 0.1, 1), pos=(0.01, 0.0, 0.04), collide=False),
    ), half_height=0.036, radius=0.042, grip_width=0.072, round=True),
    ObjectSpec("orange", (
        _sph(0.035, (1.0, 0.5, 0.02, 1)),
        _sph(0.006, (0.2, 0.45, 0.1, 1), pos=(0.0, 0.0, 0.033), collide=False),
    ), half_height=0.035, radius=0.042, grip_width=0.07, round=True),
    ObjectSpec("green can", (
        _cyl(0.033, 0.12, (0.1, 0.7, 0.25, 1)),
        _cyl(0.0335, 0.03, SILVER, z=0.02, collide=False),
    ), half_height=0.06, radius=0.04, grip_width=0.066, round=True),
    ObjectSpec("banana", (
        _box(0.085, 0.0175, 0.0175, (0.98, 0.85, 0.12, 1)),
        _box(0.008, 0.012, 0.012, (0.3, 0.22, 0.05, 1), pos=(0.09, 0.0, 0.0), collide=False),
        _box(0.006, 0.01, 0.01, (0.3, 0.22, 0.05, 1), pos=(-0.088, 0.0, 0.0), collide=False),
    ), half_height=0.0175, radius=0.09, grip_width=0.035, mass=0.12),
    ObjectSpec("pink soft toy", (
        _sph(0.034, (1.0, 0.55, 0.72, 1)),
        _sph(0.024, (1.0, 0.6, 0.76, 1), pos=(0.04, 0.0, 0.012)),
        _cyl(0.011, 0.012, (0.95, 0.4, 0.6, 1), z=0.0, collide=False),
        _sph(0.009, (0.95, 0.42, 0.62, 1), pos=(0.035, 0.018, 0.04), collide=False),
        _sph(0.009, (0.95, 0.42, 0.62, 1), pos=(0.035, -0.018, 0.04), collide=False),
    ), half_height=0.034, radius=0.06, grip_width=0.068, mass=0.08, round=True),
    ObjectSpec("wrist watch", (
        _cyl(0.022, 0.026, SILVER),
        _cyl(0.018, 0.027, (0.1, 0.12, 0.3, 1), collide=False),
        _box(0.055, 0.012, 0.005, BLACK, pos=(0.0, 0.0, -0.008), collide=False),  # the strap: looks only
    ), half_height=0.013, radius=0.06, grip_width=0.044, mass=0.08, round=True),
    ObjectSpec("stapler", (
        _box(0.065, 0.02, 0.02, (0.15, 0.15, 0.17, 1)),
        _box(0.06, 0.0205, 0.006, (0.85, 0.1, 0.3, 1), pos=(0.0, 0.0, 0.016), collide=False),
    ), half_height=0.02, radius=0.07, grip_width=0.04, mass=0.15),
    ObjectSpec("blue cup", (
        _cyl(0.035, 0.09, (0.12, 0.3, 0.85, 1)),
        _cyl(0.029, 0.004, (0.05, 0.12, 0.4, 1), z=0.044, collide=False),
    ), half_height=0.045, radius=0.042, grip_width=0.07, round=True),
]}


def _shape_kwargs(part: Part, visual: bool) -> dict:
    if part.shape == "box":
        return {"shapeType": p.GEOM_BOX, "halfExtents": part.size}
    if part.shape == "cylinder":
        key = "length" if visual else "height"
        return {"shapeType": p.GEOM_CYLINDER, "radius": part.size[0], key: part.size[1]}
    return {"shapeType": p.GEOM_SPHERE, "radius": part.size[0]}


def spawn(client: int, name: str, pos, orn) -> int:
    """Create the named object as a dynamic body; returns its body id."""
    spec = OBJECTS[name]
    vis = [p.createVisualShape(rgbaColor=part.rgba, visualFramePosition=part.pos, physicsClientId=client,
                               **_shape_kwargs(part, True)) for part in spec.parts]
    col_parts = [part for part in spec.parts if part.collide]
    if len(col_parts) == 1:
        col = p.createCollisionShape(collisionFramePosition=col_parts[0].pos, physicsClientId=client,
                                     **_shape_kwargs(col_parts[0], False))
    else:
        col = p.createCollisionShapeArray(
            shapeTypes=[_shape_kwargs(q, False)["shapeType"] for q in col_parts],
            halfExtents=[q.size if q.shape == "box" else (0, 0, 0) for q in col_parts],
            radii=[q.size[0] if q.shape != "box" else 0 for q in col_parts],
            lengths=[q.size[1] if q.shape == "cylinder" else 0 for q in col_parts],
            collisionFramePositions=[q.pos for q in col_parts],
            physicsClientId=client,
        )
    # The first visual part is the base's own shape; the rest ride on massless fixed links so that every part
    # keeps its own colour (a multi-shape visual array takes only one colour in TinyRenderer).
    n = len(vis) - 1
    body = p.createMultiBody(
        baseMass=spec.mass, baseCollisionShapeIndex=col, baseVisualShapeIndex=vis[0],
        basePosition=pos, baseOrientation=orn,
        linkMasses=[0.0] * n, linkCollisionShapeIndices=[-1] * n, linkVisualShapeIndices=vis[1:],
        linkPositions=[(0, 0, 0)] * n, linkOrientations=[(0, 0, 0, 1)] * n,
        linkInertialFramePositions=[(0, 0, 0)] * n, linkInertialFrameOrientations=[(0, 0, 0, 1)] * n,
        linkParentIndices=[0] * n, linkJointTypes=[p.JOINT_FIXED] * n, linkJointAxis=[(0, 0, 1)] * n,
        physicsClientId=client,
    )
    p.changeDynamics(body, -1, lateralFriction=1.0, spinningFriction=0.002,
                     rollingFriction=0.002 if spec.round else 0.0, physicsClientId=client)
    return body


def vertical_extent(name: str, quat) -> tuple[float, float]:
    """How far the object's collision shapes reach (below, above) its origin in orientation ``quat``."""
    from v2r.sim.transforms import matrix_from_quat

    r = matrix_from_quat(quat)
    below, above = 0.0, 0.0
    for part in OBJECTS[name].parts:
        if not part.collide:
            continue
        cz = float((r @ np.asarray(part.pos))[2])
        if part.shape == "sphere":
            e = part.size[0]
        elif part.shape == "box":
            e = float(sum(abs(r[2, i]) * part.size[i] for i in range(3)))
        else:
            radius, length = part.size
            c = abs(r[2, 2])  # cylinder axis vs vertical
            e = float(radius * np.sqrt(max(0.0, 1 - c * c)) + length / 2 * c)
        below, above = max(below, e - cz), max(above, e + cz)
    return below, above


def lying_orientation(direction: float, axis: str = "x") -> np.ndarray:
    """An object on its side with its body z horizontal, pointing along world yaw ``direction``.

    ``axis`` = "x" turns it about body x (body x stays horizontal: cans, bottles, round things);
    "y" turns it about body y, which stands an elongated object on its end (body x vertical).
    """
    from v2r.sim.transforms import quat_from_rotvec, quat_mul

    if axis == "x":
        return quat_mul(quat_from_rotvec((0, 0, direction - np.pi / 2)), quat_from_rotvec((-np.pi / 2, 0, 0)))
    return quat_mul(quat_from_rotvec((0, 0, direction)), quat_from_rotvec((0, np.pi / 2, 0)))
