"""Drive a PyBullet rollout through `v2r serve`, as a robot would: the client owns the "robot" (here the
simulator) and sends the prompt once, then one camera frame per control step, and executes the first action
of each reply.

    v2r serve --port 8000 &
    python examples/serve_client.py --prompt examples/prompts/human/open_middle_drawer.mp4 --task "open middle drawer"

Any client that speaks openpi's protocol works the same way (openpi_client.websocket_client_policy).
"""

from __future__ import annotations

import argparse

import numpy as np

from v2r.actions import Mode
from v2r.data.prompt import load_prompt
from v2r.serve import PolicyClient
from v2r.sim.env import Env


def drive(client: PolicyClient, env: Env, prompt_video: np.ndarray, max_steps: int = 120) -> dict:
    """One episode: → {"steps", "terminated", "success"/"milestones" when the env has a task, "infer_ms"}."""
    infer_ms = []
    steps, terminated = 0, False
    for steps in range(1, max_steps + 1):
        obs = {"image": env.observe()}
        if steps == 1:
            obs.update(prompt=prompt_video, reset=True)
        reply = client.infer(obs)
        infer_ms.append(reply["policy_timing"]["infer_ms"])
        env.step(reply["actions"][0])
        if reply["terminate"] or int(reply["actions"][0][0]) == Mode.TERMINATE:
            terminated = True
            break
    out = {"steps": steps, "terminated": terminated, "infer_ms": float(np.mean(infer_ms))}
    if env.spec is not None:
        ev = env.evaluate()
        out.update(success=ev["success"], milestones=ev["milestones"])
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--prompt", required=True, help="prompt video file (or a clip from `v2r record`)")
    p.add_argument("--task", default=None)
    p.add_argument("--scene-seed", type=int, default=0)
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--max-steps", type=int, default=120)
    p.add_argument("--image-size", type=int, default=None,
                   help="camera resolution (default: the server's camera_size, what its training frames were rendered at)")
    args = p.parse_args()
    with PolicyClient(args.host, args.port) as client:
        meta = client.metadata
        # the camera as the server's training data saw it (None or absent: a model without a checkpoint, or
        # another server)
        size, control_hz = args.image_size or meta.get("camera_size") or 128, meta.get("control_hz") or 5.0
        print(f"server: {meta['policy']} ({meta['preset']}), image {meta['image_size']} px; camera {size} px at {control_hz:g} Hz")
        # sampled here, as the server would, so that a long full-HD phone video is a small message
        prompt = load_prompt(args.prompt, n=meta["prompt_frames"], size=meta["image_size"])
        with Env(args.task, args.scene_seed, size, control_hz=control_hz) as env:
            print(drive(client, env, prompt, args.max_steps))


if __name__ == "__main__":
    main()
