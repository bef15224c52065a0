import errno
import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent / "data"))
from synthetic import make_dataset  # noqa: E402

from v2r.actions import ActionSpace  # noqa: E402
from v2r.config import PAPER, TrainConfig, get_preset  # noqa: E402
from v2r.errors import UserError  # noqa: E402
from v2r.train import TrainOptions, learning_rate, make_optimizer, native_bf16, resolve_precision, train, train_step  # noqa: E402

SMALL = get_preset("tiny").replace(
    model=dict(
        image_size=32, patch_size=8, conv_stem_layers=1, width=32, vit_depth=1, vit_heads=2, prompt_frames=4,
        state_frames=2, resampler_latents=4, resampler_depth=1, resampler_heads=2, fusion_depth=1, fusion_heads=2,
        decoder_depth=1, decoder_heads=2, align_dim=16, embed_dim=16, text_vocab=64, text_len=8, text_depth=1,
    ),
    train=dict(steps=6, batch_size=8, timesteps_per_pair=2, warmup_steps=2, log_every=2, val_every=3, checkpoint_every=100, val_batches=1),
)


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """These models are too small to gain from a second thread, and on a shared CPU two threads that wait for
    each other turn a 0.05 s step into a 1 s one."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("paired"), tasks=("open drawer", "pick can", "knock bottle"), robots_per_task=4)


def _opts(data, out, **kw):
    return TrainOptions(**{"data": data, "out": out, "config": SMALL, "cache_dir": data / "cache", **kw})


def _lines(out):
    return [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]


def test_learning_rate_warms_up_then_follows_a_cosine_to_the_final_rate():
    t = TrainConfig(steps=100, lr=1e-3, final_lr=1e-5, warmup_steps=10)
    lrs = [learning_rate(s, t) for s in range(100)]
    assert lrs[0] == pytest.approx(1e-4) and lrs[9] == pytest.approx(1e-3)
    assert all(a >= b for a, b in zip(lrs[9:], lrs[10:]))
    assert learning_rate(100, t) == pytest.approx(1e-5)
    assert learning_rate(55, t) == pytest.approx(1e-5 + (1e-3 - 1e-5) * 0.5 * (1 + math.cos(math.pi * 0.5)))


def test_resume_after_sigterm_repeats_the_uninterrupted_run(data, tmp_path):
    whole = train(_opts(data, tmp_path / "whole", seed=1))
    assert whole.status == "finished" and whole.step == 6

    def interrupt(step, _):
        if step == 3:
            os.kill(os.getpid(), signal.SIGTERM)

    part = train(_opts(data, tmp_path / "split", seed=1), on_step=interrupt)
    assert part.status == "interrupted" and part.step == 3
    assert (tmp_path / "split/checkpoints/last").resolve().name == "step_000003"
    with pytest.raises(UserError, match="trained with --seed 1, not 2"):
        train(_opts(data, tmp_path / "split", seed=2, resume=True))
    rest = train(_opts(data, tmp_path / "split", resume=True))  # the seed, like every option, is the checkpoint's
    assert rest.status == "finished" and rest.step == 6

    a, b = _lines(tmp_path / "whole"), _lines(tmp_path / "split")
    assert [(r["step"], r["split"]) for r in a] == [(r["step"], r["split"]) for r in b]
    for ra, rb in zip(a, b):
        for k in ("loss", "loss_ce", "loss_tcc", "loss_vvcl", "loss_vtcl", "action_accuracy"):
            assert ra[k] == pytest.approx(rb[k], rel=1e-5, abs=1e-6), (ra["step"], k)
    assert a[-1]["loss"] != a[0]["loss"]  # the run did train


def test_the_same_command_writes_the_same_weights_byte_for_byte(data, tmp_path):
    # The README's reproduction of the shipped checkpoints rests on this: the same data, options and seed give the
    # same bytes, whatever the run directory; another seed gives other weights.
    runs = [train(_opts(data, tmp_path / name, seed=seed)).checkpoint for name, seed in (("a", 0), ("b", 0), ("c", 1))]
    a, b, c = [(run / "model.safetensors").read_bytes() for run in runs]
    assert a == b
    assert a != c


def test_runs_are_never_overwritten_or_mixed(data, tmp_path):
    train(_opts(data, tmp_path, steps=1))
    with pytest.raises(UserError, match="--resume"):
        train(_opts(data, tmp_path, steps=2))
    with pytest.raises(UserError, match="another configuration"):
        train(_opts(data, tmp_path, steps=2, resume=True, config=SMALL.replace(train={"lr": 1e-2})))
    with pytest.raises(UserError, match="checkpoint of the 'tiny' preset, not 'paper'"):
        train(_opts(data, tmp_path, steps=2, resume=True, config=SMALL.replace(preset="paper")))


def test_a_full_disk_at_save_time_leaves_the_last_checkpoint_intact(data, tmp_path, monkeypatch):
    import safetensors.torch

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    def fill_disk(step, _):
        if step == 2:
            monkeypatch.setattr(safetensors.torch, "save_file", full)

    with pytest.raises(UserError, match="No space left"):
        train(_opts(data, tmp_path, checkpoint_every=1, steps=3), on_step=fill_disk)
    root = tmp_path / "checkpoints"
    assert sorted(p.name for p in root.iterdir()) == ["last", "step_000001"]
    assert (root / "last").resolve().name == "step_000001"
    monkeypatch.undo()
    assert train(_opts(data, tmp_path, checkpoint_every=1, steps=3, resume=True)).step == 3


def test_bad_inputs_are_user_errors(data, tmp_path):
    with pytest.raises(UserError, match="index.json"):
        train(_opts(tmp_path / "nothing", tmp_path / "run"))
    with pytest.raises(UserError, match="unknown source 'robt'"):
        train(_opts(data, tmp_path / "run", mixture="robt=1"))
    with pytest.raises(UserError, match="multiple"):
        train(_opts(data, tmp_path / "run", batch_size=7))
    with pytest.raises(UserError, match="--image-size 30 must be a multiple of --patch-size 8"):
        train(_opts(data, tmp_path / "run", image_size=30, patch_size=8))
    for name in ("log_every", "val_every", "checkpoint_every"):
        with pytest.raises(UserError, match=f"--{name.replace('_', '-')} must be ≥ 1"):
            train(_opts(data, tmp_path / "run", **{name: 0}))
    with pytest.raises(UserError, match="--hold-steps 4 has no effect"):
        train(_opts(data, tmp_path / "run", config=SMALL.replace(train={"final_step_fraction": 0.0}), extra_train={"final_hold_steps": 4}))
    assert not (tmp_path / "run").exists()


def test_resume_refuses_data_of_another_size_and_warns_of_another_precision(data, tmp_path):
    from rich.console import Console

    result = train(_opts(data, tmp_path, steps=1, precision="fp32"))
    trainer = result.checkpoint / "trainer.json"
    assert json.loads(trainer.read_text())["precision"] == "fp32"
    trainer.write_text(json.dumps({**json.loads(trainer.read_text()), "precision": "bf16"}))  # as if trained on an AMX machine
    console = Console(record=True, width=300)
    train(_opts(data, tmp_path, steps=2, precision="fp32", resume=True), console)
    assert "trained in bf16 until step 1 and continues in fp32" in console.export_text()
    config = result.checkpoint.parent / "step_000002" / "config.json"
    meta = json.loads(config.read_text())
    config.write_text(json.dumps({**meta, "data": {**meta["data"], "image_size": 7}}))
    with pytest.raises(UserError, match="image_size 7"):
        train(_opts(data, tmp_path, steps=3, resume=True))


def test_a_checkpoint_records_which_demonstrators_collected_its_data(data, tmp_path):
    import shutil

    from v2r.checkpoint import read_checkpoint_meta, training_experts_version

    root = shutil.copytree(data, tmp_path / "data", ignore=shutil.ignore_patterns("cache"))
    index = json.loads((root / "index.json").read_text())
    assert "experts_version" not in index  # as datasets collected before the field
    older = train(_opts(root, tmp_path / "older", steps=1)).checkpoint
    (root / "index.json").write_text(json.dumps({**index, "experts_version": 2}))
    newer = train(_opts(root, tmp_path / "newer", steps=1)).checkpoint
    assert [training_experts_version(read_checkpoint_meta(c)) for c in (older, newer)] == [1, 2]


def test_checkpoints_are_ordered_by_step_not_by_name(tmp_path):
    from v2r.train import step_checkpoints

    for step in (999_999, 1_000_000, 5):
        (tmp_path / "checkpoints" / f"step_{step:06d}").mkdir(parents=True)
    assert [p.name for p in step_checkpoints(tmp_path)] == ["step_000005", "step_999999", "step_1000000"]


@pytest.mark.parametrize("amx, avx512_bf16, native", [(True, False, True), (False, True, True), (False, False, False)])
def test_auto_precision_takes_bf16_only_where_the_cpu_has_it(monkeypatch, amx, avx512_bf16, native):
    from rich.console import Console

    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: amx, raising=False)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: avx512_bf16, raising=False)
    cpu = torch.device("cpu")
    assert native_bf16(cpu) is native
    assert resolve_precision("auto", cpu) == ("bf16" if native else "fp32")
    console = Console(record=True, width=200)
    assert resolve_precision("bf16", cpu, console) == "bf16" and resolve_precision("fp32", cpu, console) == "fp32"
    assert ("bf16 is emulated" in console.export_text()) is not native  # asked for explicitly: kept, with a warning
    with pytest.raises(UserError, match="choose auto, bf16 or fp32"):
        resolve_precision("fp16", cpu)


def test_training_runs_at_the_resolved_precision(data, tmp_path, monkeypatch):
    from rich.console import Console

    import v2r.train as train_module

    monkeypatch.setattr(train_module, "native_bf16", lambda device: False)
    seen = []
    real_step = train_module.train_step
    monkeypatch.setattr(train_module, "train_step", lambda *a, **kw: seen.append(kw["precision"]) or real_step(*a, **kw))
    console = Console(record=True, width=300)
    train(_opts(data, tmp_path / "run", steps=1), console=console)
    assert seen == ["fp32"] and ", fp32;" in console.export_text()


def test_frame_size_patch_size_state_frames_and_depths_override_the_preset():
    from v2r.train import requested_config

    m = requested_config(TrainOptions(data=Path("d"), out=Path("o"), image_size=96, patch_size=12, state_frames=6,
                                      fusion_depth=4, decoder_depth=3)).model
    assert (m.image_size, m.patch_size, m.tokens_per_frame, m.state_frames, m.fusion_depth, m.decoder_depth) == (96, 12, 64, 6, 4, 3)
    assert m.vit_depth == get_preset("tiny").model.vit_depth
    assert requested_config(TrainOptions(data=Path("d"), out=Path("o"))).model == get_preset("tiny").model
    with pytest.raises(UserError, match="conv stem's stride 4"):
        requested_config(TrainOptions(data=Path("d"), out=Path("o"), image_size=96, patch_size=6))
    with pytest.raises(UserError, match="--state-frames must be ≥ 1"):
        requested_config(TrainOptions(data=Path("d"), out=Path("o"), state_frames=0))
    with pytest.raises(UserError, match="--decoder-depth must be ≥ 1, got 0"):
        requested_config(TrainOptions(data=Path("d"), out=Path("o"), decoder_depth=0))
    assert requested_config(TrainOptions(data=Path("d"), out=Path("o"), terminate_weight=4.0)).losses.terminate_weight == 4.0
    with pytest.raises(UserError, match="--terminate-weight must be ≥ 0"):
        requested_config(TrainOptions(data=Path("d"), out=Path("o"), terminate_weight=-1.0))


def test_frames_larger_than_the_stored_ones_are_warned_about(data, tmp_path):
    from rich.console import Console

    console = Console(record=True, width=300)
    train(_opts(data, tmp_path / "run", image_size=64, steps=1), console)
    assert "stores 32 px frames; training at 64 px upsamples them" in console.export_text()
    console = Console(record=True, width=300)
    train(_opts(data, tmp_path / "same", steps=1), console)
    assert "upsamples" not in console.export_text()


def test_cli_error_is_one_line(tmp_path):
    from typer.testing import CliRunner

    from v2r.cli import app

    result = CliRunner().invoke(app, ["train", "--data", str(tmp_path / "missing"), "--out", str(tmp_path / "run")])
    assert result.exit_code == 2
    assert "not a v2r dataset" in result.output and "Traceback" not in result.output


def test_cli_passes_the_recipe_options_into_the_config(monkeypatch, tmp_path):
    from typer.testing import CliRunner

    import v2r.train
    from v2r.cli import app
    from v2r.train import requested_config

    seen = []
    monkeypatch.setattr(v2r.train, "train", lambda opts, console: seen.append(requested_config(opts)) or SimpleNamespace(status="finished"))
    args = ["train", "--data", str(tmp_path), "--out", str(tmp_path / "run"), "--state-frames", "8", "--hold-steps", "8",
            "--terminate-weight", "4", "--warmup-steps", "200"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    config = seen[0]
    assert (config.model.state_frames, config.train.final_hold_steps, config.losses.terminate_weight, config.train.warmup_steps) == (8, 8, 4.0, 200)
    result = CliRunner().invoke(app, args[:-6] + ["--hold-steps", "-1"])
    assert result.exit_code == 2 and "--hold-steps (final_hold_steps) must be ≥ 0" in result.output


def test_paper_preset_builds_and_takes_a_step_on_the_meta_device():
    from v2r.model.vid2robot import Vid2Robot

    m = PAPER.model
    with torch.device("meta"):
        model = Vid2Robot(PAPER, ActionSpace())
    optimizer = make_optimizer(model, PAPER.train)
    p, s = 2, 1
    batch = {
        "prompt": torch.zeros(p, m.prompt_frames, m.image_size, m.image_size, 3, dtype=torch.uint8),
        "robot_frames": torch.zeros(p * m.prompt_frames, m.image_size, m.image_size, 3, dtype=torch.uint8),
        "robot_video": torch.arange(p * m.prompt_frames).reshape(p, m.prompt_frames),
        "state": torch.zeros(p, s, m.state_frames, dtype=torch.long),
        "actions": torch.zeros(p, s, m.horizon, 11, dtype=torch.long),
        "action_mask": torch.ones(p, s, m.horizon, dtype=torch.bool),
        "text": torch.ones(p, m.text_len, dtype=torch.long),
        "text_mask": torch.ones(p, m.text_len, dtype=torch.bool),
    }
    metrics = train_step(model, optimizer, batch, lr=1e-4, grad_clip=1.0, device=torch.device("meta"), precision="bf16")
    assert metrics["loss"].shape == () and set(metrics) >= {"loss_ce", "loss_tcc", "loss_vvcl", "loss_vtcl"}
    assert optimizer.state  # AdamW made its moments: the step ran


def test_torchrun_with_two_processes_and_gloo(data, tmp_path):
    out = tmp_path / "ddp"
    cmd = [
        sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2", "-m", "v2r", "train",
        "--data", str(data), "--out", str(out), "--steps", "2", "--batch-size", "16", "--device", "cpu", "--log-every", "1",
    ]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = [r for r in _lines(out) if r["split"] == "train"]
    assert [r["step"] for r in lines] == [1, 2]  # rank 0 alone writes
    assert (out / "checkpoints/last/model.safetensors").is_file()


def test_init_vit_loads_pretrained_encoder_weights(data, tmp_path):
    from safetensors.torch import load_file, save_file

    from v2r.model.vit import image_encoder

    torch.manual_seed(123)
    vit = image_encoder(SMALL.model)
    weights = {k: v.contiguous() for k, v in vit.state_dict().items()}
    save_file(weights, str(tmp_path / "vit.safetensors"))
    result = train(_opts(data, tmp_path / "run", steps=1, lr=1e-9, init_vit=tmp_path / "vit.safetensors"))
    trained = load_file(str(result.checkpoint / "model.safetensors"))
    for k, v in weights.items():
        assert torch.allclose(trained[f"image_encoder.{k}"], v, atol=1e-6), k
    # the checkpoint says where φ started, and keeps saying so after a resume
    import hashlib

    digest = hashlib.sha256((tmp_path / "vit.safetensors").read_bytes()).hexdigest()
    assert json.loads((result.checkpoint / "config.json").read_text())["init_vit"]["sha256"] == digest
    resumed = train(_opts(data, tmp_path / "run", steps=2, lr=1e-9, resume=True))
    assert json.loads((resumed.checkpoint / "config.json").read_text())["init_vit"]["sha256"] == digest
    save_file({"pos_embed": torch.zeros(1, 3, 7)}, str(tmp_path / "bad.safetensors"))
    with pytest.raises(UserError, match="does not fit"):
        train(_opts(data, tmp_path / "run2", steps=1, init_vit=tmp_path / "bad.safetensors"))
    # other weights given on resume would be ignored, so they are refused
    save_file({k: v + 1 for k, v in weights.items()}, str(tmp_path / "other.safetensors"))
    with pytest.raises(UserError, match="resume without --init-vit"):
        train(_opts(data, tmp_path / "run", steps=3, lr=1e-9, resume=True, init_vit=tmp_path / "other.safetensors"))
    assert train(_opts(data, tmp_path / "run", steps=3, lr=1e-9, resume=True, init_vit=tmp_path / "vit.safetensors")).step == 3


def test_init_from_starts_a_new_run_from_a_trained_policy(data, tmp_path):
    import hashlib

    from rich.console import Console
    from safetensors.torch import load_file

    source = train(_opts(data, tmp_path / "source", steps=2)).checkpoint
    digest = hashlib.sha256((source / "model.safetensors").read_bytes()).hexdigest()
    console = Console(record=True, width=300)
    result = train(_opts(data, tmp_path / "warm", steps=1, lr=1e-9, init_from=source), console)
    # its weights, a fresh schedule from step 0 (the warmup's first rate), and a record of where it started
    start, warm = load_file(str(source / "model.safetensors")), load_file(str(result.checkpoint / "model.safetensors"))
    assert start.keys() == warm.keys() and all(torch.allclose(warm[k], v, atol=1e-6) for k, v in start.items())
    assert _lines(tmp_path / "warm")[0]["lr"] == pytest.approx(1e-9 / SMALL.train.warmup_steps)
    record = json.loads((result.checkpoint / "config.json").read_text())["init_from"]
    assert record["sha256"] == digest and record["step"] == 2 and record["path"] == str(source.resolve())
    assert "warning" not in console.export_text()  # the same dataset, seed and share split alike
    # a resume keeps the record, and refuses another starting point
    resumed = train(_opts(data, tmp_path / "warm", steps=2, lr=1e-9, resume=True, init_from=source))
    assert json.loads((resumed.checkpoint / "config.json").read_text())["init_from"]["sha256"] == digest
    with pytest.raises(UserError, match="resume without --init-from"):
        train(_opts(data, tmp_path / "warm", steps=3, lr=1e-9, resume=True, init_from=resumed.checkpoint))
    # the model is the checkpoint's; a different one asked for, another policy or a second start are refused
    with pytest.raises(UserError, match="model.state_frames"):
        train(_opts(data, tmp_path / "w2", steps=1, init_from=source, state_frames=3))
    with pytest.raises(UserError, match="not 'bcz'"):
        train(_opts(data, tmp_path / "w3", steps=1, init_from=source, policy="bcz"))
    with pytest.raises(UserError, match="give one of them"):
        train(_opts(data, tmp_path / "w4", steps=1, init_from=source, init_vit=tmp_path / "vit.safetensors"))
    with pytest.raises(UserError, match="no such checkpoint"):
        train(_opts(data, tmp_path / "w5", steps=1, init_from=tmp_path / "missing"))
    # on another dataset or seed its validation split may hold the checkpoint's training episodes, which is said
    other = make_dataset(tmp_path / "other", tasks=("open drawer", "pick can", "knock bottle"), robots_per_task=5)
    console = Console(record=True, width=300)
    train(TrainOptions(data=other, out=tmp_path / "w6", config=SMALL, cache_dir=other / "cache", steps=1, init_from=source), console)
    assert "trained on another dataset than" in console.export_text()
    console = Console(record=True, width=300)
    train(_opts(data, tmp_path / "w7", steps=1, init_from=source, seed=1), console)
    assert "trained with another split of" in console.export_text()


def test_validation_episodes_the_encoder_was_pretrained_on_are_counted(data, tmp_path):
    from rich.console import Console
    from safetensors.torch import save_file

    from v2r.data.episodes import load_dataset
    from v2r.model.vit import image_encoder

    seeds = [r["seed"] for r in load_dataset(data).records]  # as if pretrained on every episode, validation included
    weights = {k: v.contiguous() for k, v in image_encoder(SMALL.model).state_dict().items()}
    save_file(weights, str(tmp_path / "vit.safetensors"), metadata={"v2r": json.dumps({"train_episode_seeds": seeds})})
    console = Console(record=True, width=300)
    result = train(_opts(data, tmp_path / "run", steps=1, init_vit=tmp_path / "vit.safetensors"), console)
    seen = json.loads((result.checkpoint / "config.json").read_text())["init_vit"]["validation_episodes_seen"]
    assert seen > 0 and f"pretrained on {seen} of the {seen} validation episodes" in console.export_text()


def test_episodes_on_disk_that_the_index_does_not_list_are_warned_about(data, tmp_path):
    """What a collect killed by SIGKILL leaves: whole episodes that index.json does not list (yet)."""
    import shutil

    from rich.console import Console

    from v2r.data.episodes import load_dataset

    copy = tmp_path / "data"
    shutil.copytree(data, copy, ignore=shutil.ignore_patterns("cache"))
    assert load_dataset(copy).index_warning() is None
    first = load_dataset(copy).records[0]["id"]
    extra = copy / "episodes" / f"{first}-unlisted"
    shutil.copytree(copy / "episodes" / first, extra)
    shutil.copytree(copy / "episodes" / first, copy / "episodes" / ".tmp-half-written")  # a write in progress
    record = json.loads((extra / "episode.json").read_text())
    (extra / "episode.json").write_text(json.dumps({**record, "id": extra.name}))
    dataset = load_dataset(copy)
    assert dataset.unindexed == 1 and extra.name not in dataset.by_id
    console = Console(record=True, width=300)
    train(_opts(copy, tmp_path / "run", steps=1), console)
    assert "index.json does not list 1 of the whole episodes on disk" in console.export_text()


def test_a_dataset_with_evaluation_seeds_is_refused(data, tmp_path):
    import shutil

    from v2r.data.episodes import write_index
    from v2r.seeds import EVAL_SEED_BASE

    root = tmp_path / "ds"
    shutil.copytree(data, root, ignore=shutil.ignore_patterns("cache"))
    first = sorted((root / "episodes").iterdir())[0] / "episode.json"
    first.write_text(json.dumps(dict(json.loads(first.read_text()), scene_seed=EVAL_SEED_BASE + 7)))
    meta = {k: v for k, v in json.loads((root / "index.json").read_text()).items() if k not in ("format", "episodes", "pairs")}
    write_index(root, meta)
    with pytest.raises(UserError, match="evaluation seeds"):
        train(_opts(root, tmp_path / "run"))


def test_resume_takes_unspecified_options_from_the_checkpoint(data, tmp_path):
    train(_opts(data, tmp_path, steps=1, lr=2e-3, disable_losses=("tcc",)))
    # Resuming with only --resume (and more steps) keeps the run's learning rate and losses ...
    result = train(TrainOptions(data=data, out=tmp_path, steps=2, resume=True, cache_dir=data / "cache"))
    assert result.step == 2
    meta = json.loads((result.checkpoint / "config.json").read_text())
    assert meta["config"]["train"]["lr"] == 2e-3 and meta["config"]["losses"]["tcc"] is False
    # ... and an option that contradicts the checkpoint is refused.
    with pytest.raises(UserError, match="train.lr"):
        train(TrainOptions(data=data, out=tmp_path, steps=3, lr=1e-4, resume=True, cache_dir=data / "cache"))
    with pytest.raises(UserError, match="preset"):
        train(TrainOptions(data=data, out=tmp_path, steps=3, preset="paper", resume=True, cache_dir=data / "cache"))


def test_training_batches_oversample_the_terminate_step_with_hold_steps_and_validation_stays_uniform(data, tmp_path):
    from v2r.data.episodes import load_dataset
    from v2r.train import Dist, _data

    config = SMALL.replace(train={"final_step_fraction": 0.6, "final_hold_steps": 2, "val_fraction": 0.4})
    dataset = load_dataset(data)
    space = ActionSpace.from_dict(dataset.meta["action_space"])
    train_loader, val_loader, *_ = _data(_opts(data, tmp_path, config=config, seed=0), config, space, dataset, Dist())

    def terminate_share(loader):  # first target of each sample is the terminate action = its final step
        return torch.cat([loader.batch(s)["actions"][..., 0, 0].flatten() == 0 for s in range(20)]).float().mean().item()

    assert terminate_share(train_loader) > 0.55  # 0.6 + the uniform 1 in ~10 of the rest
    assert terminate_share(val_loader) < 0.25  # episodes of 6–14 steps, drawn uniformly

    def repeated_share(loader):  # states whose newest frame repeats: hold steps, and an episode's first step
        states = torch.cat([loader.batch(s)["state"].flatten(0, 1) for s in range(20)])
        return (states[:, -1] == states[:, -2]).float().mean().item()

    assert repeated_share(train_loader) > 0.35  # two in three of the 0.6 final draws are hold steps
    assert repeated_share(val_loader) < 0.15  # only first steps: 1 in 6–14
