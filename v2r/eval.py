"""The paper's evaluation protocol (§IV) on the PyBullet benchmark: Table I, Fig. 7, Table III, no-prompt.

For every task of a suite and every trial, the benchmark makes one *scene* (layout, distractors, lighting,
camera jitter) and, per prompt source, one *prompt video*: a scripted robot expert or the simulated human hand
doing the task in another scene of its own (human prompts filmed from a randomised robot-like viewpoint, as
the paper's hindsight videos). All their seeds come from ``--seed`` through ``v2r.seeds.eval_seed``, above
every training seed. Every checkpoint is rolled out on exactly the same scenes with exactly the same prompts,
so rows of one table differ only by the model.

Cross-object transfer (§IV-D) shows the prompt task's video (its own object) and judges the motion on an
out-of-distribution object that replaces it in the robot's scene. ``no-prompt`` shows all-black prompts on
the ``paper9`` tasks.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import os
import re
import shutil
import threading
from collections import Counter, defaultdict
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from v2r.actions import resolve_decoding
from v2r.errors import UserError
from v2r.files import atomic_file, jsonable
from v2r.seeds import eval_seed

EVAL_SUITES = ("paper9", "transfer", "no-prompt")
PROMPT_SOURCES = ("robot", "human")
PROMPT_RETRIES = 5  # a scripted demonstrator fails on a few percent of seeds: show the next one instead
VIDEOS_PER_CELL = 2


@dataclass(frozen=True)
class Trial:
    task: str  # the robot's task (for transfer: "<prompt task> @ <object>")
    prompt_task: str  # the task the prompt video shows
    verb: str
    source: str  # robot | human | blank
    index: int
    scene_seed: int

    @property
    def prompt_seed(self) -> int:
        return eval_seed(self.scene_seed, "prompt", self.source)


def plan_trials(suite: str, sources: list[str], trials: int, seed: int, tasks: list[str] | None = None) -> list[Trial]:
    """The trials of a suite (optionally only some of its ``tasks``), in a fixed order."""
    from v2r.sim.tasks import get_task, suite_tasks

    if suite not in EVAL_SUITES:
        raise UserError(f"unknown evaluation suite {suite!r}; choose one of: {', '.join(EVAL_SUITES)}")
    bad = [s for s in sources if s not in PROMPT_SOURCES]
    if bad:
        raise UserError(f"unknown prompt source {', '.join(bad)}; choose from: {', '.join(PROMPT_SOURCES)}")
    if not sources and suite != "no-prompt":
        raise UserError(f"no prompt source given; choose from: {', '.join(PROMPT_SOURCES)}")
    sources = list(dict.fromkeys(sources))  # "robot,robot" would run every trial twice
    if trials < 1:
        raise UserError(f"--trials must be ≥ 1, got {trials}")
    names = suite_tasks("paper9" if suite == "no-prompt" else suite)
    if tasks:
        unknown = [t for t in tasks if t not in names]
        if unknown:
            raise UserError(f"not in suite {suite}: {', '.join(map(repr, unknown))}")
        names = [t for t in names if t in tasks]
    sources = ["blank"] if suite == "no-prompt" else sources
    out = []
    for task in names:
        spec = get_task(task)
        for i in range(trials):
            # one scene per (task, trial), shared by every prompt source and every checkpoint
            scene = eval_seed(seed, "scene", task, i)
            out += [Trial(task, spec.prompt_task or task, spec.verb, s, i, scene) for s in sources]
    return out


def make_prompt_video(trial: Trial, image_size: int) -> np.ndarray:
    """The prompt video of a trial, (T, S, S, 3) at the training data's image size; black for ``blank``."""
    from v2r.sim.experts import run_episode

    if trial.source == "blank":
        return np.zeros((2, image_size, image_size, 3), np.uint8)
    embodiment, camera = ("robot", "head") if trial.source == "robot" else ("human", "hindsight")
    for attempt in range(PROMPT_RETRIES):
        seed = eval_seed(trial.prompt_seed, attempt)
        episode = run_episode(trial.prompt_task, seed, scene_seed=eval_seed(seed, "prompt scene"), embodiment=embodiment, camera=camera, image_size=image_size)
        if episode.success:
            return episode.frames
    raise RuntimeError(f"the {trial.source} demonstrator failed {PROMPT_RETRIES} times on {trial.prompt_task!r}")


