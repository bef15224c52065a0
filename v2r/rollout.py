"""Closed loop: a policy, prompted by a video, acting in a PyBullet scene until it terminates.

The camera renders at the training data's image size and frames are resized to the model's size exactly as
the training loader does, so the policy sees what it was trained on. The first action of each predicted
chunk (horizon Hz) is executed, then the policy looks again (the paper's closed loop). Several prompts chain
into a long-horizon task (paper appendix): when the policy terminates one, the next prompt is loaded and the
scene goes on as it is.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from v2r.actions import Mode, make_action
from v2r.data.prompt import square_resize

DEFAULT_MAX_STEPS = 120  # 24 s at 5 Hz: every scripted expert finishes well within it
# An arm step that moves the end effector less than this stands still. The robot expert's recorded actions do so
# in 19% of its steps (data/paper9: waiting for the gripper, the last millimetres of a precise approach); a policy
# that does it for most of a rollout has stalled.
STILL_M = 0.003


def is_still(action: np.ndarray) -> bool:
    """An arm step (not a terminate) whose motion moves the end effector less than ``STILL_M``."""
    return int(action[0]) != Mode.TERMINATE and float(np.linalg.norm(action[1:4])) < STILL_M


class TerminateGate:
    """Counts a terminate once the policy has said it at ``after`` consecutive steps (1: at once, the paper's
    loop). Until then the arm holds still for a step, keeping its gripper as it was, and the policy looks again,
    as at the hold steps it was trained on (``TrainConfig.final_hold_steps``). One per episode, shared by the
    closed loop here and ``v2r serve``, so both act alike."""

    def __init__(self, after: int = 1):
        from v2r.errors import UserError

        if after < 1:
            raise UserError(f"--terminate-after must be ≥ 1, got {after}")
        self.after = after
        self.said = 0  # consecutive steps at which the policy said terminate
        self.closedness = 0.0  # the gripper command in force (every scene starts with the gripper open)

    def __call__(self, action: np.ndarray) -> np.ndarray:
        """The action to execute for the policy's ``action``: itself, or a hold while a terminate is unconfirmed."""
        mode = int(action[0])
        self.said = self.said + 1 if mode == Mode.TERMINATE else 0
        if 0 < self.said < self.after:
            return make_action(Mode.ARM, closedness=self.closedness)
        if mode != Mode.TERMINATE:
            self.closedness = float(action[7])
        return action


def prepare_for_inference(
    model: torch.nn.Module, precision: str = "auto", *, pack: bool = True, decoding: str | None = None
) -> tuple[torch.nn.Module, str]:
    """Put a loaded policy in eval mode at the precision it will run at → (model, the precision chosen).

    bf16 casts the weights themselves, once: autocast casts every weight again at every control step (paper
    preset, cached step: 10.7 Hz with bf16 weights, 10.0 Hz under autocast). ``auto`` picks bf16 for wide models and
    fp32 for narrow ones, as measured by benchmarks/control_rate.py (at width 128 the matrices are too small
    for AMX to pay off), and fp32 wherever bf16 is emulated (``v2r.train.native_bf16``). On a CPU, bf16 also
    packs every linear layer's weight once (``pack``, see ``PackedLinear``). ``decoding`` sets how a Vid2Robot
    policy turns its bin logits into actions (``v2r.actions.decode_logits``; None: the default, ``ensemble``); BC-Z,
    a regression, has no bins, and ``ensemble`` or not is all it reads of it (``BCZ.act``).
    The model is for inference only afterwards: do not train, move or save it."""
    from v2r.actions import resolve_decoding
    from v2r.errors import UserError

    if precision not in ("auto", "fp32", "bf16"):
        raise UserError(f"--precision {precision!r}: choose auto, fp32 or bf16")
    decoding = resolve_decoding(decoding)
    model.decoding = decoding  # both policies read it in act (BCZ: ensemble or the newest chunk)
    if precision == "auto":
        from v2r.train import native_bf16

        width = getattr(model.config.model, "width", 0) if type(model).__name__ == "Vid2Robot" else 0
        precision = "bf16" if width >= 384 and native_bf16(next(model.parameters()).device) else "fp32"
    model = model.eval().to(torch.bfloat16 if precision == "bf16" else torch.float32)
    if pack and precision == "bf16" and PackedLinear.available(model):
        for module in list(model.modules()):
            for name, child in list(module.named_children()):
                if type(child) is torch.nn.Linear:
                    setattr(module, name, PackedLinear(child))
    return model, precision


