"""Small synthetic paired datasets in the real on-disk format, for the data and training tests."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np

from v2r.actions import ActionSpace, Mode
from v2r.data.episodes import write_episode, write_index

TASKS = ("open middle drawer", "pick coke can", "knock water bottle over", "close middle drawer")


def make_dataset(
    root: Path,
    *,
    tasks: tuple[str, ...] = TASKS,
    robots_per_task: int = 5,
    hindsight_per_task: int = 2,
    colocated_per_task: int = 1,
    image_size: int = 32,
    lengths: tuple[int, int] = (6, 14),
    seed: int = 0,
) -> Path:
    """Episodes of random frames and actions; robot episodes end in a terminate action. Each task's frames are
    tinted by the task so that a model can tell tasks apart."""
    rng = np.random.default_rng(seed)
    space = ActionSpace()
    scene = 0
    index = itertools.count()  # as `v2r collect` numbers its episodes
    for ti, task in enumerate(tasks):
        tint = np.array([40 * ti, 255 - 40 * ti, 120], dtype=np.int16)
        slug = task.replace(" ", "_")

        def episode(eid: str, embodiment: str, source: str, scene_seed: int, **extra) -> None:
            n = int(rng.integers(lengths[0], lengths[1] + 1))
            noise = rng.integers(-60, 60, (n, image_size, image_size, 3))
            frames = np.clip(tint + noise, 0, 255).astype(np.uint8)
            lo, hi = np.asarray(space.low), np.asarray(space.high)
            actions = rng.uniform(lo, hi, (n, 11)).astype(np.float32)
            actions[:, 0] = float(Mode.ARM)
            actions[:, 8:] = 0.0
            actions[-1, 0] = float(Mode.TERMINATE)
            record = {
                "id": eid, "task": task, "verb": task.split()[0], "instruction": task, "embodiment": embodiment,
                "source": source, "seed": int(rng.integers(1 << 30)), "scene_seed": scene_seed, "success": True,
                "length": n, "index": next(index), **extra,
            }
            write_episode(root, record, frames, actions, np.zeros((n, 9), np.float32), fps=5)

        for i in range(robots_per_task):
            scene += 1
            episode(f"robot-{slug}-{i}", "robot", "robot", scene)
        for i in range(hindsight_per_task):
            scene += 1
            episode(f"human-{slug}-{i}", "human", "hindsight", scene)
        for i in range(colocated_per_task):
            scene += 1
            episode(f"corobot-{slug}-{i}", "robot", "colocated", scene)
            episode(f"cohuman-{slug}-{i}", "human", "colocated", scene, colocated_with=f"corobot-{slug}-{i}")
    write_index(root, {"image_size": image_size, "control_hz": 5, "action_space": space.to_dict()})
    return root


def make_segmented_dataset(root: Path, *, episodes: int = 8, length: int = 10, image_size: int = 32, seed: int = 0) -> Path:
    """Robot episodes whose frames show one red square (class "coke can") moving over grey noise ("counter"),
    with the per-pixel classes ``v2r collect`` stores and proprio whose x, y are the square's centre: what
    ``v2r pretrain`` learns from, in a form a few dozen steps can learn."""
    from v2r.sim.env import SCENE_CLASSES

    rng = np.random.default_rng(seed)
    space = ActionSpace()
    side = image_size // 4
    for e in range(episodes):
        frames = rng.integers(90, 150, (length, image_size, image_size, 3)).astype(np.uint8)
        classes = np.full((length, image_size, image_size), SCENE_CLASSES.index("counter"), np.uint8)
        proprio = np.zeros((length, 8), np.float32)
        for t in range(length):
            y, x = rng.integers(0, image_size - side, 2)
            frames[t, y:y + side, x:x + side] = (220, 30, 30)
            classes[t, y:y + side, x:x + side] = SCENE_CLASSES.index("coke can")
            proprio[t, :2] = (x + side / 2) / image_size, (y + side / 2) / image_size
            proprio[t, 7] = t / length
        actions = np.zeros((length, 11), np.float32)
        actions[:, 0] = float(Mode.ARM)
        actions[-1, 0] = float(Mode.TERMINATE)
        record = {"id": f"robot-pick-{e}", "task": "pick coke can", "verb": "pick", "instruction": "pick coke can",
                  "embodiment": "robot", "source": "robot", "seed": e, "scene_seed": e, "success": True, "length": length}
        write_episode(root, record, frames, actions, proprio, fps=5, classes=classes)
    write_index(root, {"image_size": image_size, "control_hz": 5, "action_space": space.to_dict(),
                       "scene_classes": list(SCENE_CLASSES)})
    return root
