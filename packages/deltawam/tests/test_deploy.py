"""`deltawam deploy` against robot-piper's simulated arm (its CAN protocol on a private python-can virtual bus) with
camera frames rendered from the arm's measured state: the whole loop for a few seconds, then the MCAP log is read
back. A tiny random-weight PiPER checkpoint (front/wrist cameras, 7-d state and action) at 5 Hz with 24-step chunks
and a query every 2 steps. The loop runs in lockstep (each step ends once the policy has answered), so what it does
and logs is the same on an idle machine and on a CI machine that starves the process for seconds; only the late-chunk
test runs on the wall clock, with a query that never returns."""

import _thread
import base64
import dataclasses
import json
import os
import re
import signal
import threading

import cv2
import numpy as np
import pytest
import torch
from action_dit import ChunkExecutor, ExecutorConfig
from deltatok.configuration_deltatok import RGBHeadConfig
from deltatok.modeling_rgb_head import RGBHead
from deltawam import cli
from deltawam.configuration_deltawam import WAMConfig
from deltawam.deploy import DeployConfig, cameras_of, deploy
from deltawam.deploy.log import DeployRecorder
from deltawam.deploy.loop import Stop
from deltawam.deploy.timeline import ChunkTimeline, LateChunk
from deltawam.modeling_deltawam import DeltaWAM
from deltawam.online import OnlinePolicy
from deltawam_common.commands import parse_command
from mcap.reader import make_reader

Q0 = np.array([0.0, 0.8, -0.7, 0.0, 0.4, 0.0])
MOTION_IDS = {0x150, 0x151, 0x155, 0x156, 0x157, 0x159, 0x471}  # e-stop/resume, mode, joint targets, gripper, enable


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    torch.set_num_threads(1)
    piper = dict(cameras=("front", "wrist"), state_dim=7, action_dim=7, fps=5.0, execute=2, horizon=24)
    config = WAMConfig.tiny().replace(**piper)
    model = DeltaWAM(config)
    model.set_stats({"observation.state": {"mean": [*Q0, 0.03], "std": [0.3] * 6 + [0.02]},
                     "action": {"min": [*(Q0 - 0.25), 0.0], "max": [*(Q0 + 0.25), 0.07]}})  # fmt: skip
    return str(model.save_pretrained(tmp_path_factory.mktemp("piper") / "model"))


def config(tmp_path, checkpoint, **changes) -> DeployConfig:
    # feedback timeouts: the simulated arm is a thread of this process, whose feedback a starved CPU delays (a real
    # arm's is not); the watchdog itself is robot_piper's to test
    base = dict(
        checkpoint=checkpoint,
        robot="piper-sim",
        hz=5.0,
        duration_s=4.0,
        device="cpu",
        camera_width=160,
        camera_height=120,
        log=str(tmp_path / "run.mcap"),
        max_speed_rad_s=2.0,
        feedback_timeout_s=1.0,
        stop_after_s=5.0,
        lockstep=True,
    )
    return DeployConfig(**{**base, **changes})


def read_log(path) -> tuple[dict[str, list], dict]:
    """Every message of the log, each checked as Foxglove reads it: its schema parses (`foxglove_problems`), the
    message fits the schema, and it holds no NaN or infinity (which JSON has not)."""
    import jsonschema
    from robot_piper.foxglove_schemas import foxglove_problems

    with open(path, "rb") as f:
        reader = make_reader(f)
        messages: dict[str, list] = {}
        validators: dict[int, jsonschema.Validator] = {}  # one per schema: building one checks the schema (slow)
        for schema, channel, message in reader.iter_messages():
            if schema.id not in validators:
                spec = json.loads(schema.data)
                assert foxglove_problems(spec) == [], (schema.name, foxglove_problems(spec))
                validators[schema.id] = jsonschema.validators.validator_for(spec)(spec)
            payload = json.loads(message.data, parse_constant=lambda c, t=channel.topic: pytest.fail(f"{c} on {t}"))
            validators[schema.id].validate(payload)
            messages.setdefault(channel.topic, []).append(payload)
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    return messages, metadata


def logs(messages) -> str:
    return "\n".join(entry["message"] for entry in messages.get("/log", []))


class FaultyPolicy(OnlinePolicy):
    """Calls `fault()` at its `at`-th query of the run (the warm-up query is query 0)."""

    def __init__(self, model, fault, at: int):
        super().__init__(model, decode_future=True)
        self.fault, self.at, self.calls = fault, at, 0

    def query(self):
        self.calls += 1
        if self.calls == self.at + 1:
            self.fault()
        return super().query()


@pytest.fixture
def stopped(monkeypatch) -> threading.Event:
    """Set once the deployment has a reason to stop."""
    event, stop_set = threading.Event(), Stop.set

    def watched(self, *args, **kwargs):
        stop_set(self, *args, **kwargs)
        event.set()

    monkeypatch.setattr(Stop, "set", watched)
    return event


