"""What the benchmarks that rerun ``v2r eval``'s trials share: their options, the policy as ``v2r eval`` runs it,
the trials in the eval's order, a policy that wraps it to change or record its steps, and the rollouts of one
kind of task under a policy that watches the world as it acts (the same scenes, prompts and rollouts as the
eval's)."""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterator

import numpy as np
import torch

from v2r.checkpoint import load_checkpoint
from v2r.data.prompt import prompt_from_frames
from v2r.eval import Trial, make_prompt_video, plan_trials
from v2r.rollout import prepare_for_inference, run_rollout
from v2r.sim.env import Env
from v2r.sim.tasks import TaskSpec, get_task


def add_arguments(ap: argparse.ArgumentParser, suite_help: str = "") -> None:
    ap.add_argument("checkpoint")
    ap.add_argument("--seed", type=int, nargs="+", default=[8], help="Development seeds, not ones whose tables you report.")
    ap.add_argument("--trials", type=int, default=3, help="Rollouts per task and prompt source.")
    ap.add_argument("--prompts", default="robot,human")
    ap.add_argument("--suite", default="paper9", help=suite_help or None)
    ap.add_argument("--max-steps", type=int, default=120)
    ap.add_argument("--threads", type=int, default=1, help="Torch threads for the policy's steps.")
    ap.add_argument("--decoding", default=None, help="Vid2Robot's decoding (v2r eval --decoding; default: ensemble).")


def load_policy(args: argparse.Namespace) -> tuple[torch.nn.Module, int, float]:
    """The checkpoint ready for rollouts on ``--threads`` threads, the side its training frames were rendered at,
    their rate."""
    torch.set_num_threads(args.threads)
    model, _, _, meta = load_checkpoint(args.checkpoint)
    model = prepare_for_inference(model, decoding=args.decoding)[0]
    data = meta.get("data", {})
    return model, int(data.get("image_size", 128)), float(data.get("control_hz", 5.0))


def trials_of(args: argparse.Namespace, verb: str | None, model: torch.nn.Module,
              render_size: int) -> Iterator[tuple[int, Trial, TaskSpec, np.ndarray]]:
    """(seed, trial, its task, its prompt) for every trial of ``verb`` (None: of every task) in the eval's order."""
    config = model.config
    for seed in args.seed:
        for trial in plan_trials(args.suite, args.prompts.split(","), args.trials, seed):
            spec = get_task(trial.task)
            if verb is None or spec.verb == verb:
                video = make_prompt_video(trial, render_size)
                yield seed, trial, spec, prompt_from_frames(video, n=config.model.prompt_frames, size=config.model.image_size)


class Wrapped:
    """A Vid2Robot policy, for ``run_rollout``, that a subclass changes or records the steps of (``act``)."""

    can_terminate = True

    def __init__(self, model: torch.nn.Module):
        self.model, self.config = model, model.config

    def start_episode(self, prompt: torch.Tensor):
        return self.model.start_episode(prompt)

    def act(self, episode, frame: torch.Tensor) -> dict:
        return self.model.act(episode, frame)


class Watched(Wrapped):
    """A policy that records something of the world (``observe``) before each of the model's steps, and once more
    after the last (``at_end``)."""

    def __init__(self, model: torch.nn.Module, env: Env):
        super().__init__(model)
        self.env = env

    def act(self, episode, frame: torch.Tensor) -> dict:
        self.observe()
        return super().act(episode, frame)

    def observe(self) -> None:
        raise NotImplementedError

    def at_end(self) -> None:
        raise NotImplementedError


def watched_rollouts(args: argparse.Namespace, verb: str,
                     watch: Callable[[torch.nn.Module, Env, TaskSpec], Watched]) -> Iterator[tuple[int, Trial, Watched, bool]]:
    """(seed, trial, what was watched, success) for the rollout of every trial of ``verb``, in the eval's order;
    exits with a one-line error when the suite has none."""
    model, render_size, control_hz = load_policy(args)
    found = False
    for seed, trial, spec, prompt in trials_of(args, verb, model, render_size):
        found = True
        with Env(trial.task, trial.scene_seed, render_size, control_hz=control_hz) as env:
            watched = watch(model, env, spec)
            result = run_rollout(watched, env, [prompt], max_steps=args.max_steps, keep_frames=False)
            watched.at_end()
        yield seed, trial, watched, bool(result.evaluation["success"])
    if not found:
        raise SystemExit(f"no {verb} trials in suite {args.suite!r}")
