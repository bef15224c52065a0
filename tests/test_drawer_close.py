from types import SimpleNamespace

import numpy as np
import pytest
import torch

from v2r.rollout import run_rollout
from v2r.sim.env import Env
from v2r.sim.experts import RobotExpert
from v2r.sim.tasks import CLOSED_MAX


@pytest.fixture(scope="module")
def bench(load_benchmark):
    return load_benchmark("drawer_close")


class ExpertPolicy:
    """The robot expert, as a policy for ``run_rollout``."""

    can_terminate = True

    def __init__(self, env: Env):
        self.env, self.expert = env, RobotExpert(env.spec, env, np.random.default_rng(0))
        self.config = SimpleNamespace(model=SimpleNamespace(image_size=32))

    def start_episode(self, prompt):
        return None

    def act(self, episode, frame):
        return {"actions": torch.from_numpy(np.stack([self.expert.act(self.env)] * 4))}


def test_the_expert_shuts_the_drawer_beside_its_bar_and_leaves_it_shut(bench):
    with Env("close middle drawer", 3, image_size=32) as env:
        start = env.world.cabinet.q(env.world.client, "middle")
        watched = bench.Watched(ExpertPolicy(env), env, env.spec)
        result = run_rollout(watched, env, [np.zeros((1, 32, 32, 3), np.uint8)], max_steps=80, keep_frames=False)
        end = env.world.cabinet.q(env.world.client, "middle")
    assert result.evaluation["success"] and watched.opening[0] == pytest.approx(start) and start > 0.1
    assert min(watched.opening) <= CLOSED_MAX and end <= CLOSED_MAX
    assert not watched.on_bar and watched.offsets  # it touched the drawer, never its bar
    assert -0.06 < np.median(watched.offsets) < -0.04  # on the −y side, 4.5–5.5 cm beside the bar
