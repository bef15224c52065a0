"""Which way a Vid2Robot checkpoint turns the object of a *place upright* task, and how it lets go of it.

    python benchmarks/upright_turn.py checkpoints/vid2robot-tiny --seed 8 9 10

Reruns the *place upright* trials of ``v2r eval --seed SEED --prompts PROMPTS`` (the same scenes, prompts and
rollouts) and follows the object's tilt (its own axis against world up: 90° lying, as every scene starts, 0°
upright, 180° on its top) at every step. The object lies with its top to one side or the other at random, so
standing it up takes a quarter turn one way or the other, and the expert always takes the right one. Per
rollout it prints the step of the first grasp, the object's tilt and the height of its lowest point above the
counter at the last step it was held, which way it had been turned by then (*up*, more than half way to upright:
tilt under 45°; *over*, more than half way onto its top: over 135°; *neither*), and its tilt at the end. A policy
that cannot tell the object's top from its bottom turns it *over* about as often as *up*.
"""

from __future__ import annotations

import argparse

import numpy as np
import pybullet as p
import torch
from rerun import add_arguments, load_policy, trials_of

from v2r.rollout import run_rollout
from v2r.sim.env import Env
from v2r.sim.transforms import tilt

TURNED = 45.0  # degrees from lying (90°): more than half way to upright, or onto the object's top


def way_turned(tilt_deg: float) -> str:
    """``up``, ``over`` or ``neither``: which way an object that lay on its side (90°) has been turned."""
    if tilt_deg < 90.0 - TURNED:
        return "up"
    if tilt_deg > 90.0 + TURNED:
        return "over"
    return "neither"


class Watched:
    """A policy, for ``run_rollout``, that records whether the target is held, its tilt and its lowest point."""

    can_terminate = True

    def __init__(self, model: torch.nn.Module, env: Env, target: str):
        self.model, self.env, self.target, self.config = model, env, target, model.config
        self.held: list[bool] = []
        self.tilt: list[float] = []
        self.bottom: list[float] = []

    def start_episode(self, prompt: torch.Tensor):
        return self.model.start_episode(prompt)

    def act(self, episode, frame: torch.Tensor) -> dict:
        w = self.env.world
        body = w.objects[self.target]
        _, orn = w.pose(self.target)
        self.held.append(self.env.agent.held() == (body, -1))
        self.tilt.append(float(np.rad2deg(tilt(orn))))
        self.bottom.append(float(p.getAABB(body, -1, physicsClientId=w.client)[0][2]))
        return self.model.act(episode, frame)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_arguments(ap, suite_help="paper9 (the coke can) or transfer (the water bottle)")
    args = ap.parse_args()
    model, render_size, control_hz = load_policy(args)
    rows = []
    print(f"{'task':24s} {'seed':>4s} {'prompt':>9s} {'success':>7s} {'grasped at':>10s}  "
          f"last held: {'tilt':>4s} {'low, cm':>7s} {'turned':>7s}  {'end tilt':>8s}")
    for seed, trial, spec, prompt in trials_of(args, "place upright", model, render_size):
        with Env(trial.task, trial.scene_seed, render_size, control_hz=control_hz) as env:
            watched = Watched(model, env, spec.target)
            result = run_rollout(watched, env, [prompt], max_steps=args.max_steps, keep_frames=False)
            end = float(np.rad2deg(tilt(env.world.pose(spec.target)[1])))
        held = [i for i, h in enumerate(watched.held) if h]
        last = held[-1] if held else None
        row = dict(success=bool(result.evaluation["success"]), grasped=bool(held),
                   turned=way_turned(watched.tilt[last]) if held else None, end=end)
        rows.append(row)
        at = f"{held[0]:10d}" if held else f"{'-':>10s}"
        when = (f"{watched.tilt[last]:4.0f} {100 * watched.bottom[last]:7.1f} {row['turned']:>7s}" if held
                else f"{'-':>4s} {'-':>7s} {'-':>7s}")
        print(f"{trial.task[:24]:24s} {seed:4d} {trial.source + ' ' + str(trial.index):>9s} {str(row['success']):>7s} {at}  "
              f"{'':11s}{when}  {end:8.0f}", flush=True)
    if not rows:
        raise SystemExit(f"no place upright trials in suite {args.suite!r}")
    grasped = [r for r in rows if r["grasped"]]
    count = {d: sum(r["turned"] == d for r in grasped) for d in ("up", "over", "neither")}
    print(f"\n{args.checkpoint}, seed {', '.join(map(str, args.seed))}: {len(rows)} rollouts, {len(grasped)} grasped, "
          f"{sum(r['success'] for r in rows)} succeeded")
    print(f"of the {len(grasped)} grasped, turned by the last step held up {count['up']}, over {count['over']}, "
          f"neither {count['neither']}; "
          f"{sum(r['success'] for r in grasped if r['turned'] == 'up')} of those turned up succeeded; "
          f"{sum(r['end'] >= 180.0 - 20.0 for r in rows)} ended standing on the object's top")


if __name__ == "__main__":
    main()
