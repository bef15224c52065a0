"""``v2r collect``: run the scripted robot expert and the simulated human over a suite → a paired dataset.

How ``--episodes N`` is split (episode ``i`` = 0..N−1, all decided by ``i`` alone so a rerun resumes exactly):

- ``robot``: every episode is a robot expert episode; task ``i mod T`` (T = the suite's task count).
- ``human``: every episode is a hindsight human episode (own scene, randomised robot-like view); task ``i mod T``.
- ``both``: groups of four share a task (task ``(i div 4) mod T``): slots 0 and 1 are robot episodes (two
  scenes: a robot–robot pair), slot 2 a hindsight human episode, slot 3 a co-located human episode that
  shares slot 0's scene seed and camera (run after the robot ones; skipped, and counted, when slot 0 failed).

Seeds: episode ``i`` gets its demonstrator seed and its scene seed from ``numpy.random.SeedSequence([seed,
i])``; the id is ``<i:06d>-<source>-<task slug>``. Failed expert episodes are not written as episodes (so they
never reach training) but their records go to ``failed/<id>.json`` and are counted in ``index.json``.
Every episode is written atomically and ``index.json`` is rebuilt from what is on disk, so Ctrl-C or a kill
(SIGTERM, which ``collect`` turns into ``KeyboardInterrupt`` while it runs) leaves a valid dataset and rerunning
the same command finishes it without duplicates. Pool workers ignore Ctrl-C: the parent stops them.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing as mp
import os
import signal
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from v2r.actions import ActionSpace
from v2r.data.episodes import episode_exists, scan_records, write_episode, write_index
from v2r.errors import UserError
from v2r.files import write_json_atomic

EMBODIMENT_MODES = ("robot", "human", "both")
CONTROL_HZ = 5.0
PROPRIO_NAMES = ("x", "y", "z", "qx", "qy", "qz", "qw", "closedness")


@dataclass(frozen=True)
class Job:
    index: int
    id: str
    task: str
    embodiment: str  # robot | human
    source: str  # robot | hindsight | colocated
    seed: int
    scene_seed: int
    colocated_with: str | None = None


def _slug(task: str) -> str:
    return "".join(ch if ch.isalnum() else "-" for ch in task.lower()).strip("-").replace("--", "-")


def _seeds(seed: int, i: int) -> tuple[int, int]:
    a, b = np.random.SeedSequence([seed, i]).generate_state(2)
    return int(a), int(b)


def plan_jobs(suite: str, episodes: int, embodiment: str, seed: int) -> list[Job]:
    """Every episode of a collect run, in order (see the module docstring for the split)."""
    from v2r.sim.tasks import suite_tasks

    if embodiment not in EMBODIMENT_MODES:
        raise UserError(f"unknown embodiment {embodiment!r}; choose one of: {', '.join(EMBODIMENT_MODES)}")
    if episodes < 1:
        raise UserError(f"--episodes must be ≥ 1, got {episodes}")
    tasks = suite_tasks(suite)
    jobs: list[Job] = []
    for i in range(episodes):
        ep_seed, scene_seed = _seeds(seed, i)
        if embodiment == "both":
            task, slot = tasks[(i // 4) % len(tasks)], i % 4
            source = ("robot", "robot", "hindsight", "colocated")[slot]
        else:
            task, source = tasks[i % len(tasks)], ("robot" if embodiment == "robot" else "hindsight")
        partner = None
        if source == "colocated":
            partner = jobs[i - 3]
            scene_seed = partner.scene_seed
        jobs.append(Job(
            index=i, id=f"{i:06d}-{source}-{_slug(task)}", task=task,
            embodiment="robot" if source == "robot" else "human", source=source, seed=ep_seed,
            scene_seed=scene_seed, colocated_with=partner.id if partner else None))
    return jobs


def _failed_path(root: Path, job_id: str) -> Path:
    return root / "failed" / f"{job_id}.json"


def failed_records(root: Path) -> list[dict]:
    """The failed episodes' records on disk; a hidden file is the leftover of a write a kill cut short."""
    fdir = root / "failed"
    files = sorted(f for f in fdir.glob("*.json") if not f.name.startswith(".")) if fdir.is_dir() else []
    return [json.loads(f.read_text()) for f in files]


