from types import SimpleNamespace

import numpy as np
import pytest
import torch

from v2r.actions import Mode, make_action
from v2r.rollout import run_rollout


@pytest.fixture(scope="module")
def bench(load_benchmark):
    return load_benchmark("oracle_terminate")


class ScriptedPolicy:
    """Says, at step i, mode ``modes[i]``, moving up 1 cm with gripper command ``closedness``."""

    can_terminate = True

    def __init__(self, modes: list[Mode], closedness: float = 0.7):
        self.modes, self.closedness, self.step = modes, closedness, 0
        self.config = SimpleNamespace(model=SimpleNamespace(image_size=8))

    def start_episode(self, prompt):
        return None

    def act(self, episode, frame):
        mode = self.modes[self.step] if self.step < len(self.modes) else Mode.ARM
        self.step += 1
        action = make_action(mode, delta_pos=(0.0, 0.0, 0.01), closedness=self.closedness)
        return {"actions": torch.from_numpy(np.stack([action] * 4))}


class CountingEnv:
    """The task is done once ``done_after`` arm steps have been taken; records every action it is given."""

    spec = "a task"

    def __init__(self, done_after: int):
        self.done_after, self.actions, self.terminated = done_after, [], False

    def observe(self):
        return np.zeros((8, 8, 3), np.uint8)

    def step(self, action):
        self.actions.append(np.asarray(action))
        if int(action[0]) == Mode.TERMINATE:
            self.terminated = True

    def evaluate(self):
        arm_steps = sum(int(a[0]) != Mode.TERMINATE for a in self.actions)
        placed = arm_steps >= self.done_after
        success = placed and self.terminated
        return {"milestones": {"reached": placed, "grasped": placed, "placed": placed, "terminated": success},
                "success": success, "progress": 4 if success else 3 * placed}


def rollout(bench, modes, done_after, max_steps=8):
    env = CountingEnv(done_after)
    policy = bench.HeldTerminate(ScriptedPolicy(modes), env)
    result = run_rollout(policy, env, [np.zeros((2, 8, 8, 3), np.uint8)], max_steps=max_steps, keep_frames=False)
    return env, policy, result


def test_a_false_terminate_is_held_back_and_a_later_one_counts(bench):
    T, A = Mode.TERMINATE, Mode.ARM
    env, policy, result = rollout(bench, [A, T, A, A, A, T], done_after=3)
    held_back = env.actions[1]
    assert int(held_back[0]) == Mode.ARM and np.allclose(held_back[1:7], 0) and held_back[7] == pytest.approx(0.7)
    # the held-back step moves nothing but is an arm step too: three are taken before step 3; step 5 ends it
    assert policy.progress == [0, 0, 0, 3, 3, 3]
    assert policy.own_progress(result.evaluation["progress"]) == 0 and result.evaluation["success"]
    assert result.steps == 6 and result.terminated


def test_own_success_when_the_first_terminate_comes_after_the_task_is_done(bench):
    env, policy, result = rollout(bench, [Mode.ARM] * 3 + [Mode.TERMINATE], done_after=2)
    assert policy.own_progress(result.evaluation["progress"]) == 4 and result.evaluation["success"]


def test_oracle_counts_a_task_done_without_a_terminate(bench):
    env, policy, result = rollout(bench, [Mode.ARM] * 8, done_after=2, max_steps=5)
    # it never said terminate, so its own run is the held one: the task done, but never declared
    assert policy.own_progress(result.evaluation["progress"]) == 3 and not result.evaluation["success"]
    assert max(policy.progress) == 3 and not result.terminated and result.steps == 5
