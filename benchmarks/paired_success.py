"""Two checkpoints' successes on the same scenes, and whether the difference is more than the noise.

    python benchmarks/paired_success.py \
        --a examples/results/dev/data2400_steps7200_state8_*.json \
        --b examples/results/dev/noaux_data2400_steps7200_state8_*.json

Reads ``v2r eval`` reports of two checkpoints (each side any number of reports; where a report holds several
checkpoints, ``--a-model``/``--b-model`` pick one by a part of its path). For each side it prints how many
rollouts reached each milestone and how many terminated before the task was done; then it pairs the rollouts
that share a scene (the protocol's seed, task, prompt source and trial, and the same scene seed) and prints
both sides' successes on those, the difference, and the number of discordant scenes, where only one side
succeeded. Under the hypothesis that the two are equally good each discordant scene is a fair coin, so the
difference has standard error √discordant (McNemar's test); the rule we ship by is a gain of more than one.
``--per-task`` adds successes per task and per prompt source.

A training run has luck of its own, which the rollouts' √discordant does not see: two fine-tunes that differed
only in ``--seed`` differed by 3.8 of those standard errors. So ``--b`` may be given once per training run of
one recipe (each with that run's reports):

    python benchmarks/paired_success.py --a SHIPPED_REPORTS --b SEED0_REPORTS --b SEED1_REPORTS

prints each run against A, then their mean difference with the standard error of a mean of k runs: the larger
of the spread between the runs' differences (their sample standard deviation / √k) and the rollouts' own
(√(Σ discordant) / k). A recipe ships when that mean gain is more than one of those.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

MILESTONES = ("reached", "grasped", "released", "success")


def load_side(paths: list[Path], model: str) -> dict[tuple, dict]:
    """The records of one checkpoint, keyed by the scene they ran on.

    One run may appear under several paths (``last`` and its step); a scene that appears twice means the
    reports hold two checkpoints, which ``model`` must tell apart.
    """
    records: dict[tuple, dict] = {}
    for path in paths:
        report = json.loads(path.read_text())
        seed = report["protocol"]["seed"]
        for record in report["records"]:
            if model not in record["checkpoint"]:
                continue
            key = (seed, record["task"], record["source"], record["index"])
            if key in records:
                raise SystemExit(f"{path}: scene {key} appears twice; give one checkpoint per side (--a-model/--b-model)")
            records[key] = record
    if not records:
        raise SystemExit(f"no records in {len(paths)} report(s) for model {model!r}")
    return records


def milestone_counts(records: list[dict]) -> list[int]:
    """Rollouts past each milestone (reached, grasped, released) and successes, as Fig. 7 counts them."""
    return [sum(r["progress"] > i for r in records) for i in range(3)] + [sum(r["success"] for r in records)]


def describe(name: str, records: dict[tuple, dict]) -> str:
    recs = list(records.values())
    counts = " / ".join(str(c) for c in milestone_counts(recs))
    early = sum(r["terminated"] and not r["success"] for r in recs)
    checkpoints = ", ".join(sorted({r["checkpoint"] for r in recs}))
    return f"{name} ({checkpoints}): {len(recs)} rollouts, {' / '.join(MILESTONES)} {counts}, terminated early {early}"


def compare(a: dict[tuple, dict], b: dict[tuple, dict], name: str) -> tuple[int, int]:
    """Print the paired comparison of A and one B → (B − A, discordant scenes)."""
    shared = sorted(set(a) & set(b))
    if not shared:
        raise SystemExit(f"A and {name} share no scene: evaluate both with the same --seed, --trials and --prompts")
    if len(shared) < max(len(a), len(b)):  # the lines above count them; the comparison below cannot
        print(f"left out of the pairing: {len(a) - len(shared)} scenes only A has, {len(b) - len(shared)} only {name} has")
    moved = [k for k in shared if a[k]["scene_seed"] != b[k]["scene_seed"]]
    if moved:
        raise SystemExit(f"{len(moved)} scenes have the same trial but another scene seed, e.g. {moved[0]}: "
                         "the two were not evaluated by the same protocol")
    wins_a = sum(a[k]["success"] for k in shared)
    wins_b = sum(b[k]["success"] for k in shared)
    discordant = sum(a[k]["success"] != b[k]["success"] for k in shared)
    se = math.sqrt(discordant)
    ratio = f"{(wins_b - wins_a) / se:+.1f} standard errors" if discordant else "no discordant scene"
    print(f"{len(shared)} paired scenes: A {wins_a}, {name} {wins_b}, {name} − A {wins_b - wins_a:+d}, "
          f"discordant {discordant}, standard error {se:.1f}: {ratio}")
    return wins_b - wins_a, discordant


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--a", nargs="+", type=Path, required=True, help="reports of the first checkpoint")
    parser.add_argument("--b", nargs="+", type=Path, required=True, action="append",
                        help="reports of the second checkpoint; give --b once per training run to judge a recipe over its runs")
    parser.add_argument("--a-model", default="", help="only A records whose checkpoint path contains this")
    parser.add_argument("--b-model", default="", help="only B records whose checkpoint path contains this")
    parser.add_argument("--per-task", action="store_true", help="also successes per task and prompt source")
    args = parser.parse_args()

    a = load_side(args.a, args.a_model)
    runs = [load_side(paths, args.b_model) for paths in args.b]
    print(describe("A", a))
    differences, discordants = [], []
    for i, b in enumerate(runs):
        name = "B" if len(runs) == 1 else f"B{i + 1}"
        print(describe(name, b))
        difference, discordant = compare(a, b, name)
        differences.append(difference)
        discordants.append(discordant)
    if len(runs) > 1:
        k = len(runs)
        mean = sum(differences) / k
        spread = math.sqrt(sum((d - mean) ** 2 for d in differences) / (k - 1) / k)
        rollouts = math.sqrt(sum(discordants)) / k
        se = max(spread, rollouts)
        ratio = f"{mean / se:+.1f} standard errors" if se else "no discordant scene"
        print(f"B over {k} training runs: mean B − A {mean:+.1f} ({', '.join(f'{d:+d}' for d in differences)}), standard error {se:.1f} "
              f"(the larger of the runs' spread {spread:.1f} and the rollouts' {rollouts:.1f}): {ratio}")

    if args.per_task:
        common = sorted(set(a).intersection(*runs))
        sides = {"A": a, **({"B": runs[0]} if len(runs) == 1 else {f"B{i + 1}": b for i, b in enumerate(runs)})}
        for label, field in (("task", "task"), ("prompts", "source")):
            print(f"\n{label:54s} " + " ".join(f"{name:>4s}" for name in sides) + f" {'of':>4s}")
            for value in sorted({a[k][field] for k in common}):
                keys = [k for k in common if a[k][field] == value]
                print(f"{value:54s} " + " ".join(f"{sum(side[k]['success'] for k in keys):4d}" for side in sides.values()) + f" {len(keys):4d}")

if __name__ == "__main__":
    main()
