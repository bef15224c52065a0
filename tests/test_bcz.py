"""The BC-Z baseline: shapes, FiLM conditioning, overfitting, checkpoints, and a row in `v2r eval`."""

import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from model_utils import MICRO, synthetic_batch
from v2r.actions import ActionSpace, Mode
from v2r.checkpoint import load_checkpoint, save_checkpoint
from v2r.cli import app
from v2r.config import PAPER, TINY
from v2r.model.bcz import BCZ

CONFIG = MICRO.replace(bcz=dict(base_width=8, embed_dim=16, head_hidden=(32, 32)))


def make_bcz(config=CONFIG):
    torch.manual_seed(0)
    return BCZ(config, ActionSpace())


def test_shapes_and_sizes():
    model = make_bcz()
    m = CONFIG.model
    task = model.encode_prompt(torch.zeros(2, m.prompt_frames, m.image_size, m.image_size, 3, dtype=torch.uint8))
    assert task.shape == (2, 16)
    raw = model.predict_raw(torch.zeros(2, m.image_size, m.image_size, 3, dtype=torch.uint8), task)
    assert raw.shape == (2, m.horizon, 7)
    loss, metrics = model(synthetic_batch(CONFIG))
    assert loss.shape == () and {"loss_action", "loss_language", "action_accuracy"} <= set(metrics)
    # the paper-size trunk is a real ResNet-18 (11.2M without its classifier, plus FiLM)
    with torch.device("meta"):
        paper = BCZ(PAPER, ActionSpace())
    trunk = sum(p.numel() for n, p in paper.trunk.named_parameters() if ".film." not in n)
    assert 11.0e6 < trunk < 11.4e6
    tiny = BCZ(TINY, ActionSpace())
    assert sum(p.numel() for p in tiny.parameters()) < 10e6


def test_film_makes_the_trunk_depend_on_the_prompt():
    model = make_bcz()
    m = CONFIG.model
    g = torch.Generator().manual_seed(3)
    frame = torch.randint(0, 256, (1, m.image_size, m.image_size, 3), generator=g, dtype=torch.uint8)
    prompts = torch.randint(0, 256, (2, m.prompt_frames, m.image_size, m.image_size, 3), generator=g, dtype=torch.uint8)
    with torch.no_grad():
        for block in model.trunk.blocks:  # FiLM starts as the identity; give it weights as training would
            if block.film is not None:
                torch.nn.init.normal_(block.film.proj.weight, std=0.5)
        tasks = model.encode_prompt(prompts)
        a = model.predict_raw(frame, tasks[:1])
        b = model.predict_raw(frame, tasks[1:])
        for block in model.trunk.blocks:
            if block.film is not None:
                block.film.proj.weight.zero_()
                block.film.proj.bias.zero_()
        c = model.predict_raw(frame, tasks[:1])
        d = model.predict_raw(frame, tasks[1:])
    assert not torch.allclose(a, b, atol=1e-4)  # another prompt, other features, other actions
    assert torch.equal(c, d)  # without FiLM the prompt cannot reach the trunk


def test_overfits_one_batch():
    model = make_bcz()
    batch = synthetic_batch(CONFIG, pairs=2, samples=2)
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    for i in range(200):
        loss, metrics = model(batch)
        if i == 0:
            first = metrics["loss_action"].item()
        opt.zero_grad()
        loss.backward()
        opt.step()
    # the arm's Huber loss can reach 0; the gripper's log-loss on soft targets cannot (its floor is their entropy)
    assert metrics["loss_arm"].item() < 0.1 * first
    assert metrics["loss_language"].item() < 0.1


def test_language_table_is_frozen_and_seed_independent():
    a, b = make_bcz(), None
    torch.manual_seed(123)
    b = BCZ(CONFIG, ActionSpace())
    assert torch.equal(a.language_table, b.language_table)
    assert "language_table" not in dict(a.named_parameters())


