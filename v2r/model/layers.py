"""Transformer building blocks shared by every module of the model.

Parameter names follow timm's ViT (``norm1``, ``attn.qkv``, ``attn.proj``, ``norm2``, ``mlp.fc1``, ``mlp.fc2``)
so that pretrained ViT-B/16 weights load into the image encoder by name.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from einops import rearrange
from torch import nn


# Pixel normalisation of the common ImageNet-21k ViT-B/16 checkpoints (values in [-1, 1]); BC-Z uses it too.
PIXEL_MEAN, PIXEL_STD = 0.5, 0.5


def images_from_frames(frames: torch.Tensor, size: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """uint8 RGB frames (..., size, size, 3) → normalised images (N, 3, size, size) of ``dtype``, N = the
    product of the leading dimensions."""
    if frames.shape[-3:] != (size, size, 3):
        raise ValueError(f"frames must be (..., {size}, {size}, 3) RGB, got {tuple(frames.shape)}")
    x = rearrange(frames.reshape(-1, size, size, 3), "b h w c -> b c h w")
    if torch.is_grad_enabled():
        # The permuted (channels-last) layout carries through the conv stem, where torch 2.13's CPU GroupNorm
        # backward in bf16 is ~12x slower on it than on a contiguous one: training copies (the whole tiny step
        # 1.11x in bf16, README *Speed*). Without gradients the channels-last forward is the faster one, and the
        # rollouts stay those of the layout the shipped tables were measured with.
        x = x.contiguous()
    x = x.float()
    return ((x / 255.0 - PIXEL_MEAN) / PIXEL_STD).to(dtype)


def sincos_embedding(positions: torch.Tensor, dim: int) -> torch.Tensor:
    """Transformer sine-cosine features of ``positions`` (n,) → (n, dim): half sines, half cosines over
    frequencies 1/10000^(2i/dim). Values in [−1, 1], rms 1/√2."""
    if dim % 2:
        raise ValueError(f"a sine-cosine embedding needs an even width, got {dim}")
    omega = 1.0 / 10000 ** (torch.arange(dim // 2, dtype=torch.float64) / (dim // 2))
    angles = positions.double()[:, None] * omega[None]
    return torch.cat([angles.sin(), angles.cos()], dim=1).float()


def sincos_2d(grid: int, dim: int) -> torch.Tensor:
    """MAE's 2-D sine-cosine position embedding of a ``grid`` × ``grid`` patch grid → (grid², dim), row-major:
    half of the width encodes the row, half the column."""
    if dim % 4:
        raise ValueError(f"a 2-D sine-cosine embedding needs a width divisible by 4, got {dim}")
    rows, cols = torch.meshgrid(torch.arange(grid), torch.arange(grid), indexing="ij")
    return torch.cat([sincos_embedding(rows.flatten(), dim // 2), sincos_embedding(cols.flatten(), dim // 2)], dim=1)


class Mlp(nn.Module):
    def __init__(self, *, width: int, hidden: int, out: int | None = None, dropout: float = 0.0):
        super().__init__()
        self.fc1 = nn.Linear(width, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, out or width)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.drop(self.fc2(self.act(self.fc1(x))))


def attend(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, key_padding_mask: torch.Tensor | None = None) -> torch.Tensor:
    """Scaled dot-product attention; ``key_padding_mask`` (B, Lk) is True where a key is to be ignored.

    Training in bf16 on CPU writes attention out as two matrix products around a softmax: torch 2.13's fused
    kernels are slow there. Its bf16 flash-attention *backward* is ~3× slower than fp32 (0.20 s vs 0.07 s forward
    + backward for a (512, 4, 65, 32) attention), and with its math kernel the whole tiny training step was about
    1.3× slower than with these three ops (README *Speed*). A query whose keys are all masked averages them all
    (the fused kernels give it zeros); only an instruction without a word would be. Without gradients the flash
    kernel is the faster one (paper preset, cached control step in bf16: 10.7 Hz with it, 7.5 Hz with the math
    kernel), so inference keeps it, as does fp32 training, where the written-out form is no faster.
    """
    if q.device.type == "cpu" and q.dtype == torch.bfloat16 and torch.is_grad_enabled():
        scores = (q * q.shape[-1] ** -0.5) @ k.transpose(-1, -2)
        if key_padding_mask is not None:
            scores = scores.masked_fill(key_padding_mask[:, None, None, :], torch.finfo(scores.dtype).min)
        return scores.softmax(-1) @ v
    mask = None if key_padding_mask is None else ~key_padding_mask[:, None, None, :]
    return F.scaled_dot_product_attention(q, k, v, attn_mask=mask)


class SelfAttention(nn.Module):
    def __init__(self, *, width: int, heads: int):
        super().__init__()
        if width % heads:
            raise ValueError(f"width {width} is not divisible by heads {heads}")
        self.heads = heads
        self.qkv = nn.Linear(width, 3 * width)
        self.proj = nn.Linear(width, width)

    def forward(self, x: torch.Tensor, key_padding_mask: torch.Tensor | None = None) -> torch.Tensor:
        q, k, v = rearrange(self.qkv(x), "b l (three h d) -> three b h l d", three=3, h=self.heads)
        return self.proj(rearrange(attend(q, k, v, key_padding_mask), "b h l d -> b l (h d)"))


class CrossAttention(nn.Module):
    def __init__(self, *, width: int, heads: int):
        super().__init__()
        if width % heads:
            raise ValueError(f"width {width} is not divisible by heads {heads}")
        self.heads = heads
        self.q = nn.Linear(width, width)
        self.kv = nn.Linear(width, 2 * width)
        self.proj = nn.Linear(width, width)

    def forward(self, x: torch.Tensor, context: torch.Tensor, key_padding_mask: torch.Tensor | None = None) -> torch.Tensor:
        """x (B, Lq, D) attends to context (B, Lk, D)."""
        q = rearrange(self.q(x), "b l (h d) -> b h l d", h=self.heads)
        k, v = rearrange(self.kv(context), "b l (two h d) -> two b h l d", two=2, h=self.heads)
        return self.proj(rearrange(attend(q, k, v, key_padding_mask), "b h l d -> b l (h d)"))


class SelfAttentionBlock(nn.Module):
    """Pre-norm transformer encoder block (ViT)."""

    def __init__(self, *, width: int, heads: int, mlp_ratio: float = 4.0, dropout: float = 0.0):
        super().__init__()
        self.norm1 = nn.LayerNorm(width, eps=1e-6)
        self.attn = SelfAttention(width=width, heads=heads)
        self.norm2 = nn.LayerNorm(width, eps=1e-6)
        self.mlp = Mlp(width=width, hidden=int(width * mlp_ratio), dropout=dropout)

    def forward(self, x: torch.Tensor, key_padding_mask: torch.Tensor | None = None) -> torch.Tensor:
        x = x + self.attn(self.norm1(x), key_padding_mask)
        return x + self.mlp(self.norm2(x))


class CrossAttentionBlock(nn.Module):
    """Pre-norm transformer decoder block: queries attend to each other, then to the context, then an MLP.

    The paper's state-prompt encoder and action decoder are "4 layers of cross-attention"; we keep the
    queries' self-attention of a standard decoder layer (as ACT does) so that, e.g., the 44 action queries
    can agree on one consistent motion.
    """

    def __init__(self, *, width: int, heads: int, mlp_ratio: float = 4.0, dropout: float = 0.0):
        super().__init__()
        self.norm_self = nn.LayerNorm(width, eps=1e-6)
        self.self_attn = SelfAttention(width=width, heads=heads)
        self.norm_q = nn.LayerNorm(width, eps=1e-6)
        self.norm_ctx = nn.LayerNorm(width, eps=1e-6)
        self.cross_attn = CrossAttention(width=width, heads=heads)
        self.norm2 = nn.LayerNorm(width, eps=1e-6)
        self.mlp = Mlp(width=width, hidden=int(width * mlp_ratio), dropout=dropout)

    def forward(self, x: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        x = x + self.self_attn(self.norm_self(x))
        x = x + self.cross_attn(self.norm_q(x), self.norm_ctx(context))
        return x + self.mlp(self.norm2(x))


class CrossAttentionStack(nn.Module):
    """``depth`` decoder blocks and a final norm: the state-prompt encoder and the action decoder."""

    def __init__(self, *, width: int, depth: int, heads: int, mlp_ratio: float = 4.0, dropout: float = 0.0):
        super().__init__()
        self.blocks = nn.ModuleList(
            CrossAttentionBlock(width=width, heads=heads, mlp_ratio=mlp_ratio, dropout=dropout) for _ in range(depth)
        )
        self.norm = nn.LayerNorm(width, eps=1e-6)

    def forward(self, queries: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        """queries (B, Lq, D), context (B, Lk, D) → (B, Lq, D)."""
        x = queries
        for block in self.blocks:
            x = block(x, context)
        return self.norm(x)


class AttentionPool(nn.Module):
    """One learned query attends over a set of tokens (multi-head attention pooling, as in SigLIP's MAP head),
    then an MLP and a projection to ``out_dim``: a set of tokens → one vector."""

    def __init__(self, *, width: int, heads: int, out_dim: int, mlp_ratio: float = 4.0):
        super().__init__()
        self.query = nn.Parameter(torch.randn(1, 1, width) * 0.02)
        self.norm_ctx = nn.LayerNorm(width, eps=1e-6)
        self.attn = CrossAttention(width=width, heads=heads)
        self.norm = nn.LayerNorm(width, eps=1e-6)
        self.mlp = Mlp(width=width, hidden=int(width * mlp_ratio))
        self.out = nn.Linear(width, out_dim)

    def forward(self, tokens: torch.Tensor, key_padding_mask: torch.Tensor | None = None) -> torch.Tensor:
        """tokens (B, L, D) → (B, out_dim)."""
        x = self.attn(self.query.expand(tokens.shape[0], -1, -1), self.norm_ctx(tokens), key_padding_mask)
        x = x + self.mlp(self.norm(x))
        return self.out(x[:, 0])
