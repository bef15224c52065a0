import json
import os
from pathlib import Path

import numpy as np
import pytest

from model_utils import MICRO
from v2r.actions import ActionSpace
from v2r.checkpoint import save_checkpoint
from v2r.data.episodes import write_episode
from v2r.files import atomic_file, write_json_atomic
from v2r.model.vid2robot import Vid2Robot


def test_atomic_file_replaces_only_a_whole_file(tmp_path):
    path = tmp_path / "sub" / "report.json"
    with atomic_file(path) as tmp:
        assert tmp.parent == path.parent and tmp.suffix == ".json" and tmp != path  # writers pick formats by suffix
        tmp.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_file(path) as tmp:
            tmp.write_text("half of the new")
            raise RuntimeError("the writer failed")
    assert path.read_text() == "old" and [p.name for p in path.parent.iterdir()] == ["report.json"]


def test_json_holds_numpy_values(tmp_path):
    write_json_atomic(tmp_path / "r.json", {"success": np.bool_(True), "steps": np.int64(3), "pos": np.zeros(2)})
    assert json.loads((tmp_path / "r.json").read_text()) == {"success": True, "steps": 3, "pos": [0.0, 0.0]}


@pytest.fixture
def disk_events(monkeypatch):
    """What reaches the disk, in order: ("fsync", path) and ("rename", source, destination)."""
    if not os.path.isdir("/proc/self/fd"):
        pytest.skip("needs /proc to name a file descriptor")
    events = []
    fsync, rename = os.fsync, os.rename

    def logged_fsync(fd):
        events.append(("fsync", os.readlink(f"/proc/self/fd/{fd}")))
        fsync(fd)

    def logged_rename(src, dst):
        events.append(("rename", str(src), str(dst)))
        rename(src, dst)

    monkeypatch.setattr(os, "fsync", logged_fsync)
    monkeypatch.setattr(os, "rename", logged_rename)
    return events


def _flushed_before_published(events, final: Path) -> None:
    """Every file under ``final`` was flushed (under its temporary directory) before that directory was renamed
    to ``final``, and the parent directory after."""
    publish = max(i for i, e in enumerate(events) if e[0] == "rename" and e[2] == str(final))
    tmp = Path(events[publish][1]).resolve()
    flushed = {Path(e[1]) for e in events[:publish] if e[0] == "fsync"}
    for f in final.rglob("*"):
        assert tmp / f.relative_to(final) in flushed, f"{f.name} was not flushed before the rename"
    assert ("fsync", str(final.parent.resolve())) in events[publish:]


def test_a_checkpoint_reaches_the_disk_before_it_is_published(tmp_path, disk_events):
    save_checkpoint(tmp_path / "ckpt", Vid2Robot(MICRO, ActionSpace()), MICRO, ActionSpace())
    _flushed_before_published(disk_events, tmp_path / "ckpt")


def test_an_episode_reaches_the_disk_before_it_is_published(tmp_path, disk_events):
    n = 3
    record = {"id": "robot-x-0", "task": "x", "verb": "x", "instruction": "x", "embodiment": "robot", "source": "robot",
              "seed": 1, "scene_seed": 1, "success": True, "length": n}
    write_episode(tmp_path, record, np.zeros((n, 8, 8, 3), np.uint8), np.zeros((n, 11), np.float32),
                  np.zeros((n, 9), np.float32), fps=5, classes=np.zeros((n, 8, 8), np.uint8))
    final = tmp_path / "episodes" / "robot-x-0"
    assert {f.name for f in final.iterdir()} == {"video.mp4", "data.npz", "classes.npz", "episode.json"}
    _flushed_before_published(disk_events, final)



def test_writers_that_pick_a_format_by_suffix_take_any_name(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from v2r.data.video import read_video, write_png, write_video
    from v2r.plots import save_figure

    save_figure(plt.figure(), tmp_path / "scaling")  # as `benchmarks/data_scaling.py --png scaling` names it
    write_png(tmp_path / "sheet", np.zeros((4, 4, 3), np.uint8))
    assert (tmp_path / "scaling").read_bytes()[:4] == (tmp_path / "sheet").read_bytes()[:4] == b"\x89PNG"
    write_video(tmp_path / "clip", np.zeros((3, 8, 8, 3), np.uint8), fps=5)
    assert read_video(tmp_path / "clip")[0].shape == (3, 8, 8, 3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip", "scaling", "sheet"]
