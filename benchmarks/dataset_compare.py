"""Whether two sets of episodes differ, task by task: their lengths, motions and grip, and their experts' failures.

    python benchmarks/dataset_compare.py --a data/paper9-9600-seed1 --a-episodes 0:4800 \
        --b data/paper9-9600-seed1 --b-episodes 4800:9600
    python benchmarks/dataset_compare.py --a data/paper9-3200-seed1 --b data/paper9-3200-seed2

Made for the fine-tunes that gain less on some scenes than on others: if the episodes behind them differed in
what a policy learns from (how long a demonstration runs, how far and how much it turns per step, how long it
holds the gripper shut), it would show here. Every statistic is a per-episode mean, compared per task and
source (robot, hindsight, co-located) by the difference of the two sets' means over its standard error (Welch).
With no difference at all, about 1 comparison in 22 still lands beyond 2 standard errors; the last lines say how
many did, against how many would by chance. ``--episodes LO:HI`` takes the episodes of index LO ≤ i < HI.
"""

from __future__ import annotations

import argparse
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from v2r.collect import failed_records
from v2r.data.episodes import load_dataset

STATS = ("length", "move", "turn", "closed")


def episode_stats(actions: np.ndarray) -> dict[str, float]:
    """Per-episode means: steps, the gripper's translation and rotation per step, and its closedness."""
    return {"length": float(len(actions)), "move": float(np.linalg.norm(actions[:, 1:4], axis=1).mean()),
            "turn": float(np.linalg.norm(actions[:, 4:7], axis=1).mean()), "closed": float(actions[:, 7].mean())}


def index_range(text: str | None) -> tuple[int, int]:
    if text is None:
        return 0, 1 << 62
    lo, _, hi = text.partition(":")
    try:
        return int(lo or 0), int(hi) if hi else 1 << 62
    except ValueError:
        raise SystemExit(f"--episodes {text}: give LO:HI, episode indices (e.g. 0:4800)") from None


def select(data: str, episodes: str | None) -> tuple[dict[tuple[str, str], list[dict[str, float]]], dict[str, int]]:
    """The chosen episodes' statistics by (task, source), and the robot expert's failed episodes per task."""
    lo, hi = index_range(episodes)
    dataset = load_dataset(data)
    groups: dict[tuple[str, str], list[dict[str, float]]] = defaultdict(list)
    for r in dataset.records:
        if lo <= r["index"] < hi:
            groups[(r["task"], r["source"])].append(episode_stats(dataset.arrays(r["id"])["actions"]))
    failed: dict[str, int] = defaultdict(int)
    for record in failed_records(Path(data)):
        if lo <= record.get("index", -1) < hi and record.get("source") == "robot":
            failed[record["task"]] += 1
    return groups, failed


def welch_z(a: list[float], b: list[float]) -> float:
    if len(a) < 2 or len(b) < 2:
        return float("nan")
    se = math.sqrt(np.var(a, ddof=1) / len(a) + np.var(b, ddof=1) / len(b))
    diff = float(np.mean(a) - np.mean(b))
    return 0.0 if se == 0 and diff == 0 else (diff / se if se > 0 else math.copysign(math.inf, diff))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--a", required=True, help="a dataset")
    p.add_argument("--a-episodes", help="LO:HI, only its episodes of index LO <= i < HI")
    p.add_argument("--b", required=True, help="the dataset to compare it with (may be the same one)")
    p.add_argument("--b-episodes", help="LO:HI, as --a-episodes")
    args = p.parse_args()

    (a, a_failed), (b, b_failed) = select(args.a, args.a_episodes), select(args.b, args.b_episodes)
    print(f"A: {sum(map(len, a.values()))} episodes, B: {sum(map(len, b.values()))}; per task and source, "
          "the mean of A (B) and the difference in standard errors")
    print(f"{'task':<44} {'source':<9} {'n A/B':>9} " + " ".join(f"{s:>22}" for s in STATS))
    zs: list[tuple[float, str]] = []
    for key in sorted(set(a) & set(b)):
        cells = []
        for s in STATS:
            xa, xb = [e[s] for e in a[key]], [e[s] for e in b[key]]
            z = welch_z(xa, xb)
            zs.append((z, f"{key[0]} / {key[1]} / {s}"))
            cells.append(f"{np.mean(xa):7.4g} ({np.mean(xb):7.4g}) {z:+5.1f}")
        print(f"{key[0][:44]:<44} {key[1]:<9} {len(a[key]):>4}/{len(b[key]):<4} " + " ".join(f"{c:>22}" for c in cells))
    for key in sorted(set(a) ^ set(b)):
        print(f"{key[0][:44]:<44} {key[1]:<9} only in {'A' if key in a else 'B'}")
    for task in sorted(set(a_failed) | set(b_failed)):
        print(f"robot expert failures, {task}: A {a_failed.get(task, 0)}, B {b_failed.get(task, 0)}")
    finite = [(z, name) for z, name in zs if not math.isnan(z)]
    if not finite:
        raise SystemExit("no task and source has two or more episodes in both sets: nothing to compare")
    worst = max(finite, key=lambda t: abs(t[0]))
    beyond = sum(abs(z) > 2 for z, _ in finite)
    print(f"{len(finite)} comparisons: {beyond} beyond 2 standard errors (by chance alone, about {0.0455 * len(finite):.1f}), "
          f"{sum(abs(z) > 3 for z, _ in finite)} beyond 3 (about {0.0027 * len(finite):.1f}); largest {worst[0]:+.1f} ({worst[1]})")


if __name__ == "__main__":
    main()
