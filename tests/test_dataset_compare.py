import re
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent / "data"))
from synthetic import make_dataset  # noqa: E402

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "dataset_compare.py"


def compare(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *map(str, args)], capture_output=True, text=True)


def summary(out: str) -> tuple[int, int]:
    m = re.search(r"(\d+) comparisons: (\d+) beyond 2 standard errors", out)
    assert m, out
    return int(m[1]), int(m[2])


def test_finds_a_difference_in_episode_length_and_none_between_a_set_and_itself(tmp_path):
    short = make_dataset(tmp_path / "short", robots_per_task=6, hindsight_per_task=3, lengths=(6, 9))
    long = make_dataset(tmp_path / "long", robots_per_task=6, hindsight_per_task=3, lengths=(12, 16), seed=1)
    out = compare("--a", short, "--b", short)
    assert out.returncode == 0, out.stderr
    assert summary(out.stdout)[1] == 0
    out = compare("--a", short, "--b", long)
    assert out.returncode == 0, out.stderr
    rows = [line for line in out.stdout.splitlines() if " robot " in line]
    assert rows and all(float(re.findall(r"[+-]\d+\.\d", row)[0]) < -3 for row in rows)  # length, A shorter than B


def test_takes_episode_ranges_of_one_dataset(tmp_path):
    data = make_dataset(tmp_path / "d", robots_per_task=6, hindsight_per_task=3)
    out = compare("--a", data, "--a-episodes", "0:14", "--b", data, "--b-episodes", "14:")
    assert out.returncode == 0, out.stderr
    assert re.search(r"A: (\d+) episodes, B: (\d+)", out.stdout).groups() == ("14", "30")
    assert " only in " in out.stdout  # the first 14 episodes hold the first task and half of the second
    bad = compare("--a", data, "--a-episodes", "x:y", "--b", data)
    assert bad.returncode != 0 and "give LO:HI" in bad.stderr
