"""Which frames and actions of an episode a training sample uses (paper §III-D).

- A *clip* of a video (the prompt, or the full robot video for TCC/VVCL): ``n`` frame indices that always include
  the first and the last frame, sorted in time.
- A *state window* at timestep ``t``: frame ``t`` and the ``k − 1`` frames before it; before the start of the
  episode the first frame is repeated, so the window has a fixed size; a timestep past the end (a *hold* step,
  see ``sample_timesteps``) repeats the last frame.
- *Action targets* at ``t``: the actions ``t … t + H − 1``; past the episode's end they are padded with the last
  action (mode = terminate) and masked out of the loss. A hold step's targets are the last step's.

Everything here works on indices, never on pixels, so one episode's frames can be gathered once and shared.
"""

from __future__ import annotations

import numpy as np


def clip_indices(length: int, n: int, rng: np.random.Generator | None = None) -> np.ndarray:
    """``n`` sorted frame indices into a video of ``length`` frames, first (0) and last (length − 1) included.

    With ``rng`` the inner frames are a random draw (training, and validation from its fixed stream, so that its
    batches are the same at every evaluation); without, they are evenly spaced (recording a prompt, rollout). A video shorter than ``n`` frames repeats frames, so the clip keeps its size.
    """
    if length < 1:
        raise ValueError(f"a clip needs a video of at least 1 frame, got {length}")
    if n < 2:
        raise ValueError(f"a clip needs at least 2 frames (first and last), got n={n}")
    last = length - 1
    if rng is None:
        return np.rint(np.linspace(0, last, n)).astype(np.int64)
    if length - 2 >= n - 2:
        inner = rng.choice(np.arange(1, last), size=n - 2, replace=False)
    else:
        # Every inner frame once, then random repeats from the whole video to fill the clip.
        inner = np.concatenate([np.arange(1, last), rng.integers(0, length, size=n - 2 - max(length - 2, 0))])
    return np.sort(np.concatenate([[0, last], inner])).astype(np.int64)


def state_window(t: int, k: int, length: int | None = None) -> np.ndarray:
    """Frame indices of the state at timestep ``t``: ``t − k + 1 … t``, clamped at 0 (repeat the first frame)
    and, given the episode's ``length``, at its last frame."""
    idx = np.maximum(np.arange(t - k + 1, t + 1), 0)
    return (idx if length is None else np.minimum(idx, length - 1)).astype(np.int64)


def action_targets(actions: np.ndarray, t: int, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Targets at ``t``: ``actions[t : t + horizon]`` (horizon, A) padded with the last action, and a mask
    (horizon,) that is False for the padding. Works on continuous actions and on bins alike."""
    length = len(actions)
    steps = np.arange(min(t, length - 1), min(t, length - 1) + horizon)
    mask = steps < length
    return actions[np.minimum(steps, length - 1)], mask


def sample_timesteps(
    length: int, count: int, rng: np.random.Generator, final_step_fraction: float = 0.0, final_hold_steps: int = 0
) -> np.ndarray:
    """``count`` timesteps of an episode for one pair's samples: distinct where the episode is long enough.

    With ``final_step_fraction`` > 0 each one is, with that probability, the episode's last step instead (the
    step where the expert terminates) or, uniformly, one of the ``final_hold_steps`` steps after it (hold steps:
    the episode as if the arm had stayed still at its end); with 0 the draw is uniform and uses the generator
    exactly as before.
    """
    steps = rng.choice(length, size=count, replace=length < count).astype(np.int64)
    if final_step_fraction > 0:
        final = rng.random(count) < final_step_fraction
        hold = rng.integers(0, final_hold_steps + 1, size=count) if final_hold_steps else np.zeros(count, np.int64)
        steps[final] = length - 1 + hold[final]
    return steps
