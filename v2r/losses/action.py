"""Action prediction loss: cross-entropy over binned actions (paper §III-E (1)), and its metrics."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def action_ce(logits: torch.Tensor, targets: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """L_CE = −Σ_τ a_τ log â_τ, averaged over every unmasked (horizon step, action dimension).

    logits (..., H, A, K) float; targets (..., H, A) int64 bins; mask (..., H) bool, False = padding past the
    episode's end (that step's A targets do not count), or (..., H, A) to leave out single targets, or float
    (..., H, A) weights (a weighted average).
    """
    logp = F.log_softmax(logits.float(), dim=-1)
    nll = -logp.gather(-1, targets.unsqueeze(-1)).squeeze(-1)  # (..., H, A)
    weights = _weights(nll, mask)
    return (nll * weights).sum() / weights.sum().clamp_min(1.0)


def _weights(per_target: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """A mask per horizon step (..., H) or per target (..., H, A) → float weights shaped like the targets."""
    if mask is None:
        return torch.ones_like(per_target, dtype=torch.float32)
    if mask.ndim == per_target.ndim - 1:
        mask = mask.unsqueeze(-1)
    return mask.expand_as(per_target).float()


@torch.no_grad()
def action_accuracy(logits: torch.Tensor, targets: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Per-dimension bin accuracy of the argmax, averaged over unmasked targets → (A,)."""
    hit = (logits.argmax(-1) == targets).float()  # (..., H, A)
    weights = _weights(hit, mask)
    dims = tuple(range(hit.ndim - 1))
    return (hit * weights).sum(dims) / weights.sum(dims).clamp_min(1.0)


@torch.no_grad()
def expected_bin_error(logits: torch.Tensor, targets: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Per-dimension mean |E[bin] − target bin| under the predicted distribution, in bins → (A,).

    Exact-bin accuracy cannot tell a near miss from a wild one on 0.4 mm bins; this can, and it is the error of
    the expectation decoding (which the ensemble applies to a mixture of chunks)."""
    k = torch.arange(logits.shape[-1], device=logits.device, dtype=torch.float32)
    err = (logits.float().softmax(-1) @ k - targets.float()).abs()  # (..., H, A)
    weights = _weights(err, mask)
    dims = tuple(range(err.ndim - 1))
    return (err * weights).sum(dims) / weights.sum(dims).clamp_min(1.0)
