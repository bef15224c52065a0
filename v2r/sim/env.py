"""``Env``: one episode of one task, for the robot (or the simulated hand), at the policy's control rate.

    with Env("open middle drawer", seed=3, image_size=128) as env:
        frame = env.observe()                 # (H, W, 3) uint8 from the robot's head camera
        env.step(action)                      # (11,) action: EE deltas through IK, gripper, 48 physics substeps
        ...
        env.step(terminate_action)            # or env.terminate()
        env.evaluate()                        # {"milestones": {...}, "success": bool, "progress": 0..4,
                                              #  "first_held", "held_other_first", "closest_m": see v2r.sim.tasks}

``seed`` is the *scene* seed: it fixes the object layout, the distractors and how everything looks, so two
``Env``s with the same task and seed start identical (co-located human–robot episodes use this).
``transfer_object`` builds a cross-object transfer trial: the task's object is replaced by that one.
"""

from __future__ import annotations

import numpy as np

from v2r.actions import ACTION_DIM, ActionSpace, Mode
from v2r.errors import UserError
from v2r.sim import cabinet as cab
from v2r.sim.objects import MAIN_OBJECTS, OBJECTS
from v2r.sim.randomize import Camera, hindsight_camera, sample_appearance
from v2r.sim.tasks import Judge, TaskSpec, _free_xy, _yaw_quat, get_task, transfer_spec
from v2r.sim.transforms import action_rot_to_rotvec, quat_from_rotvec, quat_mul, slerp, top_down
from v2r.sim.world import PHYSICS_HZ, Layout, World

EMBODIMENTS = ("robot", "human")
# What each pixel of a frame shows, as ``Env.observe_classes`` labels it (``v2r pretrain`` learns to see them).
SCENE_CLASSES = ("background", "counter", "cabinet", *(f"{d} drawer" for d in cab.DRAWERS), "drawer handle",
                 "robot arm", "robot gripper", "human hand", *OBJECTS)
_LINK_BITS = 24


def _all_objects_layout(rng: np.random.Generator) -> Layout:
    placed, objects = [], {}
    for name in MAIN_OBJECTS:
        xy = _free_xy(rng, OBJECTS[name].radius, placed, tries=400)
        if xy is None:
            continue
        placed.append((xy, OBJECTS[name].radius))
        objects[name] = ((float(xy[0]), float(xy[1]), OBJECTS[name].half_height + 0.002),
                         _yaw_quat(rng.uniform(-np.pi, np.pi)))
    return Layout(objects=objects, drawers={d: 0.0 for d in cab.DRAWERS})


