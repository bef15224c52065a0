"""The policy server, driven by a client written here the way openpi's WebsocketClientPolicy is."""

import re
import threading

import msgpack
import numpy as np
import pytest
import torch
from websockets.sync.client import connect

from model_utils import MICRO
from v2r.actions import ActionSpace, Mode
from v2r.model.vid2robot import Vid2Robot
from v2r.serve import PolicyClient, PolicyRunner, RequestError, ServerThread, Session, validate_request

SIZE = MICRO.model.image_size


# openpi_client.msgpack_numpy, re-expressed independently of v2r.serve
def openpi_pack(obj):
    def default(o):
        if isinstance(o, np.ndarray):
            return {b"__ndarray__": True, b"data": o.tobytes(), b"dtype": o.dtype.str, b"shape": o.shape}
        if isinstance(o, np.generic):
            return {b"__npgeneric__": True, b"data": o.item(), b"dtype": o.dtype.str}
        return o

    return msgpack.packb(obj, default=default)


def openpi_unpack(data):
    def hook(o):
        if b"__ndarray__" in o:
            return np.ndarray(buffer=o[b"data"], dtype=np.dtype(o[b"dtype"]), shape=o[b"shape"])
        if b"__npgeneric__" in o:
            return np.dtype(o[b"dtype"]).type(o[b"data"])
        return o

    return msgpack.unpackb(data, object_hook=hook)


class OpenpiStyleClient:
    def __init__(self, port):
        self.ws = connect(f"ws://127.0.0.1:{port}", compression=None, max_size=None).__enter__()
        self.metadata = openpi_unpack(self.ws.recv())

    def infer(self, obs):
        self.ws.send(openpi_pack(obs))
        response = self.ws.recv()
        if isinstance(response, str):
            raise RuntimeError(f"Error in inference server:\n{response}")
        return openpi_unpack(response)


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return Vid2Robot(MICRO, ActionSpace()).eval()


@pytest.fixture(scope="module")
def server(model):
    with ServerThread(PolicyRunner(model)) as s:
        yield s


def video(seed, t=10, h=SIZE, w=SIZE):
    return np.random.default_rng(seed).integers(0, 256, (t, h, w, 3), dtype=np.uint8)


def direct_actions(model, prompt, frames, key="bins"):
    """What the model itself answers (its ``key`` output), step by step, for the same prompt and frames."""
    from v2r.data.clip import clip_indices

    episode = model.start_episode(torch.from_numpy(prompt[clip_indices(len(prompt), MICRO.model.prompt_frames)]))
    return [model.act(episode, torch.from_numpy(f))[key].numpy() for f in frames]


def test_round_trip_with_an_openpi_style_client(server, model):
    client = OpenpiStyleClient(server.port)
    assert client.metadata["image_size"] == SIZE and client.metadata["horizon"] == MICRO.model.horizon
    prompt, frames = video(1), video(2, t=4)
    replies = [client.infer({"prompt": prompt, "image": frames[0], "reset": True})]
    replies += [client.infer({"image": f}) for f in frames[1:]]
    for i, (reply, expected) in enumerate(zip(replies, direct_actions(model, prompt, frames))):
        assert reply["actions"].shape == (MICRO.model.horizon, 11) and reply["actions"].dtype == np.float32
        assert np.array_equal(reply["bins"], expected)
        assert reply["step"] == i and isinstance(reply["terminate"], bool)
        assert reply["policy_timing"]["infer_ms"] > 0


def test_malformed_requests_get_errors_and_the_connection_stays_usable(server):
    client = OpenpiStyleClient(server.port)
    good = {"prompt": video(3), "image": video(4, t=1)[0]}
    bad = [
        ({"image": np.zeros((SIZE, SIZE, 3), np.float32), "prompt": video(3)}, "uint8"),
        ({"image": np.zeros((SIZE, SIZE), np.uint8)}, "shape (H, W, 3)"),
        ({"prompt": video(3)}, "missing 'image'"),
        ({"image": good["image"], "extra": 1}, "unknown keys"),
        ({"image": good["image"], "prompt": video(3, t=1)}, "2..2048 frames"),
        ({"image": good["image"]}, "no prompt yet"),
        ({"image": good["image"], "prompt": video(3), "reset": "yes"}, "'reset' must be a bool"),
    ]
    for obs, message in bad:
        with pytest.raises(RuntimeError, match=re.escape(message)):
            client.infer(obs)
    client.ws.send(b"\xc1 not msgpack")
    assert "not a msgpack request" in client.ws.recv()
    client.ws.send("a text frame")
    assert "binary msgpack" in client.ws.recv()
    assert client.infer(good)["actions"].shape == (MICRO.model.horizon, 11)


