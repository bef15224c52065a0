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

It also prints P(terminate), the mode's terminate probability, at the steps before the task is done and at those
after (every milestone but *terminated* met, judged by the simulator before each step), and how often it is above
0.5, where the argmax mode says terminate: a policy that knows it is done but never says so shows a higher
P(terminate) after than before, still below 0.5. Its percentiles show how well any threshold could separate the
two: one at the median after the task is done also fires on every step before it that lies above that median.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from v2r.actions import Mode
from v2r.checkpoint import load_checkpoint
from v2r.data.prompt import prompt_from_frames
from v2r.eval import make_prompt_video, plan_trials
from v2r.rollout import is_still, prepare_for_inference, run_rollout
from v2r.sim.env import Env


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--trials", type=int, default=1, help="Rollouts per task.")
    ap.add_argument("--max-steps", type=int, default=120)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--decoding", default=None, help="Vid2Robot's decoding (v2r eval --decoding; default: ensemble).")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    model, config, space, meta = load_checkpoint(args.checkpoint)
    model = prepare_for_inference(model, "fp32", decoding=args.decoding)[0]
    render_size = int(meta.get("data", {}).get("image_size", 128))
    zero_bins = space.to_bins(np.zeros(11, np.float32))[0]
    zero, terminate_bin = int(zero_bins[1]), int(zero_bins[0])  # the bins of no motion and of mode 0, terminate
    probs: list[np.ndarray] = []
    p_terminate: list[float] = []
    decode = model._decode

    def recording(logits: torch.Tensor):
        first = logits[0].float().softmax(-1)  # first horizon step, (A, K)
        probs.append(first[1:4].numpy())
        p_terminate.append(float(first[0, terminate_bin]))
        return decode(logits)

    model._decode = recording
    rows = {"still": [], "moving": []}
    terminate_rows: dict[bool, list[float]] = {False: [], True: []}  # task done before the step → P(terminate)
    for trial in plan_trials("paper9", ["human"], args.trials, args.seed):
        probs.clear()
        p_terminate.clear()
        prompt = prompt_from_frames(make_prompt_video(trial, render_size), n=config.model.prompt_frames, size=config.model.image_size)
        stills: list[bool | None] = []  # None: a terminate step
        done: list[bool] = []
        with Env(trial.task, trial.scene_seed, render_size) as env:
            step = env.step

            def logging_step(action, step=step, env=env):
                milestones = env.evaluate()["milestones"]
                done.append(all(v for k, v in milestones.items() if k != "terminated"))
                stills.append(None if int(action[0]) == Mode.TERMINATE else is_still(action))
                step(action)

            env.step = logging_step
            run_rollout(model, env, [prompt], max_steps=args.max_steps, keep_frames=False)
        for p, d in zip(p_terminate, done):
            terminate_rows[d].append(p)
        for p, still in zip(probs, stills):
            if still is None:
                continue
            near_zero = p[:, zero - 2 : zero + 3].sum(-1)
            z_split = p[2, : zero - 10].sum() >= 0.15 and p[2, zero + 11 :].sum() >= 0.15
            rows["still" if still else "moving"].append((near_zero[:2].mean(), z_split))
        print(f"{trial.task}: {sum(s is True for s in stills)} of {len(stills)} steps still", flush=True)
    total = sum(len(v) for v in rows.values())
    print(f"\n{args.checkpoint}, seed {args.seed}, {model.decoding} decoding, {total} arm steps")
    for kind, v in rows.items():
        if v:
            a = np.array(v, dtype=np.float64)
            print(f"{kind:>6}: {len(v) / total:5.1%} of steps   P(no motion) x,y {a[:, 0].mean():.2f}   z split {a[:, 1].mean():5.1%}")
    for is_done, v in terminate_rows.items():
        if v:
            a = np.array(v)
            q = np.percentile(a, [10, 50, 90, 99])
            print(f"P(terminate) {'after' if is_done else 'before'} the task is done: mean {a.mean():.3f}, > 0.5 in {(a > 0.5).mean():5.1%} of {len(a)} steps; "
                  f"percentiles 10/50/90/99: {' / '.join(f'{x:.2f}' for x in q)}")


if __name__ == "__main__":
    main()
