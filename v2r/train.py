"""``v2r train``: behaviour cloning on paired videos with the paper's auxiliary losses (§III-E, Table V).

One run lives in one directory::

    RUN/metrics.jsonl                       one JSON object per logged step ("split": "train" or "val")
    RUN/checkpoints/step_000500/            model.safetensors, config.json (the model's, see v2r.checkpoint),
                                            trainer.safetensors (optimizer tensors), trainer.json (the rest)
    RUN/checkpoints/last                    → the newest step directory
    RUN/tensorboard/                        only if the tensorboard package is installed

Exact resumption needs no saved random state: the batch of step s is a function of (seed, s) (see
``v2r.data.loader``) and torch's generator is reseeded from (seed, s, rank) before every step, so the data
position and the random state of a run are both its step count. A resumed run therefore repeats an
uninterrupted run's metrics, up to float reduction order.

Multi-process runs come from ``torchrun``, which sets RANK / WORLD_SIZE / LOCAL_RANK: every rank builds the same
global batch and keeps its slice of pairs (``--batch-size`` is the global batch); gradients are averaged by DDP;
only rank 0 writes files.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import threading
import time
from collections.abc import Callable
from contextlib import ExitStack, nullcontext
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch
from rich.markup import escape
from torch import nn

from v2r.actions import ActionSpace
from v2r.config import Config, TrainConfig, check_patch_grid, get_preset
from v2r.data.episodes import Dataset, load_dataset
from v2r.data.loader import VAL_STREAM, BatchBuilder, FrameCache, PairedLoader, dataset_fingerprint
from v2r.data.sampling import PairSampler, is_eval_episode, parse_mixture, split_episodes
from v2r.errors import UserError
from v2r.files import atomic_file, fsync_path, fsync_tree, write_json_atomic

if TYPE_CHECKING:
    from rich.console import Console

AUX_LOSSES = ("tcc", "vvcl", "vtcl")
TRAINER_FORMAT = "v2r-trainer/1"


@dataclass(frozen=True)
class TrainOptions:
    """What ``v2r train`` was asked for. ``None`` means the preset's value for a new run and the checkpoint's on
    resume; an option given on resume must agree with the checkpoint (only ``steps`` may change)."""

    data: Path
    out: Path
    preset: str | None = None  # tiny when not given
    config: Config | None = None  # a whole config instead of a preset (tests, sweeps)
    policy: str | None = None  # vid2robot when not given
    steps: int | None = None
    batch_size: int | None = None
    lr: float | None = None
    mixture: str | None = None  # "robot=0.9,hindsight=0.05,colocated=0.05"
    disable_losses: tuple[str, ...] = ()
    seed: int | None = None  # 0 for a new run
    init_vit: Path | None = None
    init_from: Path | None = None  # a trained policy checkpoint to start from (its model and recipe; fresh optimizer)
    precision: str = "auto"  # auto | bf16 | fp32 (``resolve_precision``)
    device: str | None = None  # cpu | cuda; default cuda when available
    resume: bool = False
    log_every: int | None = None
    val_every: int | None = None
    checkpoint_every: int | None = None
    keep_checkpoints: int = 3  # older step directories are removed; 0 keeps all
    cache_dir: Path | None = None  # decoded-frame cache; default DATA/cache/<image size>
    image_size: int | None = None  # the frames' side in pixels (default: the preset's)
    patch_size: int | None = None  # pixels per ViT patch side (default: the preset's)
    state_frames: int | None = None  # k, the robot's frames the policy sees at each step (default: the preset's)
    fusion_depth: int | None = None  # layers of the state-prompt encoder (default: the preset's)
    decoder_depth: int | None = None  # layers of the action decoder (default: the preset's)
    terminate_weight: float | None = None  # LossConfig.terminate_weight (default: the preset's)
    extra_train: dict = field(default_factory=dict)  # further TrainConfig overrides


# ---- configuration -----------------------------------------------------------------------------------


def requested_config(opts: TrainOptions, base: Config | None = None) -> Config:
    """``opts.config``, else ``base`` (a checkpoint's config on resume), else the preset, with the command line's
    overrides applied."""
    if opts.config is not None:
        config = opts.config
    elif base is not None:
        config = base
    else:
        config = get_preset(opts.preset or "tiny")
    unknown = set(opts.disable_losses) - {"ce", *AUX_LOSSES}
    if unknown:
        raise UserError(f"unknown loss(es) to disable: {', '.join(sorted(unknown))}")
    if opts.disable_losses:
        config = config.replace(losses={name: False for name in opts.disable_losses})
    if not config.losses.enabled:
        raise UserError("every loss is switched off; keep at least one")
    if opts.terminate_weight is not None:
        if not opts.terminate_weight >= 0:
            raise UserError(f"--terminate-weight must be ≥ 0, got {opts.terminate_weight}")
        config = config.replace(losses={"terminate_weight": opts.terminate_weight})
    train: dict = dict(opts.extra_train)
    for name in ("steps", "batch_size", "lr", "log_every", "val_every", "checkpoint_every"):
        if getattr(opts, name) is not None:
            train[name] = getattr(opts, name)
    if opts.mixture is not None:
        train["mixture"] = parse_mixture(opts.mixture)
    model = {name: getattr(opts, name) for name in ("image_size", "patch_size", "state_frames", "fusion_depth", "decoder_depth")
             if getattr(opts, name) is not None}
    if model:
        config = config.replace(model=model)
        m = config.model
        for name in ("state_frames", "fusion_depth", "decoder_depth"):
            if getattr(m, name) < 1:
                raise UserError(f"--{name.replace('_', '-')} must be ≥ 1, got {getattr(m, name)}")
        check_patch_grid(m)
    if opts.policy == "bcz" and base is None and opts.config is None:
        # BC-Z trains with its own published optimiser unless the command line says otherwise, and samples
        # timesteps uniformly: it has no terminate action, so there is no final step to learn.
        from v2r.model.bcz import published_schedule

        own = {**published_schedule(train.get("batch_size", config.train.batch_size)), "final_step_fraction": 0.0, "final_hold_steps": 0}
        if "lr" in train:
            own["final_lr"] = train["lr"]
        train = {**own, **train}
    config = config.replace(train=train) if train else config
    t = config.train
    if t.steps < 1 or t.batch_size < 1 or t.timesteps_per_pair < 1:
        raise UserError(f"steps, batch size and timesteps per pair must be ≥ 1 (got {t.steps}, {t.batch_size}, {t.timesteps_per_pair})")
    if not 0 <= t.final_step_fraction < 1:
        raise UserError(f"final_step_fraction must be in [0, 1), got {t.final_step_fraction}")
    if t.final_hold_steps < 0:
        raise UserError(f"--hold-steps (final_hold_steps) must be ≥ 0, got {t.final_hold_steps}")
    if opts.extra_train.get("final_hold_steps") and t.final_step_fraction == 0:
        raise UserError(f"--hold-steps {t.final_hold_steps} has no effect: this {'policy' if opts.policy == 'bcz' else 'preset'} draws no final steps "
                        "(final_step_fraction 0), and hold steps are drawn only as final steps")
    for name in ("log_every", "val_every", "checkpoint_every"):
        if getattr(t, name) < 1:
            raise UserError(f"--{name.replace('_', '-')} must be ≥ 1, got {getattr(t, name)}")
    if t.batch_size % t.timesteps_per_pair:
        raise UserError(f"--batch-size {t.batch_size} is not a multiple of the {t.timesteps_per_pair} timesteps per pair")
    return config


def learning_rate(step: int, t: TrainConfig) -> float:
    """Linear warmup to ``lr`` over ``warmup_steps``, then a cosine to ``final_lr`` at ``steps`` (0-based step)."""
    if step < t.warmup_steps:
        return t.lr * (step + 1) / t.warmup_steps
    progress = min(1.0, (step - t.warmup_steps) / max(1, t.steps - t.warmup_steps))
    return t.final_lr + (t.lr - t.final_lr) * 0.5 * (1 + math.cos(math.pi * progress))


def make_optimizer(model: nn.Module, t: TrainConfig) -> torch.optim.AdamW:
    """AdamW; matrices (and conv kernels, embeddings) decay, biases, norms and scalars do not (as in nanoGPT)."""
    params = [p for p in model.parameters() if p.requires_grad]
    groups = [
        {"params": [p for p in params if p.ndim >= 2], "weight_decay": t.weight_decay},
        {"params": [p for p in params if p.ndim < 2], "weight_decay": 0.0},
    ]
    return torch.optim.AdamW(groups, lr=t.lr, betas=t.betas)


# ---- devices and processes ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Dist:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def init_distributed(device_type: str) -> Dist:
    """Join the process group that ``torchrun`` describes in the environment; a plain run is rank 0 of 1."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Dist()
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device_type == "cuda" else "gloo")
    return Dist(rank=dist.get_rank(), world_size=dist.get_world_size(), local_rank=int(os.environ.get("LOCAL_RANK", "0")))


