"""From a dataset on disk to training batches: a decoded-frame cache, the batch builder and a prefetching loader.

- ``FrameCache``: each episode's MP4 is decoded once, resized to the model's image size and kept as a uint8
  array in ``DIR/cache/<size>/<id>.npy`` (written atomically), which later runs memory-map instead of decoding.
- ``BatchBuilder``: (pair, generator) items → the batch dict that ``Vid2Robot.forward`` takes. One pair gives
  S state samples; every robot frame the pair needs (its clip and all its state windows) is gathered once, so the
  model encodes it once.
- ``PairedLoader``: the batch of step ``s`` is a pure function of (seed, s): the data position of a run is its
  step, a resumed run sees exactly the batches an uninterrupted one would, and every rank of a multi-process run
  draws the same global batch and keeps its own slice of pairs. A background thread builds batches ahead
  (cv2 and numpy release the GIL) so that data time hides behind the training step.
"""

from __future__ import annotations

import hashlib
import json
import os
import queue
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import torch

from v2r.actions import ActionSpace
from v2r.config import Config
from v2r.data.augment import VideoAugment
from v2r.data.clip import action_targets, clip_indices, sample_timesteps, state_window
from v2r.data.episodes import Dataset, DatasetError
from v2r.data.sampling import Pair, PairSampler
from v2r.data.video import read_video
from v2r.files import atomic_file

TRAIN_STREAM, VAL_STREAM = 0, 1  # separate random streams, so validation batches never depend on training ones


def dataset_fingerprint(dataset: Dataset) -> str:
    """A short hash of what a run trained on: episode ids, lengths, tasks, sources and the action ranges."""
    content = {
        "episodes": [[r["id"], r["length"], r["task"], r["source"], r["success"]] for r in sorted(dataset.records, key=lambda r: r["id"])],
        "action_space": dataset.meta.get("action_space"),
    }
    return hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()[:16]


class FrameCache:
    """Decoded, resized uint8 frames (T, S, S, 3) per episode, on disk next to the dataset and memory-mapped.

    A read-only dataset directory still works: the frames then stay in memory only.
    """

    def __init__(self, dataset: Dataset, image_size: int, cache_dir: str | os.PathLike | None = None):
        self.dataset = dataset
        self.size = image_size
        self.dir = Path(cache_dir) if cache_dir is not None else dataset.root / "cache" / str(image_size)
        self._frames: dict[str, np.ndarray] = {}
        self._lock = threading.Lock()
        self._lengths = {r["id"]: r["length"] for r in dataset.records}

    def __call__(self, episode_id: str) -> np.ndarray:
        frames = self._frames.get(episode_id)
        if frames is None:
            with self._lock:
                frames = self._frames.get(episode_id)
                if frames is None:
                    frames = self._frames[episode_id] = self._load(episode_id)
        return frames

    def warm(self, episode_ids: list[str], on_done: Callable[[], None] | None = None) -> None:
        """Decode (or map) the given episodes now, so that the first training steps do not pay for it."""
        for i in episode_ids:
            self(i)
            if on_done is not None:
                on_done()

    def _load(self, episode_id: str) -> np.ndarray:
        video = self.dataset.video_path(episode_id)
        path = self.dir / f"{episode_id}.npy"
        expected = (self._lengths[episode_id], self.size, self.size, 3)
        try:
            if path.is_file() and path.stat().st_mtime >= video.stat().st_mtime:
                frames = np.load(path, mmap_mode="r")
                if frames.shape == expected and frames.dtype == np.uint8:
                    return frames
        except (OSError, ValueError):
            pass  # an unreadable cache file is rebuilt below
        frames = self._decode(video, expected)
        try:
            with atomic_file(path, durable=False) as tmp:  # checked when read, rebuilt when bad: not worth a flush
                np.save(tmp, frames)
            return np.load(path, mmap_mode="r")
        except OSError:
            return frames  # no room or no permission for a cache: keep the decoded frames in memory

    def _decode(self, video: Path, expected: tuple[int, ...]) -> np.ndarray:
        from v2r.data.prompt import square_resize

        frames, _ = read_video(video)
        if len(frames) != expected[0]:
            raise DatasetError(f"{video}: {len(frames)} frames, but its episode record says length {expected[0]}")
        if frames.shape[1:3] != (self.size, self.size):
            # the same resize that rollout, eval and serve apply to the live camera and to prompts
            frames = np.stack([square_resize(f, self.size) for f in frames])
        return np.ascontiguousarray(frames)


