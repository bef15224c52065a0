"""Where a checkpoint's rollouts fail: short of the object, at the grasp, or after it; and on which object.

    python benchmarks/failure_modes.py examples/results/dev/data4800_steps14400_state8_seed{8,9,10}.json

Reads ``v2r eval`` reports (any number; ``--model`` picks one checkpoint by a part of its path) whose records
carry ``first_held`` and ``closest_m`` (reports from before those fields existed are refused). Per task it
prints the rollouts that succeeded, the failures by the last milestone met (never reached the object; reached
it but never grasped it, or for *close* never pushed the drawer; grasped it and failed later), how many took
hold of another object first, and, for the rollouts that never reached the object, how close the grasp point
came to it (median and largest, in cm; reaching means 3 cm, 6 cm for *close*). Misses by a few centimetres
mean the policy went for the right object and stopped short; misses by tens of centimetres, or grasps of
other objects, mean it went for the wrong one.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import numpy as np

STAGES = ("success", "not reached", "not grasped", "failed later")


def stage(record: dict) -> str:
    if record["success"]:
        return "success"
    return STAGES[1:][min(record["progress"], 2)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("reports", nargs="+", type=Path, help="v2r eval reports (JSON)")
    parser.add_argument("--model", default="", help="only records whose checkpoint path contains this")
    args = parser.parse_args()

    counts: dict[str, dict[str, int]] = defaultdict(lambda: dict.fromkeys((*STAGES, "other object first"), 0))
    misses: dict[str, list[float]] = defaultdict(list)
    for path in args.reports:
        for record in json.loads(path.read_text())["records"]:
            if args.model not in record["checkpoint"]:
                continue
            if "closest_m" not in record:
                raise SystemExit(f"{path}: its records have no closest_m or first_held; rerun its v2r eval")
            row = counts[record["task"]]
            row[stage(record)] += 1
            row["other object first"] += bool(record["held_other_first"])
            if record["progress"] == 0:
                misses[record["task"]].append(100 * record["closest_m"])
    if not counts:
        raise SystemExit(f"no records in {len(args.reports)} report(s) for --model {args.model!r}")

    columns = (*STAGES, "other object first")
    print(f"{'task':54s} " + " ".join(f"{c:>12s}" for c in columns) + f" {'miss, cm':>14s}")
    total = dict.fromkeys(columns, 0)
    for task in sorted(counts):
        miss = misses[task]
        spread = f"{np.median(miss):5.1f} ≤ {max(miss):5.1f}" if miss else "-"
        print(f"{task:54s} " + " ".join(f"{counts[task][c]:12d}" for c in columns) + f" {spread:>14s}")
        for c in columns:
            total[c] += counts[task][c]
    every = [m for values in misses.values() for m in values]
    spread = f"{np.median(every):5.1f} ≤ {max(every):5.1f}" if every else "-"
    print(f"{'all':54s} " + " ".join(f"{total[c]:12d}" for c in columns) + f" {spread:>14s}")
    if every:
        within = {cm: sum(m <= cm for m in every) for cm in (6, 10, 20)}
        print(f"never reached: {len(every)}; the grasp point came within 6 / 10 / 20 cm of the object in "
              f"{within[6]} / {within[10]} / {within[20]}")


if __name__ == "__main__":
    main()