def _refuse_what_bcz_lacks(opts: TrainOptions) -> None:
    """BC-Z trains an action loss and a language loss, nothing else (``--no-vtcl`` or ``--no-aux`` switches the
    language loss off): an option that would change nothing for it is refused rather than ignored."""
    moot = [f"--no-{name}" for name in ("tcc", "vvcl") if name in opts.disable_losses and set(opts.disable_losses) != set(AUX_LOSSES)]
    if opts.terminate_weight is not None:
        moot.append("--terminate-weight")
    if moot:
        raise UserError(f"{', '.join(moot)}: BC-Z has no such loss or action (it trains an action loss and a language loss; "
                        "--no-vtcl switches the language loss off)")


def resolve_device(name: str | None, local_rank: int) -> torch.device:
    if name is None:
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name not in ("cpu", "cuda", "meta"):
        raise UserError(f"--device {name!r}: choose cpu or cuda")
    if name == "cuda":
        if not torch.cuda.is_available():
            raise UserError("--device cuda: no CUDA device is available here; use --device cpu")
        torch.cuda.set_device(local_rank)
        return torch.device("cuda", local_rank)
    return torch.device(name)


def native_bf16(device: torch.device) -> bool:
    """Whether bf16 matrix products run in hardware on ``device``: a CUDA GPU with bf16, or a CPU with AMX or
    AVX512-BF16. Elsewhere PyTorch emulates them: on a 2-core AVX2 EPYC a tiny training step took 15× as long in
    bf16 as in fp32 (benchmarks/train_throughput.py), where AMX makes it faster."""
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    if device.type == "cpu":
        return any(getattr(torch.cpu, probe, lambda: False)() for probe in ("_is_amx_tile_supported", "_is_avx512_bf16_supported"))
    return False


