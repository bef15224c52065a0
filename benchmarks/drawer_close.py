"""How a Vid2Robot checkpoint shuts a drawer: where it pushes, whether the drawer was ever shut, and whether it stayed so.

    python benchmarks/drawer_close.py checkpoints/vid2robot-tiny --seed 8 9 10 11 12 13 14 15 16

Reruns the *close* trials of ``v2r eval --seed SEED --prompts PROMPTS`` (the same scenes, prompts and rollouts)
and follows the drawer and the fingers' contacts with the cabinet at every step. Per rollout it prints the
drawer's opening at the start, the least opening at any step and at the end, whether a finger touched the handle
bar, and how far beside the bar's centre (along the drawer's width) the gripper was while its fingers touched the
drawer. The robot expert's fingers push the front plate 4.5–5.5 cm beside the bar and never touch the bar (on the
−y side in version 2 of the demonstrators, on a random side in version 1). The summary counts the failures that
shut the drawer at some step (opening ≤ 2 cm, the judge's *closed*) and then left it open again, or ended within
2 cm and still failed.
"""

from __future__ import annotations

import argparse

import numpy as np
import pybullet as p
import torch
import rerun

from v2r.sim.env import Env
from v2r.sim.robot import FINGER_JOINTS
from v2r.sim.tasks import CLOSED_MAX, TaskSpec


class Watched(rerun.Watched):
    """The drawer's opening and the fingers' contacts with the cabinet before each step; the opening at the end."""

    def __init__(self, model: torch.nn.Module, env: Env, spec: TaskSpec):
        super().__init__(model, env)
        self.drawer = spec.drawer
        self.opening: list[float] = []
        self.on_bar = False  # a finger touched the handle bar
        self.offsets: list[float] = []  # gripper y beside the bar's centre while a finger touches the drawer or its bar

    def observe(self) -> None:
        w = self.env.world
        link = w.cabinet.links[self.drawer]
        self.opening.append(w.cabinet.q(w.client, self.drawer))
        # the fingers' contacts only: the expert's hand, behind its fingertips, meets the bar's front once the drawer is
        # shut, and backs off from it freely
        touched = {c[4] for c in p.getContactPoints(bodyA=self.env.agent.body, bodyB=w.cabinet.body, physicsClientId=w.client)
                   if c[3] in FINGER_JOINTS}
        if touched & {link, link + 1}:
            self.on_bar |= link + 1 in touched
            self.offsets.append(float(self.env.proprio()[1] - w.cabinet.handle_pos(w.client, self.drawer)[1]))

    def at_end(self) -> None:
        self.end = self.env.world.cabinet.q(self.env.world.client, self.drawer)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    rerun.add_arguments(ap)
    args = ap.parse_args()
    rows = []
    print(f"{'task':22s} {'seed':>4s} {'prompt':>9s} {'success':>7s}  opening cm: {'start':>5s} {'least':>5s} {'end':>5s}  "
          f"{'on bar':>6s} {'beside bar, cm':>14s}")
    for seed, trial, watched, success in rerun.watched_rollouts(args, "close", Watched):
        end = watched.end
        beside = float(np.median(watched.offsets)) if watched.offsets else float("nan")
        row = dict(success=success, start=watched.opening[0], least=min(watched.opening + [end]),
                   end=end, on_bar=watched.on_bar, beside=beside)
        rows.append(row)
        print(f"{trial.task[:22]:22s} {seed:4d} {trial.source + ' ' + str(trial.index):>9s} {str(row['success']):>7s}  "
              f"{'':11s} {100 * row['start']:5.1f} {100 * row['least']:5.1f} {100 * end:5.1f}  {str(watched.on_bar):>6s} "
              f"{100 * beside:14.1f}", flush=True)
    failed = [r for r in rows if not r["success"]]
    shut = [r for r in failed if r["least"] <= CLOSED_MAX]
    beside = [abs(r["beside"]) for r in rows if np.isfinite(r["beside"])]
    print(f"\n{args.checkpoint}, seed {', '.join(map(str, args.seed))}: {len(rows)} rollouts, {len(rows) - len(failed)} succeeded; "
          f"{sum(r['least'] <= CLOSED_MAX for r in rows)} shut the drawer at some step; {sum(r['on_bar'] for r in rows)} touched the bar")
    print(f"of the {len(failed)} failures, {len(shut)} had shut it: {sum(r['end'] > CLOSED_MAX for r in shut)} left it open again "
          f"(more than {100 * CLOSED_MAX:.0f} cm), {sum(r['end'] <= CLOSED_MAX for r in shut)} ended within it yet failed (touching it when judged, or no terminate)")
    if beside:
        print(f"pushing {np.median(beside) * 100:.1f} cm beside the bar's centre (median; 10th–90th percentile "
              f"{np.percentile(beside, 10) * 100:.1f}–{np.percentile(beside, 90) * 100:.1f})")


if __name__ == "__main__":
    main()
