"""Training throughput of the ``tiny`` preset, measured in one run and printed as ratios:

- pair sharing (the preset's S timesteps per pair, each pair's frames encoded once) vs one timestep per pair,
  at the same number of samples per step;
- bf16 autocast vs fp32 (pair sharing is measured at the precision ``v2r train --precision auto`` picks here);
- the share of each step spent waiting for data (the loader builds batches ahead in a thread), and what building
  a batch costs on its own, as a share of a step.

    python benchmarks/train_throughput.py                 # a synthetic dataset at the preset's image size
    python benchmarks/train_throughput.py --data data/sim --steps 10
    python benchmarks/train_throughput.py --image-size 128 --patch-size 16    # another frame size, as `v2r train` takes
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import torch

from v2r.actions import ActionSpace
from v2r.checkpoint import build_policy
from v2r.data.episodes import load_dataset
from v2r.data.loader import BatchBuilder, FrameCache, PairedLoader
from v2r.data.sampling import PairSampler
from v2r.train import TrainOptions, make_optimizer, requested_config, resolve_precision, train_step


def measure(dataset, config, *, samples_per_pair: int, precision: str, steps: int, warmup: int) -> dict:
    space = ActionSpace.from_dict(dataset.meta["action_space"])
    torch.manual_seed(0)
    model = build_policy("vid2robot", config, space)
    optimizer = make_optimizer(model, config.train)
    builder = BatchBuilder(dataset, config, space, FrameCache(dataset, config.model.image_size))
    sampler = PairSampler(dataset.records, config.train.mixture, strict=False)
    pairs = config.train.batch_size // samples_per_pair
    loader = PairedLoader(sampler, builder, pairs_per_batch=pairs, samples_per_pair=samples_per_pair, seed=0)
    data_time, start = 0.0, None
    batches = loader.iterate(0, warmup + steps)
    for i in range(warmup + steps):
        if i == warmup:
            data_time, start = 0.0, time.perf_counter()
        t0 = time.perf_counter()
        _, batch = next(batches)
        data_time += time.perf_counter() - t0
        train_step(model, optimizer, batch, lr=1e-4, grad_clip=1.0, device=torch.device("cpu"), precision=precision)
    elapsed = time.perf_counter() - start
    batches.close()
    # What building a batch costs when nothing overlaps it (the thread hides it, but it still takes CPU time).
    t0 = time.perf_counter()
    for i in range(steps):
        loader.batch(warmup + steps + i)
    build_s = (time.perf_counter() - t0) / steps
    return {
        "samples_per_s": steps * config.train.batch_size / elapsed, "data_share": data_time / elapsed,
        "step_s": elapsed / steps, "build_share": build_s / (elapsed / steps), "build_s": build_s,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, help="a dataset from `v2r collect` (default: a synthetic one)")
    parser.add_argument("--steps", type=int, default=6, help="timed steps per setting")
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--batch-size", type=int, default=None, help="samples per step (default: the preset's)")
    for name in ("image-size", "patch-size", "state-frames"):
        parser.add_argument(f"--{name}", type=int, default=None, help="as `v2r train` takes it (default: the preset's)")
    args = parser.parse_args()
    # The tiny preset with the overrides, checked, exactly as `v2r train` builds its config.
    config = requested_config(TrainOptions(data=Path("."), out=Path("."), batch_size=args.batch_size, image_size=args.image_size,
                                           patch_size=args.patch_size, state_frames=args.state_frames))
    with tempfile.TemporaryDirectory() as tmp:
        root = args.data
        if root is None:
            # The tests' generator of datasets in the real format (random frames, 40-frame episodes).
            sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "data"))
            from synthetic import make_dataset

            root = make_dataset(Path(tmp), tasks=tuple(f"task {i}" for i in range(8)), image_size=config.model.image_size, lengths=(30, 50))
        dataset = load_dataset(root)
        shared = config.train.timesteps_per_pair
        auto = resolve_precision("auto", torch.device("cpu"))
        other = "fp32" if auto == "bf16" else "bf16"
        settings = {
            f"{auto}, {shared} timesteps/pair": dict(samples_per_pair=shared, precision=auto),
            f"{auto}, 1 timestep/pair": dict(samples_per_pair=1, precision=auto),
            f"{other}, {shared} timesteps/pair": dict(samples_per_pair=shared, precision=other),
        }
        m = config.model
        print(f"tiny preset, {m.image_size} px, patch {m.patch_size}, {m.state_frames} state frames, {config.train.batch_size} samples/step, "
              f"{torch.get_num_threads()} threads, {args.steps} timed steps each; {torch.backends.cpu.get_cpu_capability()} CPU, "
              f"bf16 {'native' if auto == 'bf16' else 'emulated'}, so --precision auto trains in {auto}")
        results = {}
        for name, kw in settings.items():
            results[name] = r = measure(dataset, config, steps=args.steps, warmup=args.warmup, **kw)
            print(
                f"  {name:24s} {r['samples_per_s']:7.1f} samples/s  {r['step_s']:6.2f} s/step  waiting for data {100 * r['data_share']:4.1f}%"
                f"  (building a batch alone: {1000 * r['build_s']:.0f} ms = {100 * r['build_share']:.1f}% of a step)"
            )
        names = list(settings)
        print(f"pair sharing vs one timestep per pair: {results[names[0]]['samples_per_s'] / results[names[1]]['samples_per_s']:.2f}×")
        bf16, fp32 = (names[0], names[2]) if auto == "bf16" else (names[2], names[0])
        print(f"bf16 vs fp32:                          {results[bf16]['samples_per_s'] / results[fp32]['samples_per_s']:.2f}×")


if __name__ == "__main__":
    main()