def test_timeline_places_late_chunks_at_their_query_step():
    cfg = ExecutorConfig(horizon=16, query_every=8, decay=0.1, gripper_dims=(6,))
    timeline = ChunkTimeline(cfg)
    rng = np.random.default_rng(0)
    a, b = rng.uniform(-0.9, 0.9, (2, 16, 7)).astype(np.float32)
    assert not timeline.add(a, step=0, now=16)  # covers nothing from step 16 on: not kept
    assert not timeline.started
    assert timeline.add(a, step=0, now=3)  # predicted from step 0, ready at step 3
    for t in range(3, 11):
        action, weights = timeline.action(t)
        assert weights == [(t, 1.0)]
        np.testing.assert_allclose(action[:6], a[t, :6], rtol=1e-6)  # action t of the chunk is for step t
        assert action[6] == (1.0 if a[t, 6] > 0 else -1.0)
    assert timeline.add(b, step=8, now=11)  # the next query, 3 steps late
    action, weights = timeline.action(11)
    reference = ChunkExecutor(cfg)  # the same two chunks added on time
    for t in range(12):
        if t in (0, 8):
            reference.add_chunk(a if t == 0 else b)
        expected = reference.step()
    assert [age for age, _ in weights] == [11, 3] and weights[1][1] > weights[0][1]  # newer weighs more
    np.testing.assert_allclose(action, expected, rtol=1e-6)
    for t in range(12, 24):
        timeline.action(t)
    with pytest.raises(LateChunk, match="no chunk covers step 24"):
        timeline.action(24)
    with pytest.raises(ValueError, match="arrived after"):
        timeline.add(a, step=8, now=24)


def test_cameras_are_named_for_the_policy():
    parsed, _ = parse_command("deltawam", cli.resolve(["deploy"]), ["deploy", "--camera", "front=0", "--camera",
                                                                     "wrist=2", "--hz", "30", "--dry-run"])  # fmt: skip
    assert (parsed.robot, parsed.camera, parsed.hz, parsed.dry_run) == ("piper", ("front=0", "wrist=2"), 30.0, True)
    assert cameras_of(DeployConfig(robot="piper-sim"), ("front", "wrist")) == {"front": "render", "wrist": "render"}
    real = DeployConfig(robot="piper", camera=("front=0", "wrist=/dev/video2"))
    assert cameras_of(real, ("front", "wrist")) == {"front": "0", "wrist": "/dev/video2"}
    with pytest.raises(ValueError, match="policy's cameras are"):
        cameras_of(DeployConfig(robot="piper", camera=("front=0",)), ("front", "wrist"))
    with pytest.raises(ValueError, match="NAME=SOURCE"):
        cameras_of(DeployConfig(robot="piper", camera=("front",)), ("front",))
    with pytest.raises(ValueError, match="real cameras"):
        cameras_of(DeployConfig(robot="piper", camera=("front=render",)), ("front",))