def run_job(job: Job, root: str, image_size: int, perturb: float = 0.0, stop_when_done: bool = False, retry: float = 0.0) -> dict:
    """Run one episode and write it (or its failure record). Returns the record. Runs in a worker."""
    from v2r.sim.experts import run_episode
    from v2r.sim.tasks import get_task

    t0 = time.perf_counter()
    spec = get_task(job.task)
    ep = run_episode(job.task, job.seed, scene_seed=job.scene_seed, embodiment=job.embodiment,
                     camera="hindsight" if job.source == "hindsight" else "head", image_size=image_size, perturb=perturb,
                     stop_when_done=stop_when_done, retry=retry)
    record = {
        "id": job.id, "index": job.index, "task": job.task, "verb": spec.verb, "instruction": spec.instruction,
        "embodiment": job.embodiment, "source": job.source, "seed": job.seed, "scene_seed": job.scene_seed,
        "success": ep.success, "milestones": ep.result["milestones"], "length": int(len(ep.actions)),
        "camera": "hindsight" if job.source == "hindsight" else "head", "perturbed_steps": ep.result["perturbed_steps"],
        "retried": ep.result["retried"],
    }
    if job.colocated_with:
        record["colocated_with"] = job.colocated_with
    if spec.prompt_task:
        record["prompt_task"], record["object"] = spec.prompt_task, spec.target
    if ep.success:
        write_episode(root, record, ep.frames, ep.actions, ep.proprio, fps=CONTROL_HZ, classes=ep.classes)
    else:
        write_json_atomic(_failed_path(Path(root), job.id), record)
    record["seconds"] = time.perf_counter() - t0
    return record


def _worker(args) -> dict:
    return run_job(*args)


def _init_worker() -> None:
    """Pool initializer: Ctrl-C (SIGINT reaches the whole process group) is left to the parent, which stops the
    workers with ``pool.terminate()``; that SIGTERM kills them quietly rather than running the parent's handler
    that a forked worker inherits. Without this each worker prints its own KeyboardInterrupt traceback."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _raise_interrupt(signum, frame) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """While the block runs, SIGTERM (a plain ``kill``) raises KeyboardInterrupt like Ctrl-C does, so the
    ``finally`` that rebuilds ``index.json`` runs. Only in the main thread (elsewhere signals cannot be set)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        yield
    finally:  # None: the previous handler was not set from Python; the default is the closest to restore
        signal.signal(signal.SIGTERM, signal.SIG_DFL if previous is None else previous)


def _meta(args: dict, episodes: int, root: Path) -> dict:
    """The index's metadata: the collection's arguments (``args``, as checked on resume) and what is on disk."""
    from v2r.sim.env import SCENE_CLASSES

    failed: dict[str, dict[str, int]] = {}
    skipped = 0
    for r in failed_records(root):
        if r.get("skipped"):
            skipped += 1
            continue
        failed.setdefault(r["task"], {}).setdefault(r["embodiment"], 0)
        failed[r["task"]][r["embodiment"]] += 1
    return {
        **args, "episodes_requested": episodes, "control_hz": CONTROL_HZ, "fps": CONTROL_HZ,
        "action_space": ActionSpace().to_dict(), "proprio": list(PROPRIO_NAMES),
        "scene_classes": list(SCENE_CLASSES),
        "failed": failed, "skipped_colocated": skipped,
    }


def _check_same_run(root: Path, args: dict) -> None:
    index = root / "index.json"
    if not index.is_file():
        return
    try:
        old = json.loads(index.read_text())
    except json.JSONDecodeError:
        return  # rebuilt from the episodes on disk below
    old = {"perturb": 0.0, "stop_when_done": False, "retry": 0.0, "experts_version": 1, **old}  # datasets collected before these existed
    if old["experts_version"] != args["experts_version"]:
        raise UserError(f"{root}: holds episodes of version {old['experts_version']} of the scripted demonstrators, and this "
                        f"v2r's are version {args['experts_version']}; a dataset mixing them would not be one dataset: use another --out")
    for k in args:
        if k in old and old[k] != args[k]:
            raise UserError(f"{root}: holds a dataset collected with {k}={old[k]!r}, not {args[k]!r}; "
                            f"use another --out or the same arguments to resume it")


