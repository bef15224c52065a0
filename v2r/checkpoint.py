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
    path = Path(path)
    meta = read_checkpoint_meta(path)
    model, config, action_space = _policy_from_meta(path, meta)
    load_weights(model, _read_weights(path), source=str(path))
    rest = {k: v for k, v in meta.items() if k not in ("config", "action_space")}
    return model.to(device).eval(), config, action_space, rest


def _policy_from_meta(path: Path, meta: dict) -> tuple[nn.Module, Config, ActionSpace]:
    """The untrained policy that a checkpoint's config.json describes."""
    try:
        config = Config.from_dict(meta["config"])
        action_space = ActionSpace.from_dict(meta["action_space"])
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise CheckpointError(f"{path / 'config.json'}: bad config ({e})") from None
    return build_policy(meta.get("policy", "vid2robot"), config, action_space), config, action_space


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


def _read_weights(path: Path) -> dict[str, torch.Tensor]:
    from safetensors.torch import load_file

    try:
        return load_file(str(path / "model.safetensors"))
    except Exception as e:  # safetensors raises several types for a corrupt file
        raise CheckpointError(f"{path / 'model.safetensors'}: unreadable ({e})") from None


def _check_weights_fit(own: dict[str, torch.Tensor], state: dict[str, torch.Tensor], source: str) -> None:
    """One readable error listing the missing, unexpected and mis-shaped tensors, if ``state`` does not fit ``own``."""
    problems = state_dict_problems(own, state)
    if problems:
        raise CheckpointError(f"{source}: weights do not fit the model its config describes: {'; '.join(problems)}")


def load_weights(model: nn.Module, state: dict[str, torch.Tensor], source: str) -> None:
    """``load_state_dict`` with one readable error listing missing, unexpected and mis-shaped tensors."""
    own = model.state_dict()
    _check_weights_fit(own, state, source)
    model.load_state_dict({k: v.to(own[k].dtype) for k, v in state.items()})


def _lineage(sha256: str | None, meta: dict) -> set[str]:
    """The model.safetensors digests a checkpoint descends from, itself included: its ``init_from`` chain, or for
    an average, what all of its ingredients descend from."""
    own = {sha256} if sha256 else set()
    if meta.get("averaged_from"):
        return own | set.intersection(*(_lineage(r.get("sha256"), r) for r in meta["averaged_from"]))
    parent = meta.get("init_from")
    return own | (_lineage(parent.get("sha256"), parent) if isinstance(parent, dict) else set())


def average_checkpoints(paths: list[str | os.PathLike], out: str | os.PathLike) -> Path:
    """Write the uniform average of several checkpoints' weights to ``out`` (a "model soup", Wortsman et al.
    2022) → ``out``.

    Only checkpoints that descend from a common checkpoint (``v2r train --init-from`` under several seeds, or a
    start and its fine-tunes) are averaged: two networks trained apart match their hidden units by nothing, and
    the average of their weights is not a working model. The average is taken in float64 and stored in the
    model's own dtype; its ``config.json`` keeps the first checkpoint's recipe and records every ingredient.
    """
    from v2r.files import file_sha256

    paths = [Path(p) for p in paths]
    out = Path(out)
    if len(paths) < 2:
        raise UserError("give two or more checkpoints to average")
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise UserError(f"--out {out}: exists; give a new directory (an average never overwrites a checkpoint)")
    metas = [read_checkpoint_meta(p) for p in paths]
    first, name = metas[0], paths[0]
    for p, m in zip(paths[1:], metas[1:]):
        for what, get in (("policy", lambda m: m.get("policy", "vid2robot")), ("model", lambda m: m["config"].get("model") if isinstance(m.get("config"), dict) else None),
                          ("action ranges", lambda m: m.get("action_space")), ("frame size and control rate", lambda m: training_camera(m)),
                          ("demonstrator version", training_experts_version)):
            if get(m) != get(first):
                raise CheckpointError(f"{p}: its {what} differs from {name}'s; only checkpoints of one model can be averaged")
    digests = [file_sha256(p / "model.safetensors") for p in paths]
    for i, d in enumerate(digests):
        if d in digests[:i]:  # the same path, a run's last/ and its step/, or a copy
            raise UserError(f"{paths[i]}: the same weights as {paths[digests.index(d)]}, given twice; each checkpoint weighs the same, so give each once")
    if not set.intersection(*(_lineage(d, m) for d, m in zip(digests, metas))):
        raise CheckpointError(f"{', '.join(map(str, paths))}: no common start in their config.json records (`v2r train --init-from`); "
                              "the weights of networks trained apart do not average into a working one")
    model, config, action_space = _policy_from_meta(name, first)
    own = model.state_dict()
    total = {k: torch.zeros(v.shape, dtype=torch.float64) for k, v in own.items() if v.is_floating_point()}
    reference: dict[str, torch.Tensor] = {}
    for p in paths:
        state = _read_weights(p)
        _check_weights_fit(own, state, source=str(p))
        reference = reference or state
        for k, v in state.items():
            if k in total:
                total[k] += v.double()
            elif not torch.equal(v, reference[k]):
                raise CheckpointError(f"{p}: its {k} (not a weight, so not averaged) differs from {name}'s")
    model.load_state_dict({**reference, **{k: (v / len(paths)).to(own[k].dtype) for k, v in total.items()}})
    shared_data = {k: v for k, v in (first.get("data") or {}).items() if all((m.get("data") or {}).get(k) == v for m in metas)}
    ingredients = [{"path": str(p.resolve()), "sha256": d, "step": m.get("step"), "data": m.get("data", {}),
                    **{key: m[key] for key in ("init_vit", "init_from", "averaged_from") if key in m}} for p, d, m in zip(paths, digests, metas)]
    return save_checkpoint(out, model, config, action_space, extra={"data": shared_data, "averaged_from": ingredients})
