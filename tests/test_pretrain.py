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