def test_any_frame_size_is_cropped_and_resized(server):
    client = OpenpiStyleClient(server.port)
    reply = client.infer({"prompt": video(5, h=48, w=80), "image": video(6, t=1, h=120, w=90)[0]})
    assert reply["actions"].shape == (MICRO.model.horizon, 11)


def test_two_clients_are_served_independently(server, model):
    prompts, frames = [video(10), video(11)], [video(12, t=5), video(13, t=5)]
    # the decoded actions, not the bins: an untrained model's argmax bins can coincide for different inputs
    expected = [direct_actions(model, p, f, key="actions") for p, f in zip(prompts, frames)]
    results, errors = [[], []], []

    def run(i):
        try:
            with PolicyClient(port=server.port) as client:
                for t, f in enumerate(frames[i]):
                    obs = {"image": f, **({"prompt": prompts[i]} if t == 0 else {})}
                    results[i].append(client.infer(obs)["actions"])
        except Exception as e:  # surfaced below
            errors.append(e)

    threads = [threading.Thread(target=run, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert not errors
    for i in range(2):
        assert all(np.array_equal(a, b) for a, b in zip(results[i], expected[i]))
    assert any(not np.array_equal(a, b) for a, b in zip(results[0], results[1]))


def test_reset_restarts_the_frame_history(server, model):
    with PolicyClient(port=server.port) as client:
        prompt, frames = video(20), video(21, t=3)
        first = [client.infer({"image": f, **({"prompt": prompt} if i == 0 else {})})["bins"] for i, f in enumerate(frames)]
        again = [client.infer({"image": f, **({"reset": True} if i == 0 else {})})["bins"] for i, f in enumerate(frames)]
        assert all(np.array_equal(a, b) for a, b in zip(first, again))


def test_validate_request_accepts_numpy_bool():
    req = validate_request({"image": np.zeros((4, 4, 3), np.uint8), "reset": np.bool_(True)})
    assert req["reset"] is True and req["prompt"] is None
    with pytest.raises(RequestError, match="must be a map"):
        validate_request([1, 2])


def test_v2r_serve_command_end_to_end(tmp_path, model):
    import socket
    import subprocess
    import sys
    import time
    import urllib.request

    from v2r.checkpoint import save_checkpoint

    save_checkpoint(tmp_path / "ckpt", model, MICRO, model.action_space)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "v2r", "serve", "--checkpoint", str(tmp_path / "ckpt"), "--port", str(port)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                assert urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=1).read() == b"OK\n"
                break
            except OSError:
                assert proc.poll() is None and time.monotonic() < deadline, proc.stdout.read() if proc.poll() is not None else "timeout"
                time.sleep(0.3)
        with PolicyClient(port=port) as client:
            prompt, frames = video(30), video(31, t=2)
            bins = [client.infer({"image": f, **({"prompt": prompt} if i == 0 else {})})["bins"] for i, f in enumerate(frames)]
            # a key that is Rich markup goes into the server's log: it must come back as an error, not end the connection
            with pytest.raises(RuntimeError, match=re.escape("unknown keys ['[/]']")):
                client.infer({"image": frames[0], "[/]": 1})
            assert client.infer({"image": frames[0]})["step"] == 2
        assert all(np.array_equal(a, b) for a, b in zip(bins, direct_actions(model, prompt, frames)))
    finally:
        proc.terminate()
        log = proc.communicate(timeout=10)[0]
    assert f"listening on ws://127.0.0.1:{port}" in log and "bad request" in log and "Traceback" not in log, log


def test_example_client_drives_a_pybullet_rollout(server):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
    from serve_client import drive

    from v2r.sim.env import Env

    with PolicyClient(port=server.port) as client, Env("open middle drawer", 0, 48) as env:
        out = drive(client, env, video(40, h=48, w=48), max_steps=3)
    assert out["steps"] >= 1 and "milestones" in out and out["infer_ms"] > 0


def test_metadata_gives_the_camera_the_checkpoint_was_trained_with(tmp_path, model):
    from v2r.checkpoint import save_checkpoint

    save_checkpoint(tmp_path / "c", model, MICRO, ActionSpace(), extra={"data": {"image_size": 96, "control_hz": 10.0}})
    meta = PolicyRunner.from_checkpoint(tmp_path / "c").metadata()
    assert (meta["camera_size"], meta["control_hz"], meta["image_size"]) == (96, 10.0, SIZE)
    assert PolicyRunner(model).metadata()["camera_size"] is None  # no checkpoint, nothing to tell


def test_serves_a_bcz_policy():
    from v2r.model.bcz import BCZ

    torch.manual_seed(0)
    bcz = BCZ(MICRO.replace(bcz=dict(base_width=8, embed_dim=16, head_hidden=(32, 32))), ActionSpace()).eval()
    prompt, frames = video(3), video(4, t=3)
    with ServerThread(PolicyRunner(bcz)) as s, PolicyClient(port=s.port) as client:
        replies = [client.infer({"prompt": prompt, "image": frames[0]})] + [client.infer({"image": f}) for f in frames[1:]]
    for reply, expected in zip(replies, direct_actions(bcz, prompt, frames)):
        assert np.array_equal(reply["bins"], expected) and reply["terminate"] is False  # BC-Z never terminates


def test_serve_command_rejects_a_bad_device_or_port(tmp_path):
    from typer.testing import CliRunner

    from v2r.cli import app

    for args, message in ((["--device", "tpu"], "choose cpu or cuda"), (["--port", "70000"], "65535")):
        result = CliRunner().invoke(app, ["serve", "--checkpoint", str(tmp_path / "none"), *args])
        assert result.exit_code == 2 and message in result.output, result.output


def test_server_thread_reports_a_port_in_use(model):
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        with pytest.raises(OSError):
            with ServerThread(PolicyRunner(model), port=taken.getsockname()[1]):
                pass


def test_client_refuses_a_request_the_server_would_drop(server, monkeypatch):
    import v2r.serve

    with PolicyClient(port=server.port) as client:
        monkeypatch.setattr(v2r.serve, "MAX_MESSAGE_BYTES", 10_000)
        with pytest.raises(ValueError, match="the server takes at most"):
            client.infer({"prompt": video(5), "image": video(6, t=1)[0]})
        monkeypatch.undo()
        assert client.infer({"prompt": video(5), "image": video(6, t=1)[0]})["step"] == 0


class TerminatesAt(Vid2Robot):
    """The micro model, whose first action's mode is terminate at the given steps of an episode (from 1) and arm at the others."""

    def __init__(self, steps):
        torch.manual_seed(0)
        super().__init__(MICRO, ActionSpace())
        self.terminate_at = steps

    def start_episode(self, prompt):
        self.t = 0
        return super().start_episode(prompt)

    def act(self, episode, frame):
        self.t += 1
        out = super().act(episode, frame)
        out["actions"][0, 0] = float(Mode.TERMINATE if self.t in self.terminate_at else Mode.ARM)
        return out


def test_terminate_after_holds_a_lone_terminate_as_rollout_does():
    from v2r.errors import UserError

    prompt, frames = video(5), video(6, t=6)
    for after, expected in ((1, [0, 1, 0, 1, 1, 0]), (2, [0, 0, 0, 0, 1, 0])):
        runner = PolicyRunner(TerminatesAt({2, 4, 5}), terminate_after=after)
        assert runner.metadata()["terminate_after"] == after
        session = Session()
        requests = [{"image": f, **({"prompt": prompt} if i == 0 else {})} for i, f in enumerate(frames)]
        replies = [runner.infer(session, validate_request(r)) for r in requests]
        assert [int(r["terminate"]) for r in replies] == expected
        assert [int(r["terminate"]) for r in replies] == [int(r["actions"][0, 0] == Mode.TERMINATE) for r in replies]
    held = replies[1]["actions"][0]  # step 2's lone terminate: the arm stands still, the gripper as step 1 left it
    assert np.allclose(held[1:7], 0.0) and held[7] == replies[0]["actions"][0, 7]
    assert not np.allclose(replies[0]["actions"][0, 1:7], 0.0)  # the hold is not what the policy would do anyway
    # a new prompt starts a new episode, and with it a new count: the first step's terminate is held each time
    runner, session = PolicyRunner(TerminatesAt({1}), terminate_after=2), Session()
    for _ in range(2):
        assert runner.infer(session, validate_request({"image": frames[0], "prompt": prompt}))["terminate"] is False
    with pytest.raises(UserError, match="--terminate-after must be ≥ 1"):
        PolicyRunner(TerminatesAt(set()), terminate_after=0)
