import json
import re

import pytest
import torch
from safetensors.torch import save_file

from model_utils import MICRO, synthetic_batch
from v2r.actions import ActionSpace
from v2r.checkpoint import CheckpointError, load_checkpoint, load_weights, save_checkpoint
from v2r.errors import UserError
from v2r.model.vid2robot import Vid2Robot
from v2r.model.vit import ViT, load_vit_weights


def test_save_load_is_bit_exact(tmp_path):
    space = ActionSpace(low=(0.0,) + (-0.1,) * 10, high=(3.0,) + (0.1,) * 10)
    model = Vid2Robot(MICRO, space)
    save_checkpoint(tmp_path / "ckpt", model, MICRO, space, extra={"step": 7})
    loaded, config, loaded_space, extra = load_checkpoint(tmp_path / "ckpt")
    assert config == MICRO and loaded_space == space and extra["step"] == 7
    for (name, a), (_, b) in zip(model.state_dict().items(), loaded.state_dict().items()):
        assert torch.equal(a, b), name
    model.eval()
    batch = synthetic_batch(MICRO)
    assert torch.equal(model(batch)[0], loaded(batch)[0])


def test_overwrite_keeps_other_files(tmp_path):
    model = Vid2Robot(MICRO, ActionSpace())
    path = tmp_path / "ckpt"
    save_checkpoint(path, model, MICRO, ActionSpace())
    (path / "trainer.json").write_text("{}")
    save_checkpoint(path, model, MICRO, ActionSpace(), extra={"step": 2})
    assert (path / "trainer.json").exists() and json.loads((path / "config.json").read_text())["step"] == 2
    assert [p.name for p in tmp_path.iterdir()] == ["ckpt"]  # no temporary leftovers


def test_a_failed_overwrite_keeps_the_old_checkpoint_whole(tmp_path, monkeypatch):
    import v2r.checkpoint

    model = Vid2Robot(MICRO, ActionSpace())
    path = tmp_path / "ckpt"
    save_checkpoint(path, model, MICRO, ActionSpace(), extra={"step": 1})
    (path / "trainer.json").write_text('{"step": 1}')
    real_rename = v2r.checkpoint.os.rename

    def rename(src, dst):  # the swap of the new directory into place fails (a full disk, a crash)
        if ".tmp" in str(src):
            raise OSError(28, "No space left on device")
        real_rename(src, dst)

    monkeypatch.setattr(v2r.checkpoint.os, "rename", rename)
    with pytest.raises(OSError):
        save_checkpoint(path, model, MICRO, ActionSpace(), extra={"step": 2})
    monkeypatch.undo()
    assert json.loads((path / "trainer.json").read_text()) == {"step": 1}
    assert load_checkpoint(path)[3]["step"] == 1
    assert [p.name for p in tmp_path.iterdir()] == ["ckpt"]


def test_bf16_weights_load_back_as_float32(tmp_path):
    model = Vid2Robot(MICRO, ActionSpace())
    save_checkpoint(tmp_path / "c", model, MICRO, ActionSpace(), dtype=torch.bfloat16)
    loaded = load_checkpoint(tmp_path / "c")[0]
    w = loaded.action_head.weight
    assert w.dtype == torch.float32 and torch.equal(w, model.action_head.weight.to(torch.bfloat16).float())


