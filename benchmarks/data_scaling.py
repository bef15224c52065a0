"""Success against data and steps scaled together: the gain of each doubling, and two extrapolations of it.

    python benchmarks/data_scaling.py \
        --point 599:1800 examples/results/dev/data600_steps1800_state8_*.json \
        --point 1195:3600:pre-k8 examples/results/dev/pretrained_state8_seed*.json \
            examples/results/dev/shipped_vs_pretrain2400_seed*.json \
        --point 1195:3600 examples/results/dev/fp32_state8_*.json \
        --point 2392:7200 examples/results/dev/data2400_steps7200_state8_*.json \
        --point 4783:14400 examples/results/dev/data4800_steps14400_state8_*.json \
        --point 9556:28800:scratch-9600-28800 examples/results/dev/scratch_seed1data9600_steps28800_expectation_seed*.json \
        --point 9556:28800:trainseed1 examples/results/dev/scratch_seed1data9600_steps28800_trainseed1_expectation_seed*.json \
        --target 0.6 --png examples/results/data_scaling.png

Each ``--point EPISODES:STEPS[:MODEL]`` names a training run's episodes and steps, then its ``v2r eval``
reports (``MODEL`` picks one checkpoint where a report holds several, by a part of its path, as in
``paired_success.py``). Points that share a data size are replicates of one recipe and are averaged. It prints
each point's success rate with its binomial standard error, then the gain between consecutive data sizes per
doubling of the episodes, and extrapolates the last one two ways: held constant (a straight line in log data,
the optimistic reading), and, where it shrank, shrinking by the same ratio at every further doubling (a curve
that levels off; where it did not shrink, it says so). Both are extrapolations, not measurements: the points
measure the curve only between them. Every point must have run on the same scenes, or the rates are not comparable.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from paired_success import load_side


def parse_point(tokens: list[str]) -> dict:
    head, *paths = tokens
    parts = head.split(":")
    if len(parts) not in (2, 3) or not all(p.isdigit() for p in parts[:2]) or not paths:
        raise SystemExit(f"--point {' '.join(tokens)}: expected EPISODES:STEPS[:MODEL] then report paths")
    records = load_side([Path(p) for p in paths], parts[2] if len(parts) == 3 else "")
    return {"episodes": int(parts[0]), "steps": int(parts[1]), "records": records,
            "label": parts[2] if len(parts) == 3 else Path(paths[0]).name.split("_seed")[0]}


def gain_se(a: dict, b: dict) -> float:
    """Standard error of the per-doubling gain from size ``a`` to ``b``, paired by scene: √Σ d² / n with d a
    scene's success at b minus at a (averaged over replicates), which is √discordant / n for single runs, the
    standard error paired_success.py prints."""
    diffs = [b["per_scene"][k] - a["per_scene"][k] for k in a["per_scene"]]
    return math.sqrt(sum(d * d for d in diffs)) / len(diffs) / math.log2(b["episodes"] / a["episodes"])


def extrapolate(sizes: list[dict], target: float) -> dict:
    """Per-doubling gains between consecutive sizes, and where the last one leads if held or if it keeps shrinking."""
    gains = [(b["rate"] - a["rate"]) / math.log2(b["episodes"] / a["episodes"]) for a, b in zip(sizes, sizes[1:])]
    last, out = sizes[-1], {"gains": gains}
    if all("per_scene" in s for s in sizes):
        out["gain_se"] = [gain_se(a, b) for a, b in zip(sizes, sizes[1:])]
    g = gains[-1]
    if g > 0:
        out["constant_doublings"] = (target - last["rate"]) / g
    if len(gains) >= 2 and 0 < g < gains[-2]:
        ratio = g / gains[-2]
        out["ratio"], out["ceiling"] = ratio, last["rate"] + g * ratio / (1 - ratio)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--point", nargs="+", action="append", required=True, metavar="EPISODES:STEPS[:MODEL] REPORT",
                        help="one training run: its episodes and steps, then its eval reports")
    parser.add_argument("--target", type=float, default=0.6, help="success rate to extrapolate to")
    parser.add_argument("--png", type=Path, help="also plot the points, their error bars and the extrapolations here")
    args = parser.parse_args()

    points = sorted((parse_point(tokens) for tokens in args.point), key=lambda p: p["episodes"])
    scenes = set(points[0]["records"])
    for p in points[1:]:
        if set(p["records"]) != scenes:
            raise SystemExit(f"{p['label']}: its reports cover other scenes than {points[0]['label']}'s "
                             f"({len(p['records'])} against {len(scenes)}); evaluate every point on the same ones")
    print(f"{'episodes':>8s} {'steps':>6s} {'success':>12s} {'rate':>6s} {'± SE':>6s}  run")
    for p in points:
        n = len(p["records"])
        wins = sum(r["success"] for r in p["records"].values())
        p["rate"], p["se"] = wins / n, math.sqrt(wins / n * (1 - wins / n) / n)
        print(f"{p['episodes']:8d} {p['steps']:6d} {wins:5d} of {n:4d} {p['rate']:6.1%} {p['se']:6.1%}  {p['label']}")
    sizes = []
    for episodes in sorted({p["episodes"] for p in points}):
        same = [p for p in points if p["episodes"] == episodes]
        if len({p["steps"] for p in same}) > 1:
            raise SystemExit(f"the points at {episodes} episodes trained for different steps: replicates must share both")
        per_scene = {k: sum(p["records"][k]["success"] for p in same) / len(same) for k in scenes}
        sizes.append({"episodes": episodes, "steps": same[0]["steps"], "rate": sum(p["rate"] for p in same) / len(same),
                      "per_scene": per_scene})
    if len(sizes) < 2:
        raise SystemExit("the gain per doubling needs points at two or more data sizes")
    fit = extrapolate(sizes, args.target)
    for a, b, g, se in zip(sizes, sizes[1:], fit["gains"], fit["gain_se"]):
        print(f"{a['episodes']:,} → {b['episodes']:,} episodes: {b['rate']:.1%} from {a['rate']:.1%}, "
              f"{100 * g:+.1f} ± {100 * se:.1f} points per doubling (paired SE)")
    last = sizes[-1]
    print(f"extrapolations of the last gain, not measurements, to {args.target:.0%}:")
    if last["rate"] >= args.target:
        print(f"  none needed: the largest point is already at {last['rate']:.1%}")
    elif "constant_doublings" in fit:
        d = fit["constant_doublings"]
        print(f"  held constant: {d:.1f} more doublings, about {last['episodes'] * 2 ** d:,.0f} episodes and "
              f"{last['steps'] * 2 ** d:,.0f} steps ({2 ** d:.0f}× the largest point)")
        g, se = fit["gains"][-1], fit["gain_se"][-1]
        near, far = (args.target - last["rate"]) / (g + 2 * se), (args.target - last["rate"]) / (g - 2 * se) if g > 2 * se else None
        print(f"  held constant at ±2 SE of the last gain: {near:.1f} to " + (f"{far:.1f} more doublings, about "
              f"{last['episodes'] * 2 ** near:,.0f} to {last['episodes'] * 2 ** far:,.0f} episodes" if far else
              "any number of doublings (the gain's lower end is not above zero)"))
    else:
        print("  held constant: the last doubling gained nothing, so no number of doublings reaches it")
    if "ceiling" in fit:
        reach = "reaching" if fit["ceiling"] >= args.target else "never reaching"
        print(f"  shrinking by the last ratio ({fit['ratio']:.2f}× per doubling): levels off at {fit['ceiling']:.1%}, "
              f"{reach} {args.target:.0%}")
    elif len(fit["gains"]) >= 2 and fit["gains"][-1] >= fit["gains"][-2]:
        print("  shrinking: none, the last doubling gained at least as much as the one before")
    if args.png:
        plot(points, sizes, fit, args.target, args.png)
        print(f"wrote {args.png}")


def plot(points: list[dict], sizes: list[dict], fit: dict, target: float, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from v2r.plots import save_figure

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for p in points:
        ax.errorbar(p["episodes"], 100 * p["rate"], yerr=100 * p["se"], fmt="o", color="C0", capsize=3)
    for s in sizes:
        ax.annotate(f"{s['steps']:,} steps", (s["episodes"], 100 * s["rate"]), textcoords="offset points",
                    xytext=(6, -12), fontsize=8)
    ax.plot([s["episodes"] for s in sizes], [100 * s["rate"] for s in sizes], color="C0", label="measured")
    last, g = sizes[-1], fit["gains"][-1]
    # up to one doubling past where the constant reading crosses the target, six at most
    span = max(1, min(6, math.ceil(fit.get("constant_doublings", 5)) + 1))
    ahead = [i / 4 for i in range(4 * span + 1)]
    if g > 0:
        ax.plot([last["episodes"] * 2 ** d for d in ahead], [100 * min(last["rate"] + g * d, 1.0) for d in ahead],
                color="C1", linestyle=":", label="last gain held constant")
    if "ratio" in fit:
        r = fit["ratio"]  # the gain of the k-th doubling ahead is g·r^k, so after d doublings g·r·(1 − r^d)/(1 − r)
        ax.plot([last["episodes"] * 2 ** d for d in ahead], [100 * (last["rate"] + g * r * (1 - r ** d) / (1 - r)) for d in ahead],
                color="C2", linestyle="--", label=f"last gain shrinking {r:.2f}× per doubling")
    ax.axhline(100 * target, color="C3", linestyle="-.", linewidth=1, label=f"target {target:.0%}")
    ax.set_xscale("log", base=2)
    ticks = [s["episodes"] for s in sizes] + [last["episodes"] * 2 ** d for d in range(2, span + 1, 2)]
    ax.set_xticks(ticks, [f"{t:,}" for t in ticks], fontsize=8)
    ax.minorticks_off()
    ax.set_xlabel("training episodes (steps scaled with them)")
    ax.set_ylabel("success on the development scenes (%)")
    ax.set_title("Vid2Robot tiny: success against data and steps")
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    save_figure(fig, path)


if __name__ == "__main__":
    main()