class PackedLinear(torch.nn.Module):
    """A bf16 ``nn.Linear`` whose weight is reordered once into oneDNN's blocked layout.

    ``F.linear`` on bf16 CPU tensors reorders the weight on every call; for the paper preset's cached control step
    that is most of the time its matrix products take (benchmarks/control_rate.py: 1.25× faster packed, the
    same argmax bins). The layout is opaque, so the module holds no parameters: inference only."""

    def __init__(self, linear: torch.nn.Linear, rows_hint: int = 256):
        super().__init__()
        self.in_features, self.out_features = linear.in_features, linear.out_features
        self.packed_weight = torch.ops.mkldnn._reorder_linear_weight(linear.weight.detach(), rows_hint)
        self.bias = None if linear.bias is None else linear.bias.detach()

    @staticmethod
    def available(model: torch.nn.Module) -> bool:
        p = next(model.parameters(), None)
        return p is not None and p.device.type == "cpu" and torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.ops.mkldnn._linear_pointwise(x.reshape(-1, self.in_features), self.packed_weight, self.bias, "none", [], "")
        return y.reshape(*x.shape[:-1], self.out_features)

    def extra_repr(self) -> str:
        return f"in_features={self.in_features}, out_features={self.out_features}, packed bf16"


@dataclass
class RolloutResult:
    steps: int = 0
    terminated: bool = False
    prompt_switches: list[int] = field(default_factory=list)  # steps at which the next prompt was loaded
    evaluation: dict | None = None
    policy_ms: float = 0.0  # mean time of one policy call
    control_hz: float = 0.0  # control steps per second of the whole loop (policy + physics + rendering)
    frames: list[np.ndarray] = field(default_factory=list)  # what the camera saw, render size
    modes: list[int] = field(default_factory=list)
    still_steps: int = 0  # arm steps that moved the end effector less than STILL_M
    prompt_of_step: list[int] = field(default_factory=list)

    def summary(self) -> dict:
        out = {
            "steps": self.steps,
            "terminated": self.terminated,
            "prompt_switches": self.prompt_switches,
            "still_steps": self.still_steps,
            "policy_ms": round(self.policy_ms, 2),
            "control_hz": round(self.control_hz, 2),
        }
        if self.evaluation is not None:
            out.update(success=bool(self.evaluation["success"]), milestones=self.evaluation["milestones"], evaluation=self.evaluation)
        return out


