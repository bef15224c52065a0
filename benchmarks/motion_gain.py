"""Is a Vid2Robot checkpoint's motion the right size? Its rollouts with every decoded motion scaled by a gain.

    python benchmarks/motion_gain.py checkpoints/vid2robot-tiny --gain 1.3 --seed 8 9 10 --out runs/gain1.3
    python benchmarks/paired_success.py --a examples/results/dev/data4800_steps14400_state8_seed{8,9,10}.json --b runs/gain1.3/*.json

Runs ``v2r eval``'s trials (the same scenes, prompts and records; paper9's unless ``--suite``) with the position
and rotation deltas of every decoded action multiplied by ``--gain`` (the mode and the gripper as decoded), and
writes one report per seed, ``OUT/seedN.json``, for ``paired_success.py`` to pair with the checkpoint's own
reports. Rollouts that stop a few centimetres short of the object (``failure_modes.py``) could be a policy whose
expected motion is too small (expectation decoding averages the moving bins with "no motion"): then a gain above 1
would help. If the size is right, any gain away from 1 loses.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import rerun
import torch

from v2r import eval as evaluation
from v2r.files import write_json_atomic


class ScaledMotion(rerun.Wrapped):
    """A Vid2Robot policy, for ``run_rollout``, whose decoded deltas (dimensions 1–6) are multiplied by ``gain``."""

    def __init__(self, model: torch.nn.Module, gain: float):
        super().__init__(model)
        self.gain = gain

    def act(self, episode, frame: torch.Tensor) -> dict:
        out = super().act(episode, frame)
        actions = out["actions"].clone()
        actions[:, 1:7] *= self.gain
        return {**out, "actions": actions}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    rerun.add_arguments(ap)
    ap.add_argument("--gain", type=float, required=True)
    ap.add_argument("--out", type=Path, required=True, help="directory for one report per seed")
    args = ap.parse_args()
    model, render_size, control_hz = rerun.load_policy(args)
    if not hasattr(model, "start_episode"):
        raise SystemExit(f"{args.checkpoint}: not a Vid2Robot checkpoint")
    # the eval's trial runner takes its policies from the registry its workers fill; it reads only the config
    evaluation._MODELS[f"{args.checkpoint} ×{args.gain:g}"] = (ScaledMotion(model, args.gain), model.config, None, None)
    args.out.mkdir(parents=True, exist_ok=True)
    for seed in args.seed:
        records = []
        for trial in evaluation.plan_trials(args.suite, args.prompts.split(","), args.trials, seed):
            records += evaluation._run_trial((trial, render_size, control_hz, args.max_steps, 1, None))
        counts = [sum(r["progress"] > i for r in records) for i in range(3)] + [sum(r["success"] for r in records)]
        print(f"seed {seed}, gain {args.gain:g}: {len(records)} rollouts, reached / grasped / released / success "
              f"{' / '.join(map(str, counts))}", flush=True)
        report = {"protocol": {"suite": args.suite, "seed": seed, "trials": args.trials, "gain": args.gain,
                                "decoding": model.decoding}, "records": records}
        write_json_atomic(args.out / f"seed{seed}.json", report)


if __name__ == "__main__":
    main()
