"""The task registry: what each task asks for, how its episodes start, and how it is judged.

A task's name is its instruction (the paper's wording). Every task has four ordered milestones, the paper's
partial success (§IV): *reached* → *grasped* → *released at the right place* → *terminated*. They are judged
from simulator state only (distances to bounding boxes, which body the gripper or hand holds, poses, joint
positions), and in order: a later milestone never counts without the earlier ones. What each milestone means
per verb:

=============  ===================  ===========================  ==========================================
verb           reached              grasped                      released (third milestone)
=============  ===================  ===========================  ==========================================
pick           gripper within 3 cm  the object is held           still held, lifted ≥ 6 cm off the counter
move near      of the object's      (both fingers closed on it;  let go on the counter ≤ 15 cm (centres)
               bounding box         the hand: attached)          from the reference object
knock over                                                       let go lying down (≥ 60° from how it
                                                                 stood), having been tipped ≥ 45° while held
place upright                                                    let go standing (≤ 20° from upright) on
                                                                 the counter
pick-place on                                                    let go on the counter, outside the drawers
place into                                                       let go inside the drawer
open           gripper within 3 cm  the handle is held           let go with the drawer open ≥ 12 cm
               of the handle
close          gripper within 6 cm  pushed: touching the drawer  drawer closed to ≤ 2 cm, no longer touched
               of the handle        while it slid ≥ 5 cm shut
=============  ===================  ===========================  ==========================================

*terminated*: the policy said so (mode = terminate) with the first three milestones met at that moment.
An episode that ends without the policy terminating (out of steps) has its third milestone judged on the
final state, and *terminated* unmet.

The paper's "Case 2" (the bottle pinched away and landing on its side) is not a success here: without a grasp
the *grasped* milestone is never met, and a bottle that fell after a grasp-and-drop was not tipped while held.

Suites: ``paper9`` (the paper's nine evaluation tasks, Table I), ``all`` (those plus training tasks over the
same verbs with other objects and drawers; no out-of-distribution object is ever manipulated), and
``transfer`` (cross-object motion transfer, §IV-D): each of five prompt tasks with its object replaced by
an out-of-distribution one in the robot's scene, named ``"<prompt task> @ <object>"``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np
import pybullet as p

from v2r.errors import UserError
from v2r.sim import cabinet as cab
from v2r.sim.objects import EXTRA_OBJECTS, MAIN_OBJECTS, OBJECTS, TRANSFER_OBJECTS, lying_orientation, vertical_extent
from v2r.sim.transforms import matrix_from_quat, tilt
from v2r.sim.world import COUNTER_REGION, Layout

VERBS = ("knock over", "move near", "pick", "place upright", "pick-place on", "open", "close", "place into")
MILESTONES = {
    "pick": ("reached", "grasped", "lifted", "terminated"),
    "move near": ("reached", "grasped", "released near", "terminated"),
    "knock over": ("reached", "grasped", "laid down", "terminated"),
    "place upright": ("reached", "grasped", "released upright", "terminated"),
    "pick-place on": ("reached", "grasped", "released on counter", "terminated"),
    "place into": ("reached", "grasped", "released in drawer", "terminated"),
    "open": ("reached", "grasped", "released open", "terminated"),
    "close": ("reached", "pushed", "released closed", "terminated"),
}
REACH_DIST = 0.03
REACH_DIST_CLOSE = 0.06  # a drawer is pushed shut on its front, beside the handle
NEAR_DIST = 0.15
LIFT_HEIGHT = 0.06
OPEN_MIN = 0.12
CLOSED_MAX = 0.02
PUSH_MIN = 0.05
DISTRACTOR_POOL = tuple(o for o in MAIN_OBJECTS + TRANSFER_OBJECTS + EXTRA_OBJECTS)


class UnknownTaskError(UserError):
    pass


@dataclass(frozen=True)
class TaskSpec:
    """One task. ``name`` is the instruction; ``target`` the object acted on (None for open/close);
    ``reference`` the object to move near; ``drawer`` the drawer involved; ``prompt_task`` for a transfer
    trial, the task whose prompt video is shown (its object replaced by ``target``)."""

    name: str
    verb: str
    target: str | None = None
    reference: str | None = None
    drawer: str | None = None
    prompt_task: str | None = None

    @property
    def instruction(self) -> str:
        return self.prompt_task or self.name

    @property
    def objects(self) -> tuple[str, ...]:
        return tuple(o for o in (self.target, self.reference) if o)

    @property
    def milestones(self) -> tuple[str, ...]:
        return MILESTONES[self.verb]

    # --- initial state -----------------------------------------------------------------------------------
    def sample_layout(self, rng: np.random.Generator, n_distractors: int | None = None,
                      exclude: tuple[str, ...] = ()) -> Layout:
        """Object poses and drawer openings for one episode; 0–3 distractors unless ``n_distractors`` says."""
        drawers = {d: 0.0 for d in cab.DRAWERS}
        if self.verb in ("close",):
            drawers[self.drawer] = float(rng.uniform(0.15, 0.19))
        if self.verb == "place into":
            drawers[self.drawer] = float(rng.uniform(0.17, 0.19))
        if self.verb == "pick-place on":  # wide open: room to grasp well in front of the drawers above
            drawers[self.drawer] = float(rng.uniform(0.2, 0.22))
        objects: dict = {}
        placed: list[tuple[np.ndarray, float]] = []
        if self.verb == "pick-place on":
            spec = OBJECTS[self.target]
            q = drawers[self.drawer]
            floor = cab.SLOT_Z[self.drawer] + 0.012
            # towards the drawer's front: over the object the wrist must stay clear of the handle above
            y = 0.32 + rng.uniform(-0.05, 0.05)
            yaw = rng.uniform(-0.3, 0.3) + (np.pi if rng.random() < 0.5 else 0.0)  # long side along x
            half = _extent(spec, yaw, 0)
            x = max(0.6 - q + 0.012 + half, 0.6 - q / 2 - 0.03 + rng.uniform(-0.01, 0.01))
            objects[self.target] = ((x, y, floor + spec.half_height + 0.002), _yaw_quat(yaw))
        if self.verb == "move near":
            # target and reference far enough apart that the move is a real move
            for _ in range(200):
                a, b = _sample_xy(rng, self.target), _sample_xy(rng, self.reference)
                if np.linalg.norm(a - b) > 0.22:
                    break
            for name, xy in ((self.target, a), (self.reference, b)):
                objects[name] = self._resting_pose(name, xy, rng)
                # keep distractors out of the reference's neighbourhood: room to put the object down
                placed.append((xy, OBJECTS[name].radius + (0.1 if name == self.reference else 0.0)))
        elif self.target and self.verb != "pick-place on":
            region = {"knock over": KNOCK_REGION, "place upright": KNOCK_REGION,
                      "place into": OPEN_DRAWER_REGION}.get(self.verb)
            xy = _sample_xy(rng, self.target, region=region)
            objects[self.target] = self._resting_pose(self.target, xy, rng)
            placed.append((xy, OBJECTS[self.target].radius))
        n = int(rng.integers(0, 4)) if n_distractors is None else n_distractors
        pool = [o for o in DISTRACTOR_POOL if o not in objects and o not in exclude]
        for name in rng.permutation(pool)[:n]:
            xy = _free_xy(rng, OBJECTS[name].radius, placed)
            if xy is None:
                continue
            placed.append((xy, OBJECTS[name].radius))
            objects[str(name)] = (
                (float(xy[0]), float(xy[1]), OBJECTS[name].half_height + 0.002), _yaw_quat(rng.uniform(-np.pi, np.pi)))
        return Layout(objects=objects, drawers=drawers)

    def _resting_pose(self, name: str, xy: np.ndarray, rng: np.random.Generator):
        spec = OBJECTS[name]
        if self.verb == "place upright" and name == self.target:
            # on its side, body z pointing sideways (±20° off the tangent): the grasp that stands it up then
            # turns about an axis pointing away from the robot, which the Panda's wrist can do
            side = np.pi / 2 if rng.random() < 0.5 else -np.pi / 2
            outward = np.arctan2(xy[1], xy[0]) + side + rng.uniform(-0.35, 0.35)
            lie = LIE_AXIS.get(name, "x")
            return ((float(xy[0]), float(xy[1]), lying_height(name) + 0.002), tuple(lying_orientation(outward, lie)))
        yaw = _grasp_friendly_yaw(rng, *xy)
        if self.verb == "knock over" and spec.parts[0].shape == "box":
            yaw += np.pi / 2  # short side along the radial line: the knock-over grasp closes along it
        return ((float(xy[0]), float(xy[1]), spec.half_height + 0.002), _yaw_quat(yaw))


# Elongated objects lie by turning about body y (so the fingers can still close across a short side).
LIE_AXIS = {"banana": "y", "stapler": "y", "rxbar chocolate": "y",
            "green rice chip bag": "y", "green jalapeno chip bag": "y"}
KNOCK_REGION = ((0.34, 0.50), (-0.2, 0.04))  # turning things over: clear of the cabinet, within the wrist's reach
OPEN_DRAWER_REGION = ((0.32, 0.58), (-0.22, 0.03))  # the Panda hand must not catch the open drawer's front


def lying_height(name: str) -> float:
    """Height of the body origin above the counter when the object lies on its side."""
    return vertical_extent(name, lying_orientation(0.0, LIE_AXIS.get(name, "x")))[0]


def _extent(spec, yaw: float, axis: int) -> float:
    """Half-width of an upright object's main shape along world x (axis 0) or y (1) at ``yaw``."""
    part = spec.parts[0]
    if part.shape != "box":
        return part.size[0]
    c, s = abs(np.cos(yaw)), abs(np.sin(yaw))
    hx, hy = part.size[0], part.size[1]
    return float(hx * c + hy * s) if axis == 0 else float(hx * s + hy * c)


