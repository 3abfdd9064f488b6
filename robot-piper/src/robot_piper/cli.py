"""`robot-piper status | enable | disable | move-to | record | sim | recover | bench`, against a real arm (`--robot
piper --interface socketcan --channel can0`) or the simulated one: `--robot piper-sim` (the default) starts a fresh
simulated arm inside the command; `robot-piper sim --interface udp_multicast --channel 239.74.163.2` (or socketcan
vcan0) serves one that outlives commands, which then talk to it with `--robot piper` and the same interface and
channel. `robot-piper recover --input killed.mcap --output fixed.mcap` salvages a log (robot-piper's or deploy's) that
a kill cut off. Every option is a field of the command's config (`robot_piper.configs`); `--preset can0` starts from
the real arm on can0."""

from __future__ import annotations

import functools
import logging
import math
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np
from deltawam_common.commands import parse_lazy, run_command
from tqdm import tqdm

from .cameras import CameraRig, make_camera
from .configs import ArmCommandConfig, DisableConfig, MoveToConfig, RecordConfig, RecoverConfig, ServeConfig
from .kinematics import PiperKinematics
from .limits import JOINT_NAMES, N_JOINTS
from .recorder import McapRecorder
from .recording import SessionRecording
from .recover import recover
from .safety import ArmMode, SafeArm
from .session import ArmSession
from .signals import describe, exit_code, sigterm_as_interrupt
from .sim import SimConfig, SimulatedPiper

_C = "robot_piper.configs"
COMMANDS = {  # command words -> (config module, config class, "module:function" run with the config)
    "status": (_C, "ArmCommandConfig", "robot_piper.cli:status"),
    "enable": (_C, "ArmCommandConfig", "robot_piper.cli:enable"),
    "disable": (_C, "DisableConfig", "robot_piper.cli:disable"),
    "move-to": (_C, "MoveToConfig", "robot_piper.cli:move_to"),
    "record": (_C, "RecordConfig", "robot_piper.cli:record"),
    "sim": (_C, "ServeConfig", "robot_piper.cli:serve_sim"),
    "recover": (_C, "RecoverConfig", "robot_piper.cli:salvage"),
    "bench": (_C, "BenchConfig", "robot_piper.bench:bench"),
}


def interruptible(command: str) -> Callable:
    """Ctrl-C or SIGTERM ends the command as Ctrl-C does: the session closes, holding an enabled arm, a log is
    finalised, and the exit code says which signal."""

    def wrap(function: Callable) -> Callable:
        @functools.wraps(function)
        def run(cfg) -> int:
            try:
                with sigterm_as_interrupt():
                    return function(cfg) or 0
            except KeyboardInterrupt as e:
                print(
                    f"robot-piper {command}: {describe(e)}; the arm is held, the log (if any) finalised",
                    file=sys.stderr,
                )
                return exit_code(e)

        return run

    return wrap


@contextmanager
def _session(cfg: ArmCommandConfig) -> Iterator[ArmSession]:
    with ArmSession(cfg.arm_config()) as session, _held_on_interrupt(session.arm):
        yield session


def _print_status(session: ArmSession) -> None:
    s = session.driver.snapshot()
    print(f"firmware      {session.firmware or 'unknown'}")
    print(f"bus           {session.driver.bus.channel_info}")
    if s.status is not None:
        print(f"arm status    {s.status.status_name} (ctrl_mode {s.status.ctrl_mode}, mode {s.status.mode_feed})")
    print(f"{'joint':<8}{'q (deg)':>10}{'enabled':>9}{'limits (deg)':>22}{'temp C':>8}")
    for j in range(N_JOINTS):
        q = math.degrees(s.q_rad[j]) if s.q_rad is not None else float("nan")
        lim = session.limit_replies.get(j + 1)
        lim_s = f"{math.degrees(lim.min_angle_rad):.1f} .. {math.degrees(lim.max_angle_rad):.1f}" if lim else "?"
        temp = s.low_speed[j].motor_temp_c if s.low_speed[j] else "?"
        print(f"{JOINT_NAMES[j]:<8}{q:>10.2f}{str(s.enabled_joints[j]):>9}{lim_s:>22}{temp:>8}")
    if s.gripper is not None:
        print(f"gripper       {s.gripper.opening_m * 1000:.1f} mm, enabled {s.gripper.enabled}")
    if s.q_rad is not None and s.end_pose_xyz_rpy is not None:  # the URDF checked against the arm's own FK
        kin = session.arm.kinematics
        gap_mm = np.linalg.norm(kin.fk(s.q_rad, "link6")[:3, 3] - s.end_pose_xyz_rpy[:3]) * 1000
        print(f"kinematics    {kin.config.variant} URDF; FK vs end-pose feedback {gap_mm:.2f} mm")
    c = session.driver.state.counters
    print(f"frames        {c.frames} ({c.undecodable} undecodable, {c.unknown_id} unknown id, {c.error_frames} error)")


