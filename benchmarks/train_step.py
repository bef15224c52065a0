"""Forward+backward throughput of Vid2Robot: `tiny` and one `paper` step, fp32 vs bf16 autocast.

    python benchmarks/train_step.py [--tiny-pairs 16] [--samples 4] [--state-frames 8] [--repeats 3] [--compile]

Prints samples/s (a sample = one state window with its targets) for each preset and precision, and the
bf16/fp32 ratio, all measured in this one run. ``--compile`` adds both precisions under ``torch.compile`` (the
first step of each, the compilation, is left out of the timing; the time it all took is printed).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from contextlib import nullcontext
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from model_utils import synthetic_batch  # noqa: E402

from v2r.actions import ActionSpace  # noqa: E402
from v2r.config import get_preset  # noqa: E402
from v2r.model.vid2robot import Vid2Robot  # noqa: E402


def samples_per_second(model, batch, precision: str, repeats: int) -> float:
    ctx = torch.autocast("cpu", dtype=torch.bfloat16) if precision == "bf16" else nullcontext()
    n = batch["state"].shape[0] * batch["state"].shape[1]
    times = []
    for i in range(repeats + 1):  # the first run warms up kernels and allocator
        start = time.perf_counter()
        with ctx:
            loss, _ = model(batch)
        loss.backward()
        model.zero_grad(set_to_none=True)
        if i:
            times.append(time.perf_counter() - start)
    return n / min(times)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tiny-pairs", type=int, default=16)
    p.add_argument("--samples", type=int, default=4, help="state samples per pair (tiny)")
    p.add_argument("--state-frames", type=int, default=None, help="robot frames per sample, k (tiny; default: the preset's)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--skip-paper", action="store_true")
    p.add_argument("--compile", action="store_true", help="also time both precisions under torch.compile")
    args = p.parse_args()
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    rows = [("tiny", args.tiny_pairs, args.samples, args.repeats)]
    if not args.skip_paper:
        rows.append(("paper", 1, 1, 1))
    print(f"{'preset':8} {'batch':>12} {'fp32 samples/s':>15} {'bf16 samples/s':>15} {'bf16/fp32':>10}")
    for preset, pairs, samples, repeats in rows:
        config = get_preset(preset)
        if preset == "tiny" and args.state_frames:
            config = dataclasses.replace(config, model=dataclasses.replace(config.model, state_frames=args.state_frames))
        torch.manual_seed(0)
        model = Vid2Robot(config, ActionSpace()).train()
        batch = synthetic_batch(config, pairs=pairs, samples=samples)
        fp32 = samples_per_second(model, batch, "fp32", repeats)
        bf16 = samples_per_second(model, batch, "bf16", repeats)
        print(f"{preset:8} {f'{pairs}x{samples}':>12} {fp32:15.2f} {bf16:15.2f} {bf16 / fp32:9.2f}x", flush=True)
        if args.compile:
            start = time.perf_counter()
            compiled = torch.compile(model)
            for precision, eager in (("fp32", fp32), ("bf16", bf16)):
                rate = samples_per_second(compiled, batch, precision, repeats)
                print(f"{preset:8} torch.compile {precision} {rate:.2f} samples/s, {rate / eager:.2f}x eager {precision} "
                      f"(compiling and timing took {time.perf_counter() - start:.0f} s so far)", flush=True)


if __name__ == "__main__":
    main()