def test_never_terminates():
    model = make_bcz().eval()
    m = CONFIG.model
    episode = model.start_episode(torch.zeros(m.prompt_frames, m.image_size, m.image_size, 3, dtype=torch.uint8))
    out = model.act(episode, torch.zeros(m.image_size, m.image_size, 3, dtype=torch.uint8))
    assert out["actions"].shape == (m.horizon, 11) and torch.all(out["actions"][:, 0] == Mode.ARM)
    half_bin = torch.tensor(ActionSpace().bin_width[8:], dtype=torch.float32) / 2
    assert torch.all(out["actions"][:, 8:].abs() <= half_bin + 1e-6)  # the base stays still
    open_, closed = (float(ActionSpace().from_bins(np.full(11, b))[7]) for b in (0, 255))
    assert set(out["actions"][:, 7].tolist()) <= {open_, closed}  # the gripper is a switch, never half closed


def test_ensemble_executes_the_mean_of_the_chunks_covering_a_step(monkeypatch):
    model = make_bcz().eval()
    m = CONFIG.model
    horizon = m.horizon
    # three chunks whose outputs differ by step, so that each row of the mean is checkable by hand
    chunks = [torch.full((horizon, 7), 0.1 * (i + 1)) + torch.arange(horizon)[:, None] * 0.01 for i in range(3)]
    chunks[0][:, 6], chunks[1][:, 6], chunks[2][:, 6] = 2.0, -1.5, 1.0  # gripper logits: close, open, close
    calls = iter(chunks)
    monkeypatch.setattr(model, "predict_raw", lambda frames, task: next(calls)[None])
    frame = torch.zeros(m.image_size, m.image_size, 3, dtype=torch.uint8)
    prompt = torch.zeros(m.prompt_frames, m.image_size, m.image_size, 3, dtype=torch.uint8)
    episode = model.start_episode(prompt)
    out = [model.act(episode, frame)["actions"] for _ in range(3)]
    assert horizon == 2  # so the third step's mean is of the newest chunk's row 0 and the one before's row 1
    mean = (chunks[2][0] + chunks[1][1]) / 2
    assert torch.allclose(out[2][0], model.action_space.from_bins(model.action_space.to_bins(model._actions(mean))[0]))
    open_, closed = (float(ActionSpace().from_bins(np.full(11, b))[7]) for b in (0, 255))
    assert out[1][0, 7] == closed  # mean logit (−1.5 + 2.0) / 2 > 0: closed, though the newest chunk says open
    assert out[2][0, 7] == open_  # (1.0 − 1.5) / 2 < 0: open, though the newest chunk says close
    model.decoding = "expectation"  # any other decoding executes the newest chunk as it is
    calls = iter(chunks)
    episode = model.start_episode(prompt)
    newest = [model.act(episode, frame)["actions"] for _ in range(3)]
    assert newest[1][0, 7] == open_ and newest[2][0, 7] == closed
    assert torch.equal(newest[2], model.action_space.from_bins(model.action_space.to_bins(model._actions(chunks[2]))[0]))


def test_checkpoint_round_trip(tmp_path):
    model = make_bcz()
    save_checkpoint(tmp_path / "bcz", model, CONFIG, ActionSpace())
    loaded, config, _, meta = load_checkpoint(tmp_path / "bcz")
    assert isinstance(loaded, BCZ) and meta["policy"] == "bcz" and config == CONFIG
    for (k, a), (_, b) in zip(model.state_dict().items(), loaded.state_dict().items()):
        assert torch.equal(a, b), k


def test_eval_fills_a_bcz_row(tmp_path):
    from test_rollout import constant_policy

    save_checkpoint(tmp_path / "v2r", constant_policy(Mode.TERMINATE), MICRO, ActionSpace(), extra={"data": {"image_size": 48, "control_hz": 5.0}})
    save_checkpoint(tmp_path / "bcz", make_bcz(), CONFIG, ActionSpace(), extra={"data": {"image_size": 48, "control_hz": 5.0}})
    out = tmp_path / "eval"
    result = CliRunner().invoke(app, ["eval", "--checkpoint", str(tmp_path / "v2r"), "--checkpoint", str(tmp_path / "bcz"), "--task", "open middle drawer",
                                      "--prompts", "human", "--trials", "1", "--max-steps", "3", "--out", str(out), "--no-videos"])
    assert result.exit_code == 0, result.output
    report = json.loads((out / "eval_paper9.json").read_text())
    models = [r["model"] for r in report["tables"]["success"]]
    assert models == ["vid2robot (v2r)", "bcz (bcz)"]
    bcz = next(r for r in report["records"] if r["model"] == "bcz (bcz)")
    assert bcz["steps"] == 3 and bcz["terminated"] is False  # ran to the step limit, then judged
    # it cannot terminate, so its last milestone does not apply (the paper's Fig. 7 leaves BC-Z's out)
    assert bcz["milestones"]["terminated"] is None and bcz["progress"] == sum(bool(v) for v in bcz["milestones"].values())
    (row,) = [r for r in report["tables"]["partial"] if r["model"] == "bcz (bcz)"]
    assert row["4. terminated"] is None and row["1. reached"] is not None
    assert "NaN" not in (out / "eval_paper9.json").read_text()


