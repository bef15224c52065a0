"""The per-frame image encoder φ: a ViT (Dosovitskiy et al. 2020), shared by the prompt and the robot state.

Parameter names are timm's (``patch_embed.proj``, ``cls_token``, ``pos_embed``, ``blocks.N.*``, ``norm``) so that
``load_vit_weights`` can take a pretrained ViT-B/16 from a local safetensors file. The class token is kept
because pretrained position embeddings include it; it is dropped from the output, which is one token per patch.
"""

from __future__ import annotations

import math
import os

import torch
import torch.nn.functional as F
from einops import rearrange
from torch import nn

from v2r.errors import UserError
from v2r.model.layers import SelfAttentionBlock, sincos_2d


class PatchEmbed(nn.Module):
    """Image → patch tokens. ``stem_layers`` > 0 puts stride-2 3×3 convolutions before the patchify
    convolution ("early convolutions help transformers see better", Xiao et al. 2021). GroupNorm rather than
    the paper's BatchNorm: no batch statistics, so a frame encodes the same alone at rollout as in a batch."""

    def __init__(self, *, patch_size: int, width: int, stem_layers: int = 0):
        super().__init__()
        reduction = 2**stem_layers
        if patch_size % reduction:
            raise ValueError(f"patch size {patch_size} is not divisible by the conv stem's stride {reduction}")
        layers: list[nn.Module] = []
        channels = 3
        for i in range(stem_layers):
            out = width // 2 ** (stem_layers - i)
            layers += [nn.Conv2d(channels, out, 3, stride=2, padding=1, bias=False), nn.GroupNorm(8, out), nn.GELU()]
            channels = out
        self.stem = nn.Sequential(*layers)
        k = patch_size // reduction
        self.proj = nn.Conv2d(channels, width, kernel_size=k, stride=k)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """images (B, 3, H, W) float → (B, N, D)."""
        return rearrange(self.proj(self.stem(images)), "b d h w -> b (h w) d")


class ViT(nn.Module):
    def __init__(
        self,
        *,
        image_size: int,
        patch_size: int,
        width: int,
        depth: int,
        heads: int,
        mlp_ratio: float = 4.0,
        stem_layers: int = 0,
        dropout: float = 0.0,
    ):
        super().__init__()
        if image_size % patch_size:
            raise ValueError(f"image size {image_size} is not divisible by patch size {patch_size}")
        self.grid = image_size // patch_size
        self.patch_embed = PatchEmbed(patch_size=patch_size, width=width, stem_layers=stem_layers)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, width))
        # Learned, but started from MAE's 2-D sine-cosine table rather than N(0, 0.02²): trained from scratch, that
        # start was still a tenth of a patch token's scale after 3,600 steps, so where a patch is (the gripper, the
        # object) reached the policy only weakly (README, "Position and time embeddings"). Pretrained weights
        # replace it.
        pos = torch.cat([torch.zeros(1, width), sincos_2d(self.grid, width)])
        self.pos_embed = nn.Parameter(pos[None])
        self.blocks = nn.ModuleList(
            SelfAttentionBlock(width=width, heads=heads, mlp_ratio=mlp_ratio, dropout=dropout) for _ in range(depth)
        )
        self.norm = nn.LayerNorm(width, eps=1e-6)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """images (B, 3, H, W), normalised → patch tokens (B, N, D), N = (H / patch)²."""
        x = self.patch_embed(images)
        x = torch.cat([self.cls_token.expand(x.shape[0], -1, -1), x], dim=1) + self.pos_embed
        for block in self.blocks:
            x = block(x)
        return self.norm(x)[:, 1:]


def image_encoder(m) -> ViT:
    """φ as a ``ModelConfig`` describes it (the policy's, and what ``v2r pretrain`` trains for it)."""
    return ViT(image_size=m.image_size, patch_size=m.patch_size, width=m.width, depth=m.vit_depth, heads=m.vit_heads,
               mlp_ratio=m.mlp_ratio, stem_layers=m.conv_stem_layers, dropout=m.dropout)


# timm keys of a ViT classifier that the encoder does not use.
_IGNORED_PREFIXES = ("head.", "fc_norm.", "pre_logits.", "head_drop.")


def load_vit_weights(vit: ViT, path: str | os.PathLike) -> list[str]:
    """Load pretrained weights in timm naming from a safetensors file into ``vit``.

    Classifier keys (``head.*``, ``fc_norm.*``) are ignored and returned; position embeddings for another grid
    are resized bicubically (as timm does), so e.g. a 224-px checkpoint serves a 128-px encoder. Any other
    missing, unexpected or mis-shaped key is a ``UserError`` that lists them.
    """
    from safetensors.torch import load_file

    from v2r.checkpoint import state_dict_problems

    if not os.path.isfile(path):
        raise UserError(f"{path}: no such ViT weights file")
    try:
        state = load_file(str(path))
    except Exception as e:  # safetensors raises several types for a corrupt file
        raise UserError(f"{path}: not a readable safetensors file ({e})") from None
    ignored = sorted(k for k in state if k.startswith(_IGNORED_PREFIXES))
    state = {k: v for k, v in state.items() if k not in ignored}
    own = vit.state_dict()
    if "pos_embed" in state and state["pos_embed"].shape != own["pos_embed"].shape:
        state["pos_embed"] = _resize_pos_embed(state["pos_embed"], vit.grid)
    problems = state_dict_problems(own, state)
    if problems:
        raise UserError(f"{path}: does not fit this ViT: " + "; ".join(problems))
    vit.load_state_dict({k: v.to(own[k].dtype) for k, v in state.items()})
    return ignored


def _resize_pos_embed(pos: torch.Tensor, grid: int) -> torch.Tensor:
    """(1, 1 + g², D) → (1, 1 + grid², D), keeping the class token's embedding."""
    cls, patches = pos[:, :1], pos[:, 1:]
    g = math.isqrt(patches.shape[1])
    if g * g != patches.shape[1]:
        return pos  # not a square grid: left for the shape check to report
    patches = rearrange(patches, "1 (h w) d -> 1 d h w", h=g)
    patches = F.interpolate(patches.float(), size=(grid, grid), mode="bicubic", align_corners=False)
    return torch.cat([cls, rearrange(patches, "1 d h w -> 1 (h w) d").to(pos.dtype)], dim=1)
