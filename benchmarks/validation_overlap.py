"""How many of a policy run's validation episodes its image encoder was pretrained on.

    python benchmarks/validation_overlap.py --pretrain-data data/paper9-4800 --pretrain-episodes 1200 \
        --data data/paper9-4800 --data data/paper9-9600

``v2r pretrain`` trains φ on the training split of its dataset; ``v2r train --init-vit`` on another dataset (or
another ``--seed``) makes another split, whose validation episodes φ may have seen. An episode is the same
episode in two datasets when its seed is (episode i's seeds come from (collect seed, i), so a dataset collected
with more ``--episodes`` holds the smaller one as its first episodes). ``--pretrain-episodes N`` takes the
pretraining dataset as the episodes of index < N of ``--pretrain-data``: ``data/paper9``, on which the shipped
encoder was pretrained, is the first 1,200 of ``data/paper9-4800``. New encoder files list their training
episodes, and ``v2r train`` then prints and records the count itself (``init_vit.validation_episodes_seen``).
"""

from __future__ import annotations

import argparse

from v2r.data.episodes import load_dataset
from v2r.data.sampling import split_episodes


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--pretrain-data", required=True, help="the dataset the encoder was pretrained on (or one that starts with it)")
    p.add_argument("--pretrain-episodes", type=int, default=None, help="only its episodes of index < N")
    p.add_argument("--pretrain-seed", type=int, default=0, help="v2r pretrain --seed")
    p.add_argument("--data", action="append", required=True, help="a policy's dataset (repeat)")
    p.add_argument("--seed", type=int, default=0, help="v2r train --seed")
    p.add_argument("--val-fraction", type=float, default=0.1, help="the preset's train.val_fraction (tiny and paper: 0.1)")
    args = p.parse_args()

    records = load_dataset(args.pretrain_data).records
    if args.pretrain_episodes is not None:
        records = [r for r in records if r["index"] < args.pretrain_episodes]
    pretrained, _ = split_episodes(records, val_fraction=args.val_fraction, seed=args.pretrain_seed)
    seen = {r["seed"] for r in pretrained}
    print(f"encoder pretrained on {len(pretrained)} of {len(records)} episodes")
    for data in args.data:
        dataset = load_dataset(data)
        _, val = split_episodes(dataset.records, val_fraction=args.val_fraction, seed=args.seed)
        overlap = sum(r["seed"] in seen for r in val)
        print(f"{data}: {len(dataset.records)} episodes, {len(val)} validation, {overlap} of them pretrained on ({100 * overlap / max(1, len(val)):.1f}%)")


if __name__ == "__main__":
    main()