def _yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, float(np.sin(yaw / 2)), float(np.cos(yaw / 2)))


def _grasp_friendly_yaw(rng: np.random.Generator, x: float, y: float) -> float:
    """Object yaw within ±50° of the radial direction: a top-down grasp across body y then needs little wrist
    rotation (objects with a long side would otherwise often need the wrist at its limit)."""
    return float(np.arctan2(y, x) + rng.uniform(-0.9, 0.9))


def _sample_xy(rng: np.random.Generator, name: str, region=None) -> np.ndarray:
    (x0, x1), (y0, y1) = region or COUNTER_REGION
    r = min(OBJECTS[name].radius, 0.05)
    return np.array([rng.uniform(x0 + r * 0.3, x1 - r * 0.3), rng.uniform(y0 + r * 0.3, y1 - r * 0.3)])


def _free_xy(rng: np.random.Generator, radius: float, placed, tries: int = 60) -> np.ndarray | None:
    (x0, x1), (y0, y1) = COUNTER_REGION
    for _ in range(tries):
        xy = np.array([rng.uniform(x0 - 0.02, x1 + 0.04), rng.uniform(y0 - 0.06, y1)])
        if all(np.linalg.norm(xy - q) > radius + r + 0.02 for q, r in placed):
            return xy
    return None


