"""Set a deployment up (policy, arm session, cameras, log), run the two threads, and leave the arm held."""

from __future__ import annotations

import datetime
import json
import math
import threading
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
from robot_piper.cameras import CameraConfig, CameraRig, OpenCVCamera
from robot_piper.driver import BusConfig
from robot_piper.kinematics import PiperKinematics
from robot_piper.recording import SessionRecording
from robot_piper.safety import ArmMode
from robot_piper.session import ArmConfig, ArmSession
from robot_piper.signals import describe, sigterm_as_interrupt

from . import DeployConfig, cameras_of
from .arm import ACTION_DIM, STATE_DIM, PiperIO
from .log import DeployRecorder, FuturePictures
from .loop import InferenceWorker, Stop, control_loop
from .render import ArmViewCamera
from .timeline import ChunkTimeline


def check_policy(model_config, config: DeployConfig) -> None:
    """The checkpoint must speak the PiPER convention (arm.py) at the control rate."""
    c = model_config
    if c.state_dim != STATE_DIM or c.action_dim != ACTION_DIM:
        raise ValueError(
            f"this checkpoint has state_dim {c.state_dim} and action_dim {c.action_dim}; deploy on the PiPER runs "
            f"state ({STATE_DIM}) = 6 joint positions (rad) + gripper opening (m) and action ({ACTION_DIM}) = 6 "
            f"absolute joint targets + gripper opening, robot_piper's PiperRobot features"
        )
    if not math.isclose(c.fps, config.hz, rel_tol=1e-6):
        raise ValueError(f"--hz {config.hz:g} differs from the checkpoint's fps {c.fps:g}: its context frames and "
                         f"history are {c.stride} and 1 steps apart at that rate")  # fmt: skip


def load_policy(config: DeployConfig):
    from ..evaluate import load_online_policy

    return load_online_policy(config.checkpoint, config.device, seed=config.seed,
                              decode_future=config.pictures_every > 0, precision=config.precision,
                              compile=config.compile, graph=config.graph, conditioning=config.conditioning,
                              future_steps=config.future_steps)  # fmt: skip


def load_rgb_head_for(config: DeployConfig, policy):
    """The RGB head of `--rgb-head` on the policy's device, reading its backbone's final norm; None without one.
    Loaded before the arm is enabled, so that a wrong head fails with the arm untouched."""
    if not config.rgb_head:
        return None
    from deltatok.official import load_rgb_head

    try:
        return load_rgb_head(config.rgb_head, backbone=policy.model.backbone)
    except ValueError as e:
        raise ValueError(f"--rgb-head {config.rgb_head} does not fit the checkpoint's backbone: {e}") from None


def make_cameras(config: DeployConfig, sources: dict[str, str], session: ArmSession) -> CameraRig:
    def state():
        snap = session.driver.snapshot()
        return snap.q_rad, (snap.gripper.opening_m if snap.gripper else 0.0)

    cams = []
    for name, source in sources.items():
        if source == "render":
            view = "front" if name == "front" else "wrist"
            cams.append(ArmViewCamera(name, view, state, config.camera_width, config.camera_height))
        else:
            cams.append(OpenCVCamera(CameraConfig(name, source, config.camera_width, config.camera_height, config.hz)))
    return CameraRig(cams, rate_hz=config.hz)


