"""BC-Z (Jang et al. 2022), the paper's baseline, on the same inputs and action space as Vid2Robot.

    prompt (P, Np) frames ─ResNet-18─▶ global pool ─ mean over time ─▶ linear ─▶ task embedding z (P, E)
    current frame (B)     ─ResNet-18, FiLM(z) in each of its four stages─▶ global pool ─ MLP (256, 256)
                                                          ─▶ per horizon step: 6 arm deltas + gripper logit

Where we follow BC-Z: a ResNet-18 policy trunk conditioned by FiLM in all four residual stages, a task embedding
from a ResNet-18 video encoder over the prompt frames, trained end to end; continuous actions regressed with a
Huber loss on the arm deltas and a log-loss on the gripper; an auxiliary loss that regresses the video
embedding onto the instruction's language embedding (cosine); no terminate action, so a rollout runs for the
step limit (``can_terminate = False``) and is judged at its end.

Where we differ, and why:
- The language embedding is a *frozen* random projection of the instruction's hashed words, not a pretrained
  sentence encoder (none can be downloaded here). Frozen matters: regressing onto a learned text tower
  would let both collapse to a constant.
- GroupNorm instead of BatchNorm (no batch statistics: a frame acts the same alone as in a batch).
- The policy sees the current frame only, as BC-Z does; it predicts Hz = 4 steps of the shared action space
  (BC-Z predicted 10 future waypoints), and the arm deltas are regressed in [-1, 1] (scaled by each
  dimension's range) so one Huber threshold suits all of them.
- It trains with BC-Z's published optimiser (``published_schedule``) on the same data and number of samples as
  Vid2Robot. BC-Z's released config also adds N(0, 0.1) noise to its unit-norm task embedding; ours is not
  normalised (its scale is free under the cosine loss), so no noise is added.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from v2r.actions import DEFAULT_DECODING, ActionSpace, Mode, ensemble_chunks
from v2r.config import Config
from v2r.losses import action_accuracy
from v2r.model.layers import images_from_frames
from v2r.model.text import frozen_word_table, mean_word_embedding

# BC-Z's published optimiser (tensor2robot, research/bcz/configs/run_train_bc_gtcond_trajectory.gin): Adam at
# a constant learning rate of 2.5e-4 with batch 32.
PUBLISHED_LR, PUBLISHED_BATCH = 2.5e-4, 32


def published_schedule(batch_size: int) -> dict:
    """TrainConfig fields for BC-Z's own optimiser at ``batch_size``: constant learning rate, no warmup, no weight
    decay (plain Adam); the rate is scaled from batch 32 by the square root of the batch ratio, the usual rule for
    Adam (linear scaling would give 0.016 at the paper's batch of 2048)."""
    lr = PUBLISHED_LR * math.sqrt(batch_size / PUBLISHED_BATCH)
    return {"lr": lr, "final_lr": lr, "warmup_steps": 0, "weight_decay": 0.0}


ARM = slice(1, 7)  # gx, gy, gz, θxy, θyz, θzx
GRIPPER = 7


def _norm(channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(min(8, channels), channels)


class FiLM(nn.Module):
    """Feature-wise linear modulation: x · (1 + γ(z)) + β(z), starting as the identity."""

    def __init__(self, *, embed_dim: int, channels: int):
        super().__init__()
        self.proj = nn.Linear(embed_dim, 2 * channels)
        nn.init.zeros_(self.proj.weight)
        nn.init.zeros_(self.proj.bias)

    def forward(self, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        gamma, beta = self.proj(z)[:, :, None, None].chunk(2, dim=1)
        return x * (1 + gamma) + beta


class BasicBlock(nn.Module):
    def __init__(self, *, cin: int, cout: int, stride: int, film_dim: int | None = None):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.norm1 = _norm(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.norm2 = _norm(cout)
        self.film = FiLM(embed_dim=film_dim, channels=cout) if film_dim else None
        self.shortcut = nn.Identity() if stride == 1 and cin == cout else nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), _norm(cout))

    def forward(self, x: torch.Tensor, z: torch.Tensor | None = None) -> torch.Tensor:
        out = self.norm2(self.conv2(F.relu(self.norm1(self.conv1(x)))))
        if self.film is not None:
            out = self.film(out, z)
        return F.relu(out + self.shortcut(x))


class ResNet18(nn.Module):
    """ResNet-18 (2 basic blocks in each of 4 stages); with ``film_dim`` the last block of every stage is FiLMed."""

    def __init__(self, *, base_width: int, film_dim: int | None = None):
        super().__init__()
        widths = [base_width * m for m in (1, 2, 4, 8)]
        self.stem = nn.Sequential(nn.Conv2d(3, base_width, 7, 2, 3, bias=False), _norm(base_width), nn.ReLU(), nn.MaxPool2d(3, 2, 1))
        blocks, cin = [], base_width
        for i, w in enumerate(widths):
            blocks += [BasicBlock(cin=cin, cout=w, stride=1 if i == 0 else 2), BasicBlock(cin=w, cout=w, stride=1, film_dim=film_dim)]
            cin = w
        self.blocks = nn.ModuleList(blocks)
        self.out_channels = widths[-1]

    def forward(self, images: torch.Tensor, z: torch.Tensor | None = None) -> torch.Tensor:
        """images (B, 3, H, W) → globally pooled features (B, 8·base)."""
        x = self.stem(images)
        for block in self.blocks:
            x = block(x, z)
        return x.mean(dim=(2, 3))


@dataclass
class BCZEpisode:
    task: torch.Tensor  # (1, E)
    chunks: deque  # of (Hz, 7) raw outputs, the last Hz predicted (for the ensemble decoding)


class BCZ(nn.Module):
    can_terminate = False  # BC-Z has no terminate action: rollouts run to the step limit

    def __init__(self, config: Config, action_space: ActionSpace):
        super().__init__()
        m, b = config.model, config.bcz
        self.config, self.action_space = config, action_space
        self.decoding = DEFAULT_DECODING  # ensemble or the newest chunk (act); set by v2r.rollout.prepare_for_inference
        self.video_encoder = ResNet18(base_width=b.base_width)
        self.video_proj = nn.Linear(self.video_encoder.out_channels, b.embed_dim)
        self.trunk = ResNet18(base_width=b.base_width, film_dim=b.embed_dim)
        layers, width = [], self.trunk.out_channels
        for hidden in b.head_hidden:
            layers += [nn.Linear(width, hidden), nn.ReLU()]
            width = hidden
        self.head = nn.Sequential(*layers, nn.Linear(width, m.horizon * 7))
        # Frozen language embedding table (see the module docstring).
        self.register_buffer("language_table", frozen_word_table(m.text_vocab, b.embed_dim, b"bcz-language"))
        low, high = torch.tensor(action_space.low), torch.tensor(action_space.high)
        self.register_buffer("arm_mid", ((low + high) / 2)[ARM], persistent=False)
        self.register_buffer("arm_half", ((high - low) / 2)[ARM], persistent=False)
        self._terminate_bin = int(action_space.to_bins(np.zeros(11))[0][0])  # the bin of mode = terminate (0)

    @property
    def _dtype(self) -> torch.dtype:
        return self.video_proj.weight.dtype  # bf16 once cast for inference

    def encode_prompt(self, prompt: torch.Tensor) -> torch.Tensor:
        """prompt frames (P, Np, H, W, 3) uint8 → task embedding (P, E)."""
        p, n = prompt.shape[:2]
        feats = self.video_encoder(images_from_frames(prompt, self.config.model.image_size, self._dtype))
        return self.video_proj(feats.reshape(p, n, -1).mean(dim=1))

    def predict_raw(self, frames: torch.Tensor, task: torch.Tensor) -> torch.Tensor:
        """current frames (B, H, W, 3) uint8 and task embeddings (B, E) → (B, Hz, 7): 6 scaled arm deltas in
        roughly [-1, 1] and a gripper logit."""
        feats = self.trunk(images_from_frames(frames, self.config.model.image_size, self._dtype), task)
        return self.head(feats).reshape(len(frames), self.config.model.horizon, 7)

    def forward(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The same batch as ``Vid2Robot.forward``; the state window's last frame is the current one."""
        b = self.config.bcz
        task = self.encode_prompt(batch["prompt"])  # (P, E)
        n_pairs, n_samples = batch["state"].shape[:2]
        frames = batch["robot_frames"][batch["state"][..., -1].flatten()]  # (P·S, H, W, 3)
        raw = self.predict_raw(frames, task.repeat_interleave(n_samples, dim=0)).float()
        bins = batch["actions"].flatten(0, 1)  # (P·S, Hz, 11)
        target = self.action_space.from_bins(bins)
        # BC-Z has no terminate action: the terminate step (and padding) carries no arm target
        mask = (batch["action_mask"].flatten(0, 1) & (bins[..., 0] != self._terminate_bin)).float()  # (P·S, Hz)
        denom = mask.sum().clamp_min(1.0)
        arm_target = (target[..., ARM] - self.arm_mid) / self.arm_half
        huber = F.huber_loss(raw[..., :6], arm_target, delta=b.huber_delta, reduction="none").mean(-1)
        grip = F.binary_cross_entropy_with_logits(raw[..., 6], target[..., GRIPPER].clamp(0, 1), reduction="none")
        arm_loss, grip_loss = (huber * mask).sum() / denom, (grip * mask).sum() / denom
        terms = {"action": arm_loss + grip_loss}
        if self.config.losses.vtcl:
            lang = mean_word_embedding(self.language_table, batch["text"], batch["text_mask"]).float()
            terms["language"] = (1 - F.cosine_similarity(task.float(), lang, dim=-1)).mean()
        loss = terms["action"] + b.language_weight * terms.get("language", 0.0)
        with torch.no_grad():
            pred_bins, _ = self.action_space.to_bins(self._actions(raw.detach()))
            per_dim = action_accuracy(F.one_hot(pred_bins, self.action_space.bins).float(), bins, mask.bool())
        metrics = {"loss": loss.detach(), **{f"loss_{k}": v.detach() for k, v in terms.items()},
                   "loss_arm": arm_loss.detach(), "loss_gripper": grip_loss.detach(), "action_accuracy": per_dim[1:8].mean()}
        for name, acc in zip(self.action_space.names[1:8], per_dim[1:8]):
            metrics[f"accuracy/{name}"] = acc
        return loss, metrics

    def _actions(self, raw: torch.Tensor) -> torch.Tensor:
        """(…, Hz, 7) network outputs → (…, Hz, 11) actions of the shared space (mode arm, base still)."""
        out = torch.zeros(*raw.shape[:-1], 11, device=raw.device)
        out[..., 0] = float(Mode.ARM)
        out[..., ARM] = raw[..., :6].float() * self.arm_half + self.arm_mid
        # a switch, as for Vid2Robot (v2r.actions.ARGMAX_ALWAYS): every demonstration's gripper is 0 or 1, and
        # an unsure one executed as its probability is a half-closed gripper that holds nothing
        out[..., GRIPPER] = (raw[..., 6] > 0).float()
        return out

    # ---- inference: the interface rollout, eval and serve use ------------------------------------------
    @torch.no_grad()
    def start_episode(self, prompt_frames: torch.Tensor) -> BCZEpisode:
        return BCZEpisode(task=self.encode_prompt(prompt_frames[None]), chunks=deque(maxlen=self.config.model.horizon))

    @torch.no_grad()
    def act(self, episode: BCZEpisode, frame: torch.Tensor) -> dict[str, torch.Tensor]:
        """One control step → ``bins`` and ``actions`` (Hz, 11). With ``decoding == "ensemble"`` the outputs are
        ACT's temporal ensemble of the episode's last Hz chunks, as Vid2Robot's are: here the mean of the raw arm
        deltas and gripper logits that each chunk predicted for a step, the gripper then switched on the mean
        logit; any other decoding executes the newest chunk (a regression has no bins to decode)."""
        raw = self.predict_raw(frame[None], episode.task)[0].float()
        if self.decoding == "ensemble":
            episode.chunks.append(raw)
            raw = ensemble_chunks(list(episode.chunks))
        actions = self._actions(raw)
        bins, _ = self.action_space.to_bins(actions)
        return {"bins": bins, "actions": self.action_space.from_bins(bins)}

    @property
    def loss_names(self) -> tuple[str, ...]:
        """The loss terms ``forward`` trains with; ``vtcl``'s switch is the language loss's."""
        return ("action", "language") if self.config.losses.vtcl else ("action",)

    def aux_parameters(self) -> list[nn.Parameter]:
        return []  # the language loss trains the video encoder itself; its table is frozen
