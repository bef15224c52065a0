"""``v2r pretrain``: the patch-class targets, learning from them, and handing the encoder to ``v2r train``."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from tests.data.synthetic import make_dataset, make_segmented_dataset
from v2r.config import get_preset
from v2r.errors import UserError
from v2r.model.vit import image_encoder, load_vit_weights
from v2r.pretrain import PretrainOptions, patch_class_shares, pretrain


def _reference_shares(classes: np.ndarray, grid: int, n: int) -> np.ndarray:
    t, h, w = classes.shape
    out = np.zeros((t, grid * grid, n))
    ph, pw = h // grid, w // grid
    for i in range(t):
        for gy in range(grid):
            for gx in range(grid):
                block = classes[i, gy * ph:(gy + 1) * ph, gx * pw:(gx + 1) * pw]
                out[i, gy * grid + gx] = np.bincount(block.ravel(), minlength=n) / block.size
    return out


def test_patch_class_shares_match_a_pixel_count():
    rng = np.random.default_rng(0)
    classes = rng.integers(0, 5, (3, 16, 16)).astype(np.uint8)
    np.testing.assert_allclose(patch_class_shares(classes, 4, 5), _reference_shares(classes, 4, 5), atol=1e-6)
    # a size the grid does not divide is first resized (nearest) to the next multiple: shares still sum to 1
    odd = patch_class_shares(rng.integers(0, 5, (2, 18, 18)).astype(np.uint8), 4, 5)
    assert odd.shape == (2, 16, 5)
    np.testing.assert_allclose(odd.sum(-1), 1.0, atol=1e-6)


def test_pretraining_learns_what_patches_show_and_train_loads_it(tmp_path):
    data = make_segmented_dataset(tmp_path / "data", episodes=10)
    before = pretrain(PretrainOptions(data=data, out=tmp_path / "untrained.safetensors", steps=1, batch_size=8, lr=1e-9, val_every=1))
    after = pretrain(PretrainOptions(data=data, out=tmp_path / "vit.safetensors", steps=80, batch_size=32, lr=2e-3, warmup_steps=10, val_every=80))
    assert after["val_object_patches"] > 0
    assert after["val_object_patch_accuracy"] > 0.8 > before["val_object_patch_accuracy"] + 0.3
    assert after["val_class_ce"] < 0.6 * before["val_class_ce"]
    # what v2r train --init-vit does with the file: every encoder weight, nothing else, in the policy's encoder
    weights = load_file(str(tmp_path / "vit.safetensors"))
    vit = image_encoder(get_preset("tiny").model)
    assert set(weights) == set(vit.state_dict())
    load_vit_weights(vit, tmp_path / "vit.safetensors")
    for k, v in vit.state_dict().items():
        torch.testing.assert_close(v, weights[k])


def test_pretrain_refuses_a_dataset_without_classes_and_a_wrong_file_name(tmp_path):
    data = make_dataset(tmp_path / "data")
    with pytest.raises(UserError, match="no per-pixel classes"):
        pretrain(PretrainOptions(data=data, out=tmp_path / "vit.safetensors", steps=1))
    with pytest.raises(UserError, match=".safetensors"):
        pretrain(PretrainOptions(data=data, out=tmp_path / "vit.pt", steps=1))


def test_an_interrupted_pretrain_resumes_to_the_same_weights(tmp_path):
    from v2r.pretrain import resume_path

    data = make_segmented_dataset(tmp_path / "data", episodes=4, length=4)
    opts = dict(data=data, steps=4, batch_size=4, val_every=2)
    pretrain(PretrainOptions(out=tmp_path / "whole.safetensors", **opts))

    def stop_at_3(step):
        if step == 3:
            raise KeyboardInterrupt

    out = tmp_path / "cut.safetensors"
    with pytest.raises(KeyboardInterrupt):
        pretrain(PretrainOptions(out=out, **opts), on_step=stop_at_3)
    assert not out.exists() and resume_path(out).exists()
    with pytest.raises(UserError, match="other options"):
        pretrain(PretrainOptions(out=out, **{**opts, "lr": 1e-4}))
    pretrain(PretrainOptions(out=out, **opts))
    assert not resume_path(out).exists()
    whole, cut = load_file(str(tmp_path / "whole.safetensors")), load_file(str(out))
    for k in whole:
        torch.testing.assert_close(cut[k], whole[k], rtol=0, atol=0)
    with pytest.raises(UserError, match="exists"):
        pretrain(PretrainOptions(out=out, **opts))


def test_cli_reports_a_dataset_without_classes_in_one_line(tmp_path):
    from typer.testing import CliRunner

    from v2r.cli import app

    data = make_dataset(tmp_path / "data")
    result = CliRunner().invoke(app, ["pretrain", "--data", str(data), "--out", str(tmp_path / "vit.safetensors")])
    assert result.exit_code == 2 and "no per-pixel classes" in result.output and "Traceback" not in result.output
    assert not (tmp_path / "vit.safetensors").exists()


def _stop_at(n):
    def on_step(step):
        if step == n:
            raise KeyboardInterrupt
    return on_step


def _metadata(path) -> dict:
    import json

    from safetensors import safe_open

    with safe_open(str(path), "pt") as f:
        return json.loads(f.metadata()["v2r"])


def test_pretrain_makes_the_out_directory_before_its_first_resume_state(tmp_path):
    from v2r.pretrain import resume_path

    data = make_segmented_dataset(tmp_path / "data", episodes=4, length=4)
    out = tmp_path / "new" / "dir" / "vit.safetensors"
    with pytest.raises(KeyboardInterrupt):  # the state is saved at step 1, before the run would end
        pretrain(PretrainOptions(data=data, out=out, steps=3, batch_size=4, val_every=1), on_step=_stop_at(1))
    assert resume_path(out).exists() and not out.exists()


def test_a_resume_compares_precision_as_given_not_as_resolved(tmp_path, monkeypatch):
    import v2r.train

    data = make_segmented_dataset(tmp_path / "data", episodes=4, length=4)
    opts = dict(data=data, out=tmp_path / "vit.safetensors", steps=2, batch_size=4, val_every=1)
    monkeypatch.setattr(v2r.train, "native_bf16", lambda device: False)  # auto → fp32 here
    with pytest.raises(KeyboardInterrupt):
        pretrain(PretrainOptions(**opts), on_step=_stop_at(1))
    # an explicit value that is not the one given names both
    with pytest.raises(UserError, match="precision: 'auto' there, 'bf16' now"):
        pretrain(PretrainOptions(**opts, precision="bf16"))
    monkeypatch.setattr(v2r.train, "native_bf16", lambda device: True)  # the same command where auto → bf16
    pretrain(PretrainOptions(**opts))
    assert _metadata(opts["out"])["options"]["precision"] == "bf16"  # the encoder records what it trained at


def test_a_resume_refuses_a_changed_dataset_at_the_same_path(tmp_path):
    data = make_segmented_dataset(tmp_path / "data", episodes=4, length=4)
    opts = dict(data=data, out=tmp_path / "vit.safetensors", steps=3, batch_size=4, val_every=1)
    with pytest.raises(KeyboardInterrupt):
        pretrain(PretrainOptions(**opts), on_step=_stop_at(1))
    make_segmented_dataset(data, episodes=5, length=4)  # one more episode, same --data
    with pytest.raises(UserError, match="another dataset") as e:
        pretrain(PretrainOptions(**opts))
    assert "\n" not in str(e.value)


def test_pretrain_refuses_bad_sizes_before_reading_the_dataset(tmp_path):
    missing = tmp_path / "no-dataset"  # loading it would fail with another message
    for sizes in ({"image_size": 100, "patch_size": 8}, {"patch_size": 0}, {"image_size": 0}, {"patch_size": 6}):
        with pytest.raises(UserError, match="multiple of --patch-size") as e:
            pretrain(PretrainOptions(data=missing, out=tmp_path / "vit.safetensors", steps=1, **sizes))
        assert "\n" not in str(e.value)


def test_pretrain_refuses_an_empty_training_split_in_one_line(tmp_path):
    (tmp_path / "data").mkdir()
    data = make_segmented_dataset(tmp_path / "data", episodes=0)
    out = tmp_path / "new" / "vit.safetensors"
    with pytest.raises(UserError, match="no episodes to pretrain on") as e:
        pretrain(PretrainOptions(data=data, out=out, steps=1))
    assert "\n" not in str(e.value) and not out.parent.exists()


def test_the_encoder_records_the_seeds_of_its_training_episodes(tmp_path):
    from v2r.data.episodes import load_dataset
    from v2r.data.sampling import split_episodes

    data = make_segmented_dataset(tmp_path / "data", episodes=8, length=3)
    out = tmp_path / "vit.safetensors"
    pretrain(PretrainOptions(data=data, out=out, steps=1, batch_size=4, seed=3))
    train, val = split_episodes(load_dataset(data).records, val_fraction=get_preset("tiny").train.val_fraction, seed=3)
    seeds = _metadata(out)["train_episode_seeds"]
    assert val and seeds == sorted(r["seed"] for r in train)
    assert not set(seeds) & {r["seed"] for r in val}
