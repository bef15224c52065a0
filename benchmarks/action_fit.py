"""How well a Vid2Robot checkpoint predicts the demonstrations it is trained to copy, on held-out episodes, as
ratios to two policies that need no camera at all.

    python benchmarks/action_fit.py checkpoints/vid2robot-tiny --data data/paper9

On the validation split ``v2r train`` made (same fraction and seed), over the predicted 4-step chunks:

- the mean |expected − demonstrated| motion per step (the error of the expectation decoding), position
  in mm and rotation in mrad, against two references computed on the same episodes: *stand still* (predict no
  motion) and *repeat the previous action* (dead reckoning: the previous step's motion, which the state frames
  show, for every step of the chunk). A policy that reads its camera should beat both;
- P(terminate) of the first step on mid-episode states, on the last step of robot episodes and on *hold* states
  past it (the last frame repeated: the arm standing still at the end), and how often it is above 0.5, which is
  when the argmax of the mode says terminate.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from v2r.actions import Mode
from v2r.checkpoint import load_checkpoint
from v2r.data.episodes import load_dataset
from v2r.data.loader import VAL_STREAM, BatchBuilder, FrameCache, PairedLoader
from v2r.data.sampling import PairSampler, split_episodes
from v2r.train import autocast_context, evaluate, resolve_precision


def reference_errors(dataset, records: list[dict], horizon: int) -> dict[str, float]:
    """Stand-still and repeat-the-previous-action errors over every (t, t + h) of the robot episodes, in mm and
    mrad per step."""
    still_p, still_r, prev_p, prev_r = [], [], [], []
    for r in records:
        if r["embodiment"] != "robot":
            continue
        a = dataset.arrays(r["id"])["actions"].astype(np.float64)
        for t in range(len(a)):
            previous = a[t - 1] if t else np.zeros_like(a[0])
            for h in range(min(horizon, len(a) - t)):
                if a[t + h, 0] == Mode.TERMINATE:  # moves nothing; the policy's error leaves it out too
                    continue
                still_p.append(np.abs(a[t + h, 1:4]).mean())
                still_r.append(np.abs(a[t + h, 4:7]).mean())
                prev_p.append(np.abs(a[t + h, 1:4] - previous[1:4]).mean())
                prev_r.append(np.abs(a[t + h, 4:7] - previous[4:7]).mean())
    return {"still_mm": 1000 * np.mean(still_p), "still_mrad": 1000 * np.mean(still_r),
            "previous_mm": 1000 * np.mean(prev_p), "previous_mrad": 1000 * np.mean(prev_r)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint")
    p.add_argument("--data", required=True)
    p.add_argument("--batches", type=int, default=16, help="validation batches of 8 pairs × 4 timesteps")
    p.add_argument("--seed", type=int, default=0, help="the split seed of `v2r train --seed`")
    args = p.parse_args()
    model, config, space, _ = load_checkpoint(args.checkpoint)
    if not hasattr(model, "terminate_bin"):
        raise SystemExit(f"{args.checkpoint}: not a Vid2Robot checkpoint")
    model.eval()
    dataset = load_dataset(args.data)
    _, val = split_episodes(dataset.records, val_fraction=config.train.val_fraction, seed=args.seed)
    sampler = PairSampler(val, config.train.mixture, name="validation", strict=False)
    builder = BatchBuilder(dataset, config, space, FrameCache(dataset, config.model.image_size))
    common = dict(pairs_per_batch=8, samples_per_pair=4, seed=args.seed, augment=False, stream=VAL_STREAM)
    precision = resolve_precision("auto", torch.device("cpu"))  # as training validated it: bf16 where it is native
    metrics = evaluate(model, PairedLoader(sampler, builder, **common), args.batches, device=torch.device("cpu"), precision=precision)
    ref = reference_errors(dataset, val, config.model.horizon)

    # P(terminate): half the draws at an episode's end (its last step or one of two hold steps after it)
    ends = PairedLoader(sampler, builder, final_step_fraction=0.5, final_hold_steps=2, **common)
    p_term = {"mid-episode": [], "last step": [], "hold": []}
    with torch.no_grad(), autocast_context(torch.device("cpu"), precision):
        for i in range(args.batches):
            b = ends.batch(i)
            z_prompt = model.prompt_resampler(model.encode_images(b["prompt"]))
            tokens = model.encode_images(b["robot_frames"])
            state = b["state"].flatten(0, 1)
            logits = model.action_logits(tokens[state], z_prompt.repeat_interleave(b["state"].shape[1], 0)).float()
            p = logits[:, 0, 0].softmax(-1)[:, model.terminate_bin]
            final = b["actions"].flatten(0, 1)[:, 0, 0] == model.terminate_bin
            held = state[:, -1] == state[:, -2]
            for name, where in (("mid-episode", ~final), ("last step", final & ~held), ("hold", final & held)):
                p_term[name] += p[where].tolist()

    pos, rot = metrics["motion_error/position_mm"], metrics["motion_error/rotation_mrad"]
    print(f"{args.checkpoint} on {len(val)} validation episodes of {args.data}, {args.batches} batches")
    print(f"validation CE {metrics['loss_ce']:.3f}")
    print(f"position error {pos:.2f} mm/step: {pos / ref['still_mm']:.2f}× standing still ({ref['still_mm']:.2f}), "
          f"{pos / ref['previous_mm']:.2f}× repeating the previous action ({ref['previous_mm']:.2f})")
    print(f"rotation error {rot:.2f} mrad/step: {rot / ref['still_mrad']:.2f}× standing still ({ref['still_mrad']:.2f}), "
          f"{rot / ref['previous_mrad']:.2f}× repeating the previous action ({ref['previous_mrad']:.2f})")
    print("P(terminate): " + ", ".join(
        f"{name} {np.mean(v):.3f} (> 0.5 in {np.mean(np.array(v) > 0.5):.0%} of {len(v)})" for name, v in p_term.items() if v))


if __name__ == "__main__":
    main()
