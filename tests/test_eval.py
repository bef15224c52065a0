"""`v2r eval`: the protocol's bookkeeping (same scenes for every model, seeds disjoint from training) and
its tables, on checkpoints whose behaviour is known in advance."""

import json

import pytest
from typer.testing import CliRunner

from model_utils import MICRO
from test_rollout import constant_policy
from v2r.actions import ActionSpace, Mode
from v2r.checkpoint import save_checkpoint
from v2r.cli import app
from v2r.eval import plan_trials, summarize
from v2r.seeds import is_eval_seed
from v2r.sim.experts import VERSION

runner = CliRunner()
DATA = {"data": {"image_size": 48, "control_hz": 5.0, "experts_version": VERSION}}


def test_plan_shares_scenes_and_stays_out_of_training_seeds():
    plan = plan_trials("paper9", ["robot", "human"], 3, seed=0)
    assert len(plan) == 9 * 3 * 2
    by_cell = {}
    for t in plan:
        by_cell.setdefault((t.task, t.index), set()).add(t.scene_seed)
        assert is_eval_seed(t.scene_seed) and is_eval_seed(t.prompt_seed)
    assert all(len(s) == 1 for s in by_cell.values())  # robot and human prompts share the scene
    assert len({t.scene_seed for t in plan}) == 27
    assert plan_trials("paper9", ["robot"], 3, seed=0) != plan_trials("paper9", ["robot"], 3, seed=1)
    transfer = plan_trials("transfer", ["human"], 1, seed=0)
    assert all(" @ " in t.task and t.prompt_task in t.task for t in transfer)
    assert {t.source for t in plan_trials("no-prompt", ["robot"], 1, seed=0)} == {"blank"}


def test_plan_rejects_bad_arguments():
    from v2r.errors import UserError

    for kwargs, message in [
        (dict(suite="all", sources=["robot"]), "unknown evaluation suite"),
        (dict(suite="paper9", sources=["alien"]), "unknown prompt source"),
        (dict(suite="paper9", sources=["robot"], tasks=["pick apple"]), "not in suite paper9"),
        (dict(suite="paper9", sources=[]), "no prompt source"),
    ]:
        with pytest.raises(UserError, match=message):
            plan_trials(trials=1, seed=0, **kwargs)
    assert plan_trials("paper9", ["robot", "robot"], 1, seed=0) == plan_trials("paper9", ["robot"], 1, seed=0)


def test_each_checkpoint_gets_its_own_row_name(tmp_path, monkeypatch):
    from v2r.eval import model_labels

    monkeypatch.chdir(tmp_path / "..")
    paths = ["runs/x/checkpoints/step_000100", "runs/x/checkpoints/last", "a/vid2robot-tiny", "b/vid2robot-tiny", "runs/y/checkpoints/last", "."]
    labels = model_labels(paths, [{"policy": "vid2robot"}] * 5 + [{"policy": "bcz"}])
    assert len(set(labels.values())) == len(paths)
    assert labels["runs/y/checkpoints/last"] == "vid2robot (y)" and labels["runs/x/checkpoints/last"] == "vid2robot (runs/x/checkpoints/last)"
    assert labels["."] == f"bcz ({tmp_path.parent.name})"


def test_a_model_that_fails_to_load_in_a_worker_is_an_error_not_a_hang(tmp_path):
    import signal

    from v2r.errors import UserError
    from v2r.eval import run_evaluation

    save_checkpoint(tmp_path / "c", constant_policy(Mode.ARM), MICRO, ActionSpace(), extra=DATA)

    def hung(*_):
        raise TimeoutError("the evaluation pool hung")

    old = signal.signal(signal.SIGALRM, hung)
    signal.alarm(120)
    try:
        with pytest.raises(UserError, match="--precision 'fp16'"):
            run_evaluation([str(tmp_path / "c")], suite="paper9", sources=["robot"], trials=2, seed=0, tasks=["open middle drawer"],
                           workers=2, precision="fp16", max_steps=1)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def test_a_pool_whose_terminate_blocks_does_not_hold_up_the_error():
    # Pool.terminate once blocked for good in the test above, on a loaded machine: the wait on it is bounded
    import threading

    from v2r.eval import _terminate_pool

    class StuckPool:
        called = threading.Event()

        def terminate(self):
            self.called.set()
            threading.Event().wait()  # never returns, as the stuck task thread did

    pool = StuckPool()
    caller = threading.Thread(target=_terminate_pool, args=(pool, 0.2), daemon=True)
    caller.start()
    caller.join(5)
    assert pool.called.is_set() and not caller.is_alive()


