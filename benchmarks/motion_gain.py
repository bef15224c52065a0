"""Is a Vid2Robot checkpoint's motion the right size? Its rollouts with every decoded motion scaled by a gain.

    python benchmarks/motion_gain.py checkpoints/vid2robot-tiny --gain 1.3 --seed 8 9 10 --out runs/gain1.3
    python benchmarks/paired_success.py --a examples/results/dev/data4800_steps14400_state8_seed{8,9,10}.json --b runs/gain1.3/*.json

Runs ``v2r eval``'s paper9 trials (the same scenes, prompts and records) with the position and rotation deltas
of every decoded action multiplied by ``--gain`` (the mode and the gripper as decoded), and writes one report
per seed, ``OUT/seedN.json``, for ``paired_success.py`` to pair with the checkpoint's own reports. Rollouts that
stop a few centimetres short of the object (``failure_modes.py``) could be a policy whose expected motion is too
small (expectation decoding averages the moving bins with "no motion"): then a gain above 1 would help. If the
size is right, any gain away from 1 loses.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from v2r import eval as evaluation
from v2r.checkpoint import load_checkpoint
from v2r.files import write_json_atomic
from v2r.rollout import prepare_for_inference


class ScaledMotion:
    """A Vid2Robot policy, for ``run_rollout``, whose decoded deltas (dimensions 1–6) are multiplied by ``gain``."""

    can_terminate = True

    def __init__(self, model: torch.nn.Module, gain: float):
        self.model, self.gain, self.config = model, gain, model.config

    def start_episode(self, prompt: torch.Tensor):
        return self.model.start_episode(prompt)

    def act(self, episode, frame: torch.Tensor) -> dict:
        out = self.model.act(episode, frame)
        actions = out["actions"].clone()
        actions[:, 1:7] *= self.gain
        return {**out, "actions": actions}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint")
    ap.add_argument("--gain", type=float, required=True)
    ap.add_argument("--seed", type=int, nargs="+", default=[8], help="Development seeds, not ones whose tables you report.")
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--prompts", default="robot,human")
    ap.add_argument("--max-steps", type=int, default=120)
    ap.add_argument("--out", type=Path, required=True, help="directory for one report per seed")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--decoding", default=None, help="Vid2Robot's decoding (v2r eval --decoding; default: ensemble).")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    model, config, space, meta = load_checkpoint(args.checkpoint)
    if not hasattr(model, "start_episode"):
        raise SystemExit(f"{args.checkpoint}: not a Vid2Robot checkpoint")
    name = f"{args.checkpoint} ×{args.gain:g}"
    evaluation._MODELS[name] = (ScaledMotion(prepare_for_inference(model, decoding=args.decoding)[0], args.gain), config, space, meta)
    render_size = int(meta.get("data", {}).get("image_size", 128))
    control_hz = float(meta.get("data", {}).get("control_hz", 5.0))
    args.out.mkdir(parents=True, exist_ok=True)
    for seed in args.seed:
        records = []
        for trial in evaluation.plan_trials("paper9", args.prompts.split(","), args.trials, seed):
            records += evaluation._run_trial((trial, render_size, control_hz, args.max_steps, 1, None))
        counts = [sum(r["progress"] > i for r in records) for i in range(3)] + [sum(r["success"] for r in records)]
        print(f"seed {seed}, gain {args.gain:g}: {len(records)} rollouts, reached / grasped / released / success "
              f"{' / '.join(map(str, counts))}", flush=True)
        report = {"protocol": {"suite": "paper9", "seed": seed, "trials": args.trials, "gain": args.gain,
                                "decoding": evaluation._MODELS[name][0].model.decoding}, "records": records}
        write_json_atomic(args.out / f"seed{seed}.json", report)


if __name__ == "__main__":
    main()
