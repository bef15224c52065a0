"""Temporal cycle-consistency loss (Dwibedi et al. 2019), the paper's video alignment loss (§III-E (2))."""

from __future__ import annotations

from contextlib import nullcontext

import torch


def without_autocast(device: torch.device):
    """A context that computes in the tensors' own dtype even inside a bf16 autocast region (``.float()`` alone
    does not leave one); a no-op on devices autocast does not know (meta)."""
    return torch.autocast(device.type, enabled=False) if torch.amp.is_autocast_available(device.type) else nullcontext()


def _squared_distances(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """‖a_i − b_k‖² (B, T1, T2); written out rather than cdist(...)² whose sqrt has an infinite gradient at 0."""
    return (a.square().sum(-1, keepdim=True) + b.square().sum(-1)[:, None, :] - 2 * a @ b.transpose(1, 2)).clamp_min(0)


def _cycle_back_error(
    u: torch.Tensor, v: torch.Tensor, *, temperature: float, divide_by_dim: bool, normalize_indices: bool, variance_aware: bool
) -> torch.Tensor:
    """Mean over the frames i of u of the cycle-back regression error u → v → u, per batch item → (B,)."""
    scale = (u.shape[-1] if divide_by_dim else 1.0) * temperature
    # Eq. 1: α_k = softmax_k(−‖u_i − v_k‖²); ṽ_i = Σ_k α_k v_k
    alpha = torch.softmax(-_squared_distances(u, v) / scale, dim=-1)  # (B, T1, T2)
    v_tilde = alpha @ v  # (B, T1, D)
    # cycle back: β_j = softmax_j(−‖ṽ_i − u_j‖²); μ_i = Σ_j β_j · j
    beta = torch.softmax(-_squared_distances(v_tilde, u) / scale, dim=-1)  # (B, T1, T1)
    t1 = u.shape[1]
    idx = torch.arange(t1, device=u.device, dtype=u.dtype)
    if normalize_indices:
        idx = idx / max(t1 - 1, 1)
    mu = beta @ idx  # (B, T1)
    err = (mu - idx).square()
    if variance_aware:
        # The TCC authors' "regression with variance": (i − μ)²/σ² + λ·log σ², with σ² the variance of β.
        var = (beta * (idx[None, None, :] - mu[..., None]).square()).sum(-1).clamp_min(1e-6)
        err = err / var + 1e-3 * var.log()
    return err.mean(-1)


def tcc_loss(
    u: torch.Tensor,
    v: torch.Tensor,
    *,
    temperature: float = 1.0,
    divide_by_dim: bool = False,
    normalize_indices: bool = False,
    variance_aware: bool = False,
) -> torch.Tensor:
    """L_TCC = (L(E_p, E_r) + L(E_r, E_p)) / 2, averaged over the batch (paper Eq. 1–3).

    u (B, T1, D) and v (B, T2, D) are per-frame embeddings of two videos of the same task. For each frame i of
    u, the soft nearest neighbour in v is found and mapped back to a soft frame index μ_i in u; the loss is the
    mean of (μ_i − i)² with integer frame indices. The defaults are the paper's form; the options are the TCC
    authors' variants (distances divided by D, a softmax temperature, indices in [0, 1], variance-aware).
    """
    kw = dict(temperature=temperature, divide_by_dim=divide_by_dim, normalize_indices=normalize_indices, variance_aware=variance_aware)
    # In fp32 even under bf16 autocast: ‖a‖² + ‖b‖² − 2a·b cancels catastrophically in bf16 once the embeddings
    # share a large common part (tests/test_losses.py), and .float() alone does not leave autocast.
    with without_autocast(u.device):
        u, v = u.float(), v.float()
        return ((_cycle_back_error(u, v, **kw) + _cycle_back_error(v, u, **kw)) / 2).mean()