def test_summarize_counts_by_verb_and_milestone():
    def rec(model, verb, success, progress, task, other=False):
        names = ["reached", "grasped", "lifted", "terminated"]
        return {"model": model, "source": "human", "verb": verb, "task": task, "success": success, "progress": progress,
                "milestones": {n: i < progress for i, n in enumerate(names)}, "steps": 10, "still_steps": 3 * (not success),
                "held_other_first": other}

    records = [rec("A", "pick", True, 4, "pick x"), rec("A", "pick", False, 2, "pick x"), rec("A", "open", False, 0, "open y", other=True)]
    t = summarize(records, "paper9")
    row = t["success"][0]
    assert row["pick"] == 0.5 and row["open"] == 0.0 and row["overall"] == pytest.approx(1 / 3) and row["trials"] == 3
    assert row["still"] == pytest.approx(6 / 30)  # still steps over all steps of the row
    pick = next(p for p in t["partial"] if p["task"] == "pick x")
    assert pick["1. reached"] == 1.0 and pick["2. grasped"] == 1.0 and pick["3. lifted"] == 0.5 and pick["4. terminated"] == 0.5
    assert pick["held another object first"] == 0.0
    assert next(p for p in t["partial"] if p["task"] == "open y")["held another object first"] == 1.0


def test_eval_fills_a_row_per_checkpoint(tmp_path):
    ckpts = []
    older = {"data": {k: v for k, v in DATA["data"].items() if k != "experts_version"}}  # a checkpoint from before the field
    for name, mode, extra in [("moves", Mode.ARM, DATA), ("quits", Mode.TERMINATE, older)]:
        save_checkpoint(tmp_path / name, constant_policy(mode), MICRO, ActionSpace(), extra=extra)
        ckpts += ["--checkpoint", str(tmp_path / name)]
    out = tmp_path / "eval"
    stale = out / "videos" / "vid2robot_moves" / "open_middle_drawer_robot_0_success"  # an earlier eval's
    stale.mkdir(parents=True)
    args = ["eval", *ckpts, "--suite", "paper9", "--task", "open middle drawer", "--task", "pick green rice chip bag",
            "--prompts", "robot,human", "--trials", "1", "--max-steps", "3", "--out", str(out)]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    report = json.loads((out / "eval_paper9.json").read_text())
    rows = {(r["model"], r["prompts"]) for r in report["tables"]["success"]}
    assert len(rows) == 4  # 2 models × 2 prompt sources
    records = report["records"]
    assert len(records) == 2 * 2 * 2
    scenes = {}
    for r in records:
        scenes.setdefault((r["task"], r["index"]), set()).add(r["scene_seed"])
        assert r["success"] is False  # neither constant policy can do a task
        assert r["steps"] == (3 if "moves" in r["checkpoint"] else 1)
    assert all(len(s) == 1 for s in scenes.values())
    assert (out / "eval_paper9.png").stat().st_size > 1000
    videos = list((out / "videos").rglob("rollout.mp4"))
    assert len(videos) == len(records) and not stale.exists()
    assert {v.parent.parent.name for v in videos} == {"vid2robot_moves", "vid2robot_quits"}
    assert "Table I layout" in result.output and "Partial success" in result.output
    assert report["protocol"]["experts_version"] == VERSION >= 2
    assert report["trained_on_experts"] == {"vid2robot (moves)": VERSION, "vid2robot (quits)": 1}
    words = " ".join(result.output.split())  # the console wraps the note at its width
    assert words.count("note:") == 1
    assert f"note: vid2robot (quits) learnt from version 1 of the scripted demonstrators, and these prompt videos are version {VERSION}'s" in words


def test_report_path_and_seed_are_checked_before_any_rollout(tmp_path):
    for args, message in ((["--json", str(tmp_path)], "the report is a file"), (["--json", str(tmp_path / "r.png")], "r.png"), (["--seed", "-1"], "--seed")):
        result = runner.invoke(app, ["eval", "--checkpoint", str(tmp_path / "none"), *args])
        assert result.exit_code == 2 and message in result.output, result.output


