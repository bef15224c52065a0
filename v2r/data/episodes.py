"""The on-disk dataset format that ``v2r collect`` writes and training reads.

A dataset is a directory a person can browse::

    DIR/index.json                     dataset metadata + one record per episode (+ the pair table)
    DIR/episodes/<id>/video.mp4        the camera video, H.264, one frame per control step
    DIR/episodes/<id>/data.npz         actions (T, 11) float32, proprio (T, P) float32
    DIR/episodes/<id>/classes.npz      optional: what each pixel shows, (T, H, W) uint8 indices into the index's
                                       ``scene_classes`` (compressed; ``v2r pretrain`` learns from them)
    DIR/episodes/<id>/episode.json     the episode's record (written last: its presence marks a whole episode)

Frame t is what the camera saw *before* action t was taken; the last action of a robot episode has
mode = terminate. A record holds at least: ``id, task, verb, instruction, embodiment`` (robot | human),
``source`` (robot | hindsight | colocated), ``seed``, ``scene_seed``, ``success``, ``milestones``, ``length``;
co-located human episodes also hold ``colocated_with`` (the robot episode id whose scene they share).

Every write is atomic and flushed to disk (``v2r.files``): an episode is built in a hidden temporary directory and
renamed into place, and ``index.json`` is written to a temporary name and renamed, so an interrupted ``collect``
leaves a valid dataset.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from v2r.data.video import write_video
from v2r.errors import UserError
from v2r.files import fsync_path, fsync_tree, write_json_atomic

FORMAT = "v2r-dataset/1"
REQUIRED_FIELDS = ("id", "task", "verb", "instruction", "embodiment", "source", "seed", "scene_seed", "success", "length")


class DatasetError(UserError):
    """A dataset that is missing, partial or malformed; the message names the path."""


def episode_dir(root: str | os.PathLike, episode_id: str) -> Path:
    return Path(root) / "episodes" / episode_id


def episode_exists(root: str | os.PathLike, episode_id: str) -> bool:
    return (episode_dir(root, episode_id) / "episode.json").is_file()


def write_episode(
    root: str | os.PathLike,
    record: dict,
    frames: np.ndarray,
    actions: np.ndarray,
    proprio: np.ndarray,
    fps: float,
    classes: np.ndarray | None = None,
) -> None:
    """Write one whole episode atomically. ``frames`` (T, H, W, 3) uint8, ``actions`` (T, 11), ``proprio`` (T, P),
    ``classes`` (T, H, W) uint8 or None."""
    missing = [k for k in REQUIRED_FIELDS if k not in record]
    if missing:
        raise DatasetError(f"episode record lacks {', '.join(missing)}")
    t = len(frames)
    if len(actions) != t or len(proprio) != t or record["length"] != t:
        raise DatasetError(f"episode {record['id']}: {t} frames, {len(actions)} actions, {len(proprio)} proprio, length {record['length']}")
    if classes is not None and classes.shape != frames.shape[:3]:
        raise DatasetError(f"episode {record['id']}: classes of shape {classes.shape} for frames of {frames.shape}")
    final = episode_dir(root, record["id"])
    tmp = final.with_name(f".tmp-{record['id']}-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        write_video(tmp / "video.mp4", frames, fps=fps)
        np.savez(tmp / "data.npz", actions=np.asarray(actions, np.float32), proprio=np.asarray(proprio, np.float32))
        if classes is not None:
            np.savez_compressed(tmp / "classes.npz", classes=np.asarray(classes, np.uint8))
        write_json_atomic(tmp / "episode.json", record)
        fsync_tree(tmp)
        shutil.rmtree(final, ignore_errors=True)  # a partial leftover without episode.json
        os.rename(tmp, final)
        fsync_path(final.parent)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def scan_records(root: str | os.PathLike) -> list[dict]:
    """Records of every whole episode on disk (sorted by id); removes leftovers of interrupted writes."""
    ep_root = Path(root) / "episodes"
    if not ep_root.is_dir():
        return []
    records = []
    for d in sorted(ep_root.iterdir()):
        if d.name.startswith(".tmp-"):
            shutil.rmtree(d, ignore_errors=True)
            continue
        f = d / "episode.json"
        if f.is_file():
            records.append(json.loads(f.read_text()))
    return records


def pair_table(records: list[dict]) -> dict:
    """Which episodes can pair, per task: successful robot episodes, hindsight human episodes, co-located pairs.

    Robot–robot pairs are any two robot episodes of a task with different scene seeds; hindsight pairs are a
    hindsight human episode with any robot episode of its task; co-located pairs share one scene.
    """
    table: dict[str, dict] = {}
    for r in records:
        if not r["success"]:
            continue
        t = table.setdefault(r["task"], {"robot": [], "hindsight": [], "colocated": []})
        if r["embodiment"] == "robot":
            t["robot"].append(r["id"])
        elif r["source"] == "hindsight":
            t["hindsight"].append(r["id"])
        elif r["source"] == "colocated":
            t["colocated"].append([r["id"], r["colocated_with"]])
    return table


def write_index(root: str | os.PathLike, meta: dict) -> dict:
    """(Re)write ``index.json`` from the episodes on disk; ``meta`` holds dataset-level fields (image_size,
    control_hz, action_space, suite, ...)."""
    records = scan_records(root)
    index = {"format": FORMAT, **meta, "episodes": records, "pairs": pair_table(records)}
    write_json_atomic(Path(root) / "index.json", index)
    return index


@dataclass(frozen=True)
class Dataset:
    root: Path
    meta: dict
    records: list[dict]
    unindexed: int = 0  # whole episodes on disk that index.json does not list: a collect was killed, or still runs

    def index_warning(self) -> str | None:
        """What to tell a user whose run would miss episodes on disk, or None."""
        if not self.unindexed:
            return None
        return (f"{self.root}: index.json does not list {self.unindexed} of the whole episodes on disk (a `v2r collect` "
                f"was killed, or is still running); this run uses the {len(self.records)} listed. Rerun the same "
                "`v2r collect` to index them")

    @property
    def by_id(self) -> dict[str, dict]:
        return {r["id"]: r for r in self.records}

    def video_path(self, episode_id: str) -> Path:
        return episode_dir(self.root, episode_id) / "video.mp4"

    def arrays(self, episode_id: str) -> dict[str, np.ndarray]:
        with np.load(episode_dir(self.root, episode_id) / "data.npz") as z:
            return {k: z[k] for k in z.files}

    def classes(self, episode_id: str) -> np.ndarray:
        """(T, H, W) uint8: what each pixel of each frame shows (indices into ``meta["scene_classes"]``)."""
        path = episode_dir(self.root, episode_id) / "classes.npz"
        if "scene_classes" not in self.meta or not path.is_file():
            raise DatasetError(f"{path}: missing; this dataset has no per-pixel classes (collect it again with "
                               "this version of `v2r collect`)")
        try:
            with np.load(path) as z:
                return z["classes"]
        except Exception as e:  # zipfile and numpy raise several types for a damaged file
            raise DatasetError(f"{path}: unreadable ({e})") from None


def load_dataset(root: str | os.PathLike) -> Dataset:
    """Open a dataset, checking that its index and every indexed episode's files are there."""
    root = Path(root)
    index_path = root / "index.json"
    if not index_path.is_file():
        raise DatasetError(f"{root}: not a v2r dataset (no index.json); make one with `v2r collect --out {root}`")
    try:
        index = json.loads(index_path.read_text())
    except json.JSONDecodeError as e:
        raise DatasetError(f"{index_path}: malformed JSON ({e})") from None
    if index.get("format") != FORMAT:
        raise DatasetError(f"{index_path}: format {index.get('format')!r}, expected {FORMAT!r}")
    records = index.pop("episodes")
    index.pop("pairs", None)
    for r in records:
        d = episode_dir(root, r["id"])
        for name in ("video.mp4", "data.npz", "episode.json"):
            if not (d / name).is_file():
                raise DatasetError(f"{d / name}: missing (dataset is partial; rerun the same `v2r collect` to finish it)")
    listed = {r["id"] for r in records}
    unindexed = 0
    if (root / "episodes").is_dir():
        with os.scandir(root / "episodes") as entries:
            unindexed = sum(1 for e in entries if e.name not in listed and not e.name.startswith(".")
                            and os.path.isfile(os.path.join(e.path, "episode.json")))
    return Dataset(root=root, meta=index, records=records, unindexed=unindexed)
