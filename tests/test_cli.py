import json
import subprocess
import sys

from typer.testing import CliRunner

from v2r.cli import app

runner = CliRunner()


def test_help_lists_commands_without_heavy_imports():
    out = subprocess.run([sys.executable, "-m", "v2r", "--help"], capture_output=True, text=True, check=True).stdout
    assert "info" in out
    # --help must not import torch/pybullet (heavy imports live inside the commands)
    probe = "import sys, v2r.cli; print(any(m in sys.modules for m in ('torch', 'pybullet', 'cv2')))"
    assert subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout.strip() == "False"


def test_info_json_has_table_iv_keys():
    result = runner.invoke(app, ["info", "--preset", "paper", "--json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    assert report["shapes"]["image_encoder"] == [16, 196, 768]
    assert set(report["params"]) >= {"image_encoder", "prompt_resampler", "state_resampler", "state_prompt_encoder", "action_decoder", "action_head", "total"}


def test_info_table_and_unknown_preset():
    result = runner.invoke(app, ["info", "--preset", "tiny"])
    assert result.exit_code == 0 and "state_prompt_encoder" in result.output and "fewer" in result.output
    result = runner.invoke(app, ["info", "--preset", "huge"])
    assert result.exit_code == 2 and "unknown preset 'huge'" in result.output


def test_step_limits_below_one_are_refused(tmp_path):
    for command in (["rollout", "--prompt", "blank"], ["eval"]):
        result = runner.invoke(app, [*command, "--max-steps", "0", "--out", str(tmp_path / "out")])
        assert result.exit_code == 2 and "--max-steps" in result.output, result.output
    assert not (tmp_path / "out").exists()
