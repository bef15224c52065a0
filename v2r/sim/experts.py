"""Scripted demonstrators: the robot expert and the simulated human, and whole episodes from (task, seed).

Both follow the same task plan (a list of end-effector waypoints with gripper states, built from the
episode's initial simulator state) but move differently:

- the **robot expert** steps towards each waypoint at a per-episode speed (3.2–4.8 cm per 5 Hz step, inside
  the action ranges), with small path noise, a randomised approach side and grasp yaw;
- the **human** follows minimum-jerk segments at human speeds (0.2–0.38 m/s, arcs over long moves, no
  waiting for a gripper), which is why its episodes are shorter and its per-step deltas may exceed the
  robot's action ranges (they are recorded as they are).

Everything is drawn from the episode seed, so an episode is reproducible bit for bit. What varies between
episodes of one scene is jitter, never a coin flip between opposite ways of doing the task (tip the bottle left
or right, push beside the handle on this side or that): such a flip is not in the scene, and the mean of the two,
which a policy learning the demonstrations' mean would take, does neither. Nor is it hidden from the camera:
which way a can lying on its side must turn to stand up shows in how its two ends look (``v2r.sim.objects``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from v2r.actions import Mode, make_action
from v2r.sim import cabinet as cab
from v2r.sim.env import Env
from v2r.sim.objects import OBJECTS, vertical_extent
from v2r.sim.tasks import NEAR_DIST, TaskSpec
from v2r.sim.transforms import (matrix_from_quat, quat_conj, quat_from_axes, quat_from_rotvec, quat_mul,
                                rotate, rotvec_from_quat, rotvec_to_action_rot, slerp, top_down)
from v2r.sim.world import COUNTER_REGION

# The demonstrations' version: raised whenever a change alters the episodes a seed gives, so that `v2r collect`
# refuses to extend a dataset with episodes of another version. 2: no hidden coin flips (module docstring).
# 3: the coke can's top looks unlike its bottom (its episodes' frames change; the motions do not).
VERSION = 3

OPEN, CLOSED = 0.0, 1.0
MAX_STEPS_PER_WAYPOINT = 25


@dataclass
class Waypoint:
    pos: np.ndarray
    quat: np.ndarray
    closedness: float
    precise: bool = False  # reach it exactly (grasp and release points) rather than cut the corner
    wait: int = 0  # extra control steps to stay (the robot's gripper needs time to close)
    slow: bool = False  # pulling or pushing a drawer


# --- geometry of objects -----------------------------------------------------------------------------------

def support_depth(name: str, quat) -> float:
    """How far the object reaches below its origin in orientation ``quat``."""
    return vertical_extent(name, quat)[0]


def top_height(name: str, pos, quat) -> float:
    return float(pos[2] + vertical_extent(name, quat)[1])


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


def _yaw_for_fingers(f: np.ndarray, ref: float) -> float:
    """Top-down gripper yaw whose fingers close along ±``f``, the one nearer ``ref``."""
    psi = float(np.arctan2(-f[0], f[1]))
    return psi if abs(_wrap(psi - ref)) <= np.pi / 2 else _wrap(psi + np.pi)


def natural_yaw(pos) -> float:
    """The top-down yaw that leaves the Panda's last joint mid-range at ``pos`` (measured: q7 ≈ −2.34 − (yaw −
    azimuth), so yaw = azimuth − π/2 puts q7 near −0.8, with ±2 rad to spare)."""
    return float(np.arctan2(pos[1], pos[0]) - np.pi / 2)


def _grasped_across(name: str) -> bool:
    """Whether the fingers close across the object's short side (body y) rather than at any yaw."""
    return OBJECTS[name].parts[0].shape == "box" or name in ("pink soft toy", "wrist watch")


