"""Checkpoints: ``model.safetensors`` + ``config.json`` in a directory, no pickle.

``config.json`` says which policy, preset, model/loss config and action ranges the weights belong to, so a
checkpoint rebuilds its own model; loading weights of other shapes fails with a message that names them.
Both files are written into a temporary directory that is renamed into place, so a crash never leaves half
a checkpoint under the final name.
"""

from __future__ import annotations

import importlib
import json
import os
import shutil
from pathlib import Path

import torch
from torch import nn

from v2r.actions import ActionSpace
from v2r.config import Config
from v2r.errors import UserError
from v2r.files import fsync_path, fsync_tree

FORMAT = "v2r-checkpoint/1"

# The shipped, trained checkpoint that rollout, eval and serve use when no --checkpoint is given.
DEFAULT_CHECKPOINT = Path(__file__).resolve().parents[1] / "checkpoints" / "vid2robot-tiny"

# policy name → "module:Class"; every class is built as Class(config, action_space).
POLICIES: dict[str, str] = {"vid2robot": "v2r.model.vid2robot:Vid2Robot", "bcz": "v2r.model.bcz:BCZ"}


class CheckpointError(UserError):
    pass


def policy_class(name: str) -> type[nn.Module]:
    if name not in POLICIES:
        raise UserError(f"unknown policy {name!r}; choose one of: {', '.join(POLICIES)}")
    module, cls = POLICIES[name].split(":")
    return getattr(importlib.import_module(module), cls)


def policy_name(model: nn.Module) -> str:
    for name, target in POLICIES.items():
        if target == f"{type(model).__module__}:{type(model).__name__}":
            return name
    raise ValueError(f"{type(model).__name__} is not a registered policy")


def build_policy(name: str, config: Config, action_space: ActionSpace) -> nn.Module:
    return policy_class(name)(config, action_space)


def save_checkpoint(
    path: str | os.PathLike,
    model: nn.Module,
    config: Config,
    action_space: ActionSpace,
    extra: dict | None = None,
    dtype: torch.dtype | None = None,
) -> Path:
    """Write ``path/model.safetensors`` and ``path/config.json`` atomically; ``dtype=torch.bfloat16`` halves
    the size of shipped weights (they load back as float32). Other files already in ``path`` are kept."""
    from safetensors.torch import save_file

    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        state = {k: (v.to(dtype) if dtype is not None and v.is_floating_point() else v).detach().cpu().contiguous() for k, v in model.state_dict().items()}
        save_file(state, str(tmp / "model.safetensors"))
        meta = {
            "format": FORMAT,
            "policy": policy_name(model),
            "config": config.to_dict(),
            "action_space": action_space.to_dict(),
            **(extra or {}),
        }
        (tmp / "config.json").write_text(json.dumps(meta, indent=1))
        if path.exists():
            for f in path.iterdir():  # keep e.g. trainer state written beside the model
                if not (tmp / f.name).exists():
                    _link(f, tmp / f.name)  # linked, not moved: until the swap below the old directory is whole
        fsync_tree(tmp)  # before the rename that publishes it (copies included, where links are not possible)
        if path.exists():
            old = path.with_name(f".{path.name}.old{os.getpid()}")
            os.rename(path, old)
            try:
                os.rename(tmp, path)
            except OSError:
                os.rename(old, path)
                raise
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(tmp, path)
        fsync_path(path.parent)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return path