# --- judging -----------------------------------------------------------------------------------------------

class Agent(Protocol):
    """What the judge needs to know about whoever acts (``robot.Panda`` or ``hand.Hand``)."""

    def grasp_point(self) -> np.ndarray: ...
    def held(self) -> tuple[int, int] | None: ...
    def touching(self, body: int, link: int | None = None) -> bool: ...


@dataclass
class Progress:
    """Milestones met so far (ordered), plus the running facts some verbs need."""

    met: list[bool]
    max_tilt_held: float = 0.0
    initial_up: np.ndarray | None = None
    initial_q: float = 0.0

    @property
    def count(self) -> int:
        return sum(self.met)


def aabb_distance(client: int, body: int, link: int, point: np.ndarray) -> float:
    lo, hi = (np.asarray(v) for v in p.getAABB(body, link, physicsClientId=client))
    return float(np.linalg.norm(np.maximum(0.0, np.maximum(lo - point, point - hi))))


class Judge:
    """Follows one episode of one task and decides its milestones from simulator state."""

    def __init__(self, spec: TaskSpec, world, agent: Agent) -> None:
        self.spec, self.world, self.agent = spec, world, agent
        self.progress = Progress(met=[False] * 4)
        self.terminated = False
        # what the agent took hold of first (an object's name, "<drawer> drawer handle", "cabinet"), or None:
        # tells a grasp of the wrong object from no grasp at all
        self.first_held: str | None = None
        self.closest = float("inf")  # the grasp point's closest approach to the target (m), until reached
        if spec.target:
            _, orn = world.pose(spec.target)
            self.progress.initial_up = matrix_from_quat(orn)[:, 2]
        if spec.drawer:
            self.progress.initial_q = world.drawer_q(spec.drawer)

    def _target_ref(self) -> tuple[int, int]:
        s, w = self.spec, self.world
        if s.verb in ("open", "close"):
            return w.cabinet.body, w.cabinet.links[s.drawer] + 1  # the handle link
        return w.objects[s.target], -1

    def update(self, terminated: bool = False) -> None:
        """Call after every control step (and once more when the policy terminates)."""
        s, w, a, m = self.spec, self.world, self.agent, self.progress.met
        c = w.client
        body, link = self._target_ref()
        held = a.held()
        if not m[0]:
            reach = REACH_DIST_CLOSE if s.verb == "close" else REACH_DIST
            self.closest = min(self.closest, aabb_distance(c, body, link, a.grasp_point()))
            m[0] = self.closest <= reach
        if m[0] and not m[1]:
            if s.verb == "close":
                q = w.drawer_q(s.drawer)
                drawer = w.cabinet.links[s.drawer]  # its body, and its handle (the next link)
                m[1] = self.progress.initial_q - q >= PUSH_MIN and (
                    a.touching(w.cabinet.body, drawer) or a.touching(w.cabinet.body, drawer + 1))
            else:
                m[1] = held == (body, link)
        if self.first_held is None and held is not None:
            self.first_held = self._name(*held)
        if s.verb == "knock over" and held == (body, link):
            self.progress.max_tilt_held = max(self.progress.max_tilt_held, self._turned())
        if terminated and not self.terminated:
            # judged once, at the moment the policy says it is done; a later state changes nothing
            self.terminated = True
            m[2] = m[1] and self._placed()
            m[3] = m[2]

    def _name(self, body: int, link: int) -> str:
        w = self.world
        if body == w.cabinet.body:
            handles = {w.cabinet.links[d] + 1: d for d in cab.DRAWERS}
            return f"{handles[link]} drawer handle" if link in handles else "cabinet"
        return next((name for name, b in w.objects.items() if b == body), "something else")

    def _turned(self) -> float:
        _, orn = self.world.pose(self.spec.target)
        up = matrix_from_quat(orn)[:, 2]
        return float(np.arccos(np.clip(up @ self.progress.initial_up, -1.0, 1.0)))

    def _placed(self) -> bool:
        s, w, a = self.spec, self.world, self.agent
        c = w.client
        held = a.held()
        if s.verb in ("open", "close"):
            q = w.drawer_q(s.drawer)
            handle = (w.cabinet.body, w.cabinet.links[s.drawer] + 1)
            if s.verb == "open":
                return held != handle and q >= OPEN_MIN
            return q <= CLOSED_MAX and held is None and not a.touching(w.cabinet.body, None)
        obj = w.objects[s.target]
        pos, orn = w.pose(s.target)
        lo, hi = (np.asarray(v) for v in p.getAABB(obj, -1, physicsClientId=c))
        is_held = held == (obj, -1)
        on_counter = lo[2] < 0.015 and not _over_cabinet(w, pos)
        if s.verb == "pick":
            return is_held and lo[2] >= LIFT_HEIGHT
        if is_held:
            return False
        if s.verb == "move near":
            ref, _ = w.pose(s.reference)
            return on_counter and float(np.linalg.norm((pos - ref)[:2])) <= NEAR_DIST
        if s.verb == "knock over":
            return self._turned() >= np.deg2rad(60) and self.progress.max_tilt_held >= np.deg2rad(45)
        if s.verb == "place upright":
            return on_counter and tilt(orn) <= np.deg2rad(20)
        if s.verb == "pick-place on":
            return on_counter and all(not _inside(w, d, pos) for d in cab.DRAWERS)
        if s.verb == "place into":
            return _inside(w, s.drawer, pos)
        raise AssertionError(s.verb)

    def evaluate(self) -> dict:
        """Ordered milestones. Before the policy terminates (e.g. it ran out of steps) the third milestone is
        judged on the current state; *terminated* is then never met."""
        names = self.spec.milestones
        met = list(self.progress.met)
        if not self.terminated:
            met[2] = met[1] and self._placed()
        ordered = [all(met[: i + 1]) for i in range(4)]
        held_other = self.first_held is not None and self.first_held != self._name(*self._target_ref())
        return {"milestones": dict(zip(names, ordered)), "success": ordered[-1], "progress": sum(ordered),
                "first_held": self.first_held, "held_other_first": held_other,
                "closest_m": round(self.closest, 4) if np.isfinite(self.closest) else None}


