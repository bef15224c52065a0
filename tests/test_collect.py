"""`v2r collect`: a browsable dataset, pairs, atomic resume without duplicates, clear errors."""

import json
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import asdict
from pathlib import Path

import pytest
from typer.testing import CliRunner

import v2r.collect
import v2r.sim.experts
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
    ran, totals = [], []
    collect(out, workers=1, progress=lambda r, d, t: ran.append(r["id"]), on_start=totals.append, **ARGS)
    assert totals == [2]  # the episodes still to run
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
    # episodes of another version of the demonstrators (an index from before versions were recorded: version 1)
    # are never extended with this version's
    assert index["experts_version"] == v2r.sim.experts.VERSION >= 2
    for older in ({k: v for k, v in index.items() if k != "experts_version"}, {**index, "experts_version": 1}):
        (out / "index.json").write_text(json.dumps(older))
        with pytest.raises(UserError, match="holds episodes of version 1 of the scripted demonstrators"):
            collect(out, **ARGS)


def test_cli_reports_bad_suite_in_one_line(tmp_path):
    res = CliRunner().invoke(app, ["collect", "--out", str(tmp_path / "x"), "--suite", "paper10"])
    assert res.exit_code == 2
    assert "unknown suite" in res.output and "Traceback" not in res.output


def test_sigterm_leaves_an_index_of_every_episode_and_rerun_finishes(tmp_path):
    """A plain `kill` mid-collect rebuilds index.json from disk like Ctrl-C does (it used to keep the stale one)."""
    out, eps = tmp_path / "ds", tmp_path / "ds" / "episodes"
    cmd = [sys.executable, "-m", "v2r", "collect", "--out", str(out), "--suite", ARGS["suite"],
           "--episodes", str(ARGS["episodes"]), "--embodiment", ARGS["embodiment"], "--seed", str(ARGS["seed"]),
           "--image-size", str(ARGS["image_size"])]
    proc = subprocess.Popen(cmd, cwd=Path(__file__).resolve().parents[1], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 300
        # an episode directory appears whole (renamed into place), so the first one means episode 0 is done
        while not (eps.is_dir() and any(not d.name.startswith(".") for d in eps.iterdir())):
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() < deadline, "no episode written in time"
            time.sleep(0.02)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode not in (0, -signal.SIGTERM), err  # stopped by the handler, not killed by the signal
    assert "Traceback" not in err, err
    on_disk = sorted(d.name for d in eps.iterdir() if (d / "episode.json").is_file())
    assert 1 <= len(on_disk) < ARGS["episodes"]
    index = json.loads((out / "index.json").read_text())
    assert sorted(r["id"] for r in index["episodes"]) == on_disk
    assert sorted(r["id"] for r in load_dataset(out).records) == on_disk
    ran = []
    collect(out, workers=1, progress=lambda r, d, t: ran.append(r["id"]), **ARGS)
    planned = [j.id for j in plan_jobs(ARGS["suite"], ARGS["episodes"], ARGS["embodiment"], ARGS["seed"])]
    assert sorted(on_disk + ran) == sorted(planned)
    assert sorted(r["id"] for r in load_dataset(out).records) == sorted(planned)


def test_a_failure_record_cut_short_by_a_kill_is_skipped(tmp_path):
    """A worker killed mid-write leaves a hidden temporary file in failed/; it is neither read nor counted."""
    (tmp_path / "failed").mkdir()
    (tmp_path / "failed" / "robot-x-1.json").write_text(json.dumps({"task": "x", "embodiment": "robot"}))
    (tmp_path / "failed" / ".robot-x-2.json.tmp7-8.json").write_text("")
    assert v2r.collect.failed_records(tmp_path) == [{"task": "x", "embodiment": "robot"}]


def _report_signals(args) -> dict:
    """Stands in for the pool's episode runner: which signal handlers a collect worker runs with."""
    job = args[0]
    return {**asdict(job), "success": False, "length": 0, "seconds": 0.0,
            "sigint_ignored": signal.getsignal(signal.SIGINT) == signal.SIG_IGN,
            "sigterm_default": signal.getsignal(signal.SIGTERM) == signal.SIG_DFL}


def test_workers_ignore_ctrl_c_and_sigterm_handler_is_scoped(tmp_path, monkeypatch):
    """Ctrl-C reaches every process of the group: workers ignore it (the parent terminates them, quietly, so no
    per-worker KeyboardInterrupt traceback); only the parent turns SIGTERM into KeyboardInterrupt, and only while
    collect runs. A real Ctrl-C on a subprocess would race the worker start-up and the parent's terminate(), so
    this checks the handlers the pool's workers and the parent hold instead."""
    monkeypatch.setattr(v2r.collect, "_worker", _report_signals)  # looked up by name in the forked workers too
    before = signal.getsignal(signal.SIGTERM)
    recs, during = [], []

    def progress(rec, done, total):
        recs.append(rec)
        during.append(signal.getsignal(signal.SIGTERM))

    small = dict(suite="paper9", episodes=2, embodiment="robot", seed=0, image_size=16)
    collect(tmp_path / "pool", workers=2, progress=progress, **small)
    assert len(recs) == 2 and all(r["sigint_ignored"] and r["sigterm_default"] for r in recs), recs
    assert all(h not in (signal.SIG_DFL, signal.SIG_IGN, None, before) for h in during)
    assert signal.getsignal(signal.SIGTERM) == before  # restored
    errors = []  # outside the main thread no handler can be set: collect must still run
    t = threading.Thread(target=lambda: _collect_or_record(errors, tmp_path / "thread", small))
    t.start()
    t.join(timeout=60)
    assert not t.is_alive() and not errors, errors


def _collect_or_record(errors: list, out, kwargs) -> None:
    try:
        collect(out, workers=1, **kwargs)
    except BaseException as e:  # noqa: BLE001 - reported to the main thread
        errors.append(repr(e))