def collect(out: str | os.PathLike, suite: str = "paper9", episodes: int = 100, embodiment: str = "both",
            seed: int = 0, workers: int = 1, image_size: int = 128, perturb: float = 0.0,
            stop_when_done: bool = False, retry: float = 0.0, progress: Callable[[dict, int, int], None] | None = None,
            on_start: Callable[[int], None] | None = None) -> dict:
    """Collect (or resume) a dataset into ``out``. ``on_start(total)`` is called once the options have been checked
    and the episodes still to run counted, ``progress(record, done, total)`` after each of them.

    Returns a summary: per (task, embodiment) counts of written / failed episodes, frames, seconds."""
    root = Path(out)
    if image_size < 16 or image_size > 1024:
        raise UserError(f"--image-size must be between 16 and 1024 px, got {image_size}")
    if workers < 1:
        raise UserError(f"--workers must be ≥ 1, got {workers}")
    if not 0.0 <= perturb < 1.0:
        raise UserError(f"--perturb must be in [0, 1), got {perturb}")
    if not 0.0 <= retry <= 1.0:
        raise UserError(f"--retry must be in [0, 1], got {retry}")
    from v2r.sim.experts import VERSION as experts_version

    jobs = plan_jobs(suite, episodes, embodiment, seed)
    if root.exists() and not root.is_dir():
        raise UserError(f"{root}: exists and is not a directory")
    root.mkdir(parents=True, exist_ok=True)
    args = {"suite": suite, "seed": seed, "embodiment": embodiment, "image_size": image_size, "perturb": perturb,
            "stop_when_done": stop_when_done, "retry": retry, "experts_version": experts_version}
    _check_same_run(root, args)
    write_index(root, _meta(args, episodes, root))

    def done_already(job: Job) -> bool:
        return episode_exists(root, job.id) or _failed_path(root, job.id).is_file()

    first = [j for j in jobs if j.source != "colocated" and not done_already(j)]
    later = [j for j in jobs if j.source == "colocated" and not done_already(j)]
    total, done = len(first) + len(later), 0
    if on_start:
        on_start(total)
    t0 = time.perf_counter()
    new_records: list[dict] = []

    def handle(rec: dict) -> None:
        nonlocal done
        done += 1
        new_records.append(rec)
        if progress:
            progress(rec, done, total)

    ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
    pool = None
    with _sigterm_as_interrupt():
        try:
            if workers > 1 and total > 1:
                pool = ctx.Pool(workers, initializer=_init_worker)
            for phase in (first, later):
                if phase is later:
                    runnable = []
                    for j in phase:
                        if episode_exists(root, j.colocated_with):
                            runnable.append(j)
                        else:  # its robot episode failed: no scene to share
                            write_json_atomic(_failed_path(root, j.id), {**asdict(j), "skipped": True, "success": False})
                            handle({**asdict(j), "skipped": True, "success": False, "length": 0, "seconds": 0.0})
                    phase = runnable
                work = [(j, str(root), image_size, perturb, stop_when_done, retry) for j in phase]
                results = pool.imap_unordered(_worker, work) if pool else map(_worker, work)
                for rec in results:
                    handle(rec)
        finally:
            if pool:
                pool.terminate()
                pool.join()
            # rebuilt from disk: whatever finished is in, whatever did not is not
            write_index(root, _meta(args, episodes, root))
    return summarize(root, new_records, time.perf_counter() - t0)


def summarize(root: Path, new_records: list[dict], seconds: float) -> dict:
    """Per (task, embodiment) tallies of the whole dataset on disk, plus this run's rate."""
    rows: dict[tuple[str, str], dict] = {}
    for r in scan_records(root):
        row = rows.setdefault((r["task"], r["embodiment"]), {"ok": 0, "failed": 0, "frames": 0})
        row["ok"] += 1
        row["frames"] += r["length"]
    for r in failed_records(root):
        if not r.get("skipped"):
            rows.setdefault((r["task"], r["embodiment"]), {"ok": 0, "failed": 0, "frames": 0})["failed"] += 1
    ran = [r for r in new_records if not r.get("skipped")]
    for r in ran:  # worker seconds spent on this run's episodes, per row
        row = rows.get((r["task"], r["embodiment"]))
        if row is not None:
            row["seconds"] = row.get("seconds", 0.0) + r["seconds"]
    return {
        "root": str(root), "rows": {f"{t}|{e}": v for (t, e), v in sorted(rows.items())},
        "episodes_run": len(ran), "frames_run": int(sum(r["length"] for r in ran)),
        "seconds": seconds, "episodes_per_min": 60.0 * len(ran) / seconds if seconds > 0 else 0.0,
    }


def write_preview(root: str | os.PathLike, per_task: int = 1, frames_per_episode: int = 5) -> Path:
    """A contact sheet PNG (``preview.png``): per task, ``per_task`` robot and human episodes side by side."""
    import cv2

    from v2r.data.video import read_video, write_png

    root = Path(root)
    records = scan_records(root)
    if not records:
        raise UserError(f"{root}: no episodes to preview")
    tasks = list(dict.fromkeys(r["task"] for r in records))
    rows = []
    size = None
    for task in tasks:
        strips = []
        for emb in ("robot", "human"):
            eps = [r for r in records if r["task"] == task and r["embodiment"] == emb][:per_task]
            for r in eps:
                frames, _ = read_video(root / "episodes" / r["id"] / "video.mp4")
                size = frames.shape[1:3]
                idx = np.linspace(0, len(frames) - 1, frames_per_episode).astype(int)
                strips.append(np.concatenate([frames[i] for i in idx], axis=1))
            for _ in range(per_task - len(eps)):
                strips.append(None)
        rows.append((task, strips))
    h, w = size
    blank = np.full((h, w * frames_per_episode, 3), 40, np.uint8)
    label_h = 18
    out_rows = []
    for task, strips in rows:
        cells = [s if s is not None else blank for s in strips]
        gap = np.full((h, 6, 3), 255, np.uint8)
        row = np.concatenate(sum([[c, gap] for c in cells], [])[:-1], axis=1)
        label = np.full((label_h, row.shape[1], 3), 255, np.uint8)
        cv2.putText(label, f"{task}   (left: robot | right: human)", (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.42,
                    (0, 0, 0), 1, cv2.LINE_AA)
        out_rows.append(np.concatenate([label, row], axis=0))
    path = root / "preview.png"
    write_png(path, np.concatenate(out_rows, axis=0))
    return path
