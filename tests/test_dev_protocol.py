import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "dev_protocol.py"
SEEDS = [(7, "_human")] + [(seed, "") for seed in range(8, 17)]


def write_reports(folder: Path, prefix: str, checkpoint: str, decoding: str = "ensemble") -> list[Path]:
    """One report per seed of the protocol, each with two rollouts of which the first succeeds."""
    paths = []
    for seed, suffix in SEEDS:
        records = [{"checkpoint": checkpoint, "task": "close middle drawer", "source": "human", "index": i,
                    "scene_seed": 100 * seed + i, "success": i == 0, "progress": 4 if i == 0 else 1, "terminated": True}
                   for i in range(2)]
        path = folder / f"{prefix}_seed{seed}{suffix}.json"
        path.write_text(json.dumps({"protocol": {"seed": seed, "decoding": decoding}, "records": records}))
        paths.append(path)
    return paths


def run(tmp_path: Path, *args: object) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *map(str, args), "--reports", tmp_path, "--out", tmp_path / "out"],
                          capture_output=True, text=True)


def test_resume_keeps_the_reports_of_the_same_checkpoint_and_prints_their_milestones(tmp_path):
    write_reports(tmp_path, "cand", "runs/c/last")
    out = run(tmp_path, "runs/c/last", "cand", "--resume")
    assert out.returncode == 0, out.stderr
    assert out.stdout.count("kept") == 10 and "$ " not in out.stdout  # nothing evaluated again
    assert "cand (runs/c/last): 20 rollouts, reached / grasped / released / success 20 / 10 / 10 / 10, terminated early 10" in out.stdout


def test_existing_reports_stop_it_unless_they_are_this_checkpoints_and_resume_is_asked(tmp_path):
    paths = write_reports(tmp_path, "cand", "runs/c/last")
    before = [p.read_bytes() for p in paths]
    out = run(tmp_path, "runs/c/last", "cand")
    assert out.returncode != 0 and "10 reports named cand_seed* exist" in out.stderr and "--resume" in out.stderr
    out = run(tmp_path, "runs/other/last", "cand", "--resume")
    assert out.returncode != 0 and "another checkpoint's or decoding's report" in out.stderr
    out = run(tmp_path, "runs/c/last", "cand", "--resume", "--decoding", "expectation")
    assert out.returncode != 0 and "another checkpoint's or decoding's report" in out.stderr
    assert [p.read_bytes() for p in paths] == before  # nothing overwritten


def test_runs_v2r_eval_on_the_first_missing_seed_and_stops_at_its_error(tmp_path):
    paths = write_reports(tmp_path, "cand", str(tmp_path / "missing"))
    paths[3].unlink()  # seed 10's report is missing: the others are kept, seed 10 is evaluated
    out = run(tmp_path, tmp_path / "missing", "cand", "--resume")
    assert out.returncode != 0
    assert "--suite paper9 --prompts robot,human --trials 3 --workers 2 --seed 10 --decoding ensemble" in out.stdout
    assert "no such checkpoint directory" in out.stderr  # v2r eval's own message: its options were taken
    assert "seed 10: v2r eval failed" in out.stderr
    assert not paths[3].exists()