def _over_cabinet(world, pos: np.ndarray) -> bool:
    bx, by, _ = world.cabinet.base_pos
    return bx - cab.TRAVEL - 0.01 <= pos[0] and abs(pos[1] - by) <= cab.WIDTH / 2 + 0.01


def _inside(world, drawer: str, pos: np.ndarray) -> bool:
    lo, hi = world.cabinet.interior(world.client, drawer)
    # The box reaches above the drawer's walls (for what sticks out of it), and the top drawer's box so above the
    # cabinet's top: a small object lying there is on the cabinet, not in the drawer under it.
    bx, _, bz = world.cabinet.base_pos
    on_cabinet = pos[0] >= bx and pos[2] >= bz + cab.HEIGHT
    return bool(np.all(pos >= lo - 0.005) and np.all(pos <= hi)) and not on_cabinet


# --- the registry ------------------------------------------------------------------------------------------

PAPER9 = (
    "knock water bottle over",
    "move rxbar chocolate near coke can",
    "move green jalapeno chip bag near coke can",
    "pick green rice chip bag",
    "place coke can upright",
    "pick coke can from bottom drawer and place on counter",
    "open middle drawer",
    "close middle drawer",
    "place apple into top drawer",
)
TRANSFER_PROMPTS = (
    "knock water bottle over",
    "pick green rice chip bag",
    "place coke can upright",
    "pick coke can from bottom drawer and place on counter",
    "place apple into top drawer",
)