@pytest.mark.slow
def test_deploy_loop_on_the_simulated_arm_logs_everything(tmp_path, checkpoint):
    RGBHead(RGBHeadConfig.tiny()).save_pretrained(tmp_path / "head")
    summary = deploy(config(tmp_path, checkpoint, rgb_head=str(tmp_path / "head"), duration_s=6.0))
    assert summary["stop_reason"] == "duration 6 s reached" and summary["arm_mode"] == "held"
    # lockstep: 30 steps of 0.2 s; the query of step 0 answered before step 1, one every 2 steps
    assert (summary["steps"], summary["waiting_steps"], summary["actions"], summary["queries"]) == (30, 1, 29, 15)
    m, meta = read_log(tmp_path / "run.mcap")
    # states
    states = m["/piper/joint_state"]
    assert len(states) > 50 and len(m["/tf"]) > 50
    q = np.array([s["position"][:6] for s in states])
    assert np.abs(q[-1] - q[0]).max() > 0.01  # the policy moved the arm
    # commands, raw and safe, through the safety layer
    commands = m["/piper/command"]
    assert len(commands) >= 10 and all(len(c["raw"]) == len(c["safe"]) == 6 for c in commands)
    actions = m["/deltawam/action"]
    steps = [a["step"] for a in actions]
    assert steps == list(range(1, 30))  # every step, no stop-and-go
    assert all(a["sent"] for a in actions)
    lo, hi = Q0 - 0.25 - 1e-4, Q0 + 0.25 + 1e-4  # the executor clips to the demonstrations' range (min-max units)
    assert all(np.all(np.asarray(a["joints_raw"]) >= lo) and np.all(np.asarray(a["joints_raw"]) <= hi) for a in actions)
    assert any(c["kind"] == "step" for a in actions for c in a["clamps"])  # the slew limit at work, logged
    assert any(len(a["chunk_ages"]) >= 2 for a in actions)  # overlapping chunks ensembled
    for a, w in ((a, a["chunk_weights"]) for a in actions):
        assert abs(sum(w) - 1.0) < 1e-5 and len(w) == len(a["chunk_ages"])
    # camera frames
    for cam in ("front", "wrist"):
        frames = m[f"/camera/{cam}/compressed"]
        assert len(frames) >= 10 and frames[0]["format"] == "jpeg"
        assert len(m[f"/deltawam/observation/{cam}/compressed"]) >= 2
        captured = {(f["timestamp"]["sec"], f["timestamp"]["nsec"]) for f in frames}  # stamped at its frame's capture
        assert all((o["timestamp"]["sec"], o["timestamp"]["nsec"]) in captured
                   for o in m[f"/deltawam/observation/{cam}/compressed"])  # fmt: skip
    # per-query latency
    queries = m["/deltawam/query"]
    assert [q["query"] for q in queries] == list(range(15)) and [q["step"] for q in queries] == list(range(0, 30, 2))
    for q in queries:  # latency runs from the capture of the observation the chunk was predicted from
        assert q["latency_s"] >= q["query_s"] > 0 and q["observe_s"] > 0 and q["ready_step"] == q["step"]
    assert {"backbone", "encoder", "world", "memory", "dit"} <= set(queries[0]["stages_s"])
    assert np.asarray([step["action"] for step in queries[0]["chunk"]]).shape == (24, 7)
    # predicted futures as pictures: 2 camera rows; camera, now and 6 future steps
    pictures = m["/deltawam/future/compressed"]
    assert len(pictures) == len(queries)
    image = cv2.imdecode(np.frombuffer(base64.b64decode(pictures[-1]["data"]), np.uint8), cv2.IMREAD_COLOR)
    assert image.shape[0] > 2 * 128 and image.shape[1] > 8 * 128 and image.std() > 10
    drawn = m["/deltawam/future_rgb/compressed"]  # the same futures as pictures, by the RGB head
    assert len(drawn) == len(queries) and drawn[-1]["timestamp"] == pictures[-1]["timestamp"]
    image = cv2.imdecode(np.frombuffer(base64.b64decode(drawn[-1]["data"]), np.uint8), cv2.IMREAD_COLOR)
    assert image.shape[0] > 2 * 128 and image.shape[1] > 8 * 128
    assert "deploy stopped: duration 6 s reached" in logs(m)
    assert "piper" in meta and json.loads(meta["deltawam"]["deploy_config"])["hz"] == 5.0


def test_a_head_for_another_backbone_is_refused_before_the_arm_is_touched(tmp_path, checkpoint, monkeypatch):
    wide = RGBHeadConfig(in_size=96, hidden_size=32, depth=1, num_heads=2, mlp_size=64, image_size=64)
    RGBHead(wide).save_pretrained(tmp_path / "head")
    monkeypatch.setattr("deltawam.deploy.run.ArmSession", None)  # reaching the arm would fail differently
    fit = "does not fit the checkpoint's backbone: the RGB head reads 96-wide features; the backbone gives 64"
    with pytest.raises(ValueError, match=fit):
        deploy(config(tmp_path, checkpoint, rgb_head=str(tmp_path / "head")))
    with pytest.raises(ValueError, match="needs --pictures-every"):
        config(tmp_path, checkpoint, rgb_head=str(tmp_path / "head"), pictures_every=0)


def _raise():
    raise RuntimeError("simulated inference fault")


@pytest.mark.parametrize(
    "fault, at, reason, raises",
    [
        (_raise, 2, "inference failed: RuntimeError: simulated inference fault", True),
        (_raise, 0, "deploy failed: RuntimeError: simulated inference fault", True),  # in the warm-up query
        (lambda: os.kill(os.getpid(), signal.SIGTERM), 2, "interrupted (SIGTERM)", False),  # timeout, systemd
    ],
    ids=["exception", "exception-at-start", "sigterm"],
)
def test_an_exception_or_sigterm_holds_the_arm_with_the_reason_logged(tmp_path, checkpoint, fault, at, reason,
                                                                      raises):  # fmt: skip
    policy = FaultyPolicy(DeltaWAM.from_pretrained(checkpoint), fault, at=at)
    cfg = config(tmp_path, checkpoint, duration_s=20.0)
    if raises:  # after the arm is held and the reason logged
        with pytest.raises(RuntimeError, match="simulated inference fault"):
            deploy(cfg, policy)
    else:
        summary = deploy(cfg, policy)
        assert summary["stop_reason"].startswith(reason) and summary["arm_mode"] == "held"
    m, _ = read_log(tmp_path / "run.mcap")
    text = logs(m)
    assert f"held: deploy stopped: {reason}" in text and f"deploy stopped: {reason}" in text
    if at:  # the fault came at step 2 (queries at steps 0 and 2), after the arm was sent step 1's action
        assert m["/deltawam/action"][0]["step"] == 1
        last_action = m["/deltawam/action"][-1]["step"]
        assert all(q["step"] <= last_action for q in m["/deltawam/query"])  # no query after the stop