# ---- workers -------------------------------------------------------------------------------------------
_MODELS: dict = {}
_WORKER_ERROR: list[Exception] = []  # of a pool worker's start-up, raised by its first trial


def _init_pool_worker(*args) -> None:
    """A pool restarts a worker whose initializer raises, forever: keep the error for the trials to raise."""
    try:
        _init_worker(*args)
    except Exception as e:
        _WORKER_ERROR.append(e)


def _init_worker(checkpoints: list[str], threads: int, precision: str, decoding: str, device: str = "cpu") -> None:
    import torch

    from v2r.checkpoint import load_checkpoint
    from v2r.rollout import prepare_for_inference

    torch.set_num_threads(threads)
    for path in checkpoints:
        model, config, space, meta = load_checkpoint(path, device=device)
        _MODELS[path] = (prepare_for_inference(model, precision, decoding=decoding)[0], config, space, meta)


def _terminate_pool(pool, wait_s: float = 30.0) -> None:
    """Pool.terminate signals the workers and then waits on its task thread, which can block for ever on the result
    queue's lock when a worker was killed holding it (seen on a loaded machine after a worker failed to load its
    model): past wait_s, stop waiting, so that the error that ended the evaluation is raised, not a hang."""
    closer = threading.Thread(target=pool.terminate, daemon=True)
    closer.start()
    closer.join(wait_s)


def _run_trial(args: tuple) -> list[dict]:
    """All checkpoints on one trial → one result record per checkpoint."""
    from v2r.data.prompt import prompt_from_frames
    from v2r.rollout import run_rollout, write_rollout
    from v2r.sim.env import Env

    if _WORKER_ERROR:
        raise _WORKER_ERROR[0]
    trial, render_size, control_hz, max_steps, terminate_after, video_dirs = args
    video = make_prompt_video(trial, render_size)
    records = []
    for path, (model, config, _, meta) in _MODELS.items():
        m = config.model
        prompt = prompt_from_frames(video, n=m.prompt_frames, size=m.image_size)
        with Env(trial.task, trial.scene_seed, render_size, control_hz=control_hz) as env:
            keep = video_dirs is not None and trial.index < VIDEOS_PER_CELL
            result = run_rollout(model, env, [prompt], max_steps=max_steps, keep_frames=keep, terminate_after=terminate_after)
        ev = result.evaluation
        record = {
            "checkpoint": path, **asdict(trial), "success": bool(ev["success"]), "progress": int(ev["progress"]),
            "milestones": ev["milestones"], "first_held": ev["first_held"], "held_other_first": ev["held_other_first"],
            "closest_m": ev["closest_m"], "steps": result.steps, "still_steps": result.still_steps,
            "terminated": result.terminated, "policy_ms": result.policy_ms,
        }
        if result.frames:
            folder = Path(video_dirs[path]) / f"{slug(trial.task)}_{trial.source}_{trial.index}_{'success' if record['success'] else 'failure'}"
            write_rollout(folder, [prompt], result, fps=control_hz, extra={k: v for k, v in record.items() if k != "milestones"})
            record["video"] = str(folder / "rollout.mp4")
        records.append(record)
    return records


def slug(text: str) -> str:
    return re.sub(r"[^0-9A-Za-z]+", "_", text).strip("_")


def model_labels(checkpoints: list[str], metas: list[dict]) -> dict[str, str]:
    """``policy (name)``: a run's checkpoints (RUN/checkpoints/last or step_N) are named after the run; where two
    would share a name (two steps of a run, two runs' ``last``), each is named by its path instead, since a
    table has one row per name."""
    short, full = {}, {}
    for path, meta in zip(checkpoints, metas):
        p, policy = Path(path), meta.get("policy", "vid2robot")
        in_run = p.parent.name == "checkpoints" and (p.name == "last" or p.name.startswith("step_"))
        short[path] = f"{policy} ({p.parent.parent.name if in_run else p.resolve().name})"
        full[path] = f"{policy} ({path})"
    counts = Counter(short.values())
    return {c: full[c] if counts[short[c]] > 1 else short[c] for c in checkpoints}


