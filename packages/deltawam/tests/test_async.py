"""Async inference on localhost: the server `deltawam serve` starts (LeRobot's gRPC policy server with the plugin in)
and LeRobot's own `RobotClient` driving the built-in task as a LeRobot robot (`--robot.type=deltawam_pickplace`), for
a few seconds, with a tiny random-weight policy saved the way `lerobot-train` saves it.

The client sends observations only while its action queue runs low (here: 3 actions or fewer of 16), so the steps the
server hears of have gaps; the test checks that every chunk's context frames are the newest frames at or before their
control steps (not the frames that happened to arrive last; the first test shows, on gaps of its own, that the two
differ), and that the history of each query is the actions the robot executed before it."""

import socket
import threading
import time

import numpy as np
import pytest
import torch
from deltawam.configs import ServeConfig
from deltawam.configuration_deltawam import WAMConfig
from deltawam.data.synthetic import write_synthetic_dataset
from deltawam.lerobot import DeltaWAMConfig, DeltaWAMPickPlaceRobotConfig
from deltawam.modeling_deltawam import DeltaWAM
from deltawam.online import OnlinePolicy
from deltawam.serving.timeline import StepTimeline
from deltawam_envs.convention import ACTION_NAMES
from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata
from lerobot.policies.factory import make_policy, make_pre_post_processors

CHUNK = 16


@pytest.fixture
def checkpoint(tmp_path):
    root = write_synthetic_dataset(tmp_path / "synthetic", episodes=2, length=30, resolution=32)
    meta = LeRobotDatasetMetadata("local/synthetic", root=root)
    config = DeltaWAMConfig(preset="tiny", device="cpu", push_to_hub=False)
    pre, post = make_pre_post_processors(config, dataset_stats=meta.stats)
    for part in (make_policy(config, ds_meta=meta), pre, post):
        part.save_pretrained(tmp_path / "ckpt")
    return tmp_path / "ckpt"