def _move(session: ArmSession, cfg: MoveToConfig) -> None:
    arm = session.arm
    arm.enable()
    if cfg.gripper_m is not None:
        arm.gripper(cfg.gripper_m)
    q = arm.move_to(cfg.joint_targets_rad(), timeout_s=cfg.timeout_s)
    print("reached (deg):", np.round(np.degrees(q), 2).tolist())


@interruptible("sim")
def serve_sim(cfg: ServeConfig) -> int:
    sim_cfg = SimConfig(interface=cfg.interface, channel=cfg.channel)
    print(f"simulated PiPER on {cfg.interface}:{cfg.channel} (Ctrl-C stops)", flush=True)
    with SimulatedPiper(sim_cfg):
        t_end = time.monotonic() + cfg.sim_duration_s if cfg.sim_duration_s > 0 else math.inf
        try:
            while time.monotonic() < t_end:
                time.sleep(min(0.2, max(0.0, t_end - time.monotonic())))
        except KeyboardInterrupt:
            pass
    return 0


@contextmanager
def _held_on_interrupt(arm: SafeArm) -> Iterator[None]:
    """Ctrl-C or SIGTERM mid-command: hold an enabled arm where it is, while a log still records the hold."""
    try:
        yield
    except KeyboardInterrupt as e:
        if arm.mode in (ArmMode.ENABLED, ArmMode.STREAMING):
            arm.hold(f"robot-piper: {describe(e)}")
        raise


@interruptible("recover")
def salvage(cfg: RecoverConfig) -> int:
    got = recover(cfg.input, cfg.output)
    total = sum(got.messages.values())
    state = "complete: nothing was lost" if got.complete else f"cut off ({got.cut}); the unfinished chunk is lost"
    print(f"wrote {cfg.output}: {total} messages on {len(got.messages)} topics, {got.attachments} attachments; "
          f"the input was {state}")  # fmt: skip
    return 0


@interruptible("status")
def status(cfg: ArmCommandConfig) -> None:
    with _session(cfg) as session:
        _print_status(session)


@interruptible("enable")
def enable(cfg: ArmCommandConfig) -> None:
    with _session(cfg) as session:
        q = session.arm.enable()
        print("enabled, holding (deg):", np.round(np.degrees(q), 2).tolist())


@interruptible("disable")
def disable(cfg: DisableConfig) -> int:
    print("WARNING: disabling cuts power to the joints; a raised arm FALLS.", file=sys.stderr)
    if not cfg.park and not cfg.yes:
        print("refused: pass --yes to disable without parking first", file=sys.stderr)
        return 2
    with _session(cfg) as session:
        if cfg.park:
            session.arm.enable()
            session.arm.park_and_disable()
        else:
            session.arm.disable()
        print("disabled")
    return 0


@interruptible("move-to")
def move_to(cfg: MoveToConfig) -> None:
    cfg.check_joints()
    with _session(cfg) as session:
        _move(session, cfg)


@interruptible("record")
def record(cfg: RecordConfig) -> None:
    cfg.check_joints()
    with _session(cfg) as session:
        kin = PiperKinematics()
        rig = CameraRig([make_camera(c) for c in cfg.camera_configs()], cfg.camera_rate_hz)
        recording = SessionRecording(session, rec := McapRecorder(cfg.output), kin, rig, cfg.state_hz)
        with rec, recording, rig, _held_on_interrupt(session.arm):  # hooked before the cameras start; the hold logged
            if cfg.joints:
                _move(session, cfg)
            t_end = time.monotonic() + cfg.duration_s
            with tqdm(total=cfg.duration_s, desc="recording", unit="s") as bar:
                while (left := t_end - time.monotonic()) > 0:
                    time.sleep(min(0.1, left))
                    bar.n = round(cfg.duration_s - max(left, 0.0), 1)
                    bar.refresh()
        print(f"wrote {cfg.output}: " + ", ".join(f"{t} {n}" for t, n in sorted(rec.written.items())))


def parse(argv: list[str]):
    return parse_lazy("robot-piper", COMMANDS, argv)


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    return run_command("robot-piper", COMMANDS, argv)


if __name__ == "__main__":
    raise SystemExit(main())
