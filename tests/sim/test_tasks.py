import numpy as np
import pytest

from v2r.errors import UserError
from v2r.sim.env import Env
from v2r.sim.tasks import MILESTONES, PAPER9, TASKS, TRANSFER, get_task, suite_tasks


def test_paper9_names_and_suites():
    assert suite_tasks("paper9") == [
        "knock water bottle over",
        "move rxbar chocolate near coke can",
        "move green jalapeno chip bag near coke can",
        "pick green rice chip bag",
        "place coke can upright",
        "pick coke can from bottom drawer and place on counter",
        "open middle drawer",
        "close middle drawer",
        "place apple into top drawer",
    ]
    assert set(PAPER9) < set(suite_tasks("all"))
    assert {s.verb for s in TASKS.values()} == set(MILESTONES)
    prompts = {s.prompt_task for s in TRANSFER.values()}
    assert prompts == {"knock water bottle over", "pick green rice chip bag", "place coke can upright",
                       "pick coke can from bottom drawer and place on counter", "place apple into top drawer"}
    for spec in TRANSFER.values():
        assert spec.instruction == spec.prompt_task and spec.target != TASKS[spec.prompt_task].target


def test_unknown_names_are_user_errors():
    with pytest.raises(UserError, match="unknown suite"):
        suite_tasks("paper10")
    with pytest.raises(UserError, match="unknown task"):
        get_task("juggle three apples")


def test_milestones_are_ordered():
    with Env("pick coke can", seed=0, image_size=16) as env:
        env.judge.progress.met[:] = [False, True, True, True]  # later ones without the first
        out = env.evaluate()
        assert list(out["milestones"]) == ["reached", "grasped", "lifted", "terminated"]
        assert not any(out["milestones"].values()) and not out["success"] and out["progress"] == 0


def test_transfer_scene_swaps_the_object():
    with Env("knock water bottle over", seed=3, image_size=16, transfer_object="orange") as env:
        assert "orange" in env.world.objects and "water bottle" not in env.world.objects
        assert env.spec.target == "orange" and env.spec.instruction == "knock water bottle over"


def test_all_objects_scene_and_seeded_layout():
    with Env(None, seed=5, image_size=16) as a, Env(None, seed=5, image_size=16) as b:
        assert len(a.world.objects) >= 5
        for name in a.world.objects:
            np.testing.assert_array_equal(a.world.pose(name)[0], b.world.pose(name)[0])


@pytest.mark.parametrize("seed", [0, 1])
def test_the_robot_camera_tells_a_lying_cans_top_from_its_bottom(seed):
    """Laid on its side, the can must turn one way or the other to stand up. Swapping its two ends (a half turn
    about the vertical) must change what the camera sees at the policy's 64 px, or the way to turn is a coin
    flip no policy can see: in scenes 0 to 3 the can before version 3 changed 2 to 5 pixels, this one 16 to 21."""
    import pybullet as p

    from v2r.sim.transforms import quat_mul

    with Env("place coke can upright", seed, 64) as env:
        before = env.observe().astype(int)
        pos, q = env.world.pose("coke can")
        p.resetBasePositionAndOrientation(env.world.objects["coke can"], pos, quat_mul(np.array([0, 0, 1.0, 0]), q),
                                          physicsClientId=env.world.client)
        changed = int((np.abs(env.observe().astype(int) - before).max(-1) > 60).sum())
    assert changed >= 10, f"{changed} pixels changed"