def test_the_timeline_places_frames_that_arrive_with_gaps_at_their_steps():
    """Frames at irregular steps, as a client that sends only while its queue runs low: each query's context frame k
    strides back is the newest frame at or before its step, not the k-th frame back in arrival order; the executed
    actions of the client's mirrored queue are its history. Deterministic: what the localhost test below meets when
    the client's timing produces such gaps."""
    torch.manual_seed(0)
    model = DeltaWAM(WAMConfig.tiny()).eval()
    c = model.config
    model.set_stats({"observation.state": {"mean": [0.0] * c.state_dim, "std": [1.0] * c.state_dim},
                     "action": {"min": [-1.0] * c.action_dim, "max": [1.0] * c.action_dim}})  # fmt: skip
    timeline = StepTimeline(OnlinePolicy(model), aggregate=lambda old, new: new)
    rng = np.random.default_rng(0)

    def observation():
        frames = {cam: rng.integers(0, 256, (c.resolution, c.resolution, 3), dtype=np.uint8) for cam in c.cameras}
        return frames | {"state": rng.normal(size=c.state_dim).astype(np.float32), "instruction": "open the drawer"}

    offsets = [(c.context - 1 - i) * c.stride for i in range(c.context)]
    heard, by_arrival = [], 0
    for query in (0, 1, 5, 13, 14, 27):  # a frame and a query at each, as LeRobot's server predicts
        timeline.arrive(query, observation())
        heard.append(query)
        chunk = timeline.predict(query)
        assert chunk.shape == (c.horizon, c.action_dim) and np.isfinite(chunk).all()
        expected = [max((s for s in heard if s <= query - k), default=heard[0]) for k in offsets]
        assert timeline.last["context_steps"] == expected, (query, timeline.last["context_steps"], expected)
        by_arrival += [heard[max(0, len(heard) - 1 - k)] for k in offsets] != expected
        timeline.sent(query, torch.from_numpy(chunk))  # the client executes this chunk's actions up to the next
        assert timeline.last["history_steps"] == list(range(max(0, query - c.history), query)), query
    assert by_arrival >= 3  # the spacing by arrival would have picked other frames: the check above can fail


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def test_policy_server_and_robot_client_on_localhost(checkpoint, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # LeRobot's async modules open log files under ./logs when imported
    from deltawam.serving.policy_server import start
    from lerobot.async_inference.configs import RobotClientConfig
    from lerobot.async_inference.robot_client import RobotClient

    arrived, predictions = [], []  # every observation's step as it arrived; per query: its step, context, history
    arrive, predict = StepTimeline.arrive, StepTimeline.predict

    def logged_arrive(self, step, observation):
        arrived.append(step)
        arrive(self, step, observation)

    def logged_predict(self, step):
        before = len(arrived)
        chunk = predict(self, step)
        predictions.append({**self.last, "history": dict(self.history), "chunk": chunk, "arrived": before})
        return chunk

    monkeypatch.setattr(StepTimeline, "arrive", logged_arrive)
    monkeypatch.setattr(StepTimeline, "predict", logged_predict)

    port = free_port()
    server, servicer = start(ServeConfig(port=port, fps=20))
    robot = DeltaWAMPickPlaceRobotConfig(resolution=32, calibration_dir=tmp_path / "calibration")
    client = RobotClient(RobotClientConfig(policy_type="deltawam", pretrained_name_or_path=str(checkpoint),
                                           robot=robot, actions_per_chunk=CHUNK, server_address=f"localhost:{port}",
                                           fps=20, chunk_size_threshold=0.2,
                                           task="put the yellow block on the red pad"))  # fmt: skip
    executed = {}  # step -> the action the robot executed at it
    act = client.control_loop_action

    def logged_act(verbose=False):
        action = act(verbose)
        executed[client.latest_action] = np.array([action[n] for n in ACTION_NAMES])
        return action

    monkeypatch.setattr(client, "control_loop_action", logged_act)

    def stop_when_done():
        deadline = time.monotonic() + 120
        while (len(predictions) < 5 or len(executed) < 50) and time.monotonic() < deadline:
            time.sleep(0.2)
        client.shutdown_event.set()

    try:
        assert client.start()
        receiver = threading.Thread(target=client.receive_actions, daemon=True)
        receiver.start()
        threading.Thread(target=stop_when_done, daemon=True).start()
        client.control_loop(client.config.task)  # in this thread, as LeRobot's async_client runs it: the one that
        # connected the robot (its renderer's GL context belongs to that thread)
    finally:
        client.stop()
        server.stop(grace=None)
    receiver.join(10)

    # chunks came back and the robot executed their actions: finite, (7,)
    assert len(predictions) >= 5 and len(executed) >= 50, (len(predictions), len(executed))
    assert all(p["chunk"].shape == (CHUNK, 7) and np.isfinite(p["chunk"]).all() for p in predictions)
    assert all(a.shape == (7,) and np.isfinite(a).all() for a in executed.values())
    assert sorted(executed) == list(range(len(executed)))  # one action per control step, from step 0

    # the server heard of the steps irregularly ...
    heard = sorted(set(arrived))
    assert max(b - a for a, b in zip(heard, heard[1:], strict=False)) > 1, heard
    # ... and each query's context frame k strides back is the newest frame at or before its step
    wam = servicer.policy.model.config
    offsets = [(wam.context - 1 - i) * wam.stride for i in range(wam.context)]
    for p in predictions:
        t = p["step"]
        expected = [max((s for s in heard if s <= t - k), default=heard[0]) for k in offsets]
        assert p["context_steps"] == expected, (p["step"], p["context_steps"], expected, heard)

    # the history of the query at step t: the executed actions at t - K .. t - 1, as the robot executed them
    recorded = {}
    for p in predictions:
        t = p["step"]
        assert p["history_steps"] == list(range(max(0, t - wam.history), t)), (t, p["history_steps"])
        recorded |= p["history"]  # in the policy's units: the saved postprocessor gives the robot's
    assert len(recorded) >= 3 * wam.history
    units = dict(zip(recorded, servicer.postprocessor(torch.stack(list(recorded.values()))).numpy(), strict=True))
    wrong = [s for s, a in units.items() if not np.allclose(a, executed[s], atol=1e-5)]
    assert len(wrong) <= len(predictions), wrong  # at most the step a chunk may overtake on its way (timeline.py)
    policy = servicer.timeline.policy
    last = predictions[-1]
    torch.testing.assert_close(torch.stack(list(policy.executed)),
                               torch.stack([last["history"][s] for s in last["history_steps"]]))  # fmt: skip
