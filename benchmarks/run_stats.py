"""A training run's speed and validation curve, read from its ``metrics.jsonl``: the numbers the README's tables quote.

    python benchmarks/run_stats.py runs/NAME
    python benchmarks/run_stats.py runs/NAME --every 2000

Prints the median training rate in samples/s over the logged windows (10th–90th percentile) and the hours the
training steps took (each window's steps × batch / its rate, summed: pauses, restarts and validations are not in
it, and a machine that slows down midway shows in it where the median hides it); for a run not yet at its last
step, the hours its remaining steps take at the median rate of its newest 100 windows; then every validation at
a multiple of ``--every`` steps and the last one: action CE, position error of the expected bins
and closedness accuracy for Vid2Robot; for BC-Z, which has no bins, its total loss, action loss and gripper loss.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def read_metrics(run: Path) -> tuple[list[dict], list[dict]]:
    path = run / "metrics.jsonl"
    if not path.is_file():
        raise SystemExit(f"{path}: no such file; give the run directory that v2r train --out wrote")
    records = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return [r for r in records if r["split"] == "train"], [r for r in records if r["split"] == "val"]


def train_config(run: Path) -> dict:
    """The newest checkpoint's training options (the run's own, resumed or not); empty before the first checkpoint."""
    path = run / "checkpoints" / "last" / "config.json"
    return json.loads(path.read_text())["config"]["train"] if path.is_file() else {}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("--every", type=int, default=1000, help="print validations at multiples of this many steps")
    args = parser.parse_args()

    train, val = read_metrics(args.run)
    if not train:
        raise SystemExit(f"{args.run}: no training step logged yet")
    rates = np.array([r["samples_per_s"] for r in train])
    median, p10, p90 = np.median(rates), np.percentile(rates, 10), np.percentile(rates, 90)
    options = train_config(args.run)
    steps, batch, total = train[-1]["step"], options.get("batch_size"), options.get("steps")
    if batch:
        ends = [r["step"] for r in train]
        seconds = sum((end - start) * batch / r["samples_per_s"] for start, end, r in zip([0] + ends, ends, train))
        hours = f"{seconds / 3600:.1f} h of training steps"
    else:
        hours = "no checkpoint yet to read the batch size from"
    print(f"{steps} steps: median {median:.1f} samples/s (p10-p90 {p10:.1f}-{p90:.1f}), {hours}")
    if batch and total and steps < total:
        recent = rates[-100:]
        rate = np.median(recent)
        print(f"{total - steps} of {total} steps to go: {(total - steps) * batch / rate / 3600:.1f} h at the newest "
              f"{len(recent)} windows' median {rate:.1f} samples/s")
    for r in val:
        if r["step"] % args.every == 0 or r is val[-1]:
            print(f"val@{r['step']}: {validation_summary(r)}")


def validation_summary(record: dict) -> str:
    if "loss_ce" in record:  # Vid2Robot
        return (f"CE {record['loss_ce']:.3f} pos {record['motion_error/position_mm']:.2f} mm "
                f"closedness accuracy {record['accuracy/closedness']:.3f}")
    return f"loss {record['loss']:.3f} action {record['loss_action']:.3f} gripper {record['loss_gripper']:.3f}"  # BC-Z


if __name__ == "__main__":
    main()