def resolve_precision(precision: str, device: torch.device, console: "Console | None" = None) -> str:
    """``auto`` → bf16 where the device runs it natively (``native_bf16``), else fp32. An explicit bf16 is kept,
    with a warning on ``console`` where it is emulated."""
    if precision not in ("auto", "bf16", "fp32"):
        raise UserError(f"--precision {precision!r}: choose auto, bf16 or fp32")
    if precision == "auto":
        return "bf16" if native_bf16(device) else "fp32"
    if precision == "bf16" and device.type != "meta" and not native_bf16(device) and console is not None:
        console.print(f"[yellow]warning[/]: this {device.type} has no native bf16 (no AMX or AVX512-BF16): bf16 is emulated "
                      "and far slower than fp32 here; --precision auto picks fp32")
    return precision


def autocast_context(device: torch.device, precision: str):
    """bf16 autocast where the device has it (CPUs with AMX run bf16 matmuls ~7× faster than fp32). On CPU,
    attention then takes the math kernel (``v2r.model.layers.attend``): measured on the tiny preset, 64 samples,
    a step took 1.43 s in bf16 with the flash kernel, 0.88 s with the math kernel, 1.14 s in fp32 (AMX CPU).
    ``precision`` is bf16 or fp32, as ``resolve_precision`` returns it."""
    if precision not in ("bf16", "fp32"):
        raise UserError(f"--precision {precision!r}: choose bf16 or fp32")
    if precision == "fp32" or device.type == "meta":
        return nullcontext()
    if device.type == "cuda" and not native_bf16(device):
        return nullcontext()
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16)


def step_seed(seed: int, step: int, rank: int) -> int:
    return int(np.random.SeedSequence([seed, step, rank]).generate_state(1, dtype=np.uint64)[0] >> 1)


# ---- one optimisation step ---------------------------------------------------------------------------


def train_step(
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    batch: dict[str, torch.Tensor],
    *,
    lr: float,
    grad_clip: float,
    device: torch.device,
    precision: str,
) -> dict[str, torch.Tensor]:
    """Forward, backward, clip, AdamW update → the model's metrics plus ``grad_norm`` (detached tensors)."""
    for group in optimizer.param_groups:
        group["lr"] = lr
    batch = {k: v.to(device, non_blocking=True) for k, v in batch.items()}
    model.train()
    with autocast_context(device, precision):
        loss, metrics = model(batch)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip) if grad_clip > 0 else torch.zeros(())
    optimizer.step()
    return {**metrics, "grad_norm": grad_norm.detach()}


@torch.no_grad()
def evaluate(model: nn.Module, loader: PairedLoader, batches: int, *, device: torch.device, precision: str) -> dict[str, float]:
    """Mean metrics over a fixed set of validation batches (no augmentation; the same batches every time)."""
    model.eval()
    totals: dict[str, float] = {}
    for i in range(batches):
        batch = {k: v.to(device) for k, v in loader.batch(i).items()}
        with autocast_context(device, precision):
            _, metrics = model(batch)
        for k, v in metrics.items():
            totals[k] = totals.get(k, 0.0) + float(v)
    return {k: v / batches for k, v in totals.items()}


# ---- checkpoints -------------------------------------------------------------------------------------


def checkpoint_root(out: Path) -> Path:
    return Path(out) / "checkpoints"


def latest_checkpoint(out: Path) -> Path | None:
    """The newest whole step directory (partial ones never carry a final name: they are renamed into place)."""
    steps = [p for p in step_checkpoints(out) if (p / "trainer.json").is_file()]
    return steps[-1] if steps else None


def step_checkpoints(out: Path) -> list[Path]:
    """``checkpoints/step_N`` by N (as text, step_1000000 would sort before step_999999)."""
    root = checkpoint_root(out)
    found = [p for p in root.glob("step_*") if p.name[5:].isdigit()] if root.is_dir() else []
    return sorted(found, key=lambda p: int(p.name[5:]))


def optimizer_state(optimizer: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    """An optimizer's state as safetensors-ready tensors plus a JSON-ready rest (no pickle)."""
    sd = optimizer.state_dict()
    tensors, scalars = {}, {}
    for pid, state in sd["state"].items():
        for k, v in state.items():
            if torch.is_tensor(v):
                tensors[f"optimizer.{pid}.{k}"] = v.detach().cpu().contiguous()
            else:
                scalars.setdefault(str(pid), {})[k] = v
    return tensors, {"param_groups": sd["param_groups"], "scalars": scalars}


def load_optimizer_state(optimizer: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], rest: dict) -> None:
    state: dict[int, dict] = {}
    for key, v in tensors.items():
        _, pid, name = key.split(".", 2)
        state.setdefault(int(pid), {})[name] = v
    for pid, values in rest["scalars"].items():
        state.setdefault(int(pid), {}).update(values)
    optimizer.load_state_dict({"state": state, "param_groups": rest["param_groups"]})


