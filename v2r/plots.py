"""Pictures: training curves, and the atomic PNG writer every chart goes through."""

from __future__ import annotations

import json
from pathlib import Path

from v2r.files import atomic_file


def save_figure(fig, path: str | Path) -> None:
    """Write a matplotlib figure to a PNG atomically and close it."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    try:
        with atomic_file(path, suffix=Path(path).suffix or ".png") as tmp:  # matplotlib's format is the suffix's
            fig.savefig(tmp)
    finally:
        plt.close(fig)


ARM_DIMENSIONS = ("gx", "gy", "gz", "closedness")


def training_curves(metrics_jsonl: str | Path, path: str | Path) -> None:
    """RUN/metrics.jsonl → a PNG: every loss term (train and validation), the action accuracy and the validation
    accuracy of the arm's translation and gripper dimensions, and (where the policy logs it) how far the
    expected motion is from the demonstrated one."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    records = [json.loads(line) for line in Path(metrics_jsonl).read_text().splitlines() if line.strip()]
    train = [r for r in records if r.get("split") == "train"]
    val = [r for r in records if r.get("split") == "val"]
    terms = sorted({k for r in records for k in r if k.startswith("loss_")})
    errors = [k for k in ("motion_error/position_mm", "motion_error/rotation_mrad") if any(k in r for r in records)]
    fig, axes = plt.subplots(1, 3 if errors else 2, figsize=(16 if errors else 11.5, 3.6), dpi=110)
    ax_loss, ax_acc = axes[:2]
    for i, name in enumerate(["loss", *terms]):
        color = f"C{i}"
        if train:
            ax_loss.plot([r["step"] for r in train if name in r], [r[name] for r in train if name in r], color=color, lw=1, label=f"train {name}")
        if val:
            ax_loss.plot([r["step"] for r in val if name in r], [r[name] for r in val if name in r], color=color, ls="--", marker="o", ms=3, label=f"val {name}")
    ax_loss.set_xlabel("step")
    ax_loss.set_ylabel("loss")
    if ax_loss.lines:
        ax_loss.legend(fontsize=6, ncol=2)
    for split, rs, style in (("train", train, "-"), ("val", val, "--")):
        pts = [(r["step"], r["action_accuracy"]) for r in rs if "action_accuracy" in r]
        if pts:
            ax_acc.plot(*zip(*pts), color="k", ls=style, marker="o" if split == "val" else None, ms=3, label=f"{split} action accuracy (all 11)")
    # the mean hides what matters: the base never moves and the mode is nearly always "arm", so show the
    # dimensions that decide a task on their own (validation)
    for i, name in enumerate(ARM_DIMENSIONS):
        pts = [(r["step"], r[f"accuracy/{name}"]) for r in val if f"accuracy/{name}" in r]
        if pts:
            ax_acc.plot(*zip(*pts), color=f"C{i}", ls="--", marker="o", ms=3, label=f"val {name}")
    ax_acc.set_xlabel("step")
    ax_acc.set_ylabel("per-dimension bin accuracy")
    ax_acc.set_ylim(0, 1)
    if ax_acc.lines:
        ax_acc.legend(fontsize=6, loc="center right")
    if errors:
        ax_err = axes[2]
        for i, name in enumerate(errors):
            for split, rs, style in (("train", train, "-"), ("val", val, "--")):
                pts = [(r["step"], r[name]) for r in rs if name in r]
                if pts:
                    ax_err.plot(*zip(*pts), color=f"C{i}", ls=style, lw=1, marker="o" if split == "val" else None, ms=3,
                                label=f"{split} {name.split('/')[1].replace('_', ' (')})")
        ax_err.set_xlabel("step")
        ax_err.set_ylabel("|expected − demonstrated| per step")
        ax_err.set_ylim(bottom=0)
        ax_err.legend(fontsize=7)
    save_figure(fig, path)
