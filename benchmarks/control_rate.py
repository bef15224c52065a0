"""Control steps per second at batch 1: `tiny` and `paper`, cached vs uncached, fp32 vs bf16, in one run.

    python benchmarks/control_rate.py [--steps 20] [--paper-steps 3] [--rounds 3] [--skip-paper] [--variants fp32]

Cached: the prompt is encoded once per episode and each step encodes only the newest camera frame (the others'
tokens are in a ring buffer) — `Vid2Robot.act`. Uncached: every step encodes the prompt and all k state
frames again — `Vid2Robot.predict`. bf16 is the weights cast once; bf16+pack also packs the linear layers'
weights once, as rollout, eval and serve run bf16 (`v2r.rollout.prepare_for_inference`). The paper ran at
5–7 Hz on a server.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time

import torch

from v2r.actions import ActionSpace
from v2r.config import get_preset
from v2r.model.vid2robot import Vid2Robot
from v2r.rollout import prepare_for_inference


def steps_per_second(model, cached: bool, steps: int) -> float:
    m = model.config.model
    g = torch.Generator().manual_seed(0)
    prompt = torch.randint(0, 256, (m.prompt_frames, m.image_size, m.image_size, 3), generator=g, dtype=torch.uint8)
    frames = torch.randint(0, 256, (steps + 2, m.image_size, m.image_size, 3), generator=g, dtype=torch.uint8)
    with torch.no_grad():
        episode = model.start_episode(prompt) if cached else None  # once per episode, outside the loop
        for i in range(2):  # warm-up
            model.act(episode, frames[i]) if cached else model.predict(prompt, frames[: m.state_frames])
        start = time.perf_counter()
        for i in range(2, steps + 2):
            if cached:
                model.act(episode, frames[i])
            else:
                window = frames[max(0, i - m.state_frames + 1) : i + 1]
                window = torch.cat([window[:1].expand(m.state_frames - len(window), -1, -1, -1), window])
                model.predict(prompt, window)
        return steps / (time.perf_counter() - start)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--paper-steps", type=int, default=3)
    p.add_argument("--rounds", type=int, default=3, help="interleaved rounds of the cached step; the median is shown")
    p.add_argument("--skip-paper", action="store_true")
    p.add_argument("--variants", default="fp32,bf16,bf16+pack",
                   help="which of fp32, bf16, bf16+pack to run (on a CPU that emulates bf16, `paper`'s bf16 rows take many minutes)")
    args = p.parse_args()
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads; control steps/s at batch 1")
    print(f"{'preset':7} {'precision':9} {'uncached':>9} {'cached':>9} {'cached/uncached':>16}  cached per round")
    presets = [("tiny", args.steps)] + ([] if args.skip_paper else [("paper", args.paper_steps)])
    known = {"fp32": ("fp32", False), "bf16": ("bf16", False), "bf16+pack": ("bf16", True)}  # label: precision, pack
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    if not variants or set(variants) - known.keys():
        p.error(f"--variants takes some of {', '.join(known)}, got {args.variants!r}")
    for preset, steps in presets:
        torch.manual_seed(0)
        model = Vid2Robot(get_preset(preset), ActionSpace())
        models = {label: prepare_for_inference(copy.deepcopy(model), known[label][0], pack=known[label][1])[0] for label in variants}
        del model
        uncached = {label: steps_per_second(m, cached=False, steps=steps) for label, m in models.items()}
        # one machine's speed drifts by ±20% within minutes: interleave the variants and take medians
        rounds = {label: [] for label in models}
        for _ in range(args.rounds):
            for label, m in models.items():
                rounds[label].append(steps_per_second(m, cached=True, steps=steps))
        cached = {label: statistics.median(r) for label, r in rounds.items()}
        for label in models:
            per_round = " ".join(f"{r:.2f}" for r in rounds[label])
            print(f"{preset:7} {label:9} {uncached[label]:9.2f} {cached[label]:9.2f} {cached[label] / uncached[label]:15.1f}x  {per_round}", flush=True)
        ratios = []
        if {"bf16", "fp32"} <= cached.keys():
            ratios.append(f"cached bf16/fp32: {cached['bf16'] / cached['fp32']:.2f}x")
        if {"bf16+pack", "bf16"} <= cached.keys():
            ratios.append(f"packed/unpacked bf16: {cached['bf16+pack'] / cached['bf16']:.2f}x")
        if ratios:
            print(f"{preset:7} " + ", ".join(ratios))


if __name__ == "__main__":
    main()
