import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "failure_modes.py"


def record(success, progress, closest, other=False, task="pick green rice chip bag"):
    return {"checkpoint": "runs/a/last", "task": task, "success": success, "progress": progress,
            "first_held": "coke can" if other else None, "held_other_first": other, "closest_m": closest}


def run(*args):
    return subprocess.run([sys.executable, str(SCRIPT), *map(str, args)], capture_output=True, text=True)


def test_counts_failures_by_stage_and_how_far_the_misses_stopped(tmp_path):
    records = [record(True, 4, 0.01), record(False, 0, 0.05), record(False, 0, 0.12, other=True),
               record(False, 1, 0.02), record(False, 2, 0.01), record(False, 3, 0.01)]
    report = tmp_path / "r.json"
    report.write_text(json.dumps({"records": records}))
    out = run(report)
    assert out.returncode == 0, out.stderr
    row = next(line for line in out.stdout.splitlines() if line.startswith("pick green rice chip bag"))
    # 1 success, 2 never reached (5 and 12 cm: median 8.5), 1 reached but not grasped, 2 grasped and failed later
    assert row.split()[5:] == ["1", "2", "1", "2", "1", "8.5", "≤", "12.0"]
    assert "came within 6 / 10 / 20 cm of the object in 1 / 1 / 2" in out.stdout


def test_refuses_reports_without_the_grasp_fields(tmp_path):
    old = {k: v for k, v in record(True, 4, 0.01).items() if k not in ("closest_m", "first_held", "held_other_first")}
    report = tmp_path / "old.json"
    report.write_text(json.dumps({"records": [old]}))
    out = run(report)
    assert out.returncode != 0 and "rerun its v2r eval" in out.stderr