def save_training_checkpoint(
    out: Path, step: int, model: nn.Module, config: Config, action_space: ActionSpace, optimizer: torch.optim.Optimizer,
    *, policy_extra: dict, trainer: dict, keep: int,
) -> Path:
    """Write ``checkpoints/step_XXXXXX`` whole under a temporary name, rename it into place, point ``last`` at it.

    A failure (a full disk) removes the temporary directory and raises a ``UserError``; the previous checkpoints
    and ``last`` stay as they were.
    """
    from safetensors.torch import save_file

    from v2r.checkpoint import save_checkpoint

    root = checkpoint_root(out)
    final = root / f"step_{step:06d}"
    tmp = root / f".tmp-step_{step:06d}-{os.getpid()}"
    try:
        root.mkdir(parents=True, exist_ok=True)
        for leftover in root.glob(".*"):  # of a save that was killed mid-way; rank 0 is the only writer
            if leftover.is_dir() and not leftover.is_symlink():
                shutil.rmtree(leftover, ignore_errors=True)
            else:
                leftover.unlink(missing_ok=True)
        save_checkpoint(tmp, model, config, action_space, extra=policy_extra)
        tensors, rest = optimizer_state(optimizer)
        save_file(tensors, str(tmp / "trainer.safetensors"))
        write_json_atomic(tmp / "trainer.json", {"format": TRAINER_FORMAT, **trainer, "optimizer": rest})
        fsync_tree(tmp)
        if final.exists():  # e.g. Ctrl-C right after a periodic checkpoint of the same step
            shutil.rmtree(final)
        os.rename(tmp, final)
        link = root / f".last-{os.getpid()}"
        link.unlink(missing_ok=True)
        os.symlink(final.name, link)
        os.replace(link, root / "last")
        fsync_path(root)
    except OSError as e:
        shutil.rmtree(tmp, ignore_errors=True)
        raise UserError(f"{final}: could not write the checkpoint ({e.strerror or e}); earlier checkpoints are intact") from None
    if keep > 0:
        for old in step_checkpoints(out)[:-keep]:
            shutil.rmtree(old, ignore_errors=True)
    return final


def load_training_checkpoint(path: Path, device: torch.device) -> tuple[nn.Module, Config, ActionSpace, dict, dict, dict]:
    """→ (model, config, action space, config.json extras, trainer.json, optimizer tensors)."""
    from safetensors.torch import load_file

    from v2r.checkpoint import load_checkpoint

    model, config, action_space, extra = load_checkpoint(path, device=device)
    try:
        trainer = json.loads((path / "trainer.json").read_text())
        tensors = load_file(str(path / "trainer.safetensors"))
    except (OSError, ValueError) as e:
        raise UserError(f"{path}: unreadable trainer state ({e})") from None
    if trainer.get("format") != TRAINER_FORMAT:
        raise UserError(f"{path / 'trainer.json'}: format {trainer.get('format')!r}, expected {TRAINER_FORMAT!r}")
    return model, config, action_space, extra, trainer, tensors


def _config_differences(a: Config, b: Config) -> list[str]:
    """Fields in which two configs differ, as ``section.field``; the step count may change on resume."""
    da, db = a.to_dict(), b.to_dict()
    out = []
    for section in (name for name, value in da.items() if isinstance(value, dict)):
        for k in da[section]:
            if (section, k) != ("train", "steps") and da[section][k] != db.get(section, {}).get(k):
                out.append(f"{section}.{k}")
    return out


# ---- metrics -----------------------------------------------------------------------------------------


class MetricsLog:
    """``RUN/metrics.jsonl`` (and TensorBoard when installed); on resume, lines past the checkpoint are dropped
    so that the file reads as one uninterrupted run."""

    def __init__(self, out: Path, resume_step: int | None):
        self.path = Path(out) / "metrics.jsonl"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if resume_step is not None and self.path.is_file():
            kept = [line for line in self.path.read_text().splitlines() if line.strip() and json.loads(line)["step"] <= resume_step]
            with atomic_file(self.path) as tmp:
                tmp.write_text("".join(line + "\n" for line in kept))
        elif resume_step is None:
            self.path.unlink(missing_ok=True)
        self.file = open(self.path, "a")
        self.tensorboard = None
        try:
            from torch.utils.tensorboard import SummaryWriter

            self.tensorboard = SummaryWriter(str(Path(out) / "tensorboard"), purge_step=resume_step)
        except ImportError:
            pass  # TensorBoard is optional

    def write(self, record: dict) -> None:
        self.file.write(json.dumps(record) + "\n")
        self.file.flush()
        if self.tensorboard is not None:
            for k, v in record.items():
                if isinstance(v, (int, float)) and k != "step":
                    self.tensorboard.add_scalar(f"{record['split']}/{k}", v, record["step"])

    def close(self) -> None:
        self.file.close()
        if self.tensorboard is not None:
            self.tensorboard.close()