def _grasp_yaw(name: str, pos, quat, rng, spread: float = 0.6) -> float:
    radial = natural_yaw(pos)
    if _grasped_across(name):
        # Of the two equivalent yaws, the one nearer natural − π/2. Objects lie within ±0.9 rad of radial
        # (tasks._grasp_friendly_yaw), so the choice never flips inside that spread; resolved against natural
        # yaw itself it flipped at its centre, between wrist turns ~180° apart, and a policy that learns the
        # demonstrations' mean then turns half way, 90° off. Here q7 stays within about −0.1…1.7 rad.
        return _yaw_for_fingers(matrix_from_quat(quat)[:, 1], radial - np.pi / 2)
    return _wrap(radial + rng.uniform(-spread, spread))


def _grasp_z(name: str, pos, quat) -> float:
    # fingers are ~5 cm long: hold tall things near the top so the hand stays above them
    return float(max(0.014, pos[2], top_height(name, pos, quat) - 0.032))


def _front_quat() -> np.ndarray:
    """Gripper pointing +x (into the cabinet), fingers closing along world y: for vertical drawer handles."""
    return quat_from_axes(np.array([0.0, 0.0, -1.0]), np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0]))


# --- plans -------------------------------------------------------------------------------------------------

def plan(spec: TaskSpec, env: Env, rng: np.random.Generator) -> list[Waypoint]:
    """The task's waypoints from the current (initial) state; the robot and the hand both follow them."""
    w = env.world
    if spec.verb in ("open", "close"):
        return _plan_drawer(spec, env, rng)
    pos, quat = w.pose(spec.target)
    radial_yaw = float(np.arctan2(pos[1], pos[0]))
    turn = None
    if spec.verb in ("knock over", "place upright"):
        # Turn the held object about the fingers' axis, which points roughly away from the robot: the Panda's
        # wrist can then swing the gripper sideways (measured: swinging it to point outward is out of reach).
        if spec.verb == "knock over":
            f = rotate(quat_from_rotvec((0, 0, rng.uniform(-0.2, 0.2))), [np.cos(radial_yaw), np.sin(radial_yaw), 0])
            # always over the same way: which way a coin sent it is not in the scene, and the mean of two
            # opposite turns, which a policy learning the demonstrations' mean would take, is no turn at all
            angle = np.pi / 2
        else:
            body_z = matrix_from_quat(quat)[:, 2]
            f = np.cross(body_z, [0.0, 0.0, 1.0])
            f /= np.linalg.norm(f)
            angle = np.pi / 2  # maps body z onto world up
        yaw = _yaw_for_fingers(f, radial_yaw - np.pi / 2)
        turn = f * angle
    elif spec.verb == "pick-place on" and OBJECTS[spec.target].parts[0].shape != "box":
        # in a drawer the Panda hand (20 cm along the finger axis) must lie along the cabinet's face
        yaw = _yaw_for_fingers(np.array([rng.uniform(-0.2, 0.2), 1.0, 0.0]), natural_yaw(pos))
    else:
        yaw = _grasp_yaw(spec.target, pos, quat, rng)
    q_grasp = top_down(yaw)
    gz = _grasp_z(spec.target, pos, quat)
    grasp = np.array([pos[0], pos[1], gz])
    wps = _approach(grasp, q_grasp, rng, clearance=0.09 if spec.verb != "pick-place on" else 0.16)
    wps += [Waypoint(grasp, q_grasp, CLOSED, precise=True, wait=2)]
    offset = pos - grasp  # object centre relative to the grasp point, world frame
    hang = gz - (pos[2] - support_depth(spec.target, quat))  # how far the held object hangs below the grasp
    # carry things above everything else on the counter (a tall bottle in the way would be swept over)
    others = [n for n in w.objects if n != spec.target]
    tallest = max([top_height(n, *w.pose(n)) for n in others] or [0.0])
    carry_z = max(gz + 0.1, tallest + hang + 0.04)

    def place_at(xy, z_floor, q_hand, extra=0.012):
        """Waypoints to lower the held object onto a floor at ``z_floor`` at ``xy`` and let go."""
        dq = quat_mul(q_hand, quat_conj(q_grasp))
        q_obj = quat_mul(dq, quat)
        o = rotate(dq, offset)
        z = z_floor + support_depth(spec.target, q_obj) + extra - o[2]
        target = np.array([xy[0] - o[0], xy[1] - o[1], z])
        return [Waypoint(target + [0, 0, 0.05], q_hand, CLOSED),
                Waypoint(target, q_hand, CLOSED, precise=True),
                Waypoint(target, q_hand, OPEN, precise=True, wait=1)]

    def retreat(q_hand, back=0.0):
        r = matrix_from_quat(q_hand)
        last = wps[-1].pos
        out = [Waypoint(last - r[:, 2] * 0.06, q_hand, OPEN)] if back else []
        base = out[-1].pos if out else last
        return out + [Waypoint(base + [0, 0, 0.1], q_hand, OPEN)]

    if spec.verb == "pick":
        wps.append(Waypoint(grasp + [0, 0, rng.uniform(0.12, 0.16)], q_grasp, CLOSED, precise=True))
        return wps
    if spec.verb == "move near":
        ref, ref_q = w.pose(spec.reference)
        # put it down beside the reference, preferably across the hand's narrow side (the Panda hand is 20 cm
        # long along the fingers; its end would sweep a tall reference over), clear of other objects
        x_e = matrix_from_quat(q_grasp)[:, 0]
        narrow = x_e[:2] / np.linalg.norm(x_e[:2])
        (x0, x1), (y0, y1) = COUNTER_REGION
        clutter = [(w.pose(n)[0][:2], OBJECTS[n].radius) for n in others if n != spec.reference]
        reach_t = OBJECTS[spec.target].radius

        def cost(v):
            """Prefer the hand's narrow side towards the reference, on the counter, clear of other objects."""
            probe = ref[:2] + v * 0.12
            off = not (x0 - 0.04 <= probe[0] <= x1 + 0.06 and y0 - 0.08 <= probe[1] <= y1 + 0.02)
            crowd = max([r + reach_t + 0.01 - np.linalg.norm(probe - q) for q, r in clutter] or [0.0])
            return 10.0 * off + 10.0 * max(0.0, crowd) + (1.0 - abs(v @ narrow)) + (0.2 if v @ (pos - ref)[:2] < 0 else 0)

        jitter = rng.uniform(-0.25, 0.25)
        candidates = [np.array([np.cos(a + jitter), np.sin(a + jitter)]) for a in np.linspace(0, 2 * np.pi, 12, endpoint=False)]
        u = min(candidates, key=cost)
        d = min(NEAR_DIST - 0.025, _extent_along(spec.target, quat, u) + _extent_along(spec.reference, ref_q, u)
                + rng.uniform(0.015, 0.03))
        xy = ref[:2] + u * d
        lift = np.array([grasp[0], grasp[1], carry_z])
        wps.append(Waypoint(lift, q_grasp, CLOSED))
        carry = np.array([xy[0] - offset[0], xy[1] - offset[1], lift[2]])
        wps.append(Waypoint(carry, q_grasp, CLOSED))
        wps += place_at(xy, 0.0, q_grasp)
        return wps + retreat(q_grasp)
    if spec.verb in ("knock over", "place upright"):
        q_turned = quat_mul(quat_from_rotvec(turn), q_grasp)
        reach = max(OBJECTS[spec.target].parts[0].size)  # the longest half-size: room to swing
        up = grasp + [0, 0, 0.03 + reach + (0.02 if spec.verb == "place upright" else 0.0)]
        wps.append(Waypoint(up, q_grasp, CLOSED))
        wps.append(Waypoint(up + [0, 0, 0.01], q_turned, CLOSED))
        dq = quat_mul(q_turned, quat_conj(q_grasp))
        o = rotate(dq, offset)
        wps += place_at((up[0] + o[0], up[1] + o[1]), 0.0, q_turned)
        return wps + retreat(q_turned, back=0.06)
    if spec.verb == "pick-place on":
        lo, hi = w.cabinet.interior(w.client, spec.drawer)
        lift_z = max(carry_z, lo[2] + cab.WALL_H + (pos[2] - lo[2]) + 0.06)
        wps.append(Waypoint(np.array([grasp[0], grasp[1], lift_z]), q_grasp, CLOSED))
        xy = _free_spot(env, spec.target, rng)
        wps.append(Waypoint(np.array([xy[0] - offset[0], xy[1] - offset[1], lift_z]), q_grasp, CLOSED))
        wps += place_at(xy, 0.0, q_grasp)
        return wps + retreat(q_grasp)
    if spec.verb == "place into":
        centre = w.cabinet.exposed_centre(w.client, spec.drawer)
        front_top = w.cabinet.base_pos[2] + cab.SLOT_Z[spec.drawer] + cab.FRONT_H
        below = support_depth(spec.target, quat) - offset[2]  # object bottom below the grasp point
        lift_z = max(carry_z, front_top + below + 0.05)
        wps.append(Waypoint(np.array([grasp[0], grasp[1], lift_z]), q_grasp, CLOSED))
        xy = centre[:2] + [rng.uniform(-0.015, 0.015), rng.uniform(-0.05, 0.05)]
        # turn on the way so the hand lies along the cabinet's face (fingers closing along world y)
        psi = _yaw_for_fingers(np.array([0.0, 1.0, 0.0]), natural_yaw(centre))
        # Grasps across a short side sit near ±π (``_grasp_yaw``): take the nearer equivalent yaw. Other grasps
        # spread around natural yaw, across the point where the nearer one switches, so they turn to this one
        # unless that is nearly a half turn (ambiguous, and slow).
        if abs(_wrap(psi - yaw)) > (np.pi / 2 if _grasped_across(spec.target) else 2.6):
            psi = _wrap(psi + np.pi)
        q_carry = top_down(psi)
        dq = quat_mul(q_carry, quat_conj(q_grasp))
        o = rotate(dq, offset)
        wps.append(Waypoint(np.array([grasp[0], grasp[1], lift_z]), q_carry, CLOSED))  # turn, then carry
        wps.append(Waypoint(np.array([xy[0] - o[0], xy[1] - o[1], lift_z]), q_carry, CLOSED))
        wps += place_at(xy, centre[2], q_carry, extra=0.015)
        return wps + retreat(q_carry)
    raise AssertionError(spec.verb)


