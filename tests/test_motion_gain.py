from types import SimpleNamespace

import torch


def test_only_the_motion_is_scaled(load_benchmark):
    bench = load_benchmark("motion_gain")
    chunk = torch.arange(44, dtype=torch.float32).reshape(4, 11)

    class Policy:
        config = SimpleNamespace()

        def start_episode(self, prompt):
            return "episode"

        def act(self, episode, frame):
            return {"actions": chunk.clone(), "bins": "untouched"}

    scaled = bench.ScaledMotion(Policy(), 1.5)
    assert scaled.start_episode(None) == "episode"
    out = scaled.act(None, None)
    assert torch.equal(out["actions"][:, 1:7], 1.5 * chunk[:, 1:7])
    assert torch.equal(out["actions"][:, [0, 7, 8, 9, 10]], chunk[:, [0, 7, 8, 9, 10]]) and out["bins"] == "untouched"
