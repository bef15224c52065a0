"""The Perceiver Resampler ψ (Flamingo, Alayrac et al. 2022): a video's space-time tokens → a few latents.

Learned latents attend to the frame tokens concatenated with the latents themselves (Flamingo's choice, so a
latent can also read the others), and a learned time embedding is added to each frame's tokens so the latents
know the order of frames. Attention matrices are (L × (T·N + L)) instead of (T·N)², which is what makes
16 + 8 frames of 196 tokens trainable (paper §III-C).
"""

from __future__ import annotations

import torch
from einops import rearrange
from torch import nn

from v2r.model.layers import CrossAttention, Mlp, sincos_embedding


class ResamplerBlock(nn.Module):
    def __init__(self, *, width: int, heads: int, mlp_ratio: float):
        super().__init__()
        self.norm_media = nn.LayerNorm(width, eps=1e-6)
        self.norm_latents = nn.LayerNorm(width, eps=1e-6)
        self.attn = CrossAttention(width=width, heads=heads)
        self.norm2 = nn.LayerNorm(width, eps=1e-6)
        self.mlp = Mlp(width=width, hidden=int(width * mlp_ratio))

    def forward(self, latents: torch.Tensor, media: torch.Tensor) -> torch.Tensor:
        """latents (B, L, D), media (B, T·N, D) → (B, L, D)."""
        q = self.norm_latents(latents)
        latents = latents + self.attn(q, torch.cat([self.norm_media(media), q], dim=1))
        return latents + self.mlp(self.norm2(latents))


class PerceiverResampler(nn.Module):
    def __init__(self, *, width: int, depth: int, heads: int, num_latents: int, num_frames: int, mlp_ratio: float = 4.0):
        super().__init__()
        self.latents = nn.Parameter(torch.randn(num_latents, width) * 0.02)
        # Learned, started from a sine-cosine table (as the ViT's positions): at N(0, 0.02²) the frames' order was a
        # few percent of a LayerNorm'd token, too faint for the latents to tell which way the arm moves.
        self.time_embed = nn.Parameter(sincos_embedding(torch.arange(num_frames), width)[:, None])
        self.blocks = nn.ModuleList(ResamplerBlock(width=width, heads=heads, mlp_ratio=mlp_ratio) for _ in range(depth))
        self.norm = nn.LayerNorm(width, eps=1e-6)

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        """frame tokens (B, T, N, D) → latents (B, L, D)."""
        t = frames.shape[1]
        if t > self.time_embed.shape[0]:
            raise ValueError(f"resampler was built for {self.time_embed.shape[0]} frames, got {t}")
        media = rearrange(frames + self.time_embed[:t], "b t n d -> b (t n) d")
        x = self.latents.expand(frames.shape[0], -1, -1)
        for block in self.blocks:
            x = block(x, media)
        return self.norm(x)
