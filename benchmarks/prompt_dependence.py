"""Does a Vid2Robot checkpoint use its prompt and its camera? Collapse diagnostics on real episodes, as ratios.

    python benchmarks/prompt_dependence.py runs/v2r/checkpoints/step_000400 --data data/paper9

Takes two robot episodes of every task in the dataset as prompt videos (the checkpoint's frame count, first and
last frame included) and prints:

- the cosine similarity of their VVCL embeddings, between videos of the same task and of different tasks
  (1.0 for both = the embeddings have collapsed to a constant);
- how far the action logits move when only the prompt changes (same state frames), against their spread
  over bins: near 0 = the policy ignores the prompt and can only predict the average action over tasks;
- the first step's predicted (gx, gy, gz) bins per prompt (128 = no motion);
- how far the action logits move when only the state changes (eight timesteps of one robot episode per task,
  its own task's other video as the prompt), against the same spread: near 0 = the policy ignores its camera and
  acts open-loop.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
import torch.nn.functional as F

from v2r.checkpoint import load_checkpoint
from v2r.data.episodes import load_dataset
from v2r.data.clip import state_window
from v2r.data.loader import FrameCache


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint")
    p.add_argument("--data", required=True)
    args = p.parse_args()
    model, config, _, _ = load_checkpoint(args.checkpoint)
    if not hasattr(model, "vvcl_pool"):
        raise SystemExit(f"{args.checkpoint}: not a Vid2Robot checkpoint")
    m = config.model
    dataset = load_dataset(args.data)
    frames_of = FrameCache(dataset, m.image_size)
    by_task: dict[str, list[str]] = {}
    for r in dataset.records:
        if r["embodiment"] == "robot":
            by_task.setdefault(r["task"], []).append(r["id"])
    tasks = sorted(t for t, ids in by_task.items() if len(ids) >= 2)
    ids = [by_task[t][0] for t in tasks] + [by_task[t][1] for t in tasks]  # video i and i + n share a task

    def prompt(episode_id: str) -> torch.Tensor:
        f = np.asarray(frames_of(episode_id))
        return torch.from_numpy(f[np.linspace(0, len(f) - 1, m.prompt_frames).round().astype(int)].copy())

    n = len(tasks)
    with torch.no_grad():
        z = model.prompt_resampler(model.encode_images(torch.stack([prompt(i) for i in ids])))  # (2n, L, D)
        e = F.normalize(model.vvcl_pool(z).float(), dim=-1)
        sim = e @ e.T
        same = sim[torch.arange(n), torch.arange(n) + n].mean().item()
        different = ((sim.sum() - sim.trace() - 2 * sim[torch.arange(n), torch.arange(n) + n].sum()) / (2 * n * (2 * n - 2))).item()
        first = np.asarray(frames_of(ids[0]))
        state = model.encode_images(torch.from_numpy(first[[0] * m.state_frames].copy())[None])  # the first step's window
        logits = model.action_logits(state.expand(2 * n, -1, -1, -1), z).float()  # (2n, H, A, K)
        change = (logits - logits.mean(0)).abs().mean().item()
        spread = logits.std(-1).mean().item()
        bins = logits.argmax(-1)[:, 0, 1:4]
        state_ratios = []
        for i in range(n):
            robot = np.asarray(frames_of(ids[i]))
            steps = np.linspace(0, len(robot) - 1, 8).round().astype(int)
            windows = np.stack([robot[state_window(int(t), m.state_frames)] for t in steps])
            s = model.action_logits(model.encode_images(torch.from_numpy(windows)), z[i + n : i + n + 1].expand(len(steps), -1, -1)).float()
            state_ratios.append((s - s.mean(0)).abs().mean().item() / s.std(-1).mean().item())
    print(f"{args.checkpoint}: {n} tasks, 2 prompt videos each")
    print(f"VVCL cosine similarity: same task {same:.4f}, different tasks {different:.4f}")
    print(f"action logits: change with the prompt {change:.4f}, spread over bins {spread:.4f}, ratio {change / spread:.4f}")
    print("first-step (gx, gy, gz) bins per prompt:", " ".join(f"{tuple(b)}" for b in bins.tolist()))
    print(f"action logits: change with the state / spread over bins, per task: {' '.join(f'{r:.4f}' for r in state_ratios)}; mean {np.mean(state_ratios):.4f}")


if __name__ == "__main__":
    main()