def run_rollout(
    model: torch.nn.Module,
    env,
    prompts: list[np.ndarray],
    *,
    max_steps: int = DEFAULT_MAX_STEPS,
    keep_frames: bool = True,
    terminate_after: int = 1,
) -> RolloutResult:
    """Run ``model`` (see ``prepare_for_inference``) in ``env`` (a ``v2r.sim.env.Env``) prompted by ``prompts``
    (each (Np, S, S, 3) uint8 at the model's size) for at most ``max_steps`` control steps in all.

    A terminate counts once the policy has said it at ``terminate_after`` consecutive steps (``TerminateGate``)."""
    gate = TerminateGate(terminate_after)
    size = model.config.model.image_size
    weights = next(iter(model.parameters()), None) if hasattr(model, "parameters") else None
    device = weights.device if weights is not None else torch.device("cpu")  # the inputs go where the weights are
    result = RolloutResult()
    which = 0
    policy_time = 0.0
    start = time.perf_counter()
    with torch.no_grad():
        episode = model.start_episode(torch.from_numpy(prompts[0]).to(device))
        while result.steps < max_steps:
            frame = env.observe()
            t0 = time.perf_counter()
            out = model.act(episode, torch.from_numpy(square_resize(frame, size) if frame.shape[0] != size else frame).to(device))
            policy_time += time.perf_counter() - t0
            said = out["actions"][0].cpu().numpy()
            if keep_frames:
                result.frames.append(frame)
            result.modes.append(int(said[0]))
            result.prompt_of_step.append(which)
            result.steps += 1
            action = gate(said)
            mode = int(action[0])
            if mode == Mode.TERMINATE and which + 1 < len(prompts):
                which, gate.said = which + 1, 0
                result.prompt_switches.append(result.steps)
                episode = model.start_episode(torch.from_numpy(prompts[which]).to(device))
                continue
            env.step(action)
            result.still_steps += is_still(action)
            if mode == Mode.TERMINATE:
                result.terminated = True
                break
    judged_at_limit = not result.terminated and not getattr(model, "can_terminate", True)
    if judged_at_limit:
        # A policy without a terminate action (BC-Z) is judged where the step limit stops it, as the paper ran it.
        env.terminate()
    elapsed = time.perf_counter() - start
    result.policy_ms = 1000 * policy_time / max(result.steps, 1)
    result.control_hz = result.steps / elapsed if elapsed > 0 else 0.0
    if env.spec is not None:
        result.evaluation = env.evaluate()
        if judged_at_limit:
            result.evaluation = without_terminate_milestone(result.evaluation)
    return result


def without_terminate_milestone(evaluation: dict) -> dict:
    """A policy that cannot terminate has no last milestone (None: not applicable; the paper's Fig. 7 leaves
    BC-Z's out): its success is the third one, met at the step limit."""
    milestones = dict(evaluation["milestones"])
    milestones[list(milestones)[-1]] = None
    return {**evaluation, "milestones": milestones, "progress": sum(bool(v) for v in milestones.values())}


MODE_NAMES = {int(m): m.name.lower() for m in Mode}


def rollout_video_frames(prompts: list[np.ndarray], result: RolloutResult, panel: int = 256) -> np.ndarray:
    """Frames of the rollout video: the prompt clip (looping) beside the robot camera, with the step, the
    predicted mode and the prompt index written on them → (T, panel + caption, 2·panel, 3)."""
    import cv2

    caption = 24
    out = []
    for t, frame in enumerate(result.frames):
        p = prompts[result.prompt_of_step[t]]
        prompt_frame = p[(t // 2) % len(p)]  # each prompt frame shown for two control steps
        canvas = np.full((panel + caption, 2 * panel, 3), 255, np.uint8)
        canvas[:panel, :panel] = cv2.resize(prompt_frame, (panel, panel), interpolation=cv2.INTER_NEAREST)
        canvas[:panel, panel:] = cv2.resize(frame, (panel, panel), interpolation=cv2.INTER_LINEAR)
        label = f"prompt {result.prompt_of_step[t] + 1}/{len(prompts)}"
        text = f"{label}   step {t + 1:3d}   mode {MODE_NAMES.get(result.modes[t], result.modes[t])}"
        cv2.putText(canvas, text, (6, panel + 17), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(canvas, "prompt", (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        cv2.putText(canvas, "robot camera", (panel + 6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        out.append(canvas)
    return np.stack(out)


def write_rollout(out_dir: str | Path, prompts: list[np.ndarray], result: RolloutResult, fps: float, extra: dict | None = None) -> dict:
    """``out_dir/rollout.mp4``, ``out_dir/frames.png`` (six evenly spaced frames of it, to see at a glance) and
    ``out_dir/result.json``, each written atomically → the JSON written."""
    from v2r.data.prompt import contact_sheet
    from v2r.data.video import write_video
    from v2r.files import write_json_atomic

    out_dir = Path(out_dir)
    if result.frames:
        frames = rollout_video_frames(prompts, result)
        write_video(out_dir / "rollout.mp4", frames, fps=fps)
        picked = np.unique(np.linspace(0, len(frames) - 1, 6).round().astype(int))
        contact_sheet(frames[picked], out_dir / "frames.png", columns=2)
    summary = {**(extra or {}), **result.summary()}
    write_json_atomic(out_dir / "result.json", summary)
    return summary