def test_v2r_train_takes_policy_bcz(tmp_path):
    import sys
    from pathlib import Path

    from rich.console import Console

    sys.path.insert(0, str(Path(__file__).parent / "data"))
    from synthetic import make_dataset

    from v2r.train import TrainOptions, train

    data = make_dataset(tmp_path / "data", tasks=("open middle drawer", "pick coke can"), robots_per_task=3, hindsight_per_task=1, colocated_per_task=1)
    config = CONFIG.replace(train=dict(batch_size=4, timesteps_per_pair=2, warmup_steps=1, log_every=1, val_every=1000, checkpoint_every=1000))
    console = Console(record=True, width=200)
    result = train(TrainOptions(data=data, out=tmp_path / "run", config=config, policy="bcz", steps=2, seed=0), console)
    assert "losses action, language\n" in console.export_text()  # not Vid2Robot's ce, tcc, vvcl, vtcl
    model, _, _, meta = load_checkpoint(tmp_path / "run" / "checkpoints" / "last")
    assert result.status == "finished" and isinstance(model, BCZ) and meta["policy"] == "bcz"
    # --resume alone goes on training the run's own policy; naming another one is refused
    from v2r.errors import UserError

    resumed = train(TrainOptions(data=data, out=tmp_path / "run", config=config, steps=3, resume=True, seed=0), Console(quiet=True))
    assert resumed.step == 3 and json.loads((resumed.checkpoint / "config.json").read_text())["policy"] == "bcz"
    with pytest.raises(UserError, match="'bcz' policy, not 'vid2robot'"):
        train(TrainOptions(data=data, out=tmp_path / "run", config=config, policy="vid2robot", steps=4, resume=True, seed=0), Console(quiet=True))
    # Vid2Robot's loss switches that mean nothing to BC-Z are refused, and nothing is written
    for moot, asked in (("--no-tcc", {"disable_losses": ("tcc",)}), ("--no-vvcl", {"disable_losses": ("vvcl", "vtcl")}),
                        ("--terminate-weight", {"terminate_weight": 2.0})):
        with pytest.raises(UserError, match=f"^{moot}: BC-Z has no such loss"):
            train(TrainOptions(data=data, out=tmp_path / "moot", config=config, policy="bcz", steps=2, seed=0, **asked), Console(quiet=True))
    assert not (tmp_path / "moot").exists()


def test_bcz_trains_with_its_published_schedule_unless_told_otherwise():
    from pathlib import Path

    from v2r.train import TrainOptions, learning_rate, requested_config

    def train_config(**kw):
        return requested_config(TrainOptions(data=Path("d"), out=Path("o"), preset="tiny", **kw)).train

    own = train_config(policy="bcz", batch_size=32)
    assert (own.lr, own.warmup_steps, own.weight_decay) == (2.5e-4, 0, 0.0)  # tensor2robot's BC-Z config: Adam, 2.5e-4
    assert learning_rate(0, own) == learning_rate(own.steps // 2, own) == learning_rate(own.steps - 1, own) == 2.5e-4
    assert abs(train_config(policy="bcz", batch_size=128).lr - 5e-4) < 1e-12  # √(128/32) × 2.5e-4
    told = train_config(policy="bcz", batch_size=32, lr=1e-3, extra_train={"warmup_steps": 7})
    assert (told.lr, told.final_lr, told.warmup_steps) == (1e-3, 1e-3, 7)
    assert train_config(policy="vid2robot").lr == TINY.train.lr  # Vid2Robot keeps the preset's
    # Only Vid2Robot has a terminate action whose final step is worth oversampling
    assert own.final_step_fraction == 0.0 and train_config(policy="vid2robot").final_step_fraction == TINY.train.final_step_fraction > 0