def run_evaluation(
    checkpoints: list[str], *, suite: str, sources: list[str], trials: int, seed: int, tasks: list[str] | None = None, workers: int = 1,
    max_steps: int = 120, precision: str = "auto", decoding: str | None = None, terminate_after: int = 1, video_dir: str | None = None,
    progress=None, device: str = "cpu", progress_file: str | Path | None = None,
) -> dict:
    """Roll every checkpoint out on every trial → {"protocol", "models", "tables", "records"}. A policy that
    never terminates (BC-Z) runs the full ``max_steps``, as the paper ran it. ``device`` runs the policies
    (each worker loads its own copy there); the simulator always runs on the CPU.

    With ``progress_file``, every finished trial's records are appended to it, and a rerun of the same
    evaluation (the same protocol, and checkpoints with the same weights) keeps them and runs only the rest;
    the caller deletes the file once the report is written. ``progress`` is called with each trial's records,
    the kept ones first."""
    from v2r.checkpoint import read_checkpoint_meta, training_camera, training_experts_version
    from v2r.sim.experts import VERSION as experts_version

    checkpoints = list(dict.fromkeys(map(str, checkpoints)))
    decoding = resolve_decoding(decoding)
    if terminate_after < 1:
        raise UserError(f"--terminate-after must be ≥ 1, got {terminate_after}")
    metas = [read_checkpoint_meta(c) for c in checkpoints]  # fail early, with a clear message, on a bad path
    cameras = sorted({training_camera(m) for m in metas})
    if len(cameras) > 1:
        raise UserError(f"the checkpoints were trained on data of different image sizes / control rates ({cameras}): evaluate them separately")
    render_size, control_hz = cameras[0]
    plan = plan_trials(suite, sources, trials, seed, tasks)
    labels = model_labels(checkpoints, metas)
    kept: dict[tuple, list[dict]] = {}
    if progress_file:
        import torch

        from v2r.train import native_bf16

        # everything that decides a trial's records: a rerun keeps a trial only if all of it is the same
        header = {"format": PROGRESS_FORMAT, "code": _code_digest(), "checkpoints": {c: _weights_digest(c) for c in checkpoints},
                  "protocol": {"suite": suite, "sources": sources, "trials": trials, "seed": seed, "tasks": tasks, "max_steps": max_steps,
                               "precision": precision, "device": device, "native_bf16": native_bf16(torch.device(device)),
                               "decoding": decoding, "terminate_after": terminate_after, "video_dir": video_dir}}
        kept = _read_progress(progress_file, header)
    video_dirs = None
    if video_dir is not None:
        video_dirs = {c: str(Path(video_dir) / slug(labels[c])) for c in checkpoints}
        # each model's folder is rewritten whole, so no earlier run's rollouts stay beside these: on a resume,
        # all but the kept trials' (a trial cut short may have written some of its models' videos)
        keep = tuple(f"{slug(task)}_{source}_{index}_" for task, source, index in kept)
        for d in map(Path, video_dirs.values()):
            if not kept:
                shutil.rmtree(d, ignore_errors=True)
            elif d.is_dir():
                for folder in d.iterdir():
                    if not folder.name.startswith(keep):
                        shutil.rmtree(folder, ignore_errors=True)
    records: list[dict] = []
    for batch in kept.values():
        records.extend(batch)
        if progress:
            progress(batch)
    log = None
    if progress_file:
        with atomic_file(progress_file) as tmp:  # rewritten from the kept trials: a line cut short by a kill goes
            tmp.write_text(json.dumps(header) + "\n" + "".join(_progress_line(key, batch) for key, batch in kept.items()))
        log = open(progress_file, "a")
    jobs = [(t, render_size, control_hz, max_steps, terminate_after, video_dirs) for t in plan if _trial_key(t) not in kept]
    workers = max(1, min(workers, len(jobs)))
    threads = max(1, (os.cpu_count() or 1) // workers)
    pool = None
    try:
        if not jobs:
            iterator = iter(())
        elif workers == 1:
            _init_worker(checkpoints, threads, precision, decoding, device)
            iterator = map(_run_trial, jobs)
        else:
            pool = mp.get_context("spawn").Pool(workers, initializer=_init_pool_worker, initargs=(checkpoints, threads, precision, decoding, device))
            iterator = pool.imap_unordered(_run_trial, jobs)
        for batch in iterator:
            records.extend(batch)
            if log is not None:  # a line per trial: a kill mid-write loses that trial alone
                log.write(_progress_line(_trial_key(batch[0]), batch))
                log.flush()
            if progress:
                progress(batch)
    finally:
        if pool is not None:
            _terminate_pool(pool)
        if log is not None:
            log.close()
        _MODELS.clear()
    for r in records:
        r["model"] = labels[r["checkpoint"]]
    records.sort(key=lambda r: (checkpoints.index(r["checkpoint"]), r["task"], r["source"], r["index"]))
    return {
        "protocol": {"suite": suite, "tasks": sorted({t.task for t in plan}), "sources": list(dict.fromkeys(t.source for t in plan)), "trials": trials, "seed": seed,
                     "max_steps": max_steps, "image_size": render_size, "control_hz": control_hz, "decoding": decoding,
                     "terminate_after": terminate_after, "experts_version": experts_version},
        "models": [labels[c] for c in checkpoints],
        "trained_on_experts": {labels[c]: training_experts_version(m) for c, m in zip(checkpoints, metas)},
        "tables": summarize(records, suite),
        "records": records,
    }


PROGRESS_FORMAT = "v2r-eval-progress/1"


def _trial_key(trial) -> tuple:
    """A trial's name in the progress file: (task, prompt source, index); ``trial`` is a Trial or a record."""
    get = trial.get if isinstance(trial, dict) else lambda k: getattr(trial, k)
    return get("task"), get("source"), int(get("index"))


def _progress_line(key: tuple, records: list[dict]) -> str:
    return json.dumps({"trial": key, "records": records}, default=jsonable) + "\n"


def _weights_digest(checkpoint: str) -> str:
    """SHA-256 of a checkpoint's weights: a path such as ``RUN/checkpoints/last`` may name other weights later."""
    digest = hashlib.sha256()
    with open(Path(checkpoint) / "model.safetensors", "rb") as f:
        for chunk in iter(lambda: f.read(1 << 22), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _code_digest(root: Path = Path(__file__).parent) -> str:
    """SHA-256 of the package's source: the judge, the simulator and the policy all live in it, so records
    from before any change to it are not kept (a resume after an edit starts over)."""
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


def _read_progress(path: str | Path, header: dict) -> dict[tuple, list[dict]]:
    """The finished trials of an interrupted run of the same evaluation → {trial key: its records}; nothing
    if there is none, or if it was another evaluation (its file is then started over)."""
    try:
        lines = Path(path).read_text().splitlines()
    except OSError:
        return {}
    kept = {}
    try:
        if not lines or json.loads(lines[0]) != json.loads(json.dumps(header)):
            return {}
        for line in lines[1:]:
            entry = json.loads(line)
            kept[tuple(entry["trial"])] = entry["records"]
    except (json.JSONDecodeError, KeyError, TypeError):
        pass  # a line cut short by a kill: the trials before it are whole
    return kept


# ---- tables --------------------------------------------------------------------------------------------
def _rate(values: list[bool]) -> float | None:
    return float(np.mean(values)) if values else None  # None: nothing it applies to (null in the JSON, not NaN)


def summarize(records: list[dict], suite: str) -> dict:
    """Table I (success per verb and overall; rows = model × prompt source), Fig. 7 (partial success: the
    share of trials reaching each milestone, per task, and of those whose first grasp took another object than
    the task's) and, for transfer, Table III (per prompt verb)."""
    rows: dict[tuple, list[dict]] = defaultdict(list)
    for r in records:
        rows[(r["model"], r["source"])].append(r)
    verbs = sorted({r["verb"] for r in records}, key=_verb_order)
    table = []
    for (model, source), rs in rows.items():
        by_verb = {v: _rate([r["success"] for r in rs if r["verb"] == v]) for v in verbs}
        still = sum(r["still_steps"] for r in rs) / max(1, sum(r["steps"] for r in rs))
        table.append({"model": model, "prompts": source, **by_verb, "overall": _rate([r["success"] for r in rs]), "still": still, "trials": len(rs)})
    partial = []
    for (model, source), rs in rows.items():
        for task in sorted({r["task"] for r in rs}):
            tr = [r for r in rs if r["task"] == task]
            names = list(tr[0]["milestones"])
            # a milestone that does not apply (None: BC-Z's terminate) is left out of its rate
            partial.append({"model": model, "prompts": source, "task": task,
                            **{f"{i + 1}. {n}": _rate([r["progress"] > i for r in tr if r["milestones"][n] is not None])
                               for i, n in enumerate(names)},
                            "held another object first": _rate([r["held_other_first"] for r in tr]), "trials": len(tr)})
    out = {"success": table, "partial": partial, "verbs": verbs}
    if suite == "transfer":
        out["transfer_objects"] = sorted({r["task"].split(" @ ")[1] for r in records})
    return out


def _verb_order(verb: str) -> int:
    from v2r.sim.tasks import VERBS

    return VERBS.index(verb) if verb in VERBS else len(VERBS)


def print_tables(report: dict, console) -> None:
    from rich.table import Table

    t = report["tables"]
    p = report["protocol"]
    title = {"paper9": "Task success (Table I layout)", "transfer": "Cross-object motion transfer (Table III layout)", "no-prompt": "No prompt (blank prompt frames)"}[p["suite"]]
    table = Table(title=f"{title} — {p['trials']} trials per task and prompt source, seed {p['seed']}")
    table.add_column("model")
    table.add_column("prompts")
    for v in t["verbs"]:
        table.add_column(v, justify="right")
    table.add_column("overall", justify="right", style="bold")
    table.add_column("steps still", justify="right")
    for row in t["success"]:
        table.add_row(row["model"], row["prompts"], *[_pct(row[v]) for v in t["verbs"]], _pct(row["overall"]), _pct(row["still"]))
    console.print(table)
    partial = Table(title="Partial success (Fig. 7): share of trials reaching each milestone, in order "
                    "(3 = released at the right place, or the drawer/bottle state; see v2r.sim.tasks)")
    for col in ("model", "prompts", "task", "1 reach", "2 grasp", "3 place", "4 end", "other object first"):
        partial.add_column(col, justify="left" if col in ("model", "prompts", "task") else "right")
    for row in t["partial"]:
        cells = [_pct(row[k]) for k in row if k[:1].isdigit()] + [_pct(row["held another object first"])]
        partial.add_row(row["model"], row["prompts"], row["task"], *cells)
    console.print(partial)
    for model, version in report.get("trained_on_experts", {}).items():
        if version != p.get("experts_version", version):
            console.print(f"note: {model} learnt from version {version} of the scripted demonstrators, and these prompt videos "
                          f"are version {p['experts_version']}'s", markup=False, highlight=False)


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.0f}%"


def bar_chart(report: dict, path: str | Path) -> None:
    """A grouped bar chart of the success table: verbs on x, one bar per (model, prompt source)."""
    import matplotlib

    from v2r.plots import save_figure

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = report["tables"]
    cols = t["verbs"] + ["overall"]
    rows = t["success"]
    fig, ax = plt.subplots(figsize=(max(6, 1.1 * len(cols) + 2), 3.6), dpi=120)
    width = 0.8 / max(len(rows), 1)
    for i, row in enumerate(rows):
        xs = np.arange(len(cols)) + (i - (len(rows) - 1) / 2) * width
        ax.bar(xs, [100 * row[c] if row[c] is not None else float("nan") for c in cols], width, label=f"{row['model']} · {row['prompts']} prompts")
    ax.set_xticks(np.arange(len(cols)), cols, rotation=20, ha="right")
    ax.set_ylabel("success %")
    ax.set_ylim(0, 100)
    ax.set_title(f"v2r eval · {report['protocol']['suite']} · {report['protocol']['trials']} trials/cell")
    ax.legend(fontsize=7, loc="upper right")
    save_figure(fig, path)


def write_report(report: dict, path: str | Path) -> None:
    from v2r.files import write_json_atomic

    write_json_atomic(path, report)