def _all_reduce_mean(values: dict[str, float], dist_info: Dist) -> dict[str, float]:
    if dist_info.world_size == 1:
        return values
    import torch.distributed as dist

    keys = sorted(values)
    t = torch.tensor([values[k] for k in keys], dtype=torch.float64)
    dist.all_reduce(t)
    return {k: float(v) / dist_info.world_size for k, v in zip(keys, t)}


def _any_rank(flag: bool, dist_info: Dist) -> bool:
    if dist_info.world_size == 1:
        return flag
    import torch.distributed as dist

    t = torch.tensor([int(flag)])
    dist.all_reduce(t)
    return bool(t.item())


class _StopSignal:
    """SIGINT / SIGTERM ask the loop to checkpoint and stop after the current step; a second one stops at once."""

    def __init__(self):
        self.requested = False
        self.name = ""
        self._previous: dict[int, object] = {}

    def __enter__(self) -> "_StopSignal":
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        self.name = signal.Signals(signum).name

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


# ---- the run -----------------------------------------------------------------------------------------


@dataclass
class TrainResult:
    status: str  # "finished" or "interrupted"
    step: int
    checkpoint: Path | None
    last_metrics: dict


def _data(opts: TrainOptions, config: Config, action_space: ActionSpace, dataset: Dataset, dist_info: Dist):
    t = config.train
    held_out = [r["id"] for r in dataset.records if is_eval_episode(r)]
    if held_out:
        raise UserError(
            f"{dataset.root}: {len(held_out)} episodes (e.g. {held_out[0]}) have evaluation seeds (≥ 2^40, see v2r.seeds); "
            "evaluation scenes are never trained on: remove them from the dataset"
        )
    train_records, val_records = split_episodes(dataset.records, val_fraction=t.val_fraction, seed=opts.seed)
    sampler = PairSampler(train_records, t.mixture, name=f"training ({dataset.root})")
    cache = FrameCache(dataset, config.model.image_size, opts.cache_dir)
    builder = BatchBuilder(dataset, config, action_space, cache)
    pairs = t.batch_size // t.timesteps_per_pair
    if pairs % dist_info.world_size:
        raise UserError(f"--batch-size {t.batch_size} gives {pairs} pairs, which do not split over {dist_info.world_size} processes")
    common = dict(pairs_per_batch=pairs, samples_per_pair=t.timesteps_per_pair, seed=opts.seed, rank=dist_info.rank, world_size=dist_info.world_size)
    train_loader = PairedLoader(sampler, builder, augment=True, final_step_fraction=t.final_step_fraction, final_hold_steps=t.final_hold_steps, **common)
    val_loader = None
    if val_records and t.val_batches > 0:
        try:
            val_sampler = PairSampler(val_records, t.mixture, name="validation", strict=False)
            val_loader = PairedLoader(val_sampler, builder, augment=False, stream=VAL_STREAM, **common)
        except UserError:
            val_loader = None  # a validation split with no pairs at all: train without validation
    used = sorted({r["id"] for r in train_records + val_records})
    return train_loader, val_loader, cache, used, len(train_records), val_records