def _approach(grasp: np.ndarray, q: np.ndarray, rng, clearance: float) -> list[Waypoint]:
    """Come in from a random side, then straight down onto the grasp point."""
    side = rng.uniform(-np.pi, np.pi)
    via = grasp + [0.04 * np.cos(side), 0.04 * np.sin(side), clearance + rng.uniform(0.02, 0.05)]
    above = grasp + [0, 0, rng.uniform(0.05, 0.07)]
    return [Waypoint(via, q, OPEN), Waypoint(above, q, OPEN, precise=True),
            Waypoint(grasp, q, OPEN, precise=True, wait=1)]


def _extent_along(name: str, quat, u2: np.ndarray) -> float:
    """Half-width of the object's footprint along the horizontal direction ``u2``."""
    part = OBJECTS[name].parts[0]
    u = np.array([u2[0], u2[1], 0.0])
    if part.shape == "box":
        r = matrix_from_quat(quat)
        return float(sum(abs(r[:, i] @ u) * part.size[i] for i in range(3)))
    return float(part.size[0])


def _free_spot(env: Env, name: str, rng) -> np.ndarray:
    """A place on the counter clear of the other objects (for putting things down)."""
    w = env.world
    others = [(w.pose(n)[0][:2], OBJECTS[n].radius) for n in w.objects if n != name]
    (x0, x1), (y0, y1) = COUNTER_REGION
    r = OBJECTS[name].radius
    best, best_gap = None, -1.0
    for _ in range(40):
        xy = np.array([rng.uniform(x0 + 0.03, x1 - 0.04), rng.uniform(y0 + 0.04, y1 - 0.04)])
        gap = min([np.linalg.norm(xy - q) - rq - r for q, rq in others] or [1.0])
        if gap > 0.03:
            return xy
        if gap > best_gap:
            best, best_gap = xy, gap
    return best


