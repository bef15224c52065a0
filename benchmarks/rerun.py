"""What the benchmarks that rerun ``v2r eval``'s trials of one kind of task share: their options, the policy as
``v2r eval`` runs it, and those trials with their prompts (the same scenes, prompts and rollouts as the eval's)."""

from __future__ import annotations

import argparse
from collections.abc import Iterator

import numpy as np
import torch

from v2r.checkpoint import load_checkpoint
from v2r.data.prompt import prompt_from_frames
from v2r.eval import Trial, make_prompt_video, plan_trials
from v2r.rollout import prepare_for_inference
from v2r.sim.tasks import TaskSpec, get_task


def add_arguments(ap: argparse.ArgumentParser, suite_help: str = "") -> None:
    ap.add_argument("checkpoint")
    ap.add_argument("--seed", type=int, nargs="+", default=[8], help="Development seeds, not ones whose tables you report.")
    ap.add_argument("--trials", type=int, default=3, help="Rollouts per task and prompt source.")
    ap.add_argument("--prompts", default="robot,human")
    ap.add_argument("--suite", default="paper9", help=suite_help or None)
    ap.add_argument("--max-steps", type=int, default=120)
    ap.add_argument("--decoding", default=None, help="Vid2Robot's decoding (v2r eval --decoding; default: ensemble).")


def load_policy(args: argparse.Namespace) -> tuple[torch.nn.Module, int, float]:
    """The checkpoint ready for rollouts on one thread, the side its training frames were rendered at, their rate."""
    torch.set_num_threads(1)
    model, _, _, meta = load_checkpoint(args.checkpoint)
    model = prepare_for_inference(model, decoding=args.decoding)[0]
    data = meta.get("data", {})
    return model, int(data.get("image_size", 128)), float(data.get("control_hz", 5.0))


def trials_of(args: argparse.Namespace, verb: str, model: torch.nn.Module,
              render_size: int) -> Iterator[tuple[int, Trial, TaskSpec, np.ndarray]]:
    """(seed, trial, its task, its prompt) for every trial of ``verb`` in the eval's order."""
    config = model.config
    for seed in args.seed:
        for trial in plan_trials(args.suite, args.prompts.split(","), args.trials, seed):
            spec = get_task(trial.task)
            if spec.verb == verb:
                video = make_prompt_video(trial, render_size)
                yield seed, trial, spec, prompt_from_frames(video, n=config.model.prompt_frames, size=config.model.image_size)