def train(
    opts: TrainOptions,
    console: "Console | None" = None,
    on_step: Callable[[int, dict[str, float]], None] | None = None,
) -> TrainResult:
    """Train (or resume) a run; see the module docstring. ``on_step(step, metrics)`` is called after every step."""
    from rich.console import Console

    from v2r.checkpoint import build_policy

    device = resolve_device(opts.device, int(os.environ.get("LOCAL_RANK", "0")))
    dist_info = init_distributed(device.type)
    console = console if console is not None else Console()
    if not dist_info.is_main:
        console = Console(quiet=True)
    precision = resolve_precision(opts.precision, device, console)
    out = Path(opts.out)
    if opts.keep_checkpoints < 0:
        raise UserError(f"--keep-checkpoints must be ≥ 0 (0 keeps all), got {opts.keep_checkpoints}")
    dataset = load_dataset(opts.data)
    if warning := dataset.index_warning():
        console.print(f"[yellow]warning[/]: {escape(warning)}")
    action_space = ActionSpace.from_dict(dataset.meta["action_space"])
    fingerprint = dataset_fingerprint(dataset)

    latest = latest_checkpoint(out)
    if latest is not None and not opts.resume:
        raise UserError(f"{out} already holds a run (last checkpoint {latest.name}); pass --resume to continue it or choose another --out")
    start = 0
    init_vit = None  # where φ started, for the checkpoint's record
    init_from = None  # the policy checkpoint this run started from, for the checkpoint's record
    pretrained_on: set[int] | None = None  # the episode seeds φ was pretrained on, where its file lists them
    resuming = opts.resume and latest is not None
    if not resuming and opts.seed is None:
        opts = replace(opts, seed=0)
    if resuming:
        model, saved, saved_space, extra, trainer_state, opt_tensors = load_training_checkpoint(latest, device)
        asked = opts.config.preset if opts.config is not None else opts.preset
        if asked is not None and asked != saved.preset:
            raise UserError(f"{latest}: a checkpoint of the {saved.preset!r} preset, not {asked!r}; resume with --preset {saved.preset}")
        config = requested_config(opts, base=saved)
        diff = _config_differences(saved, config)
        if diff:
            raise UserError(f"{latest}: trained with another configuration ({', '.join(diff[:6])} differ); resume with the same options")
        if saved_space != action_space:
            raise UserError(f"{latest}: trained with other action ranges than {opts.data}")
        if extra.get("data", {}).get("fingerprint") != fingerprint:
            raise UserError(f"{latest}: trained on another dataset than {opts.data} (fingerprint differs)")
        for key in ("image_size", "control_hz"):  # the same episodes collected at another size or rate fingerprint alike
            if key in extra.get("data", {}) and extra["data"][key] != dataset.meta.get(key):
                raise UserError(f"{latest}: trained on data of {key} {extra['data'][key]}, and {opts.data} has {dataset.meta.get(key)}")
        policy = extra.get("policy", "vid2robot")
        if opts.policy is not None and opts.policy != policy:
            raise UserError(f"{latest}: a {policy!r} policy, not {opts.policy!r}; resume with --policy {policy} or leave it out")
        start = int(trainer_state["step"])
        if opts.seed is not None and trainer_state.get("seed") != opts.seed:
            raise UserError(f"{latest}: trained with --seed {trainer_state.get('seed')}, not {opts.seed}; a run resumes with its own seed")
        opts = replace(opts, seed=trainer_state["seed"])
        optimizer = make_optimizer(model, config.train)
        load_optimizer_state(optimizer, opt_tensors, trainer_state["optimizer"])
        init_vit = extra.get("init_vit")
        init_from = extra.get("init_from")
        if opts.init_from is not None and _sha256(Path(opts.init_from) / "model.safetensors", "--init-from") != (init_from or {}).get("sha256"):
            started = f"from {init_from['path']}" if init_from else "without --init-from"
            raise UserError(f"{latest}: this run started {started}, not from {opts.init_from}; resume without --init-from")
        if opts.init_vit is not None and _sha256(opts.init_vit) != (init_vit or {}).get("sha256"):
            started = f"from {init_vit['path']}" if init_vit else "without --init-vit"
            raise UserError(f"{latest}: its image encoder started {started}, not from {opts.init_vit}; resume without --init-vit")
        saved_precision = trainer_state.get("precision")
        if saved_precision is not None and saved_precision != precision:
            console.print(f"[yellow]warning[/]: this run trained in {saved_precision} until step {trainer_state['step']} and continues in {precision}"
                          + (" (what --precision auto picks on this machine)" if opts.precision == "auto" else "")
                          + f": its numbers from here differ from an uninterrupted run's; --precision {saved_precision} keeps it")
        console.print(f"resuming [b]{escape(str(out))}[/] from {latest.name}")
    elif opts.init_from is not None:
        model, config, policy, init_from = _warm_start(opts, action_space, dataset, fingerprint, console)
        model.to(device)
        optimizer = make_optimizer(model, config.train)
    else:
        config = requested_config(opts)
        policy = opts.policy or "vid2robot"
        torch.manual_seed(opts.seed)  # the same initial weights on every rank
        model = build_policy(policy, config, action_space)
        if opts.init_vit is not None:
            if not hasattr(model, "image_encoder"):
                raise UserError(f"--init-vit: the {policy} policy has no ViT image encoder")
            from v2r.model.vit import load_vit_weights

            load_vit_weights(model.image_encoder, opts.init_vit)
            init_vit = {"path": str(Path(opts.init_vit).resolve()), "sha256": _sha256(opts.init_vit)}
            pretrained_on = _pretrained_episode_seeds(opts.init_vit)
        model.to(device)
        optimizer = make_optimizer(model, config.train)
    if policy == "bcz":
        _refuse_what_bcz_lacks(opts)
    t = config.train
    if start >= t.steps:
        console.print(f"{out}: already trained for {start} of {t.steps} steps", markup=False)
        return TrainResult("finished", start, latest, {})

    train_loader, val_loader, cache, used_ids, n_train, val_records = _data(opts, config, action_space, dataset, dist_info)
    n_val = len(val_records)
    if start == 0 and init_vit is not None and pretrained_on is not None:
        seen = sum(r["seed"] in pretrained_on for r in val_records)
        init_vit["validation_episodes_seen"] = seen  # recorded, so that the run's validation numbers can be read for what they are
        if seen:
            console.print(f"[yellow]warning[/]: the image encoder was pretrained on {seen} of the {n_val} validation episodes "
                          f"(another dataset or --seed than its pretraining's): validation loss and accuracy are optimistic there")
    _warm_cache(cache, used_ids, dist_info, console)

    net: nn.Module = model
    if dist_info.world_size > 1:
        from torch.nn.parallel import DistributedDataParallel

        # Switched-off losses leave their heads without gradients, which DDP must be told to expect.
        net = DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None,
            find_unused_parameters=len(config.losses.enabled) < 4,
        )
    log = MetricsLog(out, start if start > 0 else None) if dist_info.is_main else None
    # image size and control rate of the data: rollout and eval render and step the simulator as it was collected
    # the split's seed and share too: with them, a run started from this checkpoint can tell whether it splits alike
    # the demonstrators' version: eval's prompt videos come from today's, which may not be the ones it learnt from
    policy_extra = {"data": {"fingerprint": fingerprint, "path": str(Path(opts.data).resolve()),
                             "image_size": dataset.meta.get("image_size"), "control_hz": dataset.meta.get("control_hz"),
                             "experts_version": dataset.meta.get("experts_version", 1),
                             "split": {"seed": opts.seed, "val_fraction": t.val_fraction}}}
    if init_vit is not None:
        policy_extra["init_vit"] = init_vit
    if init_from is not None:
        policy_extra["init_from"] = init_from
    trainer_base = {"seed": opts.seed, "precision": precision, "rng": "torch reseeded before each step from (seed, step, rank); data drawn from (seed, step)"}

    def checkpoint(step: int) -> Path | None:
        if not dist_info.is_main:
            return None
        path = save_training_checkpoint(
            out, step, model, config, action_space, optimizer, policy_extra={**policy_extra, "step": step},
            trainer={**trainer_base, "step": step, "data_position": {"step": step}}, keep=opts.keep_checkpoints,
        )
        if (out / "metrics.jsonl").is_file():
            from v2r.plots import training_curves

            training_curves(out / "metrics.jsonl", out / "curves.png")  # a picture of the run so far
        return path

    if dist_info.is_main:
        console.print(
            f"training [b]{policy}[/] ({config.preset}, {sum(p.numel() for p in model.parameters()) / 1e6:.2f}M parameters) "
            f"on {device} ×{dist_info.world_size}, {precision}; {n_train} training / {n_val} validation episodes, "
            f"pairs {train_loader.sampler.num_pairs}; losses {', '.join(model.loss_names)}"
        )
        stored = dataset.meta.get("image_size")
        if stored and config.model.image_size > stored:
            console.print(f"[yellow]warning[/]: {escape(str(opts.data))} stores {stored} px frames; training at {config.model.image_size} px upsamples them")
    last_ckpt: Path | None = latest if start > 0 else None
    last_metrics: dict = {}
    status = "finished"
    step = start
    window_start, window_data, window_steps = time.perf_counter(), 0.0, 0
    progress = step_progress(console)
    try:
        with _StopSignal() as stop, progress, ExitStack() as stack:
            task = progress.add_task("train", total=t.steps, completed=start, info="")
            batches = train_loader.iterate(start, t.steps)
            stack.callback(batches.close)  # stops the prefetching thread however the loop ends
            while step < t.steps:
                t0 = time.perf_counter()
                _, batch = next(batches)
                window_data += time.perf_counter() - t0
                torch.manual_seed(step_seed(opts.seed, step, dist_info.rank))
                lr = learning_rate(step, t)
                metrics = train_step(net, optimizer, batch, lr=lr, grad_clip=t.grad_clip, device=device, precision=precision)
                step += 1
                window_steps += 1
                progress.update(task, completed=step)
                values = {k: float(v) for k, v in metrics.items()}
                if on_step is not None:
                    on_step(step, values)
                stopping = _any_rank(stop.requested, dist_info)
                # Not also on stopping: the metrics file of a resumed run must read as an uninterrupted one.
                if step % t.log_every == 0 or step == t.steps:
                    values = _all_reduce_mean(values, dist_info)
                    elapsed = time.perf_counter() - window_start
                    record = {
                        "step": step, "split": "train", "lr": lr, **values,
                        "samples_per_s": window_steps * t.batch_size / elapsed, "data_share": window_data / elapsed,
                    }
                    last_metrics = record
                    if log is not None:
                        log.write(record)
                    progress.update(task, info=_summary(record))
                    if not console.is_terminal:  # logs of batch jobs get one plain line per logged step
                        eta = (t.steps - step) * t.batch_size / max(record["samples_per_s"], 1e-9)
                        console.print(f"step {step}/{t.steps} {_summary(record)} eta {_duration(eta)}", highlight=False, soft_wrap=True)
                    window_start, window_data, window_steps = time.perf_counter(), 0.0, 0
                if val_loader is not None and (step % t.val_every == 0 or step == t.steps):
                    v0 = time.perf_counter()
                    val = _all_reduce_mean(evaluate(net, val_loader, t.val_batches, device=device, precision=precision), dist_info)
                    if log is not None:
                        log.write({"step": step, "split": "val", **val})
                    progress.console.print(f"step {step}: validation loss {val['loss']:.4f}, action accuracy {val.get('action_accuracy', float('nan')):.3f}")
                    window_start += time.perf_counter() - v0  # validation is not training time
                if step % t.checkpoint_every == 0 or step == t.steps or stopping:
                    c0 = time.perf_counter()
                    last_ckpt = checkpoint(step) or last_ckpt
                    window_start += time.perf_counter() - c0
                if stopping:
                    status = "interrupted"
                    progress.console.print(f"{stop.name or 'stop'}: checkpoint written at step {step}; continue with --resume")
                    break
    finally:
        if log is not None:
            log.close()
        if dist_info.world_size > 1:
            import torch.distributed as dist

            dist.destroy_process_group()
    return TrainResult(status, step, last_ckpt, last_metrics)


