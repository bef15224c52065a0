"""``v2r ablate``: the paper's auxiliary-loss ablation (§IV-E, Fig. 8).

The full model and each named variant are trained on the same data with the same seed, preset and budget;
they differ only in which auxiliary losses are on. Each is then evaluated on ``paper9`` by several
"evaluators" — the paper had three people run two rollouts per task; here an evaluator is an independent
evaluation seed (its own scenes and prompt videos) with ``trials`` rollouts per task. The figure reports the
mean and standard deviation of overall success over evaluators. Every run resumes: rerunning the same command
after an interruption continues training where it stopped and re-evaluates.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from v2r.errors import UserError

AUX = ("tcc", "vvcl", "vtcl")
VARIANTS: dict[str, tuple[str, ...]] = {
    "full": (),
    "no-tcc": ("tcc",),
    "no-vvcl": ("vvcl",),
    "no-vtcl": ("vtcl",),
    "no-aux": AUX,
}


def run_ablation(
    data: Path, variants: list[str], *, out: Path, steps: int | None, trials: int, evaluators: int = 3,
    preset: str = "tiny", batch_size: int | None = None, warmup_steps: int | None = None, mixture: str | None = None,
    seed: int = 0, prompts: tuple[str, ...] = ("human",), init_vit: Path | None = None, state_frames: int | None = None,
    workers: int = 1, max_steps: int = 120, decoding: str | None = None, tasks: list[str] | None = None, config=None, console=None, progress=None,
) -> dict:
    """Train ``full`` and each variant (resuming any that exist under ``out``), evaluate all of them on the same
    scenes and prompts → {"protocol", "variants": [{variant, mean, std, per_evaluator, ...}], "checkpoints", "tables"}.
    ``config`` replaces the preset with a whole config (tests); ``tasks`` limits the paper9 tasks; ``init_vit``
    starts every variant's image encoder from the same pretrained weights; ``state_frames`` sets every variant's k."""
    from v2r.actions import resolve_decoding
    from v2r.checkpoint import read_checkpoint_meta
    from v2r.data.episodes import load_dataset
    from v2r.eval import plan_trials, run_evaluation
    from v2r.train import TrainOptions, train

    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        raise UserError(f"unknown variant(s) {', '.join(unknown)}; choose from: {', '.join(VARIANTS)}")
    if evaluators < 1:
        raise UserError(f"--evaluators must be ≥ 1, got {evaluators}")
    plan_trials("paper9", list(prompts), trials, 1000 * seed, tasks)  # evaluation's options fail now, not after hours of training
    decoding = resolve_decoding(decoding)
    load_dataset(data)  # and a path that holds no dataset fails before the first variant's banner
    names = ["full"] + [v for v in variants if v != "full"]
    checkpoints = {}
    for name in names:
        run = out / name
        opts = TrainOptions(data=Path(data), out=run, preset=preset, config=config, steps=steps, batch_size=batch_size, seed=seed,
                            mixture=mixture, extra_train={} if warmup_steps is None else {"warmup_steps": warmup_steps},
                            disable_losses=VARIANTS[name], init_vit=init_vit, state_frames=state_frames, resume=True)
        if console is not None:
            console.rule(f"training {name} (losses off: {', '.join(VARIANTS[name]) or 'none'})")
        result = train(opts, console)
        if result.status == "interrupted":
            raise KeyboardInterrupt
        checkpoints[name] = str(run / "checkpoints" / "last")
    metas = {name: read_checkpoint_meta(path) for name, path in checkpoints.items()}
    recipe = {name: _recipe(meta) for name, meta in metas.items()}
    for name in names[1:]:
        differ = [k for k in recipe["full"] if recipe[name][k] != recipe["full"][k]]
        if differ:  # e.g. a variant resumed from a run trained for more steps, or from other encoder weights
            raise UserError(f"{out / name} was trained unlike {out / 'full'} in {', '.join(differ)}: a variant may differ only in its "
                            f"auxiliary losses; retrain one of them (delete its directory) or give the options it was trained with")
    paths = list(checkpoints.values())
    per_evaluator: dict[str, list[float]] = {n: [] for n in names}
    rollouts = dict.fromkeys(names, 0)
    reports = []
    logs = evaluator_logs(out, evaluators)  # a rerun keeps their finished trials
    for e in range(evaluators):
        report = run_evaluation(paths, suite="paper9", sources=list(prompts), trials=trials, seed=1000 * seed + e, tasks=tasks,
                                workers=workers, max_steps=max_steps, decoding=decoding, progress=progress, progress_file=logs[e])
        reports.append(report["tables"]["success"])
        for name, path in checkpoints.items():
            rs = [r["success"] for r in report["records"] if r["checkpoint"] == path]
            per_evaluator[name].append(float(np.mean(rs)))
            rollouts[name] += len(rs)
    rows = [
        {"variant": n, "losses_off": list(VARIANTS[n]), "mean": float(np.mean(v)), "std": evaluator_std(v), "per_evaluator": v,
         "rollouts": rollouts[n]}
        for n, v in per_evaluator.items()
    ]
    trained = recipe["full"]  # what the checkpoints were trained with, which a resumed run's options need not say
    return {
        "protocol": {"data": str(data), "preset": config.preset if config else preset, "steps": trained["step"], "batch_size": trained["train"]["batch_size"],
                     "warmup_steps": trained["train"]["warmup_steps"], "mixture": trained["train"]["mixture"], "seed": seed, "evaluators": evaluators,
                     "init_vit": metas["full"].get("init_vit"), "state_frames": trained["model"]["state_frames"],
                     "trials": trials, "prompts": report["protocol"]["sources"], "suite": "paper9", "tasks": tasks or "all 9",
                     "decoding": decoding},
        "variants": rows,
        "checkpoints": checkpoints,
        "tables": reports,
    }


def evaluator_logs(out: Path, evaluators: int) -> list[Path]:
    """Each evaluator's progress file (``run_evaluation``): deleted once the report is written."""
    return [Path(out) / f".evaluator{e}.progress.jsonl" for e in range(evaluators)]


