"""`v2r collect`: a browsable dataset, pairs, atomic resume without duplicates, clear errors."""

import json
import shutil

import pytest
from typer.testing import CliRunner

from v2r.cli import app
from v2r.collect import collect, plan_jobs
from v2r.data.episodes import load_dataset
from v2r.errors import UserError

ARGS = dict(suite="paper9", episodes=4, embodiment="both", seed=3, image_size=32)


def test_plan_is_deterministic_and_pairs_colocated():
    a, b = plan_jobs("all", 12, "both", 0), plan_jobs("all", 12, "both", 0)
    assert a == b and len({j.id for j in a}) == 12
    assert [j.source for j in a[:4]] == ["robot", "robot", "hindsight", "colocated"]
    assert a[3].scene_seed == a[0].scene_seed and a[3].colocated_with == a[0].id
    assert a[1].scene_seed != a[0].scene_seed and len({j.task for j in a[:4]}) == 1
    assert plan_jobs("all", 12, "both", 1)[0].seed != a[0].seed


def test_collect_resume_and_interrupt(tmp_path):
    out = tmp_path / "ds"
    seen = []

    def stop_after_two(rec, done, total):
        seen.append(rec["id"])
        if done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        collect(out, workers=1, progress=stop_after_two, **ARGS)
    ds = load_dataset(out)  # an interrupted collect leaves a valid dataset
    assert len(ds.records) == 2
    # a half-written episode (no episode.json) and a stale temporary directory are cleaned up on resume
    (out / "episodes" / ".tmp-junk-1").mkdir()
    ran = []
    collect(out, workers=1, progress=lambda r, d, t: ran.append(r["id"]), **ARGS)
    assert sorted(ran + seen) == sorted(j.id for j in plan_jobs(ARGS["suite"], 4, "both", 3))
    ds = load_dataset(out)
    ids = [r["id"] for r in ds.records]
    assert len(ids) == len(set(ids)) == 4
    index = json.loads((out / "index.json").read_text())
    assert index["image_size"] == 32 and index["control_hz"] == 5.0 and index["action_space"]["bins"] == 256
    assert index["scene_classes"][0] == "background" and "robot gripper" in index["scene_classes"]
    pairs = index["pairs"]["knock water bottle over"]
    assert len(pairs["robot"]) == 2 and len(pairs["hindsight"]) == 1 and len(pairs["colocated"]) == 1
    co = ds.by_id[pairs["colocated"][0][0]]
    assert co["scene_seed"] == ds.by_id[co["colocated_with"]]["scene_seed"]
    for r in ds.records:
        arrays = ds.arrays(r["id"])
        assert arrays["actions"].shape == (r["length"], 11) and arrays["proprio"].shape == (r["length"], 8)
        assert ds.classes(r["id"]).shape == (r["length"], 32, 32)
        assert int(arrays["actions"][-1, 0]) == 0
        assert ds.video_path(r["id"]).stat().st_size > 0
    # deleting an episode and rerunning rewrites exactly that one
    shutil.rmtree(out / "episodes" / ids[1])
    again = []
    collect(out, workers=1, progress=lambda r, d, t: again.append(r["id"]), **ARGS)
    assert again == [ids[1]] and len(load_dataset(out).records) == 4
    with pytest.raises(UserError, match="seed=3"):
        collect(out, **{**ARGS, "seed": 4})
    with pytest.raises(UserError, match="perturb=0.0"):  # perturbed episodes never mix with unperturbed ones
        collect(out, **{**ARGS, "perturb": 0.05})
    with pytest.raises(UserError, match="stop_when_done=False"):
        collect(out, **{**ARGS, "stop_when_done": True})
    with pytest.raises(UserError, match="retry=0.0"):
        collect(out, **{**ARGS, "retry": 0.3})
    with pytest.raises(UserError, match=r"--retry must be in \[0, 1\]"):
        collect(tmp_path / "other", **{**ARGS, "retry": 1.5})


def test_cli_reports_bad_suite_in_one_line(tmp_path):
    res = CliRunner().invoke(app, ["collect", "--out", str(tmp_path / "x"), "--suite", "paper10"])
    assert res.exit_code == 2
    assert "unknown suite" in res.output and "Traceback" not in res.output
