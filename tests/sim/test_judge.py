"""Milestones come from simulator state: the paper's "Case 2" (the bottle pushed over) is not a success."""

import numpy as np

from v2r.actions import Mode, make_action
from v2r.sim.env import Env
from v2r.sim.transforms import tilt


def _go(env, target, closedness=0.0, steps=40):
    for _ in range(steps):
        pos, _ = env.ee_target()
        d = np.clip(np.asarray(target) - pos, -0.04, 0.04)
        if np.linalg.norm(d) < 1e-4:
            break
        env.step(make_action(Mode.ARM, tuple(d), (0, 0, 0), closedness))


def test_pushing_the_bottle_over_is_not_a_success():
    with Env("knock water bottle over", seed=0, image_size=16, n_distractors=0) as env:
        pos, _ = env.world.pose("water bottle")
        start = pos + np.array([-0.12, 0.0, 0.05])  # behind the bottle (robot side), high on it
        _go(env, start + [0, 0, 0.15])
        _go(env, start)
        _go(env, pos + np.array([0.15, 0.0, 0.05]), closedness=1.0)  # sweep through it, gripper shut
        _go(env, pos + np.array([0.15, 0.0, 0.2]), closedness=1.0)
        env.world.settle(1.0)
        assert tilt(env.world.pose("water bottle")[1]) > np.deg2rad(60), "the scripted push must knock it over"
        env.step(make_action(Mode.TERMINATE))
        out = env.evaluate()
        assert out["milestones"]["reached"] and not out["milestones"]["grasped"]
        assert not out["milestones"]["laid down"] and not out["success"]


def test_terminating_early_fails_and_milestones_stay_ordered():
    with Env("open middle drawer", seed=1, image_size=16) as env:
        env.terminate()
        out = env.evaluate()
        assert out["progress"] == 0 and not out["success"] and out["terminated_by_policy"]


def test_the_judge_names_what_was_grasped_first_even_when_it_is_the_wrong_object():
    with Env("move rxbar chocolate near coke can", seed=0, image_size=16, n_distractors=0) as env:
        assert env.evaluate()["first_held"] is None
        pos, _ = env.world.pose("coke can")  # the reference object, not the one to move
        _go(env, pos + [0, 0, 0.15])
        _go(env, pos + [0, 0, 0.02])
        for _ in range(4):
            env.step(make_action(Mode.ARM, (0, 0, 0), (0, 0, 0), 1.0))
        _go(env, pos + [0, 0, 0.2], closedness=1.0)
        assert env.world.pose("coke can")[0][2] > pos[2] + 0.1, "the scripted grasp must lift the can"
        out = env.evaluate()
        assert out["first_held"] == "coke can" and out["held_other_first"] and out["progress"] == 0
        assert out["closest_m"] > 0.03  # the rxbar, the object to move, was never reached


def test_a_small_object_on_the_cabinet_top_is_not_in_the_top_drawer():
    from v2r.sim import cabinet as cab
    from v2r.sim.tasks import _inside

    with Env("place apple into top drawer", seed=0, image_size=16) as env:
        w = env.world
        w.cabinet.set_q(w.client, "top", 0.18)
        bx, by, bz = w.cabinet.base_pos
        lo, _ = w.cabinet.interior(w.client, "top")
        # a wrist watch (1.3 cm half-height) lying on the cabinet's top, above the open drawer's back half
        assert not _inside(w, "top", np.array([bx + 0.05, by, bz + cab.HEIGHT + 0.013]))
        assert _inside(w, "top", np.array([bx - 0.09, by, lo[2] + 0.03]))  # on the open drawer's floor
        assert _inside(w, "top", np.array([bx + 0.05, by, lo[2] + 0.03]))  # on its floor, under the cabinet's top


def test_close_is_pushed_only_by_touching_that_drawer():
    """The drawer sliding shut while the arm leans on another part of the cabinet is not the robot pushing it."""
    from v2r.sim import cabinet as cab

    with Env("close middle drawer", seed=1, image_size=16, n_distractors=0) as env:
        w, judge = env.world, env.judge
        bx, by, bz = w.cabinet.base_pos
        top = np.array([bx + 0.15, by, bz + cab.HEIGHT + 0.02])
        _go(env, top + [0, 0, 0.1], closedness=1.0)
        _go(env, top - [0, 0, 0.03], closedness=1.0, steps=10)  # pressing on the cabinet's top
        assert judge.agent.touching(w.cabinet.body) and not judge.agent.touching(w.cabinet.body, w.cabinet.links["middle"])
        judge.progress.met[0] = True  # as if it had reached the handle before
        w.cabinet.set_q(w.client, "middle", w.cabinet.q(w.client, "middle") - 0.08)  # shut by something else
        judge.update()
        assert not judge.progress.met[1]
