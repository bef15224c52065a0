"""``v2r pretrain``: a start for the image encoder φ, learned from a dataset's own frames.

The paper starts φ from a pretrained ViT. Nothing can be downloaded here, and a ViT trained from scratch inside
the policy, at the step budget of a CPU, barely learns where things are: the policy trained so did no better than
repeating its previous action (examples/results/EXPERIMENTS.md, "What limited commit 4074033's checkpoint").
This trains φ alone, one frame at a time, on two things the simulator knows about every frame that
``v2r collect`` stored:

- what each patch shows: the share of its pixels of each scene class (counter, cabinet, each drawer, handles,
  robot arm, gripper, human hand, each object; ``v2r.sim.env.SCENE_CLASSES``), a soft cross-entropy per token;
- where the end effector (or the hand) is and how closed: position and closedness from ``proprio``,
  standardised, a mean squared error on an attention-pooled read-out.

Only φ runs, on single frames: the ``tiny`` encoder pretrains at ~420 frames/s on 2 cores, so it sees each of
``data/paper9``'s 36k training frames about 8 times in 12 minutes. Only the training split of ``--data`` is used (the
split ``v2r train`` makes with the same ``--seed``): the policy's validation episodes stay unseen only when the policy
trains on the same dataset with the same ``--seed``. The output records the ``seed`` of every episode it trained on
(``train_episode_seeds`` in its metadata), and ``v2r train --init-vit`` reports how many of its own validation
episodes are among them otherwise. The result is a safetensors file of φ alone in timm names, which
``v2r train --init-vit`` loads like any pretrained ViT; the two heads are dropped.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from rich.markup import escape
from torch import nn

from v2r.config import Config, check_patch_grid, get_preset
from v2r.data.augment import VideoAugment
from v2r.data.episodes import DatasetError, load_dataset
from v2r.data.loader import FrameCache, dataset_fingerprint
from v2r.data.sampling import split_episodes
from v2r.errors import UserError
from v2r.files import atomic_file
from v2r.model.layers import AttentionPool, images_from_frames
from v2r.model.vit import image_encoder

PROPRIO_TARGETS = (0, 1, 2, 7)  # x, y, z, closedness of the dataset's proprio layout


@dataclass
class PretrainOptions:
    data: Path
    out: Path  # the safetensors file to write
    preset: str = "tiny"
    image_size: int | None = None
    patch_size: int | None = None
    steps: int = 2000
    batch_size: int = 256
    lr: float = 1e-3
    warmup_steps: int = 100
    seed: int = 0
    precision: str = "auto"  # auto | bf16 | fp32 (``v2r.train.resolve_precision``)
    val_every: int = 250


class EncoderPretrainer(nn.Module):
    """φ with the two read-outs it is pretrained through."""

    def __init__(self, config: Config, n_classes: int):
        super().__init__()
        m = config.model
        self.size = m.image_size
        self.encoder = image_encoder(m)
        self.class_head = nn.Linear(m.width, n_classes)
        self.proprio_head = AttentionPool(width=m.width, heads=m.vit_heads, out_dim=len(PROPRIO_TARGETS), mlp_ratio=m.mlp_ratio)

    def forward(self, frames: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """frames (B, S, S, 3) uint8 → class logits (B, N, C), standardised proprio (B, 4)."""
        tokens = self.encoder(images_from_frames(frames, self.size))
        return self.class_head(tokens), self.proprio_head(tokens)


def patch_class_shares(classes: np.ndarray, grid: int, n_classes: int) -> np.ndarray:
    """(T, H, W) class indices → (T, grid², C) float32: the share of each patch's pixels of each class."""
    import cv2

    t, h, w = classes.shape
    if h % grid or w % grid:  # nearest-neighbour to the next multiple keeps labels exact (no blending of indices)
        h, w = grid * math.ceil(h / grid), grid * math.ceil(w / grid)
        classes = np.stack([cv2.resize(c, (w, h), interpolation=cv2.INTER_NEAREST) for c in classes])
    ph, pw = h // grid, w // grid
    patch = (np.arange(h)[:, None] // ph) * grid + np.arange(w)[None, :] // pw  # (H, W) patch index
    flat = (np.arange(t)[:, None, None] * grid * grid + patch[None]) * n_classes + classes.astype(np.int64)
    counts = np.bincount(flat.ravel(), minlength=t * grid * grid * n_classes)
    return (counts.reshape(t, grid * grid, n_classes) / (ph * pw)).astype(np.float32)


@dataclass
class _Frames:
    frames: np.ndarray  # (N, S, S, 3) uint8
    shares: np.ndarray  # (N, grid², C) float16
    proprio: np.ndarray  # (N, 4) float32, raw


def _gather(dataset, records: list[dict], cache: FrameCache, grid: int, n_classes: int, progress=None) -> _Frames:
    if not records:
        s = cache.size
        return _Frames(np.zeros((0, s, s, 3), np.uint8), np.zeros((0, grid * grid, n_classes), np.float16),
                       np.zeros((0, len(PROPRIO_TARGETS)), np.float32))
    frames, shares, proprio = [], [], []
    for r in records:
        classes = dataset.classes(r["id"])
        f = cache(r["id"])
        if len(classes) != len(f):
            raise DatasetError(f"{dataset.root}/episodes/{r['id']}: {len(classes)} class maps for {len(f)} frames")
        frames.append(np.asarray(f))
        shares.append(patch_class_shares(classes, grid, n_classes).astype(np.float16))
        proprio.append(dataset.arrays(r["id"])["proprio"][:, PROPRIO_TARGETS])
        if progress is not None:
            progress()
    return _Frames(np.concatenate(frames), np.concatenate(shares), np.concatenate(proprio).astype(np.float32))


def _batch(data: _Frames, idx: np.ndarray, mean: np.ndarray, std: np.ndarray, augment, rng) -> dict[str, torch.Tensor]:
    frames = data.frames[idx]
    if augment is not None:
        # photometric only, one draw per frame: a crop would move pixels against their patch labels
        frames = np.stack([dataclasses.replace(VideoAugment.sample(augment, rng), crop_height=1.0, crop_width=1.0)(f[None])[0]
                           for f in frames])
    return {
        "frames": torch.from_numpy(np.ascontiguousarray(frames)),
        "shares": torch.from_numpy(data.shares[idx].astype(np.float32)),
        "proprio": torch.from_numpy((data.proprio[idx] - mean) / std),
    }


def _losses(model: EncoderPretrainer, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
    logits, proprio = model(batch["frames"])
    logp = F.log_softmax(logits.float(), dim=-1)
    class_ce = -(batch["shares"] * logp).sum(-1).mean()
    proprio_mse = F.mse_loss(proprio.float(), batch["proprio"])
    return class_ce + proprio_mse, {"class_ce": class_ce.item(), "proprio_mse": proprio_mse.item()}


@torch.no_grad()
def _validate(model, data: _Frames, mean, std, autocast, batch_size: int, object_from: int) -> dict[str, float]:
    model.eval()
    ce, pos_err, close_err, hits, objects = [], [], [], 0, 0
    for start in range(0, len(data.frames), batch_size):
        idx = np.arange(start, min(start + batch_size, len(data.frames)))
        b = _batch(data, idx, mean, std, None, None)
        with autocast:
            logits, proprio = model(b["frames"])
        logp = F.log_softmax(logits.float(), -1)
        ce.append(float(-(b["shares"] * logp).sum(-1).mean()) * len(idx))
        # patches that are mostly one object: does the encoder name that object?
        top = b["shares"].argmax(-1)
        mostly_object = (top >= object_from) & (b["shares"].max(-1).values >= 0.5)
        hits += int((logp.argmax(-1) == top)[mostly_object].sum())
        objects += int(mostly_object.sum())
        got = proprio.float().numpy() * std + mean
        want = data.proprio[idx]
        pos_err.append(np.linalg.norm(got[:, :3] - want[:, :3], axis=1).sum())
        close_err.append(np.abs(got[:, 3] - want[:, 3]).sum())
    model.train()
    n = len(data.frames)
    return {"class_ce": sum(ce) / n, "object_patch_accuracy": hits / max(1, objects), "object_patches": objects,
            "position_error_mm": 1000 * float(sum(pos_err)) / n, "closedness_error": float(sum(close_err)) / n}


def resume_path(out: Path) -> Path:
    """Where an unfinished ``pretrain`` keeps its state (weights, heads, optimizer, step) until it is done."""
    return out.with_name(f".{out.name}.resume")


def _save_state(path: Path, model: nn.Module, optimizer, step: int, opts: PretrainOptions, fingerprint: str,
                history: list) -> None:
    from safetensors.torch import save_file

    from v2r.train import optimizer_state

    tensors, rest = optimizer_state(optimizer)
    tensors.update({f"model.{k}": v.detach().contiguous() for k, v in model.state_dict().items()})
    meta = {"step": step, "options": _resumable(opts), "data_fingerprint": fingerprint, "optimizer": rest, "history": history}
    with atomic_file(path) as tmp:
        save_file(tensors, str(tmp), metadata={"v2r": json.dumps(meta)})


def _resumable(opts: PretrainOptions) -> dict:
    """The options a resumed run must share with the one it continues, as given (``precision`` "auto", not what
    it resolved to: the same command resumes on a machine where auto picks otherwise)."""
    return {k: str(v) for k, v in dataclasses.asdict(opts).items() if k not in ("out", "val_every")}


def _read_state(path: Path, tensors: bool) -> tuple[dict, dict]:
    from safetensors import safe_open

    try:
        with safe_open(str(path), "pt") as f:
            meta = json.loads(f.metadata()["v2r"])
            weights = {k: f.get_tensor(k) for k in f.keys()} if tensors else {}
        if not isinstance(meta.get("options"), dict) or not isinstance(meta.get("step"), int):
            raise ValueError("no step or options recorded")
    except Exception as e:  # safetensors and json raise several types for a damaged file
        raise UserError(f"{path}: an unreadable unfinished run ({e}); delete it to start again") from None
    return meta, weights


def _check_state(path: Path, opts: PretrainOptions, precision: str, fingerprint: str) -> None:
    """Refuse to continue an unfinished run made with other options or from another dataset (before the frames
    are read). ``precision`` is what ``opts.precision`` resolves to here: a state file written before the options
    were kept as given holds the resolved value, which matches ``auto`` where auto resolves to it."""
    meta, _ = _read_state(path, tensors=False)
    saved, now = dict(meta["options"]), _resumable(opts)
    if opts.precision == "auto" and saved.get("precision") == precision:
        saved["precision"] = "auto"
    differ = sorted(k for k in saved.keys() | now.keys() if saved.get(k) != now.get(k))
    if differ:
        shown = ", ".join(f"{k}: {saved.get(k)!r} there, {now.get(k)!r} now" for k in differ)
        raise UserError(f"{path}: an unfinished run with other options ({shown}); rerun it with the same "
                        "options, or delete the file to start again")
    if meta.get("data_fingerprint", fingerprint) != fingerprint:  # absent in a state file from before it was kept
        raise UserError(f"{path}: an unfinished run on another dataset than {opts.data} (fingerprint "
                        f"{meta['data_fingerprint']} there, {fingerprint} now); delete the file to start again")


def _load_state(path: Path, model: nn.Module, optimizer) -> tuple[int, list]:
    """Load what ``_save_state`` wrote (after ``_check_state`` accepted it)."""
    from v2r.train import load_optimizer_state

    meta, tensors = _read_state(path, tensors=True)
    model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")})
    load_optimizer_state(optimizer, {k: v for k, v in tensors.items() if k.startswith("optimizer.")}, meta["optimizer"])
    return int(meta["step"]), meta["history"]


def pretrain(opts: PretrainOptions, console=None, on_step=None) -> dict:
    """Pretrain φ on ``opts.data`` and write it to ``opts.out``; returns the final validation metrics.

    Every validation also saves the run's state beside ``out`` (``resume_path``): the same command, rerun after
    an interruption, continues from there and ends with the same weights. ``on_step(step)`` is called after
    every step."""
    from rich.console import Console
    from safetensors.torch import save_file

    from v2r.train import autocast_context, learning_rate, make_optimizer, resolve_precision, step_progress

    console = console or Console()
    # compared as given on resume; recorded resolved in the encoder's metadata, so it says what it trained at
    precision = resolve_precision(opts.precision, torch.device("cpu"), console)
    out = Path(opts.out)
    if out.suffix != ".safetensors":
        raise UserError(f"--out {out}: give a .safetensors file name (what `v2r train --init-vit` takes)")
    if opts.steps < 1 or opts.batch_size < 1:
        raise UserError("--steps and --batch-size must be ≥ 1")
    if out.exists():
        raise UserError(f"{out} exists; choose another --out or delete it")
    config = get_preset(opts.preset)
    model_changes = {k: v for k, v in (("image_size", opts.image_size), ("patch_size", opts.patch_size)) if v is not None}
    if model_changes:
        config = config.replace(model=model_changes)
    m = config.model
    check_patch_grid(m)  # before any frame is read
    grid = m.image_size // m.patch_size
    dataset = load_dataset(opts.data)
    if warning := dataset.index_warning():
        console.print(f"[yellow]warning[/]: {escape(warning)}")
    names = dataset.meta.get("scene_classes")
    if not names:
        raise DatasetError(f"{opts.data}: has no per-pixel classes (collect it again with this version of `v2r collect`)")
    object_from = names.index("human hand") + 1
    train_records, val_records = split_episodes(dataset.records, val_fraction=config.train.val_fraction, seed=opts.seed)
    if not train_records:
        raise UserError(f"{opts.data}: no episodes to pretrain on (its training split with --seed {opts.seed} is empty; "
                        f"{len(dataset.records)} episodes in all, evaluation episodes are never trained on)")
    fingerprint = dataset_fingerprint(dataset)
    state = resume_path(out)
    if state.exists():
        _check_state(state, opts, precision, fingerprint)
    cache = FrameCache(dataset, m.image_size)
    with step_progress(console) as bar:
        task = bar.add_task("frames", total=len(train_records) + len(val_records), info="reading frames and classes")
        train_data = _gather(dataset, train_records, cache, grid, len(names), lambda: bar.advance(task))
        val_data = _gather(dataset, val_records, cache, grid, len(names), lambda: bar.advance(task))
    if not len(train_data.frames):
        raise UserError(f"{opts.data}: its {len(train_records)} training episodes have no frames")
    mean, std = train_data.proprio.mean(0), train_data.proprio.std(0) + 1e-6
    console.print(f"pretraining φ ({m.image_size} px, patch {m.patch_size}, {precision}) on {len(train_data.frames):,} frames of "
                  f"{len(train_records)} episodes; validation {len(val_data.frames):,} frames of {len(val_records)}")

    torch.manual_seed(opts.seed)
    model = EncoderPretrainer(config, len(names))
    t = dataclasses.replace(config.train, steps=opts.steps, lr=opts.lr, final_lr=opts.lr / 50, warmup_steps=opts.warmup_steps)
    optimizer = make_optimizer(model, t)
    autocast = autocast_context(torch.device("cpu"), precision)
    out.parent.mkdir(parents=True, exist_ok=True)  # the resume state is saved beside out from the first validation
    start, history = 0, []
    if state.exists():
        start, history = _load_state(state, model, optimizer)
        console.print(f"resuming from step {start} ({state})")
    t0 = time.perf_counter()
    with step_progress(console) as bar:
        task = bar.add_task("step", total=opts.steps, completed=start, info="")
        for step in range(start, opts.steps):
            rng = np.random.default_rng([opts.seed, 17, step])  # per step, so a resumed run draws what it would have
            for g in optimizer.param_groups:
                g["lr"] = learning_rate(step, t)
            b = _batch(train_data, rng.integers(0, len(train_data.frames), opts.batch_size), mean, std, config.augment, rng)
            with autocast:
                loss, terms = _losses(model, b)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), t.grad_clip)
            optimizer.step()
            bar.update(task, advance=1, info=f"class CE {terms['class_ce']:.3f} proprio {terms['proprio_mse']:.3f}")
            if (step + 1) % opts.val_every == 0 or step + 1 == opts.steps:
                v = _validate(model, val_data, mean, std, autocast, 512, object_from) if len(val_data.frames) else {}
                rate = (step + 1 - start) * opts.batch_size / (time.perf_counter() - t0)
                history.append({"step": step + 1, **terms, **{f"val_{k}": x for k, x in v.items()}, "frames_per_s": rate})
                console.print(f"step {step + 1}: train class CE {terms['class_ce']:.3f}, proprio {terms['proprio_mse']:.3f}; "
                              + (f"validation class CE {v['class_ce']:.3f}, object patches named {v['object_patch_accuracy']:.3f}, "
                                 f"position error {v['position_error_mm']:.1f} mm, closedness error {v['closedness_error']:.3f}; " if v else "")
                              + f"{rate:.0f} frames/s")
                if step + 1 < opts.steps:
                    _save_state(state, model, optimizer, step + 1, opts, fingerprint, history)
            if on_step is not None:
                on_step(step + 1)
    options = {k: str(v) for k, v in dataclasses.asdict(dataclasses.replace(opts, precision=precision)).items()}
    metadata = {"v2r": json.dumps({"what": "v2r pretrain image encoder", "data": str(opts.data), "preset": config.preset,
                                   "model": dataclasses.asdict(m), "options": options, "scene_classes": names,
                                   "data_fingerprint": fingerprint,
                                   # so that `v2r train --init-vit` can tell which of its validation episodes φ saw
                                   "train_episode_seeds": sorted(int(r["seed"]) for r in train_records),
                                   "history": history})}
    with atomic_file(out) as tmp:
        save_file({k: v.detach().float().contiguous() for k, v in model.encoder.state_dict().items()}, str(tmp), metadata=metadata)
    state.unlink(missing_ok=True)
    console.print(f"wrote [b]{escape(str(out))}[/] ({time.perf_counter() - t0:.0f} s); train with `v2r train --init-vit {escape(str(out))}`")
    return history[-1] if history else {}
