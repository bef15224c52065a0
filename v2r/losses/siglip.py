"""SigLIP's sigmoid contrastive loss (Zhai et al. 2023), used for VVCL and VTCL (paper §III-E (3), (4))."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from v2r.losses.tcc import without_autocast


def siglip_loss(
    z1: torch.Tensor, z2: torch.Tensor, t: torch.Tensor | float, b: torch.Tensor | float, positives: torch.Tensor | None = None
) -> torch.Tensor:
    """σ'(Z₁, Z₂) = −(1/B) Σ_ij log σ(y_ij · (t · z1_i·z2_j + b)),  y = 2·positives − 1.

    z1, z2 (B, D) are used as given (callers L2-normalise); t is the temperature (already exponentiated) and
    b the bias. ``positives`` (B, B) bool says which pairings show the same task; by default only row i of z1
    with row i of z2 (the paper's y = 2I − 1, which is the same wherever a batch holds each task once).
    """
    with without_autocast(z1.device):  # fp32 even under bf16 autocast, like the TCC loss
        logits = (z1.float() @ z2.float().T) * t + b  # (B, B)
        if positives is None:
            positives = torch.eye(len(z1), device=z1.device, dtype=torch.bool)
        labels = 2 * positives.to(logits.dtype) - 1
        return -F.logsigmoid(labels * logits).sum() / len(z1)
