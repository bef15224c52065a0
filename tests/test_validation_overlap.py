import re
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent / "data"))
from synthetic import make_dataset  # noqa: E402

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "validation_overlap.py"


def overlap(*args) -> list[tuple[int, int]]:
    out = subprocess.run([sys.executable, str(SCRIPT), *map(str, args)], capture_output=True, text=True, check=True).stdout
    return [(int(a), int(b)) for a, b in re.findall(r"(\d+) validation, (\d+) of them pretrained on", out)]


def test_counts_the_validation_episodes_of_another_split_that_pretraining_saw(tmp_path):
    data = make_dataset(tmp_path / "d", robots_per_task=8, hindsight_per_task=4)
    (n_val, same), = overlap("--pretrain-data", data, "--data", data)
    assert n_val > 0 and same == 0  # the same dataset and seed: the same split
    (_, other), = overlap("--pretrain-data", data, "--pretrain-seed", 1, "--data", data)
    assert 0 < other <= n_val  # another seed splits otherwise
    (_, prefix), = overlap("--pretrain-data", data, "--pretrain-seed", 1, "--pretrain-episodes", 12, "--data", data)
    assert prefix < other  # the first 12 episodes only: fewer of the validation episodes
