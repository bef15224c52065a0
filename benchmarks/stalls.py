"""Where a Vid2Robot checkpoint stands still in closed loop, and what its action distribution says there.

    python benchmarks/stalls.py checkpoints/vid2robot-tiny --seed 7 --trials 1

Runs the paper9 trials of ``v2r eval --seed SEED --prompts human`` (use a development seed, never an evaluation
seed you report) and, at every arm step, reads the first horizon step's bin distribution of the three position
dimensions. It prints, for steps where the decoded motion moved the end effector less than ``STILL_M`` (still)
and for the others (moving):

- the share of steps of each kind (the robot expert's recorded actions are still in 19% of its steps);
- P(no motion): the probability mass within ±2 bins of zero motion, mean over x and y;
- how often z is split: at least 15% of its mass on moves down and 15% on moves up (beyond ±10 bins, 4 mm),
  which the expectation averages to nearly nothing.

High P(no motion) at still steps means the policy is sure it should wait there (it takes the state for a grasp or
a waypoint); a split z means it cannot tell whether to go down or up.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from v2r.actions import Mode
from v2r.checkpoint import load_checkpoint
from v2r.data.prompt import prompt_from_frames
from v2r.eval import make_prompt_video, plan_trials
from v2r.rollout import STILL_M, prepare_for_inference, run_rollout
from v2r.sim.env import Env


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--trials", type=int, default=1, help="Rollouts per task.")
    ap.add_argument("--max-steps", type=int, default=120)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    model, config, space, meta = load_checkpoint(args.checkpoint)
    model = prepare_for_inference(model, "fp32")[0]
    render_size = int(meta.get("data", {}).get("image_size", 128))
    zero = int(space.to_bins(np.zeros(11, np.float32))[0][1])  # the bin of no motion
    probs: list[np.ndarray] = []
    decode = model._decode

    def recording(logits: torch.Tensor):
        probs.append(logits[0, 1:4].float().softmax(-1).numpy())  # first horizon step, (3, K)
        return decode(logits)

    model._decode = recording
    rows = {"still": [], "moving": []}
    for trial in plan_trials("paper9", ["human"], args.trials, args.seed):
        probs.clear()
        prompt = prompt_from_frames(make_prompt_video(trial, render_size), n=config.model.prompt_frames, size=config.model.image_size)
        motions: list[float] = []
        with Env(trial.task, trial.scene_seed, render_size) as env:
            step = env.step

            def logging_step(action, step=step):
                motions.append(np.nan if int(action[0]) == Mode.TERMINATE else float(np.linalg.norm(action[1:4])))
                step(action)

            env.step = logging_step
            run_rollout(model, env, [prompt], max_steps=args.max_steps, keep_frames=False)
        for p, m in zip(probs, motions):
            if m != m:  # terminate
                continue
            near_zero = p[:, zero - 2 : zero + 3].sum(-1)
            z_split = p[2, : zero - 10].sum() >= 0.15 and p[2, zero + 11 :].sum() >= 0.15
            rows["still" if m < STILL_M else "moving"].append((near_zero[:2].mean(), z_split))
        print(f"{trial.task}: {sum(m < STILL_M for m in motions if m == m)} of {len(motions)} steps still", flush=True)
    total = sum(len(v) for v in rows.values())
    print(f"\n{args.checkpoint}, seed {args.seed}, {total} arm steps")
    for kind, v in rows.items():
        if v:
            a = np.array(v, dtype=np.float64)
            print(f"{kind:>6}: {len(v) / total:5.1%} of steps   P(no motion) x,y {a[:, 0].mean():.2f}   z split {a[:, 1].mean():5.1%}")


if __name__ == "__main__":
    main()
