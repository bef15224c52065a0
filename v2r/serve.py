"""The policy as a network server for a robot client, speaking openpi's websocket protocol.

The paper ran Vid2Robot client-server at 5–7 Hz. The wire protocol is that of openpi's policy server, so
``openpi_client.websocket_client_policy.WebsocketClientPolicy`` can drive v2r unchanged:

- a websocket (binary frames, no compression); on connect the server sends one msgpack map of metadata;
- each request is a msgpack map, numpy arrays encoded as openpi's ``msgpack_numpy`` does
  (``{"__ndarray__": True, "data": bytes, "dtype": str, "shape": list}``); each reply is a msgpack map;
- an error is sent back as a *text* frame holding the message, and the connection stays usable; a message over
  ``MAX_MESSAGE_BYTES`` (256 MiB: about 40 full-HD frames) closes it instead (websocket code 1009), so a client
  sends the prompt already sampled to ``prompt_frames`` frames of ``image_size`` (the metadata's), as
  ``examples/serve_client.py`` does.

Observation keys (a request):
  ``image``   (H, W, 3) uint8 RGB, the robot camera's newest frame — every request (any size: it is
              centre-cropped and resized to the model's image size, as recording does).
  ``prompt``  (T, H, W, 3) uint8 RGB, the prompt video (T ≥ 2 frames, any size; sampled evenly to the model's
              prompt length, first and last kept) — once per episode; sending a new one starts a new episode.
  ``reset``   bool, optional — start a new episode with the last prompt (clears the frame history).
Reply keys:
  ``actions`` (Hz, 11) float32, the decoded action chunk ``[mode, gx, gy, gz, θxy, θyz, θzx, c, bx, by, bθ]``;
  its first row is the one to execute: with ``--terminate-after N`` a terminate the policy has not yet said at N
  consecutive steps is replaced there by a hold (``v2r.rollout.TerminateGate``, as ``v2r rollout`` does);
  ``bins`` (Hz, 11) int64, the policy's own argmax bins; ``terminate`` bool (the first action's mode is
  terminate); ``step`` int, the control step within the episode; ``policy_timing`` {``infer_ms``}.

Each connection has its own episode (prompt latents and frame history), so clients send one frame per step
and several clients are served independently. Inference runs in one worker thread at a time: a 2-core
machine gains nothing from running two models at once.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np
import torch

MAX_SIDE = 4096
MAX_PROMPT_FRAMES = 2048
MAX_MESSAGE_BYTES = 256 * 2**20
KNOWN_KEYS = {"image", "prompt", "reset"}


# ---- openpi's msgpack_numpy encoding -------------------------------------------------------------------
def _encode(obj: Any) -> Any:
    if isinstance(obj, (np.ndarray, np.generic)) and obj.dtype.kind in "VOc":
        raise ValueError(f"unsupported dtype {obj.dtype}")
    if isinstance(obj, np.ndarray):
        return {b"__ndarray__": True, b"data": obj.tobytes(), b"dtype": obj.dtype.str, b"shape": obj.shape}
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    return obj


def _decode(obj: dict) -> Any:
    if b"__ndarray__" in obj:
        return np.ndarray(buffer=obj[b"data"], dtype=np.dtype(obj[b"dtype"]), shape=obj[b"shape"])
    if b"__npgeneric__" in obj:
        return np.dtype(obj[b"dtype"]).type(obj[b"data"])
    return obj


def packb(obj: Any) -> bytes:
    return msgpack.packb(obj, default=_encode)


def unpackb(data: bytes) -> Any:
    return msgpack.unpackb(data, object_hook=_decode)


# ---- requests ------------------------------------------------------------------------------------------
class RequestError(ValueError):
    """A malformed request: its message goes back to the client as a text frame."""


def _frames_array(value: Any, key: str, ndim: int) -> np.ndarray:
    if not isinstance(value, np.ndarray):
        raise RequestError(f"'{key}' must be a numpy array, got {type(value).__name__}")
    if value.dtype != np.uint8:
        raise RequestError(f"'{key}' must be uint8 RGB, got dtype {value.dtype}")
    if value.ndim != ndim or value.shape[-1] != 3:
        want = "(H, W, 3)" if ndim == 3 else "(T, H, W, 3)"
        raise RequestError(f"'{key}' must have shape {want}, got {tuple(value.shape)}")
    h, w = value.shape[-3:-1]
    if not (1 <= h <= MAX_SIDE and 1 <= w <= MAX_SIDE):
        raise RequestError(f"'{key}' frames must be 1..{MAX_SIDE} pixels a side, got {h}×{w}")
    return value


def validate_request(obs: Any) -> dict:
    """Check a decoded request's keys, dtypes, shapes and sizes → {"image", "prompt" (or None), "reset"}."""
    if not isinstance(obs, dict):
        raise RequestError(f"a request must be a map, got {type(obs).__name__}")
    keys = {k.decode() if isinstance(k, bytes) else k for k in obs}
    obs = {k.decode() if isinstance(k, bytes) else k: v for k, v in obs.items()}
    unknown = keys - KNOWN_KEYS
    if unknown:
        raise RequestError(f"unknown keys {sorted(map(str, unknown))}; expected {sorted(KNOWN_KEYS)}")
    if "image" not in obs:
        raise RequestError("missing 'image' (the robot camera's newest frame, (H, W, 3) uint8)")
    image = _frames_array(obs["image"], "image", 3)
    prompt = None
    if "prompt" in obs:
        prompt = _frames_array(obs["prompt"], "prompt", 4)
        if not 2 <= len(prompt) <= MAX_PROMPT_FRAMES:
            raise RequestError(f"'prompt' must have 2..{MAX_PROMPT_FRAMES} frames, got {len(prompt)}")
    reset = obs.get("reset", False)
    if not isinstance(reset, (bool, np.bool_)):
        raise RequestError(f"'reset' must be a bool, got {type(reset).__name__}")
    return {"image": image, "prompt": prompt, "reset": bool(reset)}


