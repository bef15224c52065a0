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
import rerun

from v2r.sim.env import Env
from v2r.sim.tasks import TaskSpec
from v2r.sim.transforms import tilt

TURNED = 45.0  # degrees from lying (90°): more than half way to upright, or onto the object's top


def way_turned(tilt_deg: float) -> str:
    """``up``, ``over`` or ``neither``: which way an object that lay on its side (90°) has been turned."""
    if tilt_deg < 90.0 - TURNED:
        return "up"
    if tilt_deg > 90.0 + TURNED:
        return "over"
    return "neither"


class Watched(rerun.Watched):
    """Whether the target is held, its tilt and its lowest point, before each step; its tilt at the end."""

    def __init__(self, model: torch.nn.Module, env: Env, spec: TaskSpec):
        super().__init__(model, env)
        self.target = spec.target
        self.held: list[bool] = []
        self.tilt: list[float] = []
        self.bottom: list[float] = []

    def tilt_now(self) -> float:
        return float(np.rad2deg(tilt(self.env.world.pose(self.target)[1])))

    def observe(self) -> None:
        w = self.env.world
        body = w.objects[self.target]
        self.held.append(self.env.agent.held() == (body, -1))
        self.tilt.append(self.tilt_now())
        self.bottom.append(float(p.getAABB(body, -1, physicsClientId=w.client)[0][2]))

    def at_end(self) -> None:
        self.end = self.tilt_now()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    rerun.add_arguments(ap, suite_help="paper9 (the coke can) or transfer (the water bottle)")
    args = ap.parse_args()
    rows = []
    print(f"{'task':24s} {'seed':>4s} {'prompt':>9s} {'success':>7s} {'grasped at':>10s}  "
          f"last held: {'tilt':>4s} {'low, cm':>7s} {'turned':>7s}  {'end tilt':>8s}")
    for seed, trial, watched, success in rerun.watched_rollouts(args, "place upright", Watched):
        end = watched.end
        held = [i for i, h in enumerate(watched.held) if h]
        last = held[-1] if held else None
        row = dict(success=success, grasped=bool(held),
                   turned=way_turned(watched.tilt[last]) if held else None, end=end)
        rows.append(row)
        at = f"{held[0]:10d}" if held else f"{'-':>10s}"
        when = (f"{watched.tilt[last]:4.0f} {100 * watched.bottom[last]:7.1f} {row['turned']:>7s}" if held
                else f"{'-':>4s} {'-':>7s} {'-':>7s}")
        print(f"{trial.task[:24]:24s} {seed:4d} {trial.source + ' ' + str(trial.index):>9s} {str(row['success']):>7s} {at}  "
              f"{'':11s}{when}  {end:8.0f}", flush=True)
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