def _plan_drawer(spec: TaskSpec, env: Env, rng) -> list[Waypoint]:
    w = env.world
    h = w.cabinet.handle_pos(w.client, spec.drawer)
    q = _front_quat()
    dy = rng.uniform(-0.004, 0.004)
    if spec.verb == "open":
        pre = h + [-0.11, dy + rng.uniform(-0.03, 0.03), rng.uniform(0.0, 0.04)]
        at = h + [0.0, dy, 0.0]
        pull = rng.uniform(0.15, 0.18)
        out = at + [-pull, 0.0, 0.0]
        return [Waypoint(pre, q, OPEN), Waypoint(at + [-0.05, 0, 0], q, OPEN, precise=True),
                Waypoint(at, q, OPEN, precise=True, wait=1), Waypoint(at, q, CLOSED, precise=True, wait=2),
                Waypoint(out, q, CLOSED, precise=True, slow=True), Waypoint(out, q, OPEN, precise=True, wait=1),
                Waypoint(out + [-0.07, 0, 0.02], q, OPEN)]
    # close: push the handle shut with the closed gripper. Pointing into the cabinet for the top and middle
    # drawers; for the bottom one (open, it is low and close to the robot: beyond the wrist when pointing
    # forward) the gripper points down and 45° forward, which keeps the wrist clear of the middle handle.
    # Push the drawer's front plate beside the handle (pushing the bar itself, the closed fingertips can
    # catch it and drag the drawer open again on the way back).
    plate_x = w.cabinet.base_pos[0] - 0.012  # the front plate's face when closed
    # Always the side towards the robot's home (−y): from a random side, the demonstrations' mean is the bar.
    side = -rng.uniform(0.045, 0.055)
    if spec.drawer == "bottom":
        q = quat_mul(quat_from_rotvec((0.0, -np.pi / 4, 0.0)), top_down(0.0))
        above = h + [-0.07, side, rng.uniform(0.08, 0.11)]
        touch = h + [-0.03, side, 0.01]
        back = [-0.05, 0, 0.1]
    else:
        above = h + [-0.1, side + rng.uniform(-0.02, 0.02), rng.uniform(0.0, 0.04)]
        touch = h + [-0.02, side, 0.0]
        back = [-0.08, 0, 0.02]
    # as far past the plate's closed face as the fingertips reach ahead of the grasp point, and 2 cm more
    shut = np.array([plate_x + 0.006 + (touch[0] - h[0]) + 0.022, h[1] + side, touch[2]])
    return [Waypoint(above, q, CLOSED), Waypoint(touch, q, CLOSED, precise=True),
            Waypoint(shut, q, CLOSED, precise=True, slow=True, wait=1),
            Waypoint(shut + back, q, CLOSED)]


