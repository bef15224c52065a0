"""Every task's scripted robot expert and simulated human succeed; episodes are reproducible bit for bit."""

import numpy as np
import pytest

from v2r.actions import ActionSpace, Mode
from v2r.sim.experts import run_episode
from v2r.sim.tasks import PAPER9, get_task, suite_tasks

OTHER = [t for t in suite_tasks("all") if t not in PAPER9]
CASES = [(t, s) for t in PAPER9 for s in (0, 1)] + [(t, 0) for t in OTHER]


@pytest.mark.parametrize("embodiment", ["robot", "human"])
@pytest.mark.parametrize("task,seed", CASES)
def test_demonstrator_succeeds(task, seed, embodiment):
    ep = run_episode(task, seed, embodiment=embodiment, render=False)
    assert ep.success, f"{embodiment} failed {task!r} seed {seed}: {ep.result['milestones']}"
    assert int(ep.actions[-1, 0]) == Mode.TERMINATE and np.all(ep.actions[:-1, 0] == Mode.ARM)
    assert 8 <= len(ep.actions) <= 80
    spec = get_task(task)
    expected = {"open": f"{spec.drawer} drawer handle", "close": None}.get(spec.verb, spec.target)
    assert ep.result["first_held"] == expected, f"{embodiment} on {task!r} first held {ep.result['first_held']!r}"
    assert not ep.result["held_other_first"] and ep.result["closest_m"] <= 0.06
    if embodiment == "robot":  # the robot expert stays inside the action ranges (the human need not)
        space = ActionSpace()
        assert space.to_bins(ep.actions)[1] == 0


@pytest.mark.parametrize("embodiment,camera", [("robot", "head"), ("human", "hindsight")])
def test_seeded_episode_is_reproducible(embodiment, camera):
    a = run_episode("place apple into top drawer", 7, embodiment=embodiment, camera=camera, image_size=32)
    b = run_episode("place apple into top drawer", 7, embodiment=embodiment, camera=camera, image_size=32)
    assert a.frames.shape == (len(a.actions), 32, 32, 3) and a.frames.dtype == np.uint8
    np.testing.assert_array_equal(a.frames, b.frames)
    np.testing.assert_array_equal(a.actions, b.actions)
    np.testing.assert_array_equal(a.proprio, b.proprio)
    c = run_episode("place apple into top drawer", 8, embodiment=embodiment, camera=camera, image_size=32)
    assert not np.array_equal(a.actions[:5], c.actions[:5])


@pytest.mark.parametrize("task", ["move rxbar chocolate near coke can", "open middle drawer"])
def test_expert_that_stops_when_done_terminates_at_the_first_successful_step(task):
    full = run_episode(task, 5, render=False)
    stopped = run_episode(task, 5, render=False, stop_when_done=True)
    assert stopped.success and len(stopped.actions) < len(full.actions)
    np.testing.assert_array_equal(stopped.actions[:-1], full.actions[: len(stopped.actions) - 1])
    assert int(stopped.actions[-1, 0]) == Mode.TERMINATE
    # one step earlier the task was not done: terminating there fails
    early = run_episode(task, 5, render=False, max_steps=len(stopped.actions) - 1)
    assert not early.success
    human = run_episode(task, 5, embodiment="human", render=False, stop_when_done=True)
    assert len(human.actions) == len(run_episode(task, 5, embodiment="human", render=False).actions)


def _closings(ep) -> int:
    """How many times the recorded gripper command goes from open to closed."""
    c = ep.actions[:-1, 7]
    return int(np.sum((c[1:] > 0.5) & (c[:-1] <= 0.5)))


def test_missed_grasp_lifts_an_empty_gripper_then_grasps():
    from v2r.sim.env import Env
    from v2r.sim.experts import with_missed_grasp, plan, top_height
    from v2r.sim.tasks import get_task

    task = "pick green rice chip bag"
    plain = run_episode(task, 2, render=False)
    retried = run_episode(task, 2, render=False, retry=1.0)
    assert not plain.result["retried"] and _closings(plain) == 1
    assert retried.success and retried.result["retried"] and _closings(retried) == 2
    assert len(retried.actions) > len(plain.actions)
    assert ActionSpace().to_bins(retried.actions)[1] == 0
    # the first closing is above the object: nothing is held when the empty gripper lifts
    spec = get_task(task)
    with Env(task, 2, 32) as env:
        rng = np.random.default_rng(0)
        waypoints = plan(spec, env, rng)
        missed = with_missed_grasp(waypoints, spec, env, rng)
        top = top_height(spec.target, *env.world.pose(spec.target))
    first_close = next(wp for wp in missed if wp.closedness == 1.0)
    assert first_close.pos[2] >= top + 0.02 and len(missed) == len(waypoints) + 4
    assert [wp.closedness for wp in missed[-len(waypoints) + 1:]] == [wp.closedness for wp in waypoints[1:]]
    # drawer tasks have no grasp to miss; human demonstrations are never retried
    drawer = run_episode("open middle drawer", 2, render=False, retry=1.0)
    np.testing.assert_array_equal(drawer.actions, run_episode("open middle drawer", 2, render=False).actions)
    assert not drawer.result["retried"]
    assert not run_episode(task, 2, embodiment="human", render=False, retry=1.0).result["retried"]


