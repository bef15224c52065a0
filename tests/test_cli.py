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


def test_the_simulator_writes_nothing_when_imported():
    # pybullet's build-time banner would stand above every simulator command's output and one-line errors
    result = subprocess.run([sys.executable, "-c", "import v2r.sim.env"], capture_output=True, text=True, check=True)
    assert result.stdout == result.stderr == ""


def test_info_json_has_table_iv_keys():
    result = runner.invoke(app, ["info", "--preset", "paper", "--json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    assert report["shapes"]["image_encoder"] == [16, 196, 768]
    assert set(report["params"]) >= {"image_encoder", "prompt_resampler", "state_resampler", "state_prompt_encoder", "action_decoder", "action_head", "total"}


def test_info_lists_the_task_names_that_task_takes():
    from v2r.sim.tasks import get_task

    report = json.loads(runner.invoke(app, ["info", "--tasks", "--json"]).output)
    suites = {name: [t["task"] for t in tasks] for name, tasks in report["suites"].items()}
    assert {name: len(tasks) for name, tasks in suites.items()} == {"paper9": 9, "all": 31, "transfer": 30}
    assert set(suites["paper9"]) < set(suites["all"]) and all(get_task(t) for ts in suites.values() for t in ts)
    table = runner.invoke(app, ["info", "--tasks"])
    assert table.exit_code == 0 and "place apple into top drawer" in table.output and "@ wrist watch" in table.output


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


def test_rollout_and_eval_refuse_a_device_they_cannot_use(tmp_path):
    import torch

    cases = [(["--device", "tpu"], "choose cpu or cuda")]
    if not torch.cuda.is_available():
        cases.append((["--device", "cuda"], "no CUDA device is available here"))
    for args, message in cases:
        for command in (["rollout", "--prompt", "blank", "--out", str(tmp_path / "r")], ["eval", "--out", str(tmp_path / "e")]):
            result = CliRunner().invoke(app, [*command, *args])
            assert result.exit_code == 2 and message in result.output and "Traceback" not in result.output, result.output
    assert not (tmp_path / "r").exists() and not (tmp_path / "e").exists()


def test_eval_refuses_a_path_that_is_no_checkpoint_in_one_line(tmp_path):
    result = CliRunner().invoke(app, ["eval", "--checkpoint", str(tmp_path), "--out", str(tmp_path / "e")])
    assert result.exit_code == 2, result.output
    assert result.output.strip().splitlines() == [f"error: {tmp_path}: not a v2r checkpoint (needs model.safetensors and config.json)"]


def test_collect_refuses_bad_options_in_one_line_and_writes_nothing(tmp_path):
    for args, message in ((["--suite", "nope"], "error: unknown suite 'nope'"), (["--image-size", "4"], "error: --image-size")):
        result = CliRunner().invoke(app, ["collect", "--out", str(tmp_path / "d"), "--episodes", "2", *args])
        lines = result.output.strip().splitlines()
        assert result.exit_code == 2 and len(lines) == 1 and lines[0].startswith(message), result.output
    assert not (tmp_path / "d").exists()
