"""How much of a Vid2Robot checkpoint's failure is *when* it terminates: its rollouts with a better terminate.

    python benchmarks/oracle_terminate.py checkpoints/vid2robot-tiny --seed 8 --trials 3

Runs the paper9 trials of ``v2r eval --seed SEED --prompts PROMPTS`` with the policy's terminate checked by the
simulator. Before each step the task's third milestone (placed, laid down, lifted, shut, ...) is judged on the
current state, as it is when a policy terminates. A terminate the policy says while that milestone is not met is
not carried out: the arm holds still for the step, keeping its gripper, and the policy looks again. Three
successes per scene come out of that one run, all exact:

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
import torch

from v2r.actions import Mode, make_action
from v2r.checkpoint import load_checkpoint
from v2r.data.prompt import prompt_from_frames
from v2r.eval import make_prompt_video, plan_trials
from v2r.rollout import prepare_for_inference, run_rollout
from v2r.sim.env import Env


def progress_now(env: Env) -> int:
    """How many of the first three milestones (in order) the current state meets; 3: terminating now succeeds."""
    return min(env.evaluate()["progress"], 3)


class HeldTerminate:
    """A Vid2Robot policy, for ``run_rollout``, whose terminate is carried out only once the task is done.

    Records, per step, whether the policy said terminate and the progress before the step."""

    can_terminate = True

    def __init__(self, model: torch.nn.Module, env: Env):
        self.model, self.env, self.config = model, env, model.config
        self.closedness = 0.0  # the gripper command in force, kept while a terminate is held back
        self.said: list[bool] = []
        self.progress: list[int] = []

    def start_episode(self, prompt: torch.Tensor):
        return self.model.start_episode(prompt)

    def act(self, episode, frame: torch.Tensor) -> dict:
        out = self.model.act(episode, frame)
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
    ap.add_argument("checkpoint")
    ap.add_argument("--seed", type=int, nargs="+", default=[8], help="Development seeds, not ones whose tables you report.")
    ap.add_argument("--trials", type=int, default=3, help="Rollouts per task and prompt source.")
    ap.add_argument("--prompts", default="robot,human")
    ap.add_argument("--max-steps", type=int, default=120)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--decoding", default=None, help="Vid2Robot's decoding (v2r eval --decoding; default: ensemble).")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    model, config, _, meta = load_checkpoint(args.checkpoint)
    if not getattr(model, "can_terminate", True):
        raise SystemExit(f"{args.checkpoint}: this policy has no terminate action, so there is nothing to replace")
    model = prepare_for_inference(model, decoding=args.decoding)[0]
    render_size = int(meta.get("data", {}).get("image_size", 128))
    control_hz = float(meta.get("data", {}).get("control_hz", 5.0))
    # per task: rollouts; own reached, grasped, success; held reached, grasped, success; oracle success
    counts: dict[str, np.ndarray] = defaultdict(lambda: np.zeros(8, int))
    for seed in args.seed:
        for trial in plan_trials("paper9", args.prompts.split(","), args.trials, seed):
            video = make_prompt_video(trial, render_size)
            prompt = prompt_from_frames(video, n=config.model.prompt_frames, size=config.model.image_size)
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
    print(f"\n{args.checkpoint}, seed {seeds}, prompts {args.prompts}, {args.trials} trials, {model.decoding} decoding; reached / grasped / success")
    print(f"{'task':54s} {'rollouts':>8s} {'own':>12s} {'held':>12s} {'oracle':>6s}")
    total = sum(counts.values())
    for task, c in sorted(counts.items()) + [("all", total)]:
        print(f"{task:54s} {c[0]:8d} {' / '.join(map(str, c[1:4])):>12s} {' / '.join(map(str, c[4:7])):>12s} {c[7]:6d}")
    n = total[0]
    print(f"success: own {total[3] / n:.1%}, held {total[6] / n:.1%}, oracle {total[7] / n:.1%}")

if __name__ == "__main__":
    main()