class Env:
    """A PyBullet episode. ``task=None`` gives a scene with all the benchmark's main objects (no judge).

    Args:
        task: a task name of any suite (see ``v2r.sim.tasks.suite_tasks``), or None.
        seed: scene seed (layout, distractors, colours, light, camera jitter).
        image_size: side of the square camera image in pixels.
        embodiment: "robot" (the Panda) or "human" (the kinematic hand; no robot in the scene).
        control_hz: control steps per second; physics runs at 240 Hz underneath.
        camera: "head" (the robot's head camera), "hindsight" (a randomised robot-like view), or a ``Camera``.
        transfer_object: replace the task's object by this one (cross-object motion transfer).
        hand_style: the hand's look (``v2r.sim.hand.HandStyle``); drawn from ``seed`` if None.
        n_distractors: fix the number of distractors (default: 0–3 from the seed).
    """

    def __init__(self, task: str | None, seed: int, image_size: int = 128, *, embodiment: str = "robot",
                 control_hz: float = 5.0, camera: str | Camera = "head", transfer_object: str | None = None,
                 hand_style=None, n_distractors: int | None = None) -> None:
        if embodiment not in EMBODIMENTS:
            raise UserError(f"unknown embodiment {embodiment!r}; choose robot or human")
        if PHYSICS_HZ % control_hz:
            raise UserError(f"control rate {control_hz} Hz must divide the physics rate {PHYSICS_HZ} Hz")
        self.spec: TaskSpec | None = None
        if task is not None:
            self.spec = transfer_spec(task, transfer_object) if transfer_object else get_task(task)
        self.seed = int(seed)
        self.embodiment = embodiment
        self.control_hz = float(control_hz)
        self.substeps = int(PHYSICS_HZ // control_hz)
        self.action_space = ActionSpace()
        rng = np.random.default_rng([self.seed, 7])  # the scene's own stream, independent of the episode's
        appearance = sample_appearance(rng)
        if self.spec is None:
            layout = _all_objects_layout(rng)
        else:
            exclude = (get_task(self.spec.prompt_task).target,) if self.spec.prompt_task else ()
            layout = self.spec.sample_layout(rng, n_distractors, exclude=exclude)
        self.world = World(layout, appearance, image_size)
        if camera == "hindsight":
            self.camera = hindsight_camera(np.random.default_rng([self.seed, 11]))
        elif camera == "head":
            self.camera = appearance.camera
        elif isinstance(camera, Camera):
            self.camera = camera
        else:
            raise UserError(f"unknown camera {camera!r}; choose head or hindsight")
        w = self.world
        candidates = [(b, -1) for b in w.objects.values()]
        candidates += [(w.cabinet.body, j + 1) for j in w.cabinet.links.values()]
        w.settle(0.25)
        if embodiment == "robot":
            from v2r.sim.robot import Panda

            self.agent = Panda(w.client, candidates)
            self.agent.update_grasp()
        else:
            from v2r.sim.hand import Hand, sample_style

            style = hand_style or sample_style(np.random.default_rng([self.seed, 13]))
            start = np.array([0.3, -0.2 if style.side == "right" else 0.1, 0.3])  # in view, on its side
            self.agent = Hand(w, style, candidates, start, top_down(-0.5 if style.side == "right" else 0.5))
        self.judge = Judge(self.spec, w, self.agent) if self.spec else None
        self.terminated = False
        self.steps = 0

    # --- the loop ----------------------------------------------------------------------------------------
    def observe(self) -> np.ndarray:
        """The current camera image, (H, W, 3) uint8."""
        return self.world.render(self.camera)

    def observe_classes(self) -> tuple[np.ndarray, np.ndarray]:
        """The camera image and what each of its pixels shows: (H, W) uint8 indices into ``SCENE_CLASSES``."""
        rgb, raw = self.world.render(self.camera, segmentation=True)
        body = np.where(raw < 0, -1, raw & ((1 << _LINK_BITS) - 1))
        link = np.where(raw < 0, -2, (raw >> _LINK_BITS) - 1)
        out = np.zeros(raw.shape, np.uint8)
        index = SCENE_CLASSES.index
        w = self.world
        out[body == w.counter] = index("counter")
        for name, uid in w.objects.items():
            out[body == uid] = index(name)
        cabinet = body == w.cabinet.body
        out[cabinet] = index("cabinet")
        for drawer, j in w.cabinet.links.items():
            out[cabinet & (link == j)] = index(f"{drawer} drawer")
            out[cabinet & (link == j + 1)] = index("drawer handle")
        if self.embodiment == "robot":
            from v2r.sim.robot import HAND_LINK

            arm = body == self.agent.body
            out[arm] = index("robot arm")
            out[arm & (link >= HAND_LINK)] = index("robot gripper")
        else:
            for uid in (self.agent.body, self.agent.forearm, self.agent.sleeve):
                if uid is not None:
                    out[body == uid] = index("human hand")
        return rgb, out

    def proprio(self) -> np.ndarray:
        """(8,) float32: end-effector (or hand) position, orientation quaternion xyzw, closedness."""
        return self.agent.proprio()

    def ee_target(self) -> tuple[np.ndarray, np.ndarray]:
        """The commanded end-effector pose (what the next action's deltas are added to)."""
        if self.embodiment == "robot":
            return self.agent.target_pos.copy(), self.agent.target_quat.copy()
        return self.agent.pos.copy(), self.agent.quat.copy()

    def step(self, action: np.ndarray) -> None:
        """Apply one 11-d action for one control step. Mode terminate ends the episode (no motion)."""
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (ACTION_DIM,) or not np.all(np.isfinite(a)):
            raise UserError(f"an action must be {ACTION_DIM} finite numbers, got shape {a.shape}")
        if self.terminated:
            return
        self.steps += 1
        if int(round(a[0])) == Mode.TERMINATE:
            self.terminate()
            return
        if self.embodiment == "robot":
            # the robot cannot exceed its action ranges; the hand (a person) is not bound by them
            lo, hi = np.asarray(self.action_space.low), np.asarray(self.action_space.high)
            a = np.clip(a, lo, hi)
        dpos, drot, close = a[1:4], action_rot_to_rotvec(a[4:7]), float(a[7])
        if self.embodiment == "robot":
            self._step_robot(dpos, drot, close)
        else:
            self._step_hand(dpos, drot, close)
        if self.judge:
            self.judge.update()

    def _step_robot(self, dpos, drot, close) -> None:
        robot, w = self.agent, self.world
        p0, q0, p1, q1 = robot.command(dpos, drot, close)
        per = max(1, self.substeps // 6)
        for i in range(self.substeps):
            if i % per == 0:
                t = min(1.0, (i + per) / self.substeps)
                robot.track(p0 + (p1 - p0) * t, slerp(q0, q1, t))
            w.step_physics()
            if i % 4 == 3:
                robot.update_grasp()

    def _step_hand(self, dpos, drot, close) -> None:
        hand, w = self.agent, self.world
        p0, q0 = hand.pos.copy(), hand.quat.copy()
        p1 = p0 + dpos
        q1 = quat_mul(quat_from_rotvec(drot), q0)
        q1 /= np.linalg.norm(q1)
        for i in range(self.substeps):
            t = (i + 1) / self.substeps
            # fingers close (or open) in the first quarter of the step, like a quick human grasp
            c = hand.closedness + (close - hand.closedness) * min(1.0, 4 * t)
            hand.move_to(p0 + (p1 - p0) * t, slerp(q0, q1, t), c if abs(close - c) > 1e-6 else close)
            w.step_physics()

    def terminate(self) -> None:
        """Tell the environment the policy terminated (same as stepping a mode = terminate action)."""
        if not self.terminated:
            self.terminated = True
            if self.judge:
                self.judge.update(terminated=True)

    def evaluate(self) -> dict:
        """Ordered milestones and success, judged from simulator state (see ``v2r.sim.tasks``)."""
        if self.judge is None:
            raise UserError("this scene has no task (task=None): nothing to evaluate")
        out = self.judge.evaluate()
        out["terminated_by_policy"] = self.terminated
        out["steps"] = self.steps
        return out

    def close(self) -> None:
        self.world.close()

    def __enter__(self) -> "Env":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
