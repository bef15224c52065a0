"""When a policy says *terminate*, against how long the robot expert takes for the same task.

    python benchmarks/terminate_timing.py examples/results/dev/pretrained_state8_seed8.json --data data/paper9

Reads ``v2r eval`` reports (any number; with several checkpoints in a report, ``--model`` picks one by a part of
its path) and the dataset's index. Per task it prints the median length (10th–90th percentile) of the robot
expert's episodes, and the median step at which the policy terminated before the task was done and at which it
terminated with success. Early terminates at the demonstrations' length, whatever state the object is in, mean
the policy learned *when* the expert stops along its motion rather than *what* a done scene looks like.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import numpy as np


def spread(values: list[int]) -> str:
    if not values:
        return "-"
    lo, mid, hi = np.percentile(values, [10, 50, 90])
    return f"{mid:.0f} ({lo:.0f}–{hi:.0f})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("reports", nargs="+", type=Path, help="v2r eval reports (JSON)")
    parser.add_argument("--data", type=Path, required=True, help="the dataset the policy was trained on")
    parser.add_argument("--model", default="", help="only records whose checkpoint path contains this")
    args = parser.parse_args()

    expert = defaultdict(list)
    for episode in json.loads((args.data / "index.json").read_text())["episodes"]:
        if episode["embodiment"] == "robot":
            expert[episode["task"]].append(episode["length"])
    early, done = defaultdict(list), defaultdict(list)
    for path in args.reports:
        for record in json.loads(path.read_text())["records"]:
            if args.model in record["checkpoint"] and record["terminated"]:
                (done if record["success"] else early)[record["task"]].append(record["steps"])
    if not early and not done:
        raise SystemExit(f"no terminated rollouts in {len(args.reports)} report(s) for --model {args.model!r}")
    print(f"{'task':54s} {'expert episode':>16s} | {'terminated early':>20s} | {'terminated, success':>20s}")
    for task in sorted(expert):
        print(f"{task:54s} {spread(expert[task]):>16s} | {len(early[task]):3d} × {spread(early[task]):>14s} | "
              f"{len(done[task]):3d} × {spread(done[task]):>14s}")


if __name__ == "__main__":
    main()