class HangsOnceActing(OnlinePolicy):
    """The first query that starts after the arm was sent an action never returns (until the run has stopped)."""

    def __init__(self, model, acting: threading.Event, stopped: threading.Event):
        super().__init__(model)
        self.acting, self.stopped, self.hung = acting, stopped, False

    def query(self):
        if self.acting.is_set() and not self.hung:
            self.hung = True
            self.stopped.wait(60.0)
        return super().query()


def test_a_query_slower_than_its_chunk_holds_the_arm_where_no_chunk_covers(tmp_path, checkpoint, stopped, monkeypatch):
    """On the wall clock: once the arm moves, a query never returns (until the loop has stopped), so the newest chunk
    runs out 24 steps after its observation and the loop stops there rather than run on (or invent actions). Which
    step that is depends on the machine's load, not what happens there."""
    acting, message = threading.Event(), DeployRecorder.message

    def watched(self, topic, *args, **kwargs):
        message(self, topic, *args, **kwargs)
        if topic == "/deltawam/action":
            acting.set()

    monkeypatch.setattr(DeployRecorder, "message", watched)
    policy = HangsOnceActing(DeltaWAM.from_pretrained(checkpoint), acting, stopped)
    summary = deploy(config(tmp_path, checkpoint, duration_s=60.0, lockstep=False, pictures_every=0), policy)
    late = re.fullmatch(r"late chunk: no chunk covers step (\d+): the newest was predicted from step (\d+) and covers "
                        r"24 steps", summary["stop_reason"])  # fmt: skip
    assert late, summary["stop_reason"]
    step, first = map(int, late.groups())
    assert step == first + 24 and summary["steps"] == step and summary["arm_mode"] == "held"
    m, _ = read_log(tmp_path / "run.mcap")
    assert f"held: deploy stopped: late chunk: no chunk covers step {step}" in logs(m)
    assert [a["step"] for a in m["/deltawam/action"]][-1] == step - 1  # the chunk's last action was the last sent


@pytest.fixture
def python_ctrl_c():
    """Python's own SIGINT handler for the test: interrupt_main does nothing where SIGINT was left ignored."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def test_dry_run_sends_no_motion_frames_and_ctrl_c_stops_it(tmp_path, checkpoint, python_ctrl_c):
    policy = FaultyPolicy(DeltaWAM.from_pretrained(checkpoint), _thread.interrupt_main, at=5)  # Ctrl-C mid-run
    summary = deploy(config(tmp_path, checkpoint, dry_run=True, duration_s=20.0), policy)
    assert summary["stop_reason"] == "interrupted (Ctrl-C)" and summary["dry_run"]
    assert summary["arm_mode"] == "connected"  # never enabled
    m, _ = read_log(tmp_path / "run.mcap")
    assert len(m["/piper/can/rx"]) > 200  # the bus was recorded all along
    sent = {frame["id"] for frame in m.get("/piper/can/tx", [])}  # (the connect-time queries precede the log)
    assert not sent & MOTION_IDS, sorted(map(hex, sent))
    q = np.array([s["position"][:6] for s in m["/piper/joint_state"]])
    assert np.abs(q - q[0]).max() < 1e-3  # the arm did not move (encoder noise only)
    assert "/piper/command" not in m
    actions = m["/deltawam/action"]
    assert len(actions) >= 6 and not any(a["sent"] for a in actions)
    assert any(a["joints_raw"] != a["joints_safe"] for a in actions)  # the safety filter's targets, computed
    assert "dry run: actions are computed and logged, nothing is sent" in logs(m)
    assert "deploy stopped: interrupted (Ctrl-C)" in logs(m)


@pytest.mark.parametrize("field, value", [("hz", 0.0), ("state_hz", 0.0), ("duration_s", -1.0),
                                          ("max_speed_rad_s", -1.0), ("stop_after_s", 0.0),
                                          ("first_chunk_timeout_s", float("nan")),
                                          ("camera_width", 0), ("pictures_every", -1)])  # fmt: skip
def test_a_zero_rate_or_negative_setting_is_refused_where_the_config_is_built(field, value):
    with pytest.raises(ValueError, match=field.replace("_", "-")):
        dataclasses.replace(DeployConfig.tiny(), **{field: value})


def test_lockstep_is_refused_on_a_real_arm():
    with pytest.raises(ValueError, match="piper-sim only"):
        DeployConfig(robot="piper", lockstep=True)
