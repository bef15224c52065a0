"""Frozen dataclass configs and the two presets.

``paper`` is the paper's appendix Tables IV–VI exactly. ``tiny`` keeps the architecture and shrinks the numbers
so that the whole benchmark trains on a 2-core CPU; its values and why are in the README's design notes.
A ``Config`` is saved with every checkpoint (``to_dict``/``from_dict``) and rebuilt from it on load.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field, fields


@dataclass(frozen=True)
class ModelConfig:
    image_size: int = 224
    patch_size: int = 16
    # A few strided 3×3 convolutions in place of the single patchify layer: known to help small ViTs trained
    # from scratch (Xiao et al. 2021, "Early convolutions help transformers see better"). 0 = plain patchify.
    conv_stem_layers: int = 0
    width: int = 768  # D, shared by every module so tokens flow between them without projections
    vit_depth: int = 12
    vit_heads: int = 12
    mlp_ratio: float = 4.0
    prompt_frames: int = 16  # N in the paper
    state_frames: int = 8  # k in the paper
    resampler_latents: int = 64
    resampler_depth: int = 2
    resampler_heads: int = 12
    fusion_depth: int = 4  # state-prompt encoder
    fusion_heads: int = 8
    decoder_depth: int = 4  # action decoder
    decoder_heads: int = 8
    horizon: int = 4
    action_dim: int = 11
    action_bins: int = 256
    align_dim: int = 128  # TCC projector output
    embed_dim: int = 512  # contrastive (VVCL / VTCL) embedding size
    text_vocab: int = 4096  # hashed word buckets of the text tower
    text_len: int = 16
    text_depth: int = 2
    # VTCL's text side: "learned" (a small transformer over hashed words, trained with the loss) or "frozen"
    # (fixed random word vectors, averaged: a stand-in for a pretrained text tower; see v2r.model.text).
    text_tower: str = "learned"
    dropout: float = 0.0

    @property
    def tokens_per_frame(self) -> int:
        return (self.image_size // self.patch_size) ** 2


@dataclass(frozen=True)
class LossConfig:
    """Which of the paper's four losses are on (the total is the mean of the enabled ones) and TCC's options."""

    ce: bool = True
    tcc: bool = True
    vvcl: bool = True
    vtcl: bool = True
    # TCC options, all off by default = the paper's Eq. 1-3. The TCC authors' code divides distances by D,
    # applies a temperature, normalises frame indices and can use a variance-aware regression.
    tcc_temperature: float = 1.0
    tcc_divide_by_dim: bool = False
    tcc_normalize_indices: bool = False
    tcc_variance_aware: bool = False
    # Not in the paper: the weight, in L_CE's average, of the mode target of a terminate action (every other
    # target weighs 1). Only its mode is learned, so with 1 a terminate step counts 1/11 of any other step;
    # 11 makes it count as one step (README, "Learning to terminate").
    terminate_weight: float = 1.0

    @property
    def enabled(self) -> tuple[str, ...]:
        return tuple(n for n in ("ce", "tcc", "vvcl", "vtcl") if getattr(self, n))


@dataclass(frozen=True)
class AugmentConfig:
    """Photometric augmentation ranges, appendix Table VI; one draw per video."""

    crop_height: tuple[float, float] = (0.95, 1.0)
    crop_width: tuple[float, float] = (0.95, 1.0)
    brightness: tuple[float, float] = (0.9, 1.1)
    contrast: tuple[float, float] = (0.8, 1.2)
    hue: tuple[float, float] = (0.0, 0.03)
    saturation: tuple[float, float] = (0.8, 1.2)


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation, appendix Table V."""

    steps: int = 200_000
    batch_size: int = 2048  # samples (timesteps) per step
    timesteps_per_pair: int = 1  # samples that share one (prompt, robot episode) pair's encoded frames
    lr: float = 8e-5
    final_lr: float = 1e-6
    warmup_steps: int = 2000
    weight_decay: float = 0.01
    betas: tuple[float, float] = (0.9, 0.999)
    grad_clip: float = 1.0
    mixture: tuple[tuple[str, float], ...] = (("robot", 0.9), ("hindsight", 0.05), ("colocated", 0.05))
    # Not in the paper: the share of training timesteps drawn at an episode's last step, where the expert
    # terminates. Uniform draws put it at 1 in ~40 steps, too rare for a small model to learn when to stop
    # (README, "Learning to terminate"); validation batches always stay uniform.
    final_step_fraction: float = 0.0
    # Not in the paper: those final-step draws land, uniformly, on the last step or up to this many steps past it,
    # where the state repeats the last frame (the arm held still at the end, as a policy that has finished and
    # waits sees it) and the target is still terminate (README, "Learning to terminate").
    final_hold_steps: int = 0
    # Bookkeeping of `v2r train` (not in the paper): held-out share of episodes, and intervals in steps.
    val_fraction: float = 0.1
    val_batches: int = 4  # fixed validation batches, the same at every evaluation
    log_every: int = 10
    val_every: int = 500
    checkpoint_every: int = 1000


