import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "paired_success.py"


def report(path: Path, checkpoint: str, successes: list[bool], seed: int = 7, scene_offset: int = 0) -> Path:
    records = [
        {
            "checkpoint": checkpoint, "task": "close middle drawer", "source": "human", "index": i,
            "scene_seed": 1000 + i + scene_offset, "success": ok, "progress": 4 if ok else 1,
            "terminated": True, "steps": 30,
        }
        for i, ok in enumerate(successes)
    ]
    path.write_text(json.dumps({"protocol": {"seed": seed}, "records": records}))
    return path


def run(*args: object) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *map(str, args)], capture_output=True, text=True)


def test_pairs_scenes_and_counts_discordant(tmp_path):
    a = report(tmp_path / "a.json", "runs/a/last", [True, True, False, False, True])
    b = report(tmp_path / "b.json", "runs/b/last", [True, False, True, True, True, True])  # one scene more
    out = run("--a", a, "--b", b, "--per-task")
    assert out.returncode == 0, out.stderr
    # Five shared scenes: A 3, B 4; scenes 1, 2 and 3 differ, so the standard error is √3.
    assert "5 paired scenes: A 3, B 4, B − A +1, discordant 3, standard error 1.7: +0.6 standard errors" in out.stdout
    assert "left out of the pairing: 0 scenes only A has, 1 only B has" in out.stdout
    assert "A (runs/a/last): 5 rollouts, reached / grasped / released / success 5 / 3 / 3 / 3, terminated early 2" in out.stdout


def test_refuses_two_checkpoints_on_one_side_and_other_protocols(tmp_path):
    both = tmp_path / "both.json"
    rows = [json.loads(report(tmp_path / n, c, [True]).read_text())["records"][0] for n, c in (("x", "runs/x/last"), ("y", "runs/y/last"))]
    both.write_text(json.dumps({"protocol": {"seed": 7}, "records": rows}))
    out = run("--a", both, "--b", both, "--b-model", "runs/y")
    assert out.returncode != 0 and "appears twice" in out.stderr
    assert run("--a", both, "--a-model", "runs/x", "--b", both, "--b-model", "runs/y").returncode == 0

    other = report(tmp_path / "other.json", "runs/b/last", [True], scene_offset=5)
    out = run("--a", both, "--a-model", "runs/x", "--b", other)
    assert out.returncode != 0 and "not evaluated by the same protocol" in out.stderr
    elsewhere = report(tmp_path / "elsewhere.json", "runs/b/last", [True], seed=8)
    out = run("--a", both, "--a-model", "runs/x", "--b", elsewhere)
    assert out.returncode != 0 and "share no scene" in out.stderr


def test_a_recipe_over_several_training_runs_counts_their_spread(tmp_path):
    a = report(tmp_path / "a.json", "runs/a/last", [True] * 5 + [False] * 5)
    b1 = report(tmp_path / "b1.json", "runs/b1/last", [True] * 9 + [False])  # +4, 4 discordant
    b2 = report(tmp_path / "b2.json", "runs/b2/last", [True] * 5 + [False] * 5)  # +0, 0 discordant
    out = run("--a", a, "--b", b1, "--b", b2, "--per-task")
    assert out.returncode == 0, out.stderr
    assert "10 paired scenes: A 5, B1 9, B1 − A +4, discordant 4, standard error 2.0: +2.0 standard errors" in out.stdout
    assert "10 paired scenes: A 5, B2 5, B2 − A +0, discordant 0" in out.stdout
    # The runs' spread, sd(+4, +0) / √2 = 2.0, outweighs the rollouts', √4 / 2 = 1.0.
    assert "B over 2 training runs: mean B − A +2.0 (+4, +0), standard error 2.0 (the larger of the runs' spread 2.0 and the rollouts' 1.0): +1.0 standard errors" in out.stdout
    assert "close middle drawer" in out.stdout and "   5    9    5   10" in out.stdout
    b3 = report(tmp_path / "b3.json", "runs/b3/last", [True] * 9 + [False])
    out = run("--a", a, "--b", b1, "--b", b3)
    # Runs that agree exactly leave the rollouts' noise: √(4 + 4) / 2 = 1.4.
    assert "mean B − A +4.0 (+4, +4), standard error 1.4 (the larger of the runs' spread 0.0 and the rollouts' 1.4): +2.8 standard errors" in out.stdout
