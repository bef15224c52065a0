"""`v2r rollout`: a checkpoint in PyBullet, a playable MP4 and a valid result.json; chained prompts."""

import json

import cv2
import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from model_utils import MICRO
from v2r.actions import ActionSpace, Mode
from v2r.checkpoint import save_checkpoint
from v2r.cli import app
from v2r.data.video import read_video, write_video
from v2r.model.vid2robot import Vid2Robot

runner = CliRunner()
TASK = "open middle drawer"


def constant_policy(mode: Mode) -> Vid2Robot:
    """A model whose every prediction is the same: all-zero head weights and a bias peaked at one bin per
    dimension — `mode` for the mode, the bin of zero motion for the arm."""
    torch.manual_seed(0)
    model = Vid2Robot(MICRO, ActionSpace()).eval()
    with torch.no_grad():
        model.action_head.weight.zero_()
        model.action_head.bias.fill_(-10.0)
        model.action_head.bias[int(mode) * 255 // 3] = 10.0
    return model


def make_prompt(tmp_path, name="prompt.mp4"):
    frames = np.random.default_rng(0).integers(0, 256, (12, 48, 48, 3), dtype=np.uint8)
    write_video(tmp_path / name, frames, fps=10)
    return tmp_path / name


def test_rollout_writes_a_playable_video_and_json(tmp_path):
    ckpt = tmp_path / "ckpt"
    save_checkpoint(ckpt, constant_policy(Mode.ARM), MICRO, ActionSpace(), extra={"data": {"image_size": 48, "control_hz": 5.0}})
    out = tmp_path / "out"
    result = runner.invoke(app, ["rollout", "--prompt", str(make_prompt(tmp_path)), "--checkpoint", str(ckpt), "--task", TASK, "--max-steps", "4", "--out", str(out)])
    assert result.exit_code == 0, result.output
    frames, fps = read_video(out / "rollout.mp4")
    assert len(frames) == 4 and fps == pytest.approx(5.0)
    sheet = cv2.imread(str(out / "frames.png"))
    assert sheet.shape[1] == 2 * (frames.shape[2] + 2) and sheet.shape[0] == 2 * (frames.shape[1] + 2)  # 4 frames, 2 columns
    summary = json.loads((out / "result.json").read_text())
    assert summary["steps"] == 4 and summary["terminated"] is False and summary["success"] is False
    assert summary["still_steps"] == 0  # every step of this policy moves 1.7 cm along each axis
    assert set(summary["milestones"]) and not any(summary["milestones"].values())
    assert summary["control_hz"] > 0


def test_chained_prompts_switch_on_terminate(tmp_path):
    ckpt = tmp_path / "ckpt"
    save_checkpoint(ckpt, constant_policy(Mode.TERMINATE), MICRO, ActionSpace(), extra={"data": {"image_size": 48, "control_hz": 5.0}})
    p1, p2 = make_prompt(tmp_path, "a.mp4"), make_prompt(tmp_path, "b.mp4")
    out = tmp_path / "out"
    result = runner.invoke(app, ["rollout", "--prompt", str(p1), "--prompt", str(p2), "--prompt", "blank", "--checkpoint", str(ckpt), "--max-steps", "10", "--out", str(out)])
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "result.json").read_text())
    assert summary["prompt_switches"] == [1, 2] and summary["steps"] == 3 and summary["terminated"] is True
    assert "success" not in summary  # no task given: nothing to judge


def test_rollout_bad_inputs(tmp_path):
    ckpt = tmp_path / "ckpt"
    save_checkpoint(ckpt, constant_policy(Mode.ARM), MICRO, ActionSpace())
    (tmp_path / "empty.mp4").write_bytes(b"")
    cases = [
        (["--prompt", str(tmp_path / "empty.mp4"), "--checkpoint", str(ckpt)], "empty (0 bytes)"),
        (["--prompt", "blank", "--checkpoint", str(tmp_path / "nope")], "no such checkpoint"),
        (["--prompt", "blank", "--checkpoint", str(ckpt), "--task", "fly to the moon"], "unknown task"),
    ]
    for args, message in cases:
        result = runner.invoke(app, ["rollout", *args, "--out", str(tmp_path / "o")])
        assert result.exit_code == 2 and message in result.output, result.output


class ScriptedPolicy:
    """A policy whose action at step t (from 1) is ``script(t)``, whatever it sees."""

    config = MICRO

    def __init__(self, script):
        self.script = script

    def start_episode(self, prompt):
        self.t = 0

    def act(self, episode, frame):
        self.t += 1
        return {"actions": torch.from_numpy(self.script(self.t)[None])}


def test_rollout_counts_the_steps_the_arm_stands_still():
    from v2r.actions import make_action
    from v2r.rollout import STILL_M, run_rollout
    from v2r.sim.env import Env

    def script(t):
        """Moves 1 cm, then creeps by less than STILL_M, alternating; terminates at step 6."""
        step = 0.01 if t % 2 else 0.5 * STILL_M
        return make_action(Mode.TERMINATE if t == 6 else Mode.ARM, (step, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)

    size = MICRO.model.image_size
    with Env(TASK, 0, size) as env:
        result = run_rollout(ScriptedPolicy(script), env, [np.zeros((2, size, size, 3), np.uint8)], max_steps=20, keep_frames=False)
    assert result.steps == 6 and result.terminated and result.still_steps == 2  # steps 2 and 4; 6 terminates


def test_terminate_after_holds_still_until_the_policy_says_it_again():
    from v2r.actions import make_action
    from v2r.errors import UserError
    from v2r.rollout import run_rollout
    from v2r.sim.env import Env

    def script(t):
        """Closes the gripper at step 2, says terminate alone at step 3, then again at steps 6 and 7."""
        return make_action(Mode.TERMINATE if t in (3, 6, 7) else Mode.ARM, (0.01, 0.0, 0.0), (0.0, 0.0, 0.0), float(t >= 2))

    size = MICRO.model.image_size
    prompt = [np.zeros((2, size, size, 3), np.uint8)]
    for terminate_after, steps in ((1, 3), (2, 7)):
        with Env(TASK, 0, size) as env:
            executed = []
            step = env.step
            env.step = lambda a: (executed.append(np.array(a)), step(a))
            result = run_rollout(ScriptedPolicy(script), env, prompt, max_steps=20, keep_frames=False, terminate_after=terminate_after)
        assert result.steps == steps and result.terminated and env.terminated
        assert [int(a[0]) for a in executed] == [Mode.ARM] * (steps - 1) + [Mode.TERMINATE]
    hold = executed[2]  # step 3's lone terminate: the arm stands still and the gripper stays closed
    assert np.allclose(hold[1:7], 0.0) and hold[7] == 1.0 and result.still_steps == 2  # steps 3 and 6
    with Env(TASK, 0, size) as env, pytest.raises(UserError, match="--terminate-after must be ≥ 1"):
        run_rollout(ScriptedPolicy(script), env, prompt, terminate_after=0)