# --- executing a plan --------------------------------------------------------------------------------------

class RobotExpert:
    """Closed-loop waypoint follower producing robot actions inside the action ranges."""

    def __init__(self, spec: TaskSpec, env: Env, rng: np.random.Generator) -> None:
        self.rng = rng
        self.speed = float(rng.uniform(0.032, 0.048))
        self.rot_speed = float(rng.uniform(0.18, 0.28))
        self.noise = float(rng.uniform(0.0, 0.003))
        self.waypoints = plan(spec, env, rng)
        self.i = 0
        self.waited = 0
        self.steps_here = 0

    def act(self, env: Env) -> np.ndarray:
        if self.i >= len(self.waypoints):
            return make_action(Mode.TERMINATE)
        self.steps_here += 1
        if self.steps_here > MAX_STEPS_PER_WAYPOINT:  # stuck: move on (the episode will be judged as it ends)
            self.i, self.waited, self.steps_here = self.i + 1, 0, 0
            return self.act(env)
        wp = self.waypoints[self.i]
        pos, quat = env.ee_target()
        d = wp.pos - pos
        dist = float(np.linalg.norm(d))
        v = self.speed * (0.6 if wp.slow else 1.0)
        step = d if dist <= v else d / dist * v
        if dist > 0.06:  # small wobble on long moves, corrected on the next step
            step = step + self.rng.normal(0.0, self.noise, 3)
        rv = rotvec_from_quat(quat_mul(wp.quat, quat_conj(quat)))
        ang = float(np.linalg.norm(rv))
        rstep = rv if ang <= self.rot_speed else rv / ang * self.rot_speed
        remaining = np.linalg.norm(d - step)
        tol = 1e-4 if wp.precise else 0.02
        if remaining <= tol and ang - np.linalg.norm(rstep) <= 1e-3:
            if self.waited >= wp.wait:
                self.i += 1
                self.waited = self.steps_here = 0
            else:
                self.waited += 1
        step = np.clip(step, -0.0499, 0.0499)  # strictly inside the range once stored as float32
        return make_action(Mode.ARM, tuple(step), tuple(rotvec_to_action_rot(rstep)), wp.closedness)


