"""Vid2Robot (paper §III-C, appendix Table IV): prompt video + robot camera history → binned actions.

    prompt (P, Np) frames ─φ─▶ (P, Np, N, D) ─ψ_p─▶ z_prompt (P, L, D) ──────────────┐ keys/values
    state  (B, k)  frames ─φ─▶ (B, k, N, D)  ─ψ_s─▶ z_state  (B, L, D) ─ state-prompt encoder ─▶ (B, L, D)
                                   action queries (H·A, D) ─ action decoder (keys/values ↑) ─▶ (B, H·A, D)
                                                                        ─ action head ─▶ (B, H, A, 256)

Training adds the three auxiliary losses on the same features: TCC on alignment-pooled per-frame embeddings of
the prompt and the robot video, VVCL between attention-pooled ψ_p encodings of both videos, VTCL between those
and a text embedding of the instruction. Language never enters the policy's action path.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from einops import rearrange
from torch import nn

from v2r.actions import DEFAULT_DECODING, ActionSpace, Mode, decode_logits, ensemble_chunks, make_action
from v2r.config import Config
from v2r.losses import action_accuracy, action_ce, expected_bin_error, siglip_loss, tcc_loss
from v2r.model.layers import AttentionPool, CrossAttentionStack, Mlp, images_from_frames
from v2r.model.perceiver import PerceiverResampler
from v2r.model.text import FrozenTextEmbedding, TextEncoder
from v2r.model.vit import image_encoder

# Modules and parameters that only the auxiliary losses use; with --no-aux they receive no gradient.
AUX_MODULES = ("alignment_pool", "vvcl_pool", "vtcl_pool", "text_encoder")
AUX_PARAMETERS = ("vvcl_logit_scale", "vvcl_logit_bias", "vtcl_logit_scale", "vtcl_logit_bias")


def same_instruction(text: torch.Tensor, text_mask: torch.Tensor) -> torch.Tensor:
    """(P, P) bool: which pairs of a batch carry the same instruction (token ids and mask), i.e. show one task."""
    ids = text.masked_fill(~text_mask.bool(), -1)
    return (ids[:, None, :] == ids[None, :, :]).all(-1)


@dataclass
class Episode:
    """What a control loop keeps between steps: the prompt's latents and the recent frames' tokens."""

    z_prompt: torch.Tensor  # (1, L, D)
    frame_tokens: deque  # of (N, D), at most k
    chunks: deque  # of (H, 11, bins) bin distributions, the last H predicted (for the ensemble decoding)


class Vid2Robot(nn.Module):
    def __init__(self, config: Config, action_space: ActionSpace):
        super().__init__()
        m = config.model
        if action_space.bins != m.action_bins:
            raise ValueError(f"action space has {action_space.bins} bins but the model predicts {m.action_bins}")
        self.config = config
        self.action_space = action_space
        self.decoding = DEFAULT_DECODING  # how act/predict turn bin logits into an action (v2r.actions.decode_logits)
        self.terminate_bin = int(action_space.to_bins(make_action(Mode.TERMINATE))[0][0])
        d = m.width
        self.image_encoder = image_encoder(m)
        self.prompt_resampler = PerceiverResampler(
            width=d, depth=m.resampler_depth, heads=m.resampler_heads, num_latents=m.resampler_latents,
            num_frames=m.prompt_frames, mlp_ratio=m.mlp_ratio,
        )
        self.state_resampler = PerceiverResampler(
            width=d, depth=m.resampler_depth, heads=m.resampler_heads, num_latents=m.resampler_latents,
            num_frames=m.state_frames, mlp_ratio=m.mlp_ratio,
        )
        self.state_prompt_encoder = CrossAttentionStack(width=d, depth=m.fusion_depth, heads=m.fusion_heads, mlp_ratio=m.mlp_ratio, dropout=m.dropout)
        # ACT-style fixed action position queries: one per (horizon step, action dimension), decoded in one pass.
        self.action_queries = nn.Parameter(torch.randn(m.horizon * m.action_dim, d) * 0.02)
        self.action_decoder = CrossAttentionStack(width=d, depth=m.decoder_depth, heads=m.decoder_heads, mlp_ratio=m.mlp_ratio, dropout=m.dropout)
        self.action_head = nn.Linear(d, m.action_bins)

        # Auxiliary heads. Φ ("alignment pooling"): spatial mean of φ's tokens → 2-layer MLP projector.
        self.alignment_pool = Mlp(width=d, hidden=d, out=m.align_dim)
        self.vvcl_pool = AttentionPool(width=d, heads=m.resampler_heads, out_dim=m.embed_dim, mlp_ratio=m.mlp_ratio)
        self.vtcl_pool = AttentionPool(width=d, heads=m.resampler_heads, out_dim=m.embed_dim, mlp_ratio=m.mlp_ratio)
        if m.text_tower == "learned":
            self.text_encoder = TextEncoder(
                vocab=m.text_vocab, max_len=m.text_len, width=d, depth=m.text_depth, heads=m.resampler_heads, out_dim=m.embed_dim
            )
        elif m.text_tower == "frozen":
            self.text_encoder = FrozenTextEmbedding(vocab=m.text_vocab, out_dim=m.embed_dim)
        else:
            raise ValueError(f"text_tower must be 'learned' or 'frozen', got {m.text_tower!r}")
        # SigLIP's published initialisation: t = exp(t′) with t′ = log 10, b = −10.
        for name in ("vvcl", "vtcl"):
            setattr(self, f"{name}_logit_scale", nn.Parameter(torch.tensor(math.log(10.0))))
            setattr(self, f"{name}_logit_bias", nn.Parameter(torch.tensor(-10.0)))
        self.reset()

    # ---- encoders -------------------------------------------------------------------------------------
    def encode_images(self, frames: torch.Tensor) -> torch.Tensor:
        """φ: uint8 RGB frames (..., H, W, 3) → patch tokens (..., N, D), each frame on its own."""
        lead = frames.shape[:-3]
        # in the weights' dtype, so that a model cast to bf16 for inference takes bf16 inputs
        tokens = self.image_encoder(images_from_frames(frames, self.config.model.image_size, self.image_encoder.pos_embed.dtype))
        return tokens.reshape(*lead, *tokens.shape[1:])

    def action_logits(self, state_tokens: torch.Tensor, z_prompt: torch.Tensor) -> torch.Tensor:
        """State frame tokens (B, k, N, D) and prompt latents (B, L, D) → action logits (B, H, A, K)."""
        m = self.config.model
        z_state = self.state_resampler(state_tokens)  # (B, L, D)
        z_state_prompt = self.state_prompt_encoder(z_state, z_prompt)  # (B, L, D)
        queries = self.action_queries.expand(state_tokens.shape[0], -1, -1)
        out = self.action_decoder(queries, z_state_prompt)  # (B, H·A, D)
        return rearrange(self.action_head(out), "b (h a) k -> b h a k", h=m.horizon, a=m.action_dim)

    # ---- training -------------------------------------------------------------------------------------
    def forward(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The training loss: the mean of the enabled losses (paper: L = (L_CE + L_TCC + L_VVCL + L_VTCL) / 4).

        batch, for P (prompt, robot episode) pairs with S state samples each:
          prompt (P, Np, H, W, 3) uint8; robot_frames (F, H, W, 3) uint8, every robot frame the batch uses once;
          robot_video (P, Np) and state (P, S, k) int64 indices into robot_frames; actions (P, S, Hz, 11) int64
          bins; action_mask (P, S, Hz) bool; text (P, L) int64 and text_mask (P, L) bool.
        Each robot frame is encoded once however many state windows and the robot video share it.
        """
        losses_on = self.config.losses
        prompt_tokens = self.encode_images(batch["prompt"])  # (P, Np, N, D)
        robot_tokens = self.encode_images(batch["robot_frames"])  # (F, N, D)
        n_pairs, n_samples = batch["state"].shape[:2]
        z_prompt = self.prompt_resampler(prompt_tokens)  # (P, L, D)

        terms: dict[str, torch.Tensor] = {}
        metrics: dict[str, torch.Tensor] = {}
        if losses_on.ce:
            state_tokens = rearrange(robot_tokens[batch["state"]], "p s k n d -> (p s) k n d")
            logits = self.action_logits(state_tokens, z_prompt.repeat_interleave(n_samples, dim=0))
            targets = batch["actions"].flatten(0, 1)
            # A terminate action moves nothing (Env.step), so its other dimensions are not targets: taught, their
            # "no motion" at an episode's end showed the policy that a still arm stays still (README, "Learning
            # to terminate").
            mask = batch["action_mask"].flatten(0, 1)[..., None] & self.executed(targets)
            weights = mask.float()
            weights[..., 0] *= torch.where(targets[..., 0] == self.terminate_bin, self.config.losses.terminate_weight, 1.0)
            terms["ce"] = action_ce(logits, targets, weights)
            per_dim = action_accuracy(logits, targets, mask)
            metrics["action_accuracy"] = per_dim.mean()
            for name, acc in zip(self.action_space.names, per_dim):
                metrics[f"accuracy/{name}"] = acc
            error = expected_bin_error(logits, targets, mask) * torch.as_tensor(self.action_space.bin_width, dtype=torch.float32, device=logits.device)
            metrics["motion_error/position_mm"] = 1000 * error[1:4].mean()  # gx, gy, gz
            metrics["motion_error/rotation_mrad"] = 1000 * error[4:7].mean()  # θxy, θyz, θzx

        if losses_on.tcc or losses_on.vvcl or losses_on.vtcl:
            robot_video_tokens = robot_tokens[batch["robot_video"]]  # (P, Np, N, D)
        if losses_on.tcc:
            terms["tcc"] = tcc_loss(
                self.alignment_pool(prompt_tokens.mean(dim=2)),
                self.alignment_pool(robot_video_tokens.mean(dim=2)),
                temperature=losses_on.tcc_temperature, divide_by_dim=losses_on.tcc_divide_by_dim,
                normalize_indices=losses_on.tcc_normalize_indices, variance_aware=losses_on.tcc_variance_aware,
            )
        if losses_on.vvcl or losses_on.vtcl:
            z_robot = self.prompt_resampler(robot_video_tokens)  # ψ_p(φ(robot video)), (P, L, D)
            # The paper's positives are "the videos of robot and prompt performing the same task"; where a batch holds
            # a task twice (more pairs than tasks), those off-diagonal pairs are positives too, not negatives, and a
            # video is not pushed away from its own instruction's text.
            positives = same_instruction(batch["text"], batch["text_mask"])
        if losses_on.vvcl:
            terms["vvcl"] = siglip_loss(
                F.normalize(self.vvcl_pool(z_prompt).float(), dim=-1), F.normalize(self.vvcl_pool(z_robot).float(), dim=-1),
                self.vvcl_logit_scale.exp(), self.vvcl_logit_bias, positives,
            )
        if losses_on.vtcl:
            z_text = F.normalize(self.text_encoder(batch["text"], batch["text_mask"]).float(), dim=-1)
            t, b = self.vtcl_logit_scale.exp(), self.vtcl_logit_bias
            terms["vtcl"] = (
                siglip_loss(F.normalize(self.vtcl_pool(z_prompt).float(), dim=-1), z_text, t, b, positives)
                + siglip_loss(F.normalize(self.vtcl_pool(z_robot).float(), dim=-1), z_text, t, b, positives)
            ) / 2
        if not terms:
            raise ValueError("every loss is switched off")
        loss = torch.stack(list(terms.values())).mean()
        metrics = {"loss": loss.detach(), **{f"loss_{k}": v.detach() for k, v in terms.items()}, **{k: v.detach() for k, v in metrics.items()}}
        return loss, metrics

    def executed(self, targets: torch.Tensor) -> torch.Tensor:
        """Which target bins (..., 11) a robot carries out: all of them, except that of a terminate action only
        the mode counts → bool, shaped like ``targets``."""
        out = torch.ones_like(targets, dtype=torch.bool)
        out[..., 1:] = (targets[..., :1] != self.terminate_bin).expand_as(out[..., 1:])
        return out

    # ---- inference ------------------------------------------------------------------------------------
    # The prompt never changes during an episode and φ works per frame, so an episode keeps the prompt latents
    # and the last k frames' tokens: a control step encodes one new frame, not k + Np. The state lives in an
    # `Episode` object so that a server can run one per client; reset/set_prompt/select_action are the
    # single-episode convenience API on top of it.
    @torch.no_grad()
    def start_episode(self, prompt_frames: torch.Tensor) -> "Episode":
        """Encode the prompt video (Np, H, W, 3) uint8 once for a new episode."""
        m = self.config.model
        return Episode(z_prompt=self.prompt_resampler(self.encode_images(prompt_frames[None])),
                       frame_tokens=deque(maxlen=m.state_frames), chunks=deque(maxlen=m.horizon))

    @torch.no_grad()
    def act(self, episode: "Episode", frame: torch.Tensor) -> dict[str, torch.Tensor]:
        """One control step from the newest camera frame (H, W, 3) uint8 → ``bins`` (Hz, 11) argmax bins and
        ``actions`` (Hz, 11) decoded by ``self.decoding`` (``ensemble``: from the episode's last Hz chunks). While
        fewer than k frames exist the first is repeated, as in training."""
        episode.frame_tokens.append(self.encode_images(frame[None])[0])
        k = self.config.model.state_frames
        history = [episode.frame_tokens[0]] * (k - len(episode.frame_tokens)) + list(episode.frame_tokens)
        logits = self.action_logits(torch.stack(history)[None], episode.z_prompt)[0]
        if self.decoding == "ensemble":
            episode.chunks.append(logits.float().softmax(-1))
            logits = ensemble_chunks(list(episode.chunks)).log()
        return self._decode(logits)

    def reset(self) -> None:
        """Forget the prompt and the frame history: call at the start of every episode."""
        self._episode: Episode | None = None

    def set_prompt(self, prompt_frames: torch.Tensor) -> None:
        self._episode = self.start_episode(prompt_frames)

    def select_action(self, frame: torch.Tensor) -> dict[str, torch.Tensor]:
        if self._episode is None:
            raise RuntimeError("call set_prompt(prompt_frames) before select_action")
        return self.act(self._episode, frame)

    @torch.no_grad()
    def predict(self, prompt_frames: torch.Tensor, state_frames: torch.Tensor) -> dict[str, torch.Tensor]:
        """Uncached step: prompt (Np, H, W, 3) and the k state frames (k, H, W, 3) → as ``act``, from this one
        chunk (it keeps no episode, so ``ensemble`` decodes as ``expectation`` here)."""
        z_prompt = self.prompt_resampler(self.encode_images(prompt_frames[None]))
        logits = self.action_logits(self.encode_images(state_frames[None]), z_prompt)
        return self._decode(logits[0])

    def _decode(self, logits: torch.Tensor) -> dict[str, torch.Tensor]:
        return decode_logits(logits, self.action_space, self.decoding)

    @property
    def loss_names(self) -> tuple[str, ...]:
        """The loss terms ``forward`` trains with."""
        return self.config.losses.enabled

    def aux_parameters(self) -> list[nn.Parameter]:
        params = [p for name in AUX_MODULES for p in getattr(self, name).parameters()]
        return params + [getattr(self, name) for name in AUX_PARAMETERS]
