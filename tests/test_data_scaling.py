import subprocess
import sys
from pathlib import Path

from test_paired_success import report

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "data_scaling.py"


def run(*args: object) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *map(str, args)], capture_output=True, text=True)


def successes(wins: int, n: int = 20) -> list[bool]:
    return [i < wins for i in range(n)]


def test_gain_per_doubling_and_its_two_extrapolations(tmp_path):
    # 20%, 30% and 40% at 100, 200 and 400 episodes: 10 points per doubling, so 60% two doublings past 400.
    small = report(tmp_path / "small.json", "runs/small/last", successes(4))
    mid = report(tmp_path / "mid.json", "runs/mid/last", successes(6))
    large = report(tmp_path / "large.json", "runs/large/last", successes(8))
    png = tmp_path / "scaling.png"
    out = run("--point", "100:300", small, "--point", "200:600", mid, "--point", "400:1200", large,
              "--target", "0.6", "--png", png)
    assert out.returncode == 0, out.stderr
    assert "     100    300     4 of   20  20.0%   8.9%  small.json" in out.stdout
    # scenes 12 and 13 succeed only at 400 episodes: √2 / 20 = 7.1 points, too wide to bound the doublings above
    assert "200 → 400 episodes: 40.0% from 30.0%, +10.0 ± 7.1 points per doubling (paired SE)" in out.stdout
    assert "held constant: 2.0 more doublings, about 1,600 episodes and 4,800 steps (4× the largest point)" in out.stdout
    assert "held constant at ±2 SE of the last gain: 0.8 to any number of doublings" in out.stdout
    assert "shrinking: none, the last doubling gained at least as much as the one before" in out.stdout
    assert "levels off" not in out.stdout
    assert png.stat().st_size > 0
    out = run("--point", "100:300", small, "--point", "400:1200", large, "--target", "0.3")
    assert "none needed: the largest point is already at 40.0%" in out.stdout


def test_shrinking_gains_level_off_and_replicates_are_averaged(tmp_path):
    # 10% at 100 episodes; two replicates at 200 (25% and 35%: 30% on average); 40% at 400. Gains +20 then
    # +10 points per doubling, half as much each time: 40 + 10·(1/2 + 1/4 + …) = 50%, short of 60%.
    out = run("--point", "100:300", report(tmp_path / "a.json", "runs/a/last", successes(2)),
              "--point", "200:600", report(tmp_path / "b.json", "runs/b/last", successes(5)),
              "--point", "200:600", report(tmp_path / "b1.json", "runs/b1/last", successes(7)),
              "--point", "400:1200", report(tmp_path / "c.json", "runs/c/last", successes(8)))
    assert out.returncode == 0, out.stderr
    assert "100 → 200 episodes: 30.0% from 10.0%, +20.0 ± " in out.stdout
    assert "held constant: 2.0 more doublings" in out.stdout
    assert "shrinking by the last ratio (0.50× per doubling): levels off at 50.0%, never reaching 60%" in out.stdout


def test_refuses_points_on_other_scenes_at_one_size_or_replicates_of_other_steps(tmp_path):
    a = report(tmp_path / "a.json", "runs/a/last", successes(4))
    fewer = report(tmp_path / "fewer.json", "runs/b/last", successes(4, n=10))
    out = run("--point", "100:300", a, "--point", "200:600", fewer)
    assert out.returncode != 0 and "evaluate every point on the same ones" in out.stderr
    b = report(tmp_path / "b.json", "runs/b/last", successes(6))
    out = run("--point", "100:300", a, "--point", "100:300", b)
    assert out.returncode != 0 and "two or more data sizes" in out.stderr
    out = run("--point", "100:300", a, "--point", "100:600", b, "--point", "200:600", b)
    assert out.returncode != 0 and "replicates must share both" in out.stderr
    out = run("--point", "100", a)
    assert out.returncode != 0 and "EPISODES:STEPS[:MODEL]" in out.stderr