class HumanDemo:
    """The simulated person: the same plan as minimum-jerk segments at human speed; actions are the hand's
    own end-effector deltas."""

    def __init__(self, spec: TaskSpec, env: Env, rng: np.random.Generator) -> None:
        waypoints = plan(spec, env, rng)
        speed = float(rng.uniform(0.2, 0.38))
        dt = 1.0 / env.control_hz
        pos, quat = env.ee_target()
        c = 0.0
        lateral = 1.0 if env.agent.style.side == "left" else -1.0
        self.poses: list[tuple[np.ndarray, np.ndarray, float]] = []
        for wp in waypoints:
            dist = float(np.linalg.norm(wp.pos - pos))
            ang = float(np.linalg.norm(rotvec_from_quat(quat_mul(wp.quat, quat_conj(quat)))))
            n = max(1, int(np.ceil(max(dist / (speed * dt), ang / 1.2) * (1.4 if wp.slow else 1.0))))
            bump = min(0.04, 0.25 * dist) if dist > 0.1 else 0.0
            side = rng.uniform(-0.02, 0.02) * lateral if dist > 0.1 else 0.0
            perp = np.cross(wp.pos - pos, [0.0, 0.0, 1.0])
            perp = perp / (np.linalg.norm(perp) + 1e-9)
            for k in range(1, n + 1):
                s = k / n
                mj = 10 * s**3 - 15 * s**4 + 6 * s**5  # minimum jerk
                arc = np.sin(np.pi * mj)
                pk = pos + (wp.pos - pos) * mj + np.array([0, 0, bump * arc]) + perp * side * arc
                self.poses.append((pk, slerp(quat, wp.quat, mj), c if k < n else wp.closedness))
            c = wp.closedness
            pos, quat = wp.pos.copy(), wp.quat.copy()
            for _ in range(int(rng.integers(0, 2)) if wp.precise else 0):
                self.poses.append((pos.copy(), quat.copy(), c))
        self.i = 0

    def act(self, env: Env) -> np.ndarray:
        if self.i >= len(self.poses):
            return make_action(Mode.TERMINATE)
        pos, quat = env.ee_target()
        p1, q1, c = self.poses[self.i]
        self.i += 1
        rv = rotvec_from_quat(quat_mul(q1, quat_conj(quat)))
        return make_action(Mode.ARM, tuple(p1 - pos), tuple(rotvec_to_action_rot(rv)), c)