def test_an_interrupted_eval_keeps_its_finished_trials_and_runs_the_rest(tmp_path, monkeypatch):
    import v2r.eval as evaluation

    save_checkpoint(tmp_path / "c", constant_policy(Mode.ARM), MICRO, ActionSpace(), extra=DATA)
    ran = []
    run_trial = evaluation._run_trial
    monkeypatch.setattr(evaluation, "_run_trial", lambda job: ran.append(job[0].index) or run_trial(job))
    kw = dict(suite="paper9", sources=["robot"], trials=3, seed=0, tasks=["open middle drawer"], max_steps=2)
    log = tmp_path / ".eval.progress.jsonl"
    whole = evaluation.run_evaluation([str(tmp_path / "c")], progress_file=log, **kw)
    lines = log.read_text().splitlines()
    assert ran == [0, 1, 2] and len(lines) == 4  # the header, then a line per finished trial
    log.write_text("\n".join(lines[:2]) + "\n" + lines[2][: len(lines[2]) // 2])  # killed while writing trial 1
    ran.clear()
    resumed = evaluation.run_evaluation([str(tmp_path / "c")], progress_file=log, **kw)
    untimed = [[{k: v for k, v in r.items() if k != "policy_ms"} for r in report["records"]] for report in (whole, resumed)]
    assert ran == [1, 2] and untimed[0] == untimed[1] and resumed["tables"] == whole["tables"]
    lines = log.read_text().splitlines()  # rewritten without the torn line, so a second kill loses only its own trial
    assert len(lines) == 4 and all(json.loads(line) for line in lines)
    log.write_text("\n".join(lines[:3]) + "\n" + lines[3][:10])
    ran.clear()
    evaluation.run_evaluation([str(tmp_path / "c")], progress_file=log, **kw)
    assert ran == [2]
    ran.clear()
    evaluation.run_evaluation([str(tmp_path / "c")], progress_file=log, **kw)  # everything kept: nothing runs
    assert ran == []
    ran.clear()
    evaluation.run_evaluation([str(tmp_path / "c")], progress_file=log, **{**kw, "max_steps": 3})  # another evaluation
    assert ran == [0, 1, 2]
    monkeypatch.setattr(evaluation, "_code_digest", lambda: "0" * 64)  # the judge or the simulator was edited
    ran.clear()
    evaluation.run_evaluation([str(tmp_path / "c")], progress_file=log, **{**kw, "max_steps": 3})
    assert ran == [0, 1, 2]
    save_checkpoint(tmp_path / "c", constant_policy(Mode.TERMINATE), MICRO, ActionSpace(), extra=DATA)  # other weights, same path
    ran.clear()
    evaluation.run_evaluation([str(tmp_path / "c")], progress_file=log, **{**kw, "max_steps": 3})
    assert ran == [0, 1, 2]


def test_the_code_digest_changes_with_any_source_file(tmp_path):
    import shutil
    from pathlib import Path

    import v2r
    from v2r.eval import _code_digest

    copy = tmp_path / "v2r"
    shutil.copytree(Path(v2r.__file__).parent, copy, ignore=shutil.ignore_patterns("__pycache__"))
    before = _code_digest(copy)
    assert before == _code_digest(Path(v2r.__file__).parent)
    judge = copy / "sim" / "tasks.py"
    judge.write_text(judge.read_text().replace("NEAR_DIST", "NEAR_DIST ", 1))
    assert _code_digest(copy) != before


def test_eval_command_removes_its_progress_file_once_the_report_is_written(tmp_path):
    save_checkpoint(tmp_path / "c", constant_policy(Mode.ARM), MICRO, ActionSpace(), extra=DATA)
    out = tmp_path / "eval"
    result = runner.invoke(app, ["eval", "--checkpoint", str(tmp_path / "c"), "--task", "open middle drawer", "--prompts", "robot",
                                 "--trials", "1", "--max-steps", "2", "--out", str(out), "--no-videos"])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in out.iterdir()) == ["eval_paper9.json", "eval_paper9.png"]


def test_ctrl_c_in_eval_says_how_to_continue(tmp_path, monkeypatch):
    import v2r.eval as evaluation

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    save_checkpoint(tmp_path / "c", constant_policy(Mode.ARM), MICRO, ActionSpace(), extra=DATA)
    monkeypatch.setattr(evaluation, "run_evaluation", interrupted)
    result = runner.invoke(app, ["eval", "--checkpoint", str(tmp_path / "c"), "--out", str(tmp_path / "eval"), "--no-videos"])
    assert result.exit_code == 130 and "rerun the same command to continue" in result.output and "Traceback" not in result.output


def test_a_resumed_eval_keeps_the_kept_trials_videos_and_only_those(tmp_path):
    from v2r.eval import run_evaluation

    save_checkpoint(tmp_path / "c", constant_policy(Mode.ARM), MICRO, ActionSpace(), extra=DATA)
    kw = dict(suite="paper9", sources=["robot"], trials=2, seed=0, tasks=["open middle drawer"], max_steps=2,
              video_dir=str(tmp_path / "videos"), progress_file=tmp_path / ".p.jsonl")
    run_evaluation([str(tmp_path / "c")], **kw)
    folder = tmp_path / "videos" / "vid2robot_c"
    first, second = sorted(p.name for p in folder.iterdir())
    lines = (tmp_path / ".p.jsonl").read_text().splitlines()
    (tmp_path / ".p.jsonl").write_text("\n".join(lines[:2]) + "\n")  # killed during trial 1, after its video
    (folder / second.replace("failure", "success")).mkdir()  # as if trial 1 had come out otherwise before the kill
    run_evaluation([str(tmp_path / "c")], **kw)
    assert sorted(p.name for p in folder.iterdir()) == [first, second]
