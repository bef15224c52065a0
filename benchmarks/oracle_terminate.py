"""How much of a Vid2Robot checkpoint's failure is *when* it terminates: its rollouts with a better terminate.

    python benchmarks/oracle_terminate.py checkpoints/vid2robot-tiny --seed 8 --trials 3

Runs the trials of ``v2r eval --suite SUITE --seed SEED --prompts PROMPTS`` (paper9 by default) with the
policy's terminate checked by the simulator. Before each step the task's third milestone (placed, laid down,
lifted, shut, ...) is judged on the current state, as it is when a policy terminates. A terminate the policy
says while that milestone is not met is not carried out: the arm holds still for the step, keeping its gripper,
and the policy looks again. Three successes per scene come out of that one run, all exact:

- *own*: the task was done when the policy first said terminate. Up to that step the run is the policy's own
  (same scene, prompt, policy and physics), so this is what ``v2r eval`` reports for it on the scene;
- *held*: the policy said terminate at some step where the task was done, its false terminates held back. This
  is what a policy whose terminate never fired early, and was otherwise the same, would achieve;
- *oracle*: the task was done before some step, so a perfect terminate would have ended there with success.
  Up to the first such step the runs of *held* and *oracle* are the same.

Per task it prints how many rollouts reached the object and grasped it (or, for *close*, pushed the drawer),
and succeeded, in the policy's own run and in the held-back one, and the oracle's successes; all within the same
step limit. ``--seed`` takes several seeds.
"""

from __future__ import annotations

import argparse
from collections import defaultdict

import numpy as np
import rerun
import torch

from v2r.actions import Mode, make_action
from v2r.rollout import run_rollout
from v2r.sim.env import Env


def progress_now(env: Env) -> int:
    """How many of the first three milestones (in order) the current state meets; 3: terminating now succeeds."""
    return min(env.evaluate()["progress"], 3)


class HeldTerminate(rerun.Wrapped):
    """A Vid2Robot policy, for ``run_rollout``, whose terminate is carried out only once the task is done.

    Records, per step, whether the policy said terminate and the progress before the step."""

    def __init__(self, model: torch.nn.Module, env: Env):
        super().__init__(model)
        self.env = env
        self.closedness = 0.0  # the gripper command in force, kept while a terminate is held back
        self.said: list[bool] = []
        self.progress: list[int] = []

    def act(self, episode, frame: torch.Tensor) -> dict:
        out = super().act(episode, frame)
        said, progress = int(out["actions"][0, 0]) == Mode.TERMINATE, progress_now(self.env)
        self.said.append(said)
        self.progress.append(progress)
        if not said:
            self.closedness = float(out["actions"][0, 7])
        elif progress < 3:
            actions = out["actions"].clone()
            actions[0] = torch.from_numpy(make_action(Mode.ARM, closedness=self.closedness)).to(actions.dtype)
            return {**out, "actions": actions}
        return out

    def own_progress(self, final: int) -> int:
        """Milestones the policy's own loop would have met (4: success): those at its first terminate, where
        it would have stopped, or ``final``, the held-back run's, if it never said terminate."""
        if not any(self.said):
            return final
        reached = self.progress[self.said.index(True)]
        return 4 if reached == 3 else reached


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    rerun.add_arguments(ap)
    args = ap.parse_args()
    model, render_size, control_hz = rerun.load_policy(args)
    if not getattr(model, "can_terminate", True):
        raise SystemExit(f"{args.checkpoint}: this policy has no terminate action, so there is nothing to replace")
    # per task: rollouts; own reached, grasped, success; held reached, grasped, success; oracle success
    counts: dict[str, np.ndarray] = defaultdict(lambda: np.zeros(8, int))
    for seed, trial, _, prompt in rerun.trials_of(args, None, model, render_size):
        with Env(trial.task, trial.scene_seed, render_size, control_hz=control_hz) as env:
            policy = HeldTerminate(model, env)
            result = run_rollout(policy, env, [prompt], max_steps=args.max_steps, keep_frames=False)
        held = int(result.evaluation["progress"])
        own = policy.own_progress(held)
        oracle = max(policy.progress) == 3
        counts[trial.task] += [1, own >= 1, own >= 2, own == 4, held >= 1, held >= 2, held == 4, oracle]
        print(f"{trial.task} (seed {seed}, {trial.source} {trial.index}): milestones own {own}, held {held}, "
              f"oracle {'success' if oracle else 'failure'}; {result.steps} steps", flush=True)
    seeds = ", ".join(map(str, args.seed))
    print(f"\n{args.checkpoint}, suite {args.suite}, seed {seeds}, prompts {args.prompts}, {args.trials} trials, {model.decoding} decoding; reached / grasped / success")
    print(f"{'task':54s} {'rollouts':>8s} {'own':>12s} {'held':>12s} {'oracle':>6s}")
    total = sum(counts.values())
    for task, c in sorted(counts.items()) + [("all", total)]:
        print(f"{task:54s} {c[0]:8d} {' / '.join(map(str, c[1:4])):>12s} {' / '.join(map(str, c[4:7])):>12s} {c[7]:6d}")
    n = total[0]
    print(f"success: own {total[3] / n:.1%}, held {total[6] / n:.1%}, oracle {total[7] / n:.1%}")


if __name__ == "__main__":
    main()
