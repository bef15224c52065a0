"""The physical scene: one PyBullet client in DIRECT mode with the counter, the cabinet and the objects.

Everything takes the client id explicitly; there is never a global connection. Physics runs at 240 Hz.
The world frame has the robot's base at the origin on the counter, x pointing away from the robot, z up;
the counter's surface is z = 0.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np
import pybullet as p
import pybullet_data

from v2r.sim import cabinet as cab
from v2r.sim.objects import spawn
from v2r.sim.randomize import Appearance, Camera

PHYSICS_HZ = 240
CABINET_POS = (0.60, 0.32, 0.0)
# Where task objects are placed on the counter: in front of the robot, clear of the opening drawers.
COUNTER_REGION = ((0.32, 0.58), (-0.22, 0.12))
COUNTER_BOUNDS = ((-0.15, 1.0), (-0.6, 0.6))  # the counter top itself


@dataclass
class Layout:
    """Initial state: every object's pose and every drawer's opening."""

    objects: dict[str, tuple[tuple[float, float, float], tuple[float, float, float, float]]]
    drawers: dict[str, float] = field(default_factory=lambda: {d: 0.0 for d in cab.DRAWERS})


class World:
    """Counter, cabinet and objects in a fresh PyBullet client. Close it (or use ``with``) to free the client."""

    def __init__(self, layout: Layout, appearance: Appearance, image_size: int) -> None:
        self.client = p.connect(p.DIRECT)
        self.image_size = int(image_size)
        self.appearance = appearance
        self.camera = appearance.camera
        c = self.client
        p.resetSimulation(physicsClientId=c)
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        p.setTimeStep(1.0 / PHYSICS_HZ, physicsClientId=c)
        p.setPhysicsEngineParameter(numSolverIterations=60, deterministicOverlappingPairs=1, physicsClientId=c)
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=c)
        self._build_static(appearance)
        self.cabinet = cab.build_cabinet(c, CABINET_POS, appearance.cabinet_rgba, appearance.drawer_rgba,
                                         appearance.handle_rgba)
        for d, q in layout.drawers.items():
            self.cabinet.set_q(c, d, q)
        self.objects: dict[str, int] = {}
        for name, (pos, orn) in layout.objects.items():
            self.objects[name] = spawn(c, name, pos, orn)
        self._proj = None

    def _build_static(self, a: Appearance) -> None:
        c = self.client
        (x0, x1), (y0, y1) = COUNTER_BOUNDS
        half = ((x1 - x0) / 2, (y1 - y0) / 2, 0.02)
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=a.counter_rgba, physicsClientId=c)
        self.counter = p.createMultiBody(0, col, vis, basePosition=((x0 + x1) / 2, (y0 + y1) / 2, -0.02),
                                         physicsClientId=c)
        p.changeDynamics(self.counter, -1, lateralFriction=0.8, physicsClientId=c)
        if a.counter_texture:
            tex = p.loadTexture(os.path.join(pybullet_data.getDataPath(), a.counter_texture), physicsClientId=c)
            p.changeVisualShape(self.counter, -1, textureUniqueId=tex, rgbaColor=a.counter_rgba, physicsClientId=c)
        fvis = p.createVisualShape(p.GEOM_BOX, halfExtents=(3, 3, 0.01), rgbaColor=a.floor_rgba, physicsClientId=c)
        self.floor = p.createMultiBody(0, -1, fvis, basePosition=(0, 0, -0.8), physicsClientId=c)

    # --- state -------------------------------------------------------------------------------------------
    def pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        pos, orn = p.getBasePositionAndOrientation(self.objects[name], physicsClientId=self.client)
        return np.asarray(pos), np.asarray(orn)

    def drawer_q(self, drawer: str) -> float:
        return self.cabinet.q(self.client, drawer)

    def step_physics(self, n: int = 1) -> None:
        for _ in range(n):
            p.stepSimulation(physicsClientId=self.client)

    def settle(self, seconds: float = 0.3) -> None:
        self.step_physics(int(seconds * PHYSICS_HZ))

    # --- camera ------------------------------------------------------------------------------------------
    def render(self, camera: Camera | None = None, *, segmentation: bool = False):
        """RGB (H, W, 3) uint8 from ``camera`` (default: this scene's head camera), TinyRenderer, no shadows.

        With ``segmentation`` also PyBullet's (H, W) int32 mask: body id + (link index + 1) << 24, −1 for nothing.
        """
        cam = camera or self.camera
        s = self.image_size
        view = p.computeViewMatrix(cam.eye, cam.target, cam.up, physicsClientId=self.client)
        proj = p.computeProjectionMatrixFOV(cam.fov, 1.0, 0.05, 4.0, physicsClientId=self.client)
        a = self.appearance
        img = p.getCameraImage(
            s, s, view, proj, renderer=p.ER_TINY_RENDERER, shadow=0,
            flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX if segmentation else p.ER_NO_SEGMENTATION_MASK,
            lightDirection=a.light_direction, lightColor=a.light_colour, lightAmbientCoeff=a.ambient,
            lightDiffuseCoeff=a.diffuse, lightSpecularCoeff=0.05, physicsClientId=self.client,
        )
        rgb = np.asarray(img[2], dtype=np.uint8).reshape(s, s, 4)[:, :, :3].copy()
        if not segmentation:
            return rgb
        return rgb, np.asarray(img[4], dtype=np.int32).reshape(s, s)

    def close(self) -> None:
        if self.client is not None and self.client >= 0:
            try:
                p.disconnect(physicsClientId=self.client)
            except p.error:
                pass
            self.client = -1

    def __enter__(self) -> "World":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:  # a forgotten World must not leak its client
        try:
            self.close()
        except Exception:
            pass