def with_missed_grasp(waypoints: list[Waypoint], spec: TaskSpec, env: Env, rng: np.random.Generator) -> list[Waypoint]:
    """The plan with a missed grasp first: the gripper closes 2–4 cm above the object, lifts empty, opens and
    goes on with the plan's own approach and grasp.

    Why: in the unmodified demonstrations the end of the expert's motion is always the end of the task, and the
    policy learned to terminate on that clock, whether or not the object came along (README, *What limits it*).
    Here an empty gripper lifted over the object is followed by another try, not by *terminate*. Only the object
    tasks have one; the drawer tasks' plans (a handle pulled, a front pushed) are returned unchanged."""
    if spec.verb in ("open", "close"):
        return waypoints
    k = next(i for i, wp in enumerate(waypoints) if wp.closedness == CLOSED)  # the grasp; before it: via, above, grasp (open)
    grasp = waypoints[k]
    pos, quat = env.world.pose(spec.target)
    miss = np.array([grasp.pos[0], grasp.pos[1], max(grasp.pos[2], top_height(spec.target, pos, quat)) + rng.uniform(0.02, 0.04)])
    lifted = miss + [0.0, 0.0, rng.uniform(0.05, 0.07)]
    missed = [Waypoint(miss, grasp.quat, OPEN, precise=True), Waypoint(miss, grasp.quat, CLOSED, precise=True, wait=grasp.wait),
              Waypoint(lifted, grasp.quat, CLOSED), Waypoint(lifted, grasp.quat, OPEN, precise=True, wait=1)]
    return waypoints[:k - 2] + missed + waypoints[k - 2:]


# --- perturbed execution (DART) ----------------------------------------------------------------------------

class Perturbation:
    """Executes something other than the robot expert's action for a few steps, while the episode records the
    expert's action at every step (Laskey et al. 2017, "DART: noise injection for robust imitation learning").

    Why: the unperturbed demonstrations show still frames only with a "keep still" target (the expert waiting
    for its gripper), and a policy trained on them stands still in half of its closed-loop steps. Pauses show
    still frames away from any grasp with the expert's "go on" as the target; nudges show the arm off the
    expert's path with the way back as the target. At rate 0.05 it did not reduce the stalls (README,
    "Perturbed demonstrations"), so the shipped data is unperturbed.

    Each arm step starts a perturbation with probability ``rate``: half of them a pause of 2–5 steps (no motion,
    the gripper command kept), half a nudge of 1–2 steps (a random offset of up to 2 cm on top of the expert's
    motion, only while it cruises between waypoints, so nothing near a grasp is knocked).
    """

    PAUSE_STEPS = (2, 5)
    NUDGE_STEPS = (1, 2)
    NUDGE_RADIUS = 0.02  # metres
    CRUISE = 0.03  # an expert step at least this long is a move between waypoints, not an approach

    def __init__(self, rate: float, rng: np.random.Generator) -> None:
        if not 0.0 <= rate < 1.0:
            raise ValueError(f"perturbation rate must be in [0, 1), got {rate}")
        self.rate, self.rng = rate, rng
        self.kind, self.left, self.offset = "", 0, np.zeros(3)
        self.steps = 0  # perturbed steps so far

    def executed(self, action: np.ndarray) -> np.ndarray:
        """The action to execute in place of the expert's ``action`` (returned unchanged when unperturbed)."""
        if int(action[0]) != Mode.ARM:
            self.left = 0
            return action
        cruising = float(np.linalg.norm(action[1:4])) >= self.CRUISE
        if self.left == 0 and self.rate > 0 and self.rng.random() < self.rate:
            if self.rng.random() < 0.5:
                self.kind, self.left = "pause", int(self.rng.integers(self.PAUSE_STEPS[0], self.PAUSE_STEPS[1] + 1))
            elif cruising:
                direction = self.rng.normal(size=3)
                self.offset = direction / np.linalg.norm(direction) * self.rng.uniform(0.0, self.NUDGE_RADIUS)
                self.kind, self.left = "nudge", int(self.rng.integers(self.NUDGE_STEPS[0], self.NUDGE_STEPS[1] + 1))
        if self.left == 0 or (self.kind == "nudge" and not cruising):
            self.left = 0
            return action
        self.left -= 1
        self.steps += 1
        out = action.copy()
        if self.kind == "pause":
            out[1:7] = 0.0
        else:
            out[1:4] = np.clip(out[1:4] + self.offset, -0.0499, 0.0499)
        return out


