"""``v2r info``: each module's output shape and parameter count, in the layout of the paper's Table IV; and,
with ``--tasks``, the benchmark's task suites.

Shapes are measured, not computed: the model is built on PyTorch's meta device (no memory, no arithmetic)
and one sample is pushed through it, so the table always matches the code.
"""

from __future__ import annotations

import torch
from rich.console import Console
from rich.table import Table

from v2r.actions import ActionSpace
from v2r.config import get_preset

MODULES = ("image_encoder", "prompt_resampler", "state_resampler", "state_prompt_encoder", "action_decoder", "action_head")


def model_info(preset: str) -> dict:
    """{"preset", "shapes": module → output shape without batch, "params": module → count (+ "total"),
    "attention": the §III-C attention-matrix sizes}."""
    from v2r.model.vid2robot import Vid2Robot

    config = get_preset(preset)
    m = config.model
    with torch.device("meta"):
        model = Vid2Robot(config, ActionSpace(bins=m.action_bins))
        prompt = torch.zeros(1, m.prompt_frames, m.image_size, m.image_size, 3, dtype=torch.uint8)
        state = torch.zeros(1, m.state_frames, m.image_size, m.image_size, 3, dtype=torch.uint8)
        with torch.no_grad():
            prompt_tokens = model.encode_images(prompt)
            z_prompt = model.prompt_resampler(prompt_tokens)
            state_tokens = model.encode_images(state)
            z_state = model.state_resampler(state_tokens)
            z_state_prompt = model.state_prompt_encoder(z_state, z_prompt)
            decoded = model.action_decoder(model.action_queries[None], z_state_prompt)
            logits = model.action_head(decoded)
    outputs = {
        "image_encoder": prompt_tokens,
        "prompt_resampler": z_prompt,
        "state_resampler": z_state,
        "state_prompt_encoder": z_state_prompt,
        "action_decoder": decoded,
        "action_head": logits.reshape(1, m.horizon, m.action_dim, m.action_bins),
    }
    params = {name: sum(p.numel() for p in getattr(model, name).parameters()) for name in MODULES}
    params["action_queries"] = model.action_queries.numel()
    params["aux_heads"] = sum(p.numel() for p in model.aux_parameters())
    params["total"] = sum(p.numel() for p in model.parameters())
    n = m.tokens_per_frame
    video_tokens = (m.prompt_frames + m.state_frames) * n
    return {
        "preset": preset,
        "shapes": {k: list(v.shape[1:]) for k, v in outputs.items()},
        "params": params,
        "attention": {
            "video_tokens": video_tokens,
            "full_self_attention_entries": video_tokens**2,
            # the paper's count: tokens × latents per resampler (§III-C), without the latents' own keys
            "resampler_cross_attention_entries": (m.prompt_frames + m.state_frames) * n * m.resampler_latents,
        },
    }


def print_model_info(report: dict, console: Console) -> None:
    notes = {
        "image_encoder": "prompt video, each frame through φ (ViT)",
        "prompt_resampler": "Perceiver Resampler over all space-time tokens",
        "state_resampler": "same architecture, own weights, state frames",
        "state_prompt_encoder": "queries = state tokens, keys/values = prompt tokens",
        "action_decoder": "queries = action position embeddings (horizon × 11)",
        "action_head": "linear projection to bins",
    }
    table = Table(title=f"Vid2Robot, preset '{report['preset']}' (one sample)")
    table.add_column("module")
    table.add_column("output", justify="right")
    table.add_column("params", justify="right")
    table.add_column("notes")
    for name in MODULES:
        table.add_row(name, "×".join(map(str, report["shapes"][name])), f"{report['params'][name]:,}", notes[name])
    table.add_row("action_queries", "", f"{report['params']['action_queries']:,}", "learned, one per (step, dimension)")
    table.add_row("aux heads", "", f"{report['params']['aux_heads']:,}", "TCC projector, 2 attention pools, text tower, SigLIP t/b")
    table.add_row("[b]total[/b]", "", f"[b]{report['params']['total']:,}[/b]", "")
    console.print(table)
    a = report["attention"]
    console.print(
        f"Attention matrix entries (§III-C): full self-attention over all {a['video_tokens']:,} video tokens = "
        f"{a['full_self_attention_entries']:,}; two Perceiver Resamplers = {a['resampler_cross_attention_entries']:,} "
        f"({a['full_self_attention_entries'] / a['resampler_cross_attention_entries']:.0f}× fewer)."
    )


def task_suites() -> dict:
    """{"suites": suite → [{"task", "verb"}, ...]}: the names ``--suite`` and ``--task`` take."""
    from v2r.sim.tasks import SUITES, get_task

    return {"suites": {suite: [{"task": t, "verb": get_task(t).verb} for t in names] for suite, names in SUITES.items()}}


def print_tasks(report: dict, console: Console) -> None:
    paper9 = {t["task"] for t in report["suites"]["paper9"]}
    notes = {"paper9": "the paper's nine evaluation tasks (Table I)", "all": "paper9 and the training tasks beside them",
             "transfer": "prompt task @ the object that replaces its own (Table III)"}
    for suite, tasks in report["suites"].items():
        table = Table(title=f"suite '{suite}': {len(tasks)} tasks, {notes.get(suite, '')}")
        table.add_column("task")
        table.add_column("verb")
        for t in tasks:
            table.add_row(t["task"] + (" [dim](paper9)[/]" if suite == "all" and t["task"] in paper9 else ""), t["verb"])
        console.print(table)