def evaluator_std(per_evaluator: list[float]) -> float:
    """The sample standard deviation (ddof 1): with three evaluators, as in Fig. 8, the population one reads 18% low."""
    return float(np.std(per_evaluator, ddof=1)) if len(per_evaluator) > 1 else 0.0


BOOKKEEPING = ("log_every", "val_every", "val_batches", "checkpoint_every")  # how a run reported itself, not how it trained


def _recipe(meta: dict) -> dict:
    """What two variants of one ablation must share: everything they were trained with but the losses."""
    c = meta["config"]
    return {"step": meta.get("step"), "data": meta.get("data", {}).get("fingerprint"),
            "init_vit": (meta.get("init_vit") or {}).get("sha256"), "model": c["model"],
            "train": {k: v for k, v in c["train"].items() if k not in BOOKKEEPING}, "augment": c["augment"]}


def print_ablation(report: dict, console) -> None:
    from rich.table import Table

    p = report["protocol"]
    table = Table(title=f"Auxiliary-loss ablation (Fig. 8 layout): paper9 success over {p['evaluators']} evaluators × {p['trials']} trials per task, {'/'.join(p['prompts'])} prompts")
    for col in ("variant", "losses off", "success mean ± std", "per evaluator", "rollouts"):
        table.add_column(col, justify="right" if col not in ("variant", "losses off") else "left")
    for r in report["variants"]:
        table.add_row(r["variant"], ", ".join(r["losses_off"]) or "—", f"{100 * r['mean']:.0f}% ± {100 * r['std']:.0f}",
                      " ".join(f"{100 * v:.0f}%" for v in r["per_evaluator"]), str(r["rollouts"]))
    console.print(table)


def ablation_chart(report: dict, path: str | Path) -> None:
    import matplotlib

    from v2r.plots import save_figure

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = report["variants"]
    fig, ax = plt.subplots(figsize=(1.2 * len(rows) + 2, 3.4), dpi=120)
    ax.bar([r["variant"] for r in rows], [100 * r["mean"] for r in rows], yerr=[100 * r["std"] for r in rows], capsize=4, color="#4c72b0")
    ax.set_ylabel("paper9 success %")
    ax.set_ylim(0, 100)
    ax.set_title("v2r ablate: auxiliary losses\n(mean ± std over evaluators)", fontsize=10)  # two lines: fits two bars
    save_figure(fig, path)