def _spec_from_name(name: str) -> TaskSpec:
    words = name.split()
    if name.startswith("knock ") and name.endswith(" over"):
        return TaskSpec(name, "knock over", target=name[len("knock "):-len(" over")])
    if name.startswith("move ") and " near " in name:
        a, b = name[len("move "):].split(" near ")
        return TaskSpec(name, "move near", target=a, reference=b)
    if name.startswith("pick ") and " from " in name and name.endswith(" drawer and place on counter"):
        obj, rest = name[len("pick "):].split(" from ")
        return TaskSpec(name, "pick-place on", target=obj, drawer=rest.split()[0])
    if name.startswith("pick "):
        return TaskSpec(name, "pick", target=name[len("pick "):])
    if name.startswith("place ") and name.endswith(" upright"):
        return TaskSpec(name, "place upright", target=name[len("place "):-len(" upright")])
    if name.startswith("place ") and " into " in name and name.endswith(" drawer"):
        obj, rest = name[len("place "):].split(" into ")
        return TaskSpec(name, "place into", target=obj, drawer=rest.split()[0])
    if words[0] in ("open", "close") and len(words) == 3 and words[2] == "drawer":
        return TaskSpec(name, words[0], drawer=words[1])
    raise AssertionError(f"cannot parse task name {name!r}")


_TRAINING_EXTRA = (
    "knock coke can over",
    "move apple near water bottle",
    "move coke can near green rice chip bag",
    "move rxbar chocolate near apple",
    "move green rice chip bag near water bottle",
    "move green jalapeno chip bag near apple",
    "pick coke can",
    "pick rxbar chocolate",
    "pick apple",
    "pick green jalapeno chip bag",
    "pick water bottle",
    "place water bottle upright",
    "pick apple from middle drawer and place on counter",
    "pick rxbar chocolate from top drawer and place on counter",
    "pick coke can from middle drawer and place on counter",
    "open top drawer",
    "open bottom drawer",
    "close top drawer",
    "close bottom drawer",
    "place coke can into middle drawer",
    "place rxbar chocolate into bottom drawer",
    "place apple into middle drawer",
)

TASKS: dict[str, TaskSpec] = {n: _spec_from_name(n) for n in PAPER9 + _TRAINING_EXTRA}


def transfer_spec(prompt_task: str, obj: str) -> TaskSpec:
    """The transfer trial: ``prompt_task``'s motion, done on ``obj`` in place of the prompt's object."""
    if prompt_task not in TASKS:
        raise UnknownTaskError(f"unknown prompt task {prompt_task!r}")
    base = TASKS[prompt_task]
    if obj not in OBJECTS:
        raise UnknownTaskError(f"unknown object {obj!r}; known: {', '.join(OBJECTS)}")
    return replace(base, name=f"{prompt_task} @ {obj}", target=obj, prompt_task=prompt_task)


TRANSFER: dict[str, TaskSpec] = {
    s.name: s for s in (transfer_spec(t, o) for t in TRANSFER_PROMPTS for o in TRANSFER_OBJECTS)}
SUITES: dict[str, tuple[str, ...]] = {
    "paper9": PAPER9,
    "all": tuple(TASKS),
    "transfer": tuple(TRANSFER),
}


def suite_tasks(suite: str) -> list[str]:
    """Task names of a suite, in a fixed order."""
    if suite not in SUITES:
        raise UnknownTaskError(f"unknown suite {suite!r}; choose one of: {', '.join(SUITES)}")
    return list(SUITES[suite])


def get_task(name: str) -> TaskSpec:
    """A task of any suite (transfer trials included) by name."""
    if name in TASKS:
        return TASKS[name]
    if name in TRANSFER:
        return TRANSFER[name]
    raise UnknownTaskError(f"unknown task {name!r}; `v2r info --tasks` lists every suite's tasks")