def _paused_moves(ep) -> int:
    """Steps whose recorded action moves the arm ≥ 1 cm while the arm itself moved < 2 mm."""
    moved = np.linalg.norm(np.diff(ep.proprio[:, :3], axis=0), axis=1)
    wanted = np.linalg.norm(ep.actions[:-1, 1:4], axis=1)
    return int(np.sum((wanted >= 0.01) & (moved < 0.002)))


def test_perturbed_episode_records_the_experts_actions():
    plain = run_episode("move rxbar chocolate near coke can", 3, render=False)
    perturbed = run_episode("move rxbar chocolate near coke can", 3, render=False, perturb=0.3)
    assert plain.result["perturbed_steps"] == 0 and _paused_moves(plain) == 0
    # pauses: the arm stands still while the recorded action is the expert's move; the episode still succeeds
    assert perturbed.success and perturbed.result["perturbed_steps"] >= 5 and _paused_moves(perturbed) >= 2
    assert len(perturbed.actions) > len(plain.actions)
    assert ActionSpace().to_bins(perturbed.actions)[1] == 0  # recorded actions stay inside the ranges
    # the human demonstrator is never perturbed
    human = run_episode("move rxbar chocolate near coke can", 3, embodiment="human", render=False, perturb=0.3)
    assert human.result["perturbed_steps"] == 0


def test_perturbation_leaves_terminate_and_approaches_alone():
    from v2r.actions import make_action
    from v2r.sim.experts import Perturbation

    p = Perturbation(0.99, np.random.default_rng(0))
    stop = make_action(Mode.TERMINATE)
    assert all(np.array_equal(p.executed(stop), stop) for _ in range(20)) and p.steps == 0
    approach = make_action(Mode.ARM, (0.01, 0.0, -0.005), (0.0, 0.0, 0.0), 1.0)  # short: near a waypoint
    kinds = set()
    for _ in range(200):
        out = p.executed(approach)
        if not np.array_equal(out, approach):
            kinds.add(p.kind)
            np.testing.assert_array_equal(out[1:7], 0.0)  # only pauses here, never a nudge
            assert out[7] == approach[7]  # the gripper command is kept
    assert kinds == {"pause"}
    cruise = make_action(Mode.ARM, (0.04, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
    outs = [p.executed(cruise) for _ in range(200)]
    nudges = [o[1:4] - cruise[1:4] for o in outs if np.any(o[1:4] != 0) and not np.array_equal(o, cruise)]
    assert len(nudges) >= 20 and max(np.linalg.norm(n) for n in nudges) <= Perturbation.NUDGE_RADIUS + 1e-9
    with pytest.raises(ValueError, match="rate"):
        Perturbation(1.0, np.random.default_rng(0))


def _angle(q1, q2) -> float:
    return float(2 * np.arccos(min(1.0, abs(float(np.dot(q1, q2))))))


@pytest.mark.parametrize("task", ["knock water bottle over", "close middle drawer"])
def test_a_scene_has_one_way_of_doing_its_task(task):
    """Demonstrations of one scene may differ by jitter, not by a hidden coin flip between opposite motions, whose
    mean (what a policy that learns the demonstrations' mean would do) does neither: no turn, or a push on the bar."""
    from v2r.sim.env import Env
    from v2r.sim.experts import plan

    spec = get_task(task)
    with Env(task, 3, image_size=32) as env:
        plans = [plan(spec, env, np.random.default_rng(k)) for k in range(8)]
        if spec.verb == "knock over":
            turned = [wps[-3].quat for wps in plans]  # where it lets go of the object, laid down
            assert max(_angle(turned[0], q) for q in turned) < 0.6
        else:
            w = env.world
            handle_y = w.cabinet.handle_pos(w.client, spec.drawer)[1]
            pushes = [wps[2].pos[1] - handle_y for wps in plans]  # the push, beside the handle bar
            assert max(pushes) < -0.04


def test_a_box_grasp_turns_the_wrist_less_as_the_box_turns_less():
    """The gripper yaw follows the box's yaw over its whole spread (±0.9 rad about radial) without jumping half a
    turn between the two equivalent grasps, which would make the demonstrations' mean turn 90° off."""
    from v2r.sim.experts import _grasp_yaw, _wrap, natural_yaw

    pos = np.array([0.45, -0.1, 0.02])
    radial = float(np.arctan2(pos[1], pos[0]))
    yaws = [_grasp_yaw("green rice chip bag", pos, np.array([0, 0, np.sin((radial + u) / 2), np.cos((radial + u) / 2)]), None)
            for u in np.linspace(-0.9, 0.9, 37)]
    assert max(abs(_wrap(b - a)) for a, b in zip(yaws, yaws[1:])) < 0.1
    assert all(abs(_wrap(y - natural_yaw(pos) + np.pi / 2)) < 1.0 for y in yaws)  # q7 well inside its range