def _warm_cache(cache: FrameCache, ids: list[str], dist_info: Dist, console) -> None:
    """Decode every episode once before training; ranks split the work, then all map the shared cache files."""
    from rich.progress import Progress

    mine = ids[dist_info.rank :: dist_info.world_size]
    with Progress(console=console, transient=True) as progress:
        task = progress.add_task(f"decoding frames → {cache.dir}", total=len(mine))
        cache.warm(mine, on_done=lambda: progress.advance(task))
    if dist_info.world_size > 1:
        import torch.distributed as dist

        dist.barrier()


def _warm_start(opts: TrainOptions, action_space: ActionSpace, dataset: Dataset, fingerprint: str, console) -> tuple[nn.Module, Config, str, dict]:
    """``--init-from``: a new run that starts from a trained policy's weights → (model, config, policy name, the
    record of where it started). The model and, unless the command line says otherwise, the recipe are the
    checkpoint's; the optimizer and the learning-rate schedule start afresh, from step 0."""
    from v2r.checkpoint import load_checkpoint

    path = Path(opts.init_from)
    if opts.init_vit is not None:
        raise UserError("--init-from and --init-vit: the checkpoint's image encoder is trained already; give one of them")
    model, saved, saved_space, meta = load_checkpoint(path)
    policy = meta.get("policy", "vid2robot")
    if opts.policy is not None and opts.policy != policy:
        raise UserError(f"--init-from {path}: a {policy!r} policy, not {opts.policy!r}")
    asked = opts.config.preset if opts.config is not None else opts.preset
    if asked is not None and asked != saved.preset:
        raise UserError(f"--init-from {path}: a checkpoint of the {saved.preset!r} preset, not {asked!r}")
    config = requested_config(opts, base=saved)
    differ = [d for d in _config_differences(saved, config) if d.startswith("model.")]
    if differ:
        raise UserError(f"--init-from {path}: its model differs from the one asked for ({', '.join(differ[:6])}); leave those options out")
    if saved_space != action_space:
        raise UserError(f"--init-from {path}: trained with other action ranges than {opts.data}")
    trained_on = meta.get("data") or {}
    for key in ("image_size", "control_hz"):
        if key in trained_on and trained_on[key] != dataset.meta.get(key):
            raise UserError(f"--init-from {path}: trained on data of {key} {trained_on[key]}, and {opts.data} has {dataset.meta.get(key)}")
    split = {"seed": opts.seed, "val_fraction": config.train.val_fraction}
    if trained_on.get("fingerprint") != fingerprint or trained_on.get("split") != split:
        # A split is drawn from the dataset, the seed and the share: if any differs (or is not recorded, as in
        # checkpoints older than this record), the new validation split may hold the checkpoint's training episodes.
        why = "on another dataset than" if trained_on.get("fingerprint") != fingerprint else \
              ("with another split of" if "split" in trained_on else "on an unrecorded split of")
        console.print(f"[yellow]warning[/]: {escape(str(path))} was trained {why} {escape(str(opts.data))}: "
                      "some of this run's validation episodes may be among its training episodes, so validation loss and accuracy are optimistic")
    record = {"path": str(path.resolve()), "sha256": _sha256(path / "model.safetensors", "--init-from"), "step": meta.get("step"),
              "data": trained_on, **{key: meta[key] for key in ("init_vit", "init_from") if key in meta}}
    return model.train(), config, policy, record