def _link(src: str | os.PathLike, dst: str | os.PathLike) -> None:
    """Hard-link a file, or copy it where the filesystem has no links; a directory is linked file by file."""
    if os.path.isdir(src):
        shutil.copytree(src, dst, copy_function=_link)
        return
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def read_checkpoint_meta(path: str | os.PathLike) -> dict:
    path = Path(path)
    cfg_file = path / "config.json"
    if path.is_file():
        raise CheckpointError(f"{path}: a file; pass the checkpoint directory that holds model.safetensors and config.json")
    if not path.is_dir():
        hint = " (the shipped checkpoint is missing: train one with `v2r train` or pass --checkpoint)" if path == DEFAULT_CHECKPOINT else ""
        raise CheckpointError(f"{path}: no such checkpoint directory{hint}")
    if not cfg_file.is_file() or not (path / "model.safetensors").is_file():
        raise CheckpointError(f"{path}: not a v2r checkpoint (needs model.safetensors and config.json)")
    try:
        meta = json.loads(cfg_file.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CheckpointError(f"{cfg_file}: malformed JSON ({e})") from None
    if not isinstance(meta, dict):
        raise CheckpointError(f"{cfg_file}: a JSON {type(meta).__name__}, expected an object")
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{cfg_file}: format {meta.get('format')!r}, expected {FORMAT!r}")
    return meta


def training_camera(meta: dict) -> tuple[int, float]:
    """A checkpoint's ``config.json`` → (the side its training frames were rendered at, their control rate in Hz):
    what a rollout's camera must match (the model resizes to its own ``image_size``; a frame rendered at that
    size directly differs from a downsampled one at every edge)."""
    data = meta.get("data", {})
    return int(data.get("image_size", 128)), float(data.get("control_hz", 5.0))


def training_experts_version(meta: dict) -> int:
    """A checkpoint's ``config.json`` → the version of the scripted demonstrators (``v2r.sim.experts.VERSION``)
    that collected its training data; checkpoints from before the field was recorded were trained on version 1."""
    return int(meta.get("data", {}).get("experts_version", 1))


def load_checkpoint(path: str | os.PathLike, device: str | torch.device = "cpu") -> tuple[nn.Module, Config, ActionSpace, dict]:
    """Rebuild the policy a checkpoint describes and load its weights → (model in eval mode, config, action
    space, the rest of config.json)."""
    from safetensors.torch import load_file

    path = Path(path)
    meta = read_checkpoint_meta(path)
    try:
        config = Config.from_dict(meta.pop("config"))
        action_space = ActionSpace.from_dict(meta.pop("action_space"))
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise CheckpointError(f"{path / 'config.json'}: bad config ({e})") from None
    model = build_policy(meta.get("policy", "vid2robot"), config, action_space)
    try:
        state = load_file(str(path / "model.safetensors"))
    except Exception as e:  # safetensors raises several types for a corrupt file
        raise CheckpointError(f"{path / 'model.safetensors'}: unreadable ({e})") from None
    load_weights(model, state, source=str(path))
    return model.to(device).eval(), config, action_space, meta


def state_dict_problems(own: dict[str, torch.Tensor], state: dict[str, torch.Tensor]) -> list[str]:
    """What keeps ``state`` from loading into a module whose state dict is ``own``: missing, unexpected and
    mis-shaped tensors, a few named of each; empty when it fits."""

    def some(names: list[str]) -> str:
        return ", ".join(names[:4]) + ("…" if len(names) > 4 else "")

    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    mismatched = [f"{k} {tuple(state[k].shape)}≠{tuple(own[k].shape)}" for k in own if k in state and state[k].shape != own[k].shape]
    problems = []
    if missing:
        problems.append(f"missing {len(missing)} keys ({some(missing)})")
    if unexpected:
        problems.append(f"unexpected {len(unexpected)} keys ({some(unexpected)})")
    if mismatched:
        problems.append(f"wrong shapes: {some(mismatched)}")
    return problems


def load_weights(model: nn.Module, state: dict[str, torch.Tensor], source: str) -> None:
    """``load_state_dict`` with one readable error listing missing, unexpected and mis-shaped tensors."""
    own = model.state_dict()
    problems = state_dict_problems(own, state)
    if problems:
        raise CheckpointError(f"{source}: weights do not fit the model its config describes: {'; '.join(problems)}")
    model.load_state_dict({k: v.to(own[k].dtype) for k, v in state.items()})