class BatchBuilder:
    """Builds the batch dict for a list of pairs; see ``Vid2Robot.forward`` for the keys and shapes."""

    def __init__(self, dataset: Dataset, config: Config, action_space: ActionSpace, cache: FrameCache):
        self.dataset = dataset
        self.config = config
        self.action_space = action_space
        self.cache = cache
        self._records = dataset.by_id
        self._bins: dict[str, np.ndarray] = {}
        self._lock = threading.Lock()

    def bins(self, episode_id: str) -> np.ndarray:
        """The robot episode's actions as bins (T, 11) int64, computed once."""
        out = self._bins.get(episode_id)
        if out is None:
            actions = self.dataset.arrays(episode_id)["actions"]
            if len(actions) != self._records[episode_id]["length"]:
                raise DatasetError(f"{self.dataset.root}/episodes/{episode_id}/data.npz: {len(actions)} actions for length {self._records[episode_id]['length']}")
            out, _ = self.action_space.to_bins(actions)
            with self._lock:
                self._bins[episode_id] = out
        return out

    def __call__(
        self, items: list[tuple[Pair, np.random.Generator]], *, samples_per_pair: int, augment: bool, final_step_fraction: float = 0.0,
        final_hold_steps: int = 0,
    ) -> dict[str, torch.Tensor]:
        from v2r.model.text import tokenize

        m = self.config.model
        prompts, robot_frames, robot_video, states, actions, masks = [], [], [], [], [], []
        offset = 0
        for pair, rng in items:
            prompt = self.cache(pair.prompt)
            prompt_clip = prompt[clip_indices(len(prompt), m.prompt_frames, rng)]
            robot = self.cache(pair.robot)
            length = len(robot)
            video_idx = clip_indices(length, m.prompt_frames, rng)
            steps = sample_timesteps(length, samples_per_pair, rng, final_step_fraction, final_hold_steps)
            windows = np.stack([state_window(int(t), m.state_frames, length) for t in steps])  # (S, k)
            # Gather each robot frame once: the clip and the windows index into the pair's unique frames.
            used, inverse = np.unique(np.concatenate([video_idx, windows.ravel()]), return_inverse=True)
            frames = robot[used]
            if augment:
                prompt_clip = VideoAugment.sample(self.config.augment, rng)(prompt_clip)
                frames = VideoAugment.sample(self.config.augment, rng)(frames)
            prompts.append(prompt_clip)
            robot_frames.append(frames)
            robot_video.append(offset + inverse[: len(video_idx)])
            states.append(offset + inverse[len(video_idx) :].reshape(windows.shape))
            offset += len(used)
            bins = self.bins(pair.robot)
            targets = [action_targets(bins, int(t), m.horizon) for t in steps]
            actions.append(np.stack([a for a, _ in targets]))
            masks.append(np.stack([k for _, k in targets]))
        text, text_mask = tokenize(
            [self._records[pair.robot]["instruction"] for pair, _ in items], vocab=m.text_vocab, max_len=m.text_len
        )
        return {
            "prompt": torch.from_numpy(np.stack(prompts)),
            "robot_frames": torch.from_numpy(np.concatenate(robot_frames)),
            "robot_video": torch.from_numpy(np.stack(robot_video).astype(np.int64)),
            "state": torch.from_numpy(np.stack(states).astype(np.int64)),
            "actions": torch.from_numpy(np.stack(actions).astype(np.int64)),
            "action_mask": torch.from_numpy(np.stack(masks)),
            "text": text,
            "text_mask": text_mask,
        }


class PairedLoader:
    """Batches by step number: ``batch(step)`` is deterministic, ``iterate`` builds them ahead in a thread.

    ``pairs_per_batch`` counts pairs over all ranks; rank r keeps the r-th contiguous slice of them.
    """

    def __init__(
        self,
        sampler: PairSampler,
        builder: BatchBuilder,
        *,
        pairs_per_batch: int,
        samples_per_pair: int,
        seed: int,
        augment: bool = True,
        final_step_fraction: float = 0.0,
        final_hold_steps: int = 0,
        stream: int = TRAIN_STREAM,
        rank: int = 0,
        world_size: int = 1,
    ):
        if pairs_per_batch % world_size:
            raise ValueError(f"{pairs_per_batch} pairs per batch do not split over {world_size} ranks")
        self.sampler = sampler
        self.builder = builder
        self.pairs_per_batch = pairs_per_batch
        self.samples_per_pair = samples_per_pair
        self.seed = seed
        self.augment = augment
        self.final_step_fraction = final_step_fraction
        self.final_hold_steps = final_hold_steps
        self.stream = stream
        self.rank = rank
        self.world_size = world_size

    def pairs(self, step: int) -> list[tuple[Pair, np.random.Generator]]:
        """This rank's pairs of step ``step``, each with its own generator (so a slice needs no other pair)."""
        pairs = self.sampler.sample(self.pairs_per_batch, np.random.default_rng([self.stream, self.seed, step]))
        per_rank = self.pairs_per_batch // self.world_size
        mine = range(self.rank * per_rank, (self.rank + 1) * per_rank)
        return [(pairs[j], np.random.default_rng([self.stream, self.seed, step, j])) for j in mine]

    def batch(self, step: int) -> dict[str, torch.Tensor]:
        return self.builder(self.pairs(step), samples_per_pair=self.samples_per_pair, augment=self.augment,
                            final_step_fraction=self.final_step_fraction, final_hold_steps=self.final_hold_steps)

    def iterate(self, start: int, stop: int, prefetch: int = 2) -> Iterator[tuple[int, dict[str, torch.Tensor]]]:
        """(step, batch) for steps start … stop − 1, built ``prefetch`` batches ahead in a background thread."""
        q: queue.Queue = queue.Queue(maxsize=max(1, prefetch))
        done = threading.Event()

        def put(item) -> bool:
            """Queue an item unless the consumer has gone; → whether to go on."""
            while not done.is_set():
                try:
                    q.put(item, timeout=0.1)
                    return True
                except queue.Full:
                    continue
            return False

        def work() -> None:
            try:
                for step in range(start, stop):
                    if not put((step, self.batch(step))):
                        return
            except BaseException as e:  # handed to the consumer, which re-raises it in the main thread
                put(e)

        thread = threading.Thread(target=work, name="v2r-loader", daemon=True)
        thread.start()
        try:
            for _ in range(start, stop):
                item = q.get()
                if isinstance(item, BaseException):
                    raise item
                yield item
        finally:
            done.set()
            thread.join(timeout=5)