# --- whole episodes ----------------------------------------------------------------------------------------

@dataclass
class Episode:
    frames: np.ndarray  # (T, H, W, 3) uint8; frame t is seen before action t
    actions: np.ndarray  # (T, 11) float32; the last has mode = terminate
    proprio: np.ndarray  # (T, 8) float32
    classes: np.ndarray  # (T, H, W) uint8: what each pixel shows, indices into ``v2r.sim.env.SCENE_CLASSES``
    result: dict = field(default_factory=dict)  # Env.evaluate() plus what the record needs

    @property
    def success(self) -> bool:
        return bool(self.result["success"])


def run_episode(task: str, seed: int, *, scene_seed: int | None = None, embodiment: str = "robot",
                camera: str = "head", image_size: int = 128, transfer_object: str | None = None,
                max_steps: int = 120, render: bool = True, perturb: float = 0.0,
                stop_when_done: bool = False, retry: float = 0.0) -> Episode:
    """One scripted episode of ``task``: the robot expert (embodiment="robot") or the simulated human.

    ``seed`` drives the demonstrator (speed, noise, approach side, the hand's look); ``scene_seed``
    (default: ``seed``) the scene. ``camera`` "head" or "hindsight" (the human filmed from a randomised
    robot-like view). ``render=False`` skips the camera (for measuring success quickly; frames are empty).
    ``perturb`` > 0 executes the robot expert's actions through a ``Perturbation`` of that rate (its own seed
    stream, so the scene and the plan stay those of the unperturbed episode); the recorded actions are the
    expert's, and ``result["perturbed_steps"]`` counts the steps that executed something else. ``retry`` is the
    chance that a robot episode starts with a missed grasp (``with_missed_grasp``; its own seed stream too), and
    ``result["retried"]`` says whether it did.
    """
    scene_seed = seed if scene_seed is None else scene_seed
    rng = np.random.default_rng([int(seed), 1])
    hand_style = None
    if embodiment == "human":
        from v2r.sim.hand import sample_style

        hand_style = sample_style(np.random.default_rng([int(seed), 2]))
    with Env(task, scene_seed, image_size, embodiment=embodiment, camera=camera,
             transfer_object=transfer_object, hand_style=hand_style) as env:
        demo = (RobotExpert if embodiment == "robot" else HumanDemo)(env.spec, env, rng)
        retried = False
        if embodiment == "robot" and retry > 0.0:
            retry_rng = np.random.default_rng([int(seed), 4])
            if retry_rng.random() < retry:
                planned = demo.waypoints
                demo.waypoints = with_missed_grasp(planned, env.spec, env, retry_rng)
                retried = len(demo.waypoints) > len(planned)
        perturbation = Perturbation(perturb if embodiment == "robot" else 0.0, np.random.default_rng([int(seed), 3]))
        frames, classes, actions, proprio = [], [], [], []
        while True:
            frame, labels = env.observe_classes() if render else (np.zeros((1, 1, 3), np.uint8), np.zeros((1, 1), np.uint8))
            frames.append(frame)
            classes.append(labels)
            proprio.append(env.proprio())
            done = stop_when_done and embodiment == "robot" and env.evaluate()["progress"] >= 3
            a = demo.act(env) if len(actions) < max_steps - 1 and not done else make_action(Mode.TERMINATE)
            actions.append(a)
            env.step(perturbation.executed(a))
            if int(a[0]) == Mode.TERMINATE:
                break
        result = {**env.evaluate(), "perturbed_steps": perturbation.steps, "retried": retried}
    return Episode(np.stack(frames), np.stack(actions).astype(np.float32), np.stack(proprio).astype(np.float32),
                   np.stack(classes), result)