@dataclass(frozen=True)
class BCZConfig:
    """The BC-Z baseline (Jang et al. 2022). It shares ``ModelConfig``'s image size, prompt frames, horizon and
    action dimensions so both policies see the same inputs and predict the same action space."""

    base_width: int = 64  # ResNet-18 stage widths are base × (1, 2, 4, 8): 64 gives the standard ResNet-18
    embed_dim: int = 512  # the task embedding FiLM conditions on
    head_hidden: tuple[int, ...] = (256, 256)
    huber_delta: float = 1.0  # on arm deltas scaled to [-1, 1] by their ranges
    language_weight: float = 1.0


@dataclass(frozen=True)
class Config:
    preset: str = "paper"
    model: ModelConfig = field(default_factory=ModelConfig)
    losses: LossConfig = field(default_factory=LossConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    bcz: BCZConfig = field(default_factory=BCZConfig)

    def replace(self, **sections) -> "Config":
        """A copy with some sections' fields replaced: ``cfg.replace(losses={"tcc": False})``."""
        out = {}
        for name, changes in sections.items():
            section = getattr(self, name)
            out[name] = dataclasses.replace(section, **changes) if dataclasses.is_dataclass(section) else changes
        return dataclasses.replace(self, **out)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "Config":
        def build(klass, values: dict):
            if not isinstance(values, dict):
                raise ValueError(f"{klass.__name__}: {values!r} is not an object")
            defaults = klass()
            unknown = set(values) - {f.name for f in fields(klass)}
            if unknown:
                raise ValueError(f"unknown {klass.__name__} fields: {', '.join(sorted(unknown))}")
            kw = {}
            for k, v in values.items():
                default = getattr(defaults, k)
                if isinstance(default, tuple):
                    v = _tuplify(v)
                elif default is not None and not _same_kind(v, default):  # a hand-edited config fails here, not deep in a model
                    raise ValueError(f"{klass.__name__}.{k} = {v!r}, expected {type(default).__name__}")
                kw[k] = v
            return klass(**kw)

        if not isinstance(d, dict):
            raise ValueError(f"{d!r} is not an object")

        return cls(
            preset=d.get("preset", "custom"),
            model=build(ModelConfig, d.get("model", {})),
            losses=build(LossConfig, d.get("losses", {})),
            augment=build(AugmentConfig, d.get("augment", {})),
            train=build(TrainConfig, d.get("train", {})),
            bcz=build(BCZConfig, d.get("bcz", {})),
        )


def check_patch_grid(m: ModelConfig) -> None:
    """A UserError unless ``m``'s frames cut into whole patches and a patch into whole conv-stem strides."""
    from v2r.errors import UserError

    stride = 2**m.conv_stem_layers
    if m.image_size < 1 or m.patch_size < 1 or m.image_size % m.patch_size or m.patch_size % stride:
        raise UserError(f"--image-size {m.image_size} must be a multiple of --patch-size {m.patch_size}, "
                        f"and the patch size a multiple of the conv stem's stride {stride}")


def _same_kind(value, default) -> bool:
    if isinstance(default, bool) or isinstance(value, bool):
        return isinstance(value, bool) and isinstance(default, bool)
    if isinstance(default, float):
        return isinstance(value, (int, float))
    return isinstance(value, type(default))


def _tuplify(v):
    return tuple(_tuplify(x) for x in v) if isinstance(v, (list, tuple)) else v


PAPER = Config(preset="paper")

TINY = Config(
    preset="tiny",
    model=ModelConfig(
        image_size=64,
        patch_size=8,
        conv_stem_layers=2,
        width=128,
        vit_depth=4,
        vit_heads=4,
        mlp_ratio=2.0,
        prompt_frames=8,
        state_frames=4,
        resampler_latents=16,
        resampler_depth=2,
        resampler_heads=4,
        fusion_depth=2,
        fusion_heads=4,
        decoder_depth=2,
        decoder_heads=4,
        align_dim=64,
        embed_dim=128,
        text_vocab=1024,
        text_len=16,
        text_depth=1,
        text_tower="frozen",  # a learned tower stayed collapsed with the video side on this budget (README)
    ),
    # The paper's TCC regresses raw frame indices: on the shared image encoder its gradient measured 84× the
    # action loss's, so clipping the total left φ little of the action loss and the policy hardly used its camera
    # (README, "TCC's scale"). Indices in [0, 1], the TCC authors' own default, bring it to 2–4×.
    losses=LossConfig(tcc_normalize_indices=True),
    train=TrainConfig(steps=20_000, batch_size=64, timesteps_per_pair=4, lr=5e-4, final_lr=1e-5, warmup_steps=500, weight_decay=0.05,
                      final_step_fraction=0.1, final_hold_steps=2),
    bcz=BCZConfig(base_width=24, embed_dim=128),
)

PRESETS: dict[str, Config] = {"tiny": TINY, "paper": PAPER}


def get_preset(name: str) -> Config:
    from v2r.errors import UserError

    if name not in PRESETS:
        raise UserError(f"unknown preset {name!r}; choose one of: {', '.join(PRESETS)}")
    return PRESETS[name]