def test_wrong_shapes_fail_clearly(tmp_path):
    small = Vid2Robot(MICRO, ActionSpace())
    wider = MICRO.replace(model=dict(width=32, align_dim=8))
    with pytest.raises(CheckpointError, match="wrong shapes"):
        load_weights(Vid2Robot(wider, ActionSpace()), small.state_dict(), source="test")
    # a checkpoint whose config.json was edited to another size
    save_checkpoint(tmp_path / "c", small, MICRO, ActionSpace())
    meta = json.loads((tmp_path / "c" / "config.json").read_text())
    meta["config"]["model"]["width"] = 32
    (tmp_path / "c" / "config.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="do not fit"):
        load_checkpoint(tmp_path / "c")


def test_not_a_checkpoint(tmp_path):
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(CheckpointError, match="not a v2r checkpoint"):
        load_checkpoint(tmp_path / "empty")
    (tmp_path / "empty" / "model.safetensors").write_bytes(b"garbage")
    (tmp_path / "empty" / "config.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="malformed JSON"):
        load_checkpoint(tmp_path / "empty")
    (tmp_path / "empty" / "config.json").write_bytes(b"\xff\xfe{}")
    with pytest.raises(CheckpointError, match="malformed JSON"):
        load_checkpoint(tmp_path / "empty")
    (tmp_path / "empty" / "config.json").write_text("[]")
    with pytest.raises(CheckpointError, match="expected an object"):
        load_checkpoint(tmp_path / "empty")
    with pytest.raises(CheckpointError, match="a file; pass the checkpoint directory"):
        load_checkpoint(tmp_path / "empty" / "model.safetensors")


@pytest.mark.parametrize("edit, message", [
    (lambda m: m.update(config=5), "is not an object"),
    (lambda m: m["config"].update(model=[]), "ModelConfig: [] is not an object"),
    (lambda m: m["config"]["model"].update(width="wide"), "ModelConfig.width = 'wide', expected int"),
    (lambda m: m["config"]["model"].update(width=True), "expected int"),
    (lambda m: m.update(action_space=None), "bad config"),
])
def test_a_hand_edited_config_is_a_clear_error(tmp_path, edit, message):
    save_checkpoint(tmp_path / "c", Vid2Robot(MICRO, ActionSpace()), MICRO, ActionSpace())
    meta = json.loads((tmp_path / "c" / "config.json").read_text())
    edit(meta)
    (tmp_path / "c" / "config.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match=re.escape(message)):
        load_checkpoint(tmp_path / "c")


def timm_like_state(vit: ViT, grid: int) -> dict[str, torch.Tensor]:
    """What a timm ViT classifier's state dict looks like: our names, a classifier head, another grid."""
    state = {k: torch.randn_like(v) for k, v in vit.state_dict().items()}
    state["pos_embed"] = torch.randn(1, 1 + grid * grid, vit.pos_embed.shape[-1])
    state["head.weight"] = torch.randn(10, vit.pos_embed.shape[-1])
    state["head.bias"] = torch.randn(10)
    return state


def test_load_pretrained_vit(tmp_path):
    vit = ViT(image_size=32, patch_size=8, width=32, depth=2, heads=2)
    state = timm_like_state(vit, grid=4)
    save_file(state, str(tmp_path / "vit.safetensors"))
    ignored = load_vit_weights(vit, tmp_path / "vit.safetensors")
    assert ignored == ["head.bias", "head.weight"]
    assert torch.equal(vit.blocks[1].attn.qkv.weight, state["blocks.1.attn.qkv.weight"])
    assert torch.equal(vit.patch_embed.proj.weight, state["patch_embed.proj.weight"])


def test_pretrained_vit_other_grid_is_resized(tmp_path):
    vit = ViT(image_size=32, patch_size=8, width=32, depth=1, heads=2)
    state = timm_like_state(vit, grid=14)  # a 224-px checkpoint into a 32-px encoder
    save_file(state, str(tmp_path / "vit.safetensors"))
    load_vit_weights(vit, tmp_path / "vit.safetensors")
    assert vit.pos_embed.shape == (1, 17, 32)
    assert torch.equal(vit.pos_embed[0, 0], state["pos_embed"][0, 0])  # class token kept


def test_pretrained_vit_mismatch_is_a_clear_error(tmp_path):
    vit = ViT(image_size=32, patch_size=8, width=32, depth=2, heads=2)
    state = timm_like_state(vit, grid=4)
    del state["blocks.1.mlp.fc2.weight"]
    state["blocks.0.attn.qkv.weight"] = torch.randn(3, 3)
    save_file(state, str(tmp_path / "vit.safetensors"))
    with pytest.raises(UserError, match=r"missing 1 keys \(blocks\.1\.mlp\.fc2\.weight\).*wrong shapes: blocks\.0\.attn\.qkv\.weight"):
        load_vit_weights(vit, tmp_path / "vit.safetensors")
    (tmp_path / "bad.safetensors").write_bytes(b"\x00" * 20)
    with pytest.raises(UserError, match="not a readable safetensors"):
        load_vit_weights(vit, tmp_path / "bad.safetensors")