# ---- the policy side -----------------------------------------------------------------------------------
@dataclass
class Session:
    """One client's episode."""

    prompt: np.ndarray | None = None
    episode: Any = None
    step: int = 0
    gate: Any = None  # the episode's TerminateGate
    stats: dict = field(default_factory=lambda: {"requests": 0, "errors": 0})


class PolicyRunner:
    """A loaded policy plus the preprocessing a raw request needs; thread-safe (one inference at a time)."""

    def __init__(self, model: torch.nn.Module, precision: str = "auto", device: str = "cpu", decoding: str | None = None,
                 camera: tuple[int, float] | None = None, terminate_after: int = 1):
        """``camera``: (render side, control Hz) of the training data (``v2r.checkpoint.training_camera``), sent
        to clients in the metadata so they can match it; None for a model that has no checkpoint.
        ``terminate_after``: as ``v2r rollout --terminate-after``."""
        from v2r.rollout import TerminateGate, prepare_for_inference

        TerminateGate(terminate_after)  # a bad value fails here, at start-up, not at a client's first request
        self.terminate_after = terminate_after
        self.device = torch.device(device)
        self.model, self.precision = prepare_for_inference(model.to(self.device), precision, decoding=decoding)
        self.lock = threading.Lock()
        m = model.config.model
        self.size, self.prompt_frames = m.image_size, m.prompt_frames
        self.camera = camera

    @classmethod
    def from_checkpoint(cls, path, precision: str = "auto", device: str = "cpu", decoding: str | None = None,
                        terminate_after: int = 1) -> "PolicyRunner":
        from v2r.checkpoint import load_checkpoint, training_camera

        model, _, _, meta = load_checkpoint(path, device=device)
        return cls(model, precision=precision, device=device, decoding=decoding, camera=training_camera(meta),
                   terminate_after=terminate_after)

    def metadata(self) -> dict:
        m = self.model.config.model
        return {
            "server": "v2r",
            "policy": type(self.model).__name__,
            "precision": self.precision,
            "decoding": self.model.decoding,
            "terminate_after": self.terminate_after,
            "preset": self.model.config.preset,
            "image_size": m.image_size,
            # what the training frames were rendered at, before the resize to image_size, and their rate
            "camera_size": None if self.camera is None else self.camera[0],
            "control_hz": None if self.camera is None else self.camera[1],
            "prompt_frames": m.prompt_frames,
            "state_frames": m.state_frames,
            "horizon": m.horizon,
            "action_space": self.model.action_space.to_dict(),
            "observation_keys": sorted(KNOWN_KEYS),
        }

    def _square(self, frame: np.ndarray) -> np.ndarray:
        """A writable (size, size, 3) copy: decoded request buffers are read-only."""
        from v2r.data.prompt import square_resize

        return np.array(frame) if frame.shape[:2] == (self.size, self.size) else square_resize(frame, self.size)

    def infer(self, session: Session, request: dict) -> dict:
        from v2r.data.prompt import prompt_from_frames
        from v2r.rollout import TerminateGate

        if request["prompt"] is not None:
            session.prompt = prompt_from_frames(request["prompt"], n=self.prompt_frames, size=self.size)
            session.episode = None
        if request["reset"] or session.episode is None:
            if session.prompt is None:
                raise RequestError("no prompt yet: send 'prompt' (T, H, W, 3) uint8 with the first request of an episode")
            session.episode, session.step, session.gate = None, 0, TerminateGate(self.terminate_after)
        start = time.perf_counter()
        with self.lock, torch.no_grad():
            if session.episode is None:
                session.episode = self.model.start_episode(torch.from_numpy(session.prompt).to(self.device))
            out = self.model.act(session.episode, torch.from_numpy(self._square(request["image"])).to(self.device))
        infer_ms = (time.perf_counter() - start) * 1000
        session.step += 1
        actions = out["actions"].cpu().numpy().astype(np.float32)
        actions[0] = session.gate(actions[0])
        return {
            "actions": actions,
            "bins": out["bins"].cpu().numpy().astype(np.int64),
            "terminate": bool(int(round(float(actions[0, 0]))) == 0),
            "step": session.step - 1,
            "policy_timing": {"infer_ms": infer_ms},
        }

