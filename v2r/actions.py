"""The paper's 11-d action space (§III-D) and its 256-bin discretisation.

An action is ``[mode, gx, gy, gz, θxy, θyz, θzx, c, bx, by, bθ]``:

- ``mode`` ∈ {terminate, arm, base, both} (an integer 0..3);
- ``gx, gy, gz``: end-effector position deltas in metres per control step, in the robot base frame;
- ``θxy, θyz, θzx``: end-effector rotation deltas in radians per control step (about z, x and y);
- ``c``: gripper closedness, 0 = open, 1 = closed (an absolute target, not a delta);
- ``bx, by, bθ``: base displacement; our robot is stationary so these stay 0, but keep their slots.

Every dimension is scaled to [0, 1] by its own range and cut into ``bins`` equal bins. The ranges are
data: they are saved with every dataset and checkpoint (``ActionSpace.to_dict``), never re-derived.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
import torch

ACTION_NAMES: tuple[str, ...] = ("mode", "gx", "gy", "gz", "rxy", "ryz", "rzx", "closedness", "bx", "by", "btheta")
ACTION_DIM = len(ACTION_NAMES)


class Mode(IntEnum):
    TERMINATE = 0
    ARM = 1
    BASE = 2
    BOTH = 3


# Position deltas of ±5 cm and rotation deltas of ±0.3 rad per step cover a scripted expert at 5 Hz
# (≤ 25 cm/s), while keeping a bin (0.4 mm, 2.3 mrad) well under what the simulator's IK can resolve.
_DEFAULT_LOW = (0.0, -0.05, -0.05, -0.05, -0.3, -0.3, -0.3, 0.0, -0.05, -0.05, -0.3)
_DEFAULT_HIGH = (3.0, 0.05, 0.05, 0.05, 0.3, 0.3, 0.3, 1.0, 0.05, 0.05, 0.3)


@dataclass(frozen=True)
class ActionSpace:
    """Per-dimension ranges and the bin count; converts between continuous actions and bins."""

    low: tuple[float, ...] = _DEFAULT_LOW
    high: tuple[float, ...] = _DEFAULT_HIGH
    bins: int = 256
    names: tuple[str, ...] = field(default=ACTION_NAMES)

    def __post_init__(self) -> None:
        if not (len(self.low) == len(self.high) == len(self.names) == ACTION_DIM):
            raise ValueError(f"an action space needs {ACTION_DIM} ranges, got {len(self.low)} low / {len(self.high)} high")
        bad = [n for n, lo, hi in zip(self.names, self.low, self.high) if not hi > lo]
        if bad:
            raise ValueError(f"action range must have high > low for: {', '.join(bad)}")
        if self.bins < 2:
            raise ValueError(f"bins must be ≥ 2, got {self.bins}")

    @property
    def bin_width(self) -> np.ndarray:
        """Width of one bin in each dimension's own units, shape (11,)."""
        return (np.asarray(self.high) - np.asarray(self.low)) / self.bins

    def to_bins(self, actions: np.ndarray | torch.Tensor) -> tuple[np.ndarray | torch.Tensor, int]:
        """Continuous actions (..., 11) → bin indices (..., 11) int64, and how many values were clipped.

        Values outside a dimension's range go to its first or last bin and are counted, never raised on.
        """
        is_torch = isinstance(actions, torch.Tensor)
        x = actions.detach().cpu().double().numpy() if is_torch else np.asarray(actions, dtype=np.float64)
        if x.shape[-1] != ACTION_DIM:
            raise ValueError(f"actions must end in {ACTION_DIM} dimensions, got shape {tuple(x.shape)}")
        lo, hi = np.asarray(self.low), np.asarray(self.high)
        n_clipped = int(np.count_nonzero((x < lo) | (x > hi)))
        unit = (np.clip(x, lo, hi) - lo) / (hi - lo)
        idx = np.minimum(np.floor(unit * self.bins), self.bins - 1).astype(np.int64)
        return (torch.from_numpy(idx).to(actions.device) if is_torch else idx), n_clipped

    def from_bins(self, bins: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
        """Bin indices (..., 11) → bin-centre values (..., 11) float32; ``mode`` is rounded to its integer."""
        if isinstance(bins, torch.Tensor):  # stays on its device: BC-Z calls this in every training step
            lo = torch.tensor(self.low, dtype=torch.float64, device=bins.device)
            hi = torch.tensor(self.high, dtype=torch.float64, device=bins.device)
            values = lo + (bins.double() + 0.5) / self.bins * (hi - lo)
            values[..., 0] = torch.round(values[..., 0])
            return values.float()
        lo, hi = np.asarray(self.low), np.asarray(self.high)
        values = lo + (np.asarray(bins).astype(np.float64) + 0.5) / self.bins * (hi - lo)
        values[..., 0] = np.rint(values[..., 0])
        return values.astype(np.float32)

    def to_dict(self) -> dict:
        return {"names": list(self.names), "low": list(self.low), "high": list(self.high), "bins": self.bins}

    @classmethod
    def from_dict(cls, d: dict) -> "ActionSpace":
        names = tuple(d.get("names", ACTION_NAMES))
        if names != ACTION_NAMES:
            raise ValueError(f"unknown action layout {names}; expected {ACTION_NAMES}")
        return cls(low=tuple(float(v) for v in d["low"]), high=tuple(float(v) for v in d["high"]), bins=int(d["bins"]), names=names)


def make_action(
    mode: Mode = Mode.ARM,
    delta_pos: tuple[float, float, float] = (0.0, 0.0, 0.0),
    delta_rot: tuple[float, float, float] = (0.0, 0.0, 0.0),
    closedness: float = 0.0,
) -> np.ndarray:
    """One 11-d action for a stationary base; ``delta_rot`` is (θxy, θyz, θzx)."""
    return np.array([float(mode), *delta_pos, *delta_rot, closedness, 0.0, 0.0, 0.0], dtype=np.float32)


# ---- decoding the policy's bin distributions into an action ----------------------------------------------
DECODINGS = ("expectation", "argmax", "ensemble")
DEFAULT_DECODING = "ensemble"
# Dimensions that are switches rather than quantities: mode is categorical, and closedness is 0 or 1 in every
# demonstration (the mean of an unsure gripper is a half-closed one that holds nothing).
ARGMAX_ALWAYS = (ACTION_NAMES.index("mode"), ACTION_NAMES.index("closedness"))


def resolve_decoding(decoding: str | None) -> str:
    """A ``--decoding`` value → the decoding to use: None is the default; an unknown name is a ``UserError``."""
    from v2r.errors import UserError

    if decoding is None:
        return DEFAULT_DECODING
    if decoding not in DECODINGS:
        raise UserError(f"--decoding {decoding!r}: choose {', '.join(DECODINGS[:-1])} or {DECODINGS[-1]}")
    return decoding


def ensemble_chunks(chunks: list[torch.Tensor]) -> torch.Tensor:
    """ACT's temporal ensemble: the per-step predictions (H, ...) of the last chunks, oldest first (Vid2Robot's bin
    distributions (H, 11, bins), BC-Z's raw outputs (H, 7)), → for each of the H steps from now, the mean of what
    the chunks still covering it predicted for it.

    The chunk predicted i steps ago holds this step at its row i; the newest chunk alone covers the last step.
    ACT weighs the chunks by exp(−m·i), i counted from the oldest, with m = 0.01: over 4 chunks within 3% of the
    plain mean used here."""
    horizon = chunks[-1].shape[0]
    rows = []
    for j in range(horizon):
        covering = [chunk[age + j] for age, chunk in enumerate(reversed(chunks)) if age + j < horizon]
        rows.append(torch.stack(covering).mean(0))
    return torch.stack(rows)


def decode_logits(logits: torch.Tensor, space: ActionSpace, decoding: str = DEFAULT_DECODING) -> dict[str, torch.Tensor]:
    """Bin logits (..., 11, bins) → ``bins`` (..., 11), the argmax bins, and ``actions`` (..., 11), the action.

    ``argmax`` is the paper's: each dimension's most likely bin centre. ``expectation`` takes the mean of each
    motion dimension's bin distribution instead and keeps argmax for mode and closedness. Why: the experts'
    speeds spread a moving step over dozens of bins, so while the policy is unsure of the speed its single most
    likely bin is "no motion" (bin 128 holds 21–27% of the position targets) and argmax stands still, whereas
    the mean moves the way the demonstrations moved (README, "Decoding"). ``ensemble`` (the default) decodes as
    ``expectation`` here; a control loop that keeps its recent chunks (``Vid2Robot.act``) passes the log of
    their temporal ensemble (``ensemble_chunks``).
    """
    if decoding not in DECODINGS:
        raise ValueError(f"unknown decoding {decoding!r}; choose one of: {', '.join(DECODINGS)}")
    if decoding == "ensemble":  # the mixture of chunks is formed by the caller, which keeps them (Vid2Robot.act)
        decoding = "expectation"
    logits = logits.float()
    bins = logits.argmax(-1)
    actions = space.from_bins(bins)
    if decoding == "expectation":
        lo = torch.tensor(space.low, dtype=torch.float32, device=logits.device)
        hi = torch.tensor(space.high, dtype=torch.float32, device=logits.device)
        centres = (torch.arange(space.bins, dtype=torch.float32, device=logits.device) + 0.5) / space.bins
        mean = lo + (logits.softmax(-1) @ centres) * (hi - lo)
        keep = torch.zeros(ACTION_DIM, dtype=torch.bool, device=logits.device)
        keep[list(ARGMAX_ALWAYS)] = True
        actions = torch.where(keep, actions, mean)
    return {"bins": bins, "actions": actions}
