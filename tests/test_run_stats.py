import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "run_stats.py"


def make_run(folder: Path, rates: list[float], batch: int = 32, steps: int | None = None) -> Path:
    (folder / "checkpoints" / "last").mkdir(parents=True)
    train = {"batch_size": batch} if steps is None else {"batch_size": batch, "steps": steps}
    (folder / "checkpoints" / "last" / "config.json").write_text(json.dumps({"config": {"train": train}}))
    lines = [{"step": 10 * (i + 1), "split": "train", "samples_per_s": r} for i, r in enumerate(rates)]
    for step, ce in ((20, 1.5), (30, 1.25), (40, 1.0)):
        lines.append({"step": step, "split": "val", "loss_ce": ce, "motion_error/position_mm": 10 * ce, "accuracy/closedness": 0.5 + ce / 10})
    (folder / "metrics.jsonl").write_text("".join(json.dumps(line) + "\n" for line in sorted(lines, key=lambda r: r["step"])))
    return folder


def test_prints_the_median_rate_its_hours_and_the_chosen_validations(tmp_path):
    run = make_run(tmp_path / "run", [10.0, 20.0, 30.0, 40.0, 1000.0], batch=36_000)
    out = subprocess.run([sys.executable, str(SCRIPT), run, "--every", "20"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    # windows of 10 steps × 36,000 samples at 10, 20, 30, 40 and 1000 samples/s: 75,360 s = 20.9 h; the outlier moves
    # the percentiles, not the median
    assert lines[0] == "50 steps: median 30.0 samples/s (p10-p90 14.0-616.0), 20.9 h of training steps"
    assert lines[1:] == ["val@20: CE 1.500 pos 15.00 mm closedness accuracy 0.650",
                         "val@40: CE 1.000 pos 10.00 mm closedness accuracy 0.600"]  # 30 is not a multiple of 20


def test_an_unfinished_run_prints_the_hours_left_at_its_newest_rate(tmp_path):
    # 110 windows of 10 steps: the first ten at 1 sample/s fall outside the newest 100 (at 36 and 72 samples/s)
    run = make_run(tmp_path / "run", [1.0] * 10 + [36.0] * 50 + [72.0] * 50, batch=36, steps=2000)
    out = subprocess.run([sys.executable, str(SCRIPT), run], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    # 900 steps × 36 samples at the median 54 samples/s: 600 s
    assert out.stdout.splitlines()[1] == "900 of 2000 steps to go: 0.2 h at the newest 100 windows' median 54.0 samples/s"
    finished = make_run(tmp_path / "finished", [10.0, 20.0], steps=20)
    out = subprocess.run([sys.executable, str(SCRIPT), finished], capture_output=True, text=True)
    assert "to go" not in out.stdout


def test_a_bcz_run_prints_its_own_losses(tmp_path):
    run = make_run(tmp_path / "run", [10.0, 20.0])
    lines = [{"step": 10, "split": "train", "samples_per_s": 10.0},
             {"step": 20, "split": "val", "loss": 0.5, "loss_action": 0.375, "loss_gripper": 0.25, "action_accuracy": 0.2}]
    (run / "metrics.jsonl").write_text("".join(json.dumps(line) + "\n" for line in lines))
    out = subprocess.run([sys.executable, str(SCRIPT), run, "--every", "20"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines()[1:] == ["val@20: loss 0.500 action 0.375 gripper 0.250"]


def test_before_the_first_checkpoint_it_prints_the_rate_alone(tmp_path):
    run = make_run(tmp_path / "run", [10.0, 20.0, 30.0])
    (run / "checkpoints" / "last" / "config.json").unlink()
    out = subprocess.run([sys.executable, str(SCRIPT), run], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines()[0] == "30 steps: median 20.0 samples/s (p10-p90 12.0-28.0), no checkpoint yet to read the batch size from"


def test_a_folder_without_metrics_is_a_one_line_error(tmp_path):
    out = subprocess.run([sys.executable, str(SCRIPT), tmp_path], capture_output=True, text=True)
    assert out.returncode != 0 and out.stderr.strip().endswith("no such file; give the run directory that v2r train --out wrote")
