import json
import re
import shutil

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


def _fine_tunes(tmp_path, n=2):
    """A start and ``n`` fine-tunes of it (its weights, moved by different noise), saved as `v2r train
    --init-from` saves them → (start path, fine-tune paths)."""
    from v2r.files import file_sha256

    space = ActionSpace()
    torch.manual_seed(0)
    start = save_checkpoint(tmp_path / "start", Vid2Robot(MICRO, space), MICRO, space, extra={"step": 10})
    record = {"path": str(start), "sha256": file_sha256(start / "model.safetensors"), "step": 10}
    tunes = []
    for i in range(n):
        model = load_checkpoint(start)[0]
        with torch.no_grad():
            for p in model.parameters():
                p.add_(torch.randn_like(p) * 0.01)
        tunes.append(save_checkpoint(tmp_path / f"tune{i}", model, MICRO, space, extra={"step": 5, "init_from": record,
                                                                                         "data": {"image_size": 128, "control_hz": 5.0, "split": {"seed": i}}}))
    return start, tunes


def test_average_is_the_mean_of_the_weights_and_records_its_ingredients(tmp_path):
    from safetensors.torch import load_file

    from v2r.checkpoint import average_checkpoints

    start, tunes = _fine_tunes(tmp_path, 3)
    out = average_checkpoints(tunes, tmp_path / "soup")
    model, config, space, meta = load_checkpoint(out)
    states = [load_file(str(t / "model.safetensors")) for t in tunes]
    for k, v in model.state_dict().items():
        expected = sum(s[k].double() for s in states) / 3
        assert torch.equal(v, expected.float()), k
    assert config == MICRO and [r["path"] for r in meta["averaged_from"]] == [str(t.resolve()) for t in tunes]
    assert meta["data"] == {"image_size": 128, "control_hz": 5.0}  # the seeds' splits differ, so none is the average's
    # a start averaged with its fine-tune, and an average with a further fine-tune of the same start, share that start too
    average_checkpoints([start, tunes[0]], tmp_path / "wise")
    average_checkpoints([out, tunes[1]], tmp_path / "again")


def test_average_refuses_what_does_not_average(tmp_path):
    from v2r.checkpoint import average_checkpoints

    start, tunes = _fine_tunes(tmp_path)
    torch.manual_seed(1)
    apart = save_checkpoint(tmp_path / "apart", Vid2Robot(MICRO, ActionSpace()), MICRO, ActionSpace())
    bigger = MICRO.replace(model={"decoder_depth": MICRO.model.decoder_depth + 1})
    other = save_checkpoint(tmp_path / "other", Vid2Robot(bigger, ActionSpace()), bigger, ActionSpace())
    shutil.copytree(tunes[0], tmp_path / "copy")  # as a run's last/ holds its newest step/
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "model.safetensors").write_text("keep me")
    cases = [
        ([tunes[0]], tmp_path / "o1", "two or more"),
        ([tunes[0], tmp_path / "tune0"], tmp_path / "o2", "given twice"),
        ([tunes[0], tmp_path / "copy"], tmp_path / "o2b", "the same weights as"),
        ([tunes[0], apart], tmp_path / "o3", "no common start"),
        ([tunes[0], other], tmp_path / "o4", "its model differs"),
        (tunes, tmp_path / "taken", "exists"),
    ]
    for paths, out, message in cases:
        with pytest.raises(UserError, match=message):
            average_checkpoints(paths, out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["apart", "copy", "other", "start", "taken", "tune0", "tune1"]
    assert (tmp_path / "taken" / "model.safetensors").read_text() == "keep me"


def test_average_keeps_an_equal_non_weight_entry_and_refuses_a_differing_one(tmp_path, monkeypatch):
    from v2r.checkpoint import average_checkpoints

    # neither shipped policy holds an integer buffer today; one that did (a counter, an index) must not be averaged
    build = Vid2Robot.__init__

    def with_counter(self, *args, **kwargs):
        build(self, *args, **kwargs)
        self.register_buffer("counter", torch.tensor([7]))

    monkeypatch.setattr(Vid2Robot, "__init__", with_counter)
    start, tunes = _fine_tunes(tmp_path)
    model = load_checkpoint(average_checkpoints(tunes, tmp_path / "soup"))[0]
    assert model.counter.dtype == torch.int64 and model.counter.tolist() == [7]
    moved = load_checkpoint(tunes[1])[0]
    moved.counter.fill_(8)
    save_checkpoint(tunes[1], moved, MICRO, ActionSpace(), extra=load_checkpoint(tunes[1])[3])
    with pytest.raises(CheckpointError, match=r"its counter \(not a weight, so not averaged\) differs"):
        average_checkpoints(tunes, tmp_path / "soup2")
    assert not (tmp_path / "soup2").exists()


def test_v2r_average_writes_a_checkpoint_or_says_in_one_line_why_not(tmp_path):
    from typer.testing import CliRunner

    from v2r.cli import app

    _, tunes = _fine_tunes(tmp_path)
    runner = CliRunner()
    result = runner.invoke(app, ["average", *map(str, tunes), "--out", str(tmp_path / "soup")])
    assert result.exit_code == 0 and "averaged 2 checkpoints" in result.output, result.output
    assert load_checkpoint(tmp_path / "soup")[3]["averaged_from"][1]["path"] == str(tunes[1].resolve())
    result = runner.invoke(app, ["average", str(tunes[0]), str(tmp_path / "nothing"), "--out", str(tmp_path / "soup2")])
    assert result.exit_code == 2 and "no such checkpoint directory" in result.output and len(result.output.strip().splitlines()) == 1, result.output
    assert not (tmp_path / "soup2").exists()