def _sha256(path: Path, option: str = "--init-vit") -> str:
    from v2r.files import file_sha256

    if not Path(path).is_file():
        raise UserError(f"{option} {path}: no such file")
    return file_sha256(path)


def _pretrained_episode_seeds(path: Path) -> set[int] | None:
    """The seeds of the episodes ``v2r pretrain`` trained these weights on; None for other weights, or older files."""
    from safetensors import safe_open

    with safe_open(str(path), "pt") as f:
        meta = (f.metadata() or {}).get("v2r")
    try:
        seeds = json.loads(meta).get("train_episode_seeds") if meta else None
    except (json.JSONDecodeError, AttributeError):
        return None
    return set(seeds) if isinstance(seeds, list) else None


def step_progress(console):
    """The progress bar of an optimisation loop (``v2r train``, ``v2r pretrain``): steps done of all, ETA and an
    ``info`` field for the latest losses. Drawn only on a terminal: a log file gets the printed step lines instead."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    return Progress(
        TextColumn("[b]step"), MofNCompleteColumn(), BarColumn(bar_width=24), TimeRemainingColumn(),
        TextColumn("{task.fields[info]}"), console=console, refresh_per_second=2, disable=not console.is_terminal,
    )


def _duration(seconds: float) -> str:
    seconds = int(seconds)
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


def _summary(r: dict) -> str:
    terms = " ".join(f"{k[5:]} {v:.3f}" for k, v in r.items() if k.startswith("loss_"))
    acc = f" acc {r['action_accuracy']:.3f}" if "action_accuracy" in r else ""
    return (
        f"loss {r['loss']:.4f} ({terms}){acc} lr {r['lr']:.2e} "
        f"{r['samples_per_s']:.1f} samples/s data {100 * r['data_share']:.0f}%"
    )
