"""The development protocol: the 513 rollouts, on scenes no table uses, that every shipped checkpoint was chosen on.

    python benchmarks/dev_protocol.py CHECKPOINT PREFIX                          # about 11 min for tiny on 2 cores
    python benchmarks/dev_protocol.py CHECKPOINT PREFIX --decoding expectation
    python benchmarks/dev_protocol.py CHECKPOINT PREFIX --resume                 # after a run cut short

Runs ``v2r eval --checkpoint CHECKPOINT --suite paper9 --prompts robot,human --trials 3 --workers 2 --seed N`` for
N = 8…16 and ``--prompts human --seed 7`` (the README's *How the shipped checkpoint was chosen*), writes the
reports to ``examples/results/dev/PREFIX_seedN.json`` (seed 7: ``PREFIX_seed7_human.json``), where
``benchmarks/paired_success.py`` reads them, and prints their milestones. Reports already under PREFIX stop it
before anything runs, unless ``--resume``: then those of this checkpoint with this decoding are kept, and the
evaluation that was cut short keeps its finished trials (``v2r eval``'s progress file beside its report).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from paired_success import describe, load_side

# (seed, prompt sources, report suffix): 9 tasks × 3 trials × (2 sources × 9 seeds + 1 source) = 513 rollouts
RUNS = [(7, "human", "_human")] + [(seed, "robot,human", "") for seed in range(8, 17)]


def report_path(reports: Path, prefix: str, seed: int, suffix: str) -> Path:
    return reports / f"{prefix}_seed{seed}{suffix}.json"


def kept_report(path: Path, checkpoint: str, decoding: str) -> bool:
    """Whether an existing report is this checkpoint's, with this decoding (else the run stops: it is not ours)."""
    report = json.loads(path.read_text())
    return report["protocol"]["decoding"] == decoding and {r["checkpoint"] for r in report["records"]} == {checkpoint}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoint", help="checkpoint directory, e.g. runs/NAME/checkpoints/last")
    parser.add_argument("prefix", help="the reports' names start with this")
    parser.add_argument("--decoding", default="ensemble", help="v2r eval --decoding (default: ensemble, the shipped one)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--reports", type=Path, default=Path("examples/results/dev"))
    parser.add_argument("--out", type=Path, default=Path("out/dev"), help="v2r eval's --out (bar charts), a folder per seed")
    parser.add_argument("--resume", action="store_true", help="keep this checkpoint's reports already under PREFIX")
    args = parser.parse_args()

    paths = [report_path(args.reports, args.prefix, seed, suffix) for seed, _, suffix in RUNS]
    existing = [p for p in paths if p.exists()]
    if existing and not args.resume:
        raise SystemExit(f"{len(existing)} reports named {args.prefix}_seed* exist (e.g. {existing[0]}): "
                         "pass --resume to keep them, or another PREFIX")
    for path in existing:
        if not kept_report(path, args.checkpoint, args.decoding):
            raise SystemExit(f"{path} is another checkpoint's or decoding's report: not resuming over it")
    args.reports.mkdir(parents=True, exist_ok=True)
    for (seed, sources, _), path in zip(RUNS, paths):
        if path.exists():
            print(f"seed {seed}: kept {path}")
            continue
        command = [sys.executable, "-m", "v2r", "eval", "--checkpoint", args.checkpoint, "--suite", "paper9",
                   "--prompts", sources, "--trials", "3", "--workers", str(args.workers), "--seed", str(seed),
                   "--decoding", args.decoding, "--no-videos", "--out", str(args.out / args.prefix / f"seed{seed}"),
                   "--json", str(path)]
        print("$ " + " ".join(command[2:]), flush=True)
        if subprocess.run(command).returncode != 0:
            raise SystemExit(f"seed {seed}: v2r eval failed; rerun with --resume to go on from it")
    print(describe(args.prefix, load_side(paths, "")))


if __name__ == "__main__":
    main()