def _wait_for_frames(rig: CameraRig, names, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if all(n in rig.latest() for n in names):
            return
        time.sleep(0.01)
    missing = [n for n in names if n not in rig.latest()]
    raise ConnectionError(f"no frame from camera(s) {missing} within {timeout_s:g} s: {rig.errors}")


def _percentiles(values: list[float]) -> dict:
    if not values:
        return {}
    v = np.asarray(values)
    return {"p50": float(np.median(v)), "p90": float(np.percentile(v, 90)), "max": float(v.max())}


def run(config: DeployConfig, policy=None) -> dict:
    if not config.checkpoint and policy is None:
        raise ValueError("--checkpoint is required: a save_pretrained folder or hub id")
    if config.hz <= 0:
        raise ValueError(f"--hz must be > 0, got {config.hz}")
    policy = policy if policy is not None else load_policy(config)
    mc = policy.model.config
    check_policy(mc, config)
    rgb_head = load_rgb_head_for(config, policy)
    sources = cameras_of(config, mc.cameras)
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y%m%d-%H%M%S")
    log_path = Path(config.log or f"runs/deploy/{stamp}.mcap")
    log_path.parent.mkdir(parents=True, exist_ok=True)
    arm_config = ArmConfig(
        robot=config.robot,
        bus=BusConfig(config.interface, config.channel),
        safety=config.safety(),
    )
    stop = Stop()
    summary: dict = {"log": str(log_path), "dry_run": config.dry_run}
    with ArmSession(arm_config) as session:
        rig = make_cameras(config, sources, session)
        recording = SessionRecording(session, rec := DeployRecorder(log_path), PiperKinematics(), rig, config.state_hz)
        with rec, recording, rig:  # hooked before the cameras start, so that every frame a policy sees is logged
            meta = {"deploy_config": asdict(config), "model_config": mc.to_dict(), "checkpoint": config.checkpoint}
            rec.metadata("deltawam", {k: json.dumps(v) for k, v in meta.items()})
            counts: dict = {}
            worker = None
            try:
                with sigterm_as_interrupt():  # `timeout`, systemd, docker: the same stop as Ctrl-C
                    worker = _run_threads(config, policy, session, rig, rec, stop, counts, rgb_head)
            except KeyboardInterrupt as e:  # during set-up, or a second Ctrl-C
                stop.set(describe(e), "warning")
            except BaseException as e:  # set-up failed (cameras, enable, the warm-up query)
                stop.set(f"deploy failed: {type(e).__name__}: {e}", "error", e)
            stop.set("stopped")  # no-op when a reason is already set
            reason = stop.reason.splitlines()[0]
            if not config.dry_run and session.arm.mode != ArmMode.CONNECTED:
                session.arm.hold(f"deploy stopped: {reason}", stop.level)  # never disabled: a raised arm would fall
            rec.log(stop.level, f"deploy stopped: {stop.reason}", "deltawam.deploy")
            summary |= {
                "stop_reason": reason,
                "queries": worker.queries if worker else 0,
                "latency_s": _percentiles(worker.latencies if worker else []),
                **counts,
                "arm_mode": session.arm.mode.value,
            }
            rec.metadata("deltawam.summary", {k: json.dumps(v) for k, v in summary.items()})
    print(json.dumps(summary, indent=2))
    if stop.error is not None:
        raise stop.error
    return summary


def _run_threads(config: DeployConfig, policy, session: ArmSession, rig: CameraRig, rec: DeployRecorder, stop: Stop,
                 counts: dict, rgb_head=None) -> InferenceWorker:  # fmt: skip
    mc = policy.model.config
    _wait_for_frames(rig, mc.cameras)
    io = PiperIO(session.arm, rig, mc.cameras, mc.resolution, config.dry_run, config.gripper_effort_nm)
    if config.dry_run:
        rec.log("info", "dry run: actions are computed and logged, nothing is sent", "deltawam.deploy")
    else:
        session.arm.enable()  # anti-lunge: 1 % speed, target pinned to the measured position
    tick = time.perf_counter()  # a warm-up query (first-call allocations, kernel choice), then a clean start
    policy.reset(config.instruction)
    policy.predict_chunk(io.observation(config.instruction))
    rec.log("info", f"warm-up query {time.perf_counter() - tick:.3f} s", "deltawam.deploy")
    policy.reset(config.instruction)
    step = [0]
    pictures = FuturePictures(mc.cameras, mc.dt, rgb_head=rgb_head) if config.pictures_every > 0 else None
    worker = InferenceWorker(policy, rec, pictures, max(config.pictures_every, 1), lambda: step[0], stop)
    timeline = ChunkTimeline(policy.executor.config)

    def control() -> None:
        counts.update(control_loop(io, timeline, worker, rec, config, stop, step))

    worker.start()
    thread = threading.Thread(target=control, name="deltawam-control", daemon=True)
    thread.start()
    try:
        while thread.is_alive():
            thread.join(0.1)
    except KeyboardInterrupt as e:
        stop.set(describe(e), "warning")
        thread.join()
    finally:
        stop.set("stopped")  # releases the inference thread
        worker.join(timeout=30.0)
    return worker