# ---- the network side ----------------------------------------------------------------------------------
class PolicyServer:
    def __init__(self, runner: PolicyRunner, host: str = "127.0.0.1", port: int = 8000, log=None):
        self.runner, self.host, self.port = runner, host, port
        self.log = log or (lambda msg: None)

    async def _handle(self, websocket) -> None:
        session = Session()
        peer = getattr(websocket, "remote_address", None)
        self.log(f"client connected: {peer}")
        try:
            await websocket.send(packb(self.runner.metadata()))
            async for message in websocket:
                session.stats["requests"] += 1
                try:
                    if isinstance(message, str):
                        raise RequestError("requests must be binary msgpack frames, got a text frame")
                    try:
                        obs = unpackb(message)
                    except Exception as e:  # msgpack raises several types for garbage
                        raise RequestError(f"not a msgpack request ({type(e).__name__}: {e})") from None
                    reply = await asyncio.to_thread(self.runner.infer, session, validate_request(obs))
                    await websocket.send(packb(reply))
                except (RequestError, ValueError, TypeError) as e:
                    session.stats["errors"] += 1
                    self.log(f"bad request from {peer}: {e}")
                    await websocket.send(f"error: {e}")
        except Exception as e:  # a dropped connection ends only this client's session
            from websockets.exceptions import ConnectionClosed

            if not isinstance(e, ConnectionClosed):
                self.log(f"connection {peer} failed: {type(e).__name__}: {e}")
        finally:
            self.log(f"client disconnected: {peer} ({session.stats['requests']} requests, {session.stats['errors']} errors)")

    @staticmethod
    def _health(connection, request):
        from http import HTTPStatus

        if request.path == "/healthz":
            return connection.respond(HTTPStatus.OK, "OK\n")
        return None

    async def serve(self, ready: asyncio.Event | None = None, stop: asyncio.Event | None = None) -> None:
        from websockets.asyncio.server import serve

        async with serve(self._handle, self.host, self.port, compression=None, max_size=MAX_MESSAGE_BYTES, process_request=self._health) as server:
            self.port = server.sockets[0].getsockname()[1]  # port 0 → the one the OS picked
            self.log(f"listening on ws://{self.host}:{self.port} (health: http://{self.host}:{self.port}/healthz)")
            if ready is not None:
                ready.set()
            await (stop.wait() if stop is not None else asyncio.Future())


class ServerThread:
    """Run a PolicyServer in a background thread (tests, the PyBullet example): ``with ServerThread(runner) as s``."""

    def __init__(self, runner: PolicyRunner, host: str = "127.0.0.1", port: int = 0):
        self.server = PolicyServer(runner, host, port)
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._error: Exception | None = None
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        self._stop = asyncio.Event()
        ready = asyncio.Event()

        async def main():
            task = asyncio.create_task(self.server.serve(ready, self._stop))
            waiter = asyncio.create_task(ready.wait())
            await asyncio.wait({task, waiter}, return_when=asyncio.FIRST_COMPLETED)
            if task.done():  # it never listened (a port in use): its exception goes to __enter__
                waiter.cancel()
                task.result()
            self._ready.set()
            await task

        try:
            self._loop.run_until_complete(main())
        except Exception as e:
            self._error = e
        finally:
            self._ready.set()
            self._loop.close()

    def __enter__(self) -> "ServerThread":
        self._thread.start()
        if not self._ready.wait(30):
            raise RuntimeError("policy server did not start in 30 s")
        if self._error is not None:
            raise self._error
        return self

    @property
    def port(self) -> int:
        return self.server.port

    def __exit__(self, *exc) -> None:
        with contextlib.suppress(RuntimeError):  # the loop has ended already: the server failed
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(10)


class PolicyClient:
    """A small client speaking the same protocol as openpi's ``WebsocketClientPolicy``."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8000, timeout: float = 30.0):
        from websockets.sync.client import connect

        # entered as a context manager because websockets ≥ 17.1 deprecates bare connect(); closed in close()
        self._ws = connect(f"ws://{host}:{port}", compression=None, max_size=MAX_MESSAGE_BYTES, open_timeout=timeout).__enter__()
        self.metadata = unpackb(self._ws.recv())

    def infer(self, obs: dict) -> dict:
        """Send one observation; a server-side error raises RuntimeError with the server's message."""
        message = packb(obs)
        if len(message) > MAX_MESSAGE_BYTES:  # the server would drop the connection instead of answering
            raise ValueError(f"a {len(message) / 2**20:.0f} MiB request; the server takes at most {MAX_MESSAGE_BYTES // 2**20} MiB: "
                             "send the prompt sampled to the model's frames and size (v2r.data.prompt.prompt_from_frames with the "
                             "metadata's prompt_frames and image_size)")
        self._ws.send(message)
        reply = self._ws.recv()
        if isinstance(reply, str):
            raise RuntimeError(f"policy server: {reply}")
        return unpackb(reply)

    def close(self) -> None:
        self._ws.close()

    def __enter__(self) -> "PolicyClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
