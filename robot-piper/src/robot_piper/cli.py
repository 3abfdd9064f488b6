"""`robot-piper status|enable|disable|move-to|record|sim|recover`, against a real arm (`--robot piper --interface
socketcan --channel can0`) or the simulated one: `--robot piper-sim` (the default) starts a fresh simulated arm inside
the command; `robot-piper sim --interface udp_multicast --channel 239.74.163.2` (or socketcan vcan0) serves one that
outlives commands, which then talk to it with `--robot piper` and the same interface and channel. `robot-piper
recover --input killed.mcap --output fixed.mcap` salvages a log (robot-piper's or deploy's) that a kill cut off."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
from deltawam_common.checks import require_non_negative, require_positive
from deltawam_common.cli import run_cli
from tqdm import tqdm

from .cameras import CameraConfig, CameraRig, make_camera
from .driver import BusConfig
from .kinematics import PiperKinematics
from .limits import JOINT_NAMES, N_JOINTS
from .recorder import McapRecorder
from .recording import SessionRecording
from .recover import recover
from .safety import ArmMode, SafeArm, SafetyConfig
from .session import ROBOTS, ArmConfig, ArmSession
from .signals import describe, exit_code, sigterm_as_interrupt
from .sim import SimConfig, SimulatedPiper


@dataclass(frozen=True)
class CliConfig:
    robot: str = "piper-sim"
    interface: str = "socketcan"
    channel: str = "can0"
    speed_pct: int = 50
    max_speed_rad_s: float = 1.0
    feedback_timeout_s: float = 0.05  # feedback older than this holds the arm and refuses commands
    connect_timeout_s: float = 2.0  # how long to wait for the first complete feedback
    joints: tuple[float, ...] = ()  # move-to / record: joint targets
    degrees: bool = False  # joints are given in degrees
    gripper_m: float | None = None
    timeout_s: float = 20.0
    park: bool = True  # disable: move to the rest pose first
    yes: bool = False  # disable without parking: confirm that a raised arm will fall
    output: str = "piper.mcap"  # record: the log; recover: the salvaged log
    input: str = ""  # recover: the log a kill cut off (kept as it is)
    duration_s: float = 5.0
    state_hz: float = 50.0
    cameras: tuple[str, ...] = ()  # name=source, e.g. front=0 wrist=/dev/video2 front=synthetic
    camera_rate_hz: float = 15.0
    sim_duration_s: float = 0.0  # sim: serve this long; 0 = until interrupted

    def __post_init__(self) -> None:
        # A zero rate would kill a logging thread (1 / hz) and a zero duration end a command that did nothing.
        require_positive(self, "connect_timeout_s", "timeout_s", "duration_s", "state_hz", "camera_rate_hz")
        require_non_negative(self, "sim_duration_s", "until interrupted")

    def arm_config(self) -> ArmConfig:
        safety = SafetyConfig(
            speed_pct=self.speed_pct, max_speed_rad_s=self.max_speed_rad_s, feedback_timeout_s=self.feedback_timeout_s
        )
        bus = BusConfig(self.interface, self.channel)
        return ArmConfig(robot=self.robot, bus=bus, safety=safety, feedback_timeout_s=self.connect_timeout_s)

    def joint_targets_rad(self) -> np.ndarray:
        if len(self.joints) != N_JOINTS:
            raise SystemExit(f"--joints needs {N_JOINTS} values, got {len(self.joints)}")
        q = np.asarray(self.joints, dtype=float)
        return np.radians(q) if self.degrees else q

    def camera_configs(self) -> list[CameraConfig]:
        out = []
        for spec in self.cameras:
            name, _, source = spec.partition("=")
            out.append(CameraConfig(name=name, source=source or "0", width=320, height=240))
        return out


PRESETS = {
    "sim": CliConfig(),
    "can0": CliConfig(robot="piper", interface="socketcan", channel="can0"),
}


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


def _move(session: ArmSession, cfg: CliConfig) -> None:
    arm = session.arm
    arm.enable()
    if cfg.gripper_m is not None:
        arm.gripper(cfg.gripper_m)
    q = arm.move_to(cfg.joint_targets_rad(), timeout_s=cfg.timeout_s)
    print("reached (deg):", np.round(np.degrees(q), 2).tolist())


def serve_sim(cfg: CliConfig) -> int:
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


def salvage(cfg: CliConfig) -> int:
    if not cfg.input:
        raise ValueError("recover needs --input, the log to salvage, and --output")
    got = recover(cfg.input, cfg.output)
    total = sum(got.messages.values())
    state = "complete: nothing was lost" if got.complete else f"cut off ({got.cut}); the unfinished chunk is lost"
    print(f"wrote {cfg.output}: {total} messages on {len(got.messages)} topics, {got.attachments} attachments; "
          f"the input was {state}")  # fmt: skip
    return 0


def run(command: str, cfg: CliConfig) -> int:
    if command == "sim":
        return serve_sim(cfg)
    if command == "recover":
        return salvage(cfg)
    with ArmSession(cfg.arm_config()) as session, _held_on_interrupt(session.arm):
        arm = session.arm
        if command == "status":
            _print_status(session)
        elif command == "enable":
            q = arm.enable()
            print("enabled, holding (deg):", np.round(np.degrees(q), 2).tolist())
        elif command == "disable":
            print("WARNING: disabling cuts power to the joints; a raised arm FALLS.", file=sys.stderr)
            if cfg.park:
                arm.enable()
                arm.park_and_disable()
            elif cfg.yes:
                arm.disable()
            else:
                print("refused: pass --yes to disable without parking first", file=sys.stderr)
                return 2
            print("disabled")
        elif command == "move-to":
            _move(session, cfg)
        elif command == "record":
            kin = PiperKinematics()
            rig = CameraRig([make_camera(c) for c in cfg.camera_configs()], cfg.camera_rate_hz)
            recording = SessionRecording(session, rec := McapRecorder(cfg.output), kin, rig, cfg.state_hz)
            with rec, recording, rig, _held_on_interrupt(arm):  # hooked before the cameras start; the hold logged
                if cfg.joints:
                    _move(session, cfg)
                t_end = time.monotonic() + cfg.duration_s
                with tqdm(total=cfg.duration_s, desc="recording", unit="s") as bar:
                    while (left := t_end - time.monotonic()) > 0:
                        time.sleep(min(0.1, left))
                        bar.n = round(cfg.duration_s - max(left, 0.0), 1)
                        bar.refresh()
            print(f"wrote {cfg.output}: " + ", ".join(f"{t} {n}" for t, n in sorted(rec.written.items())))
    return 0


def parse_args(argv: list[str] | None = None) -> tuple[str, CliConfig]:
    d = CliConfig()
    p = argparse.ArgumentParser(prog="robot-piper", description=__doc__)
    p.add_argument("command", choices=["status", "enable", "disable", "move-to", "record", "sim", "recover"])
    p.add_argument("--preset", choices=sorted(PRESETS), default=None, help="start from a preset, then apply options")
    p.add_argument("--robot", choices=ROBOTS)
    p.add_argument("--interface", help=f"python-can interface (default {d.interface}; piper-sim uses virtual)")
    p.add_argument("--channel")
    p.add_argument("--speed-pct", type=int, dest="speed_pct")
    p.add_argument("--max-speed-rad-s", type=float, dest="max_speed_rad_s")
    p.add_argument("--feedback-timeout-s", type=float, dest="feedback_timeout_s")
    p.add_argument("--connect-timeout-s", type=float, dest="connect_timeout_s")
    p.add_argument("--joints", type=float, nargs=N_JOINTS, help="six joint targets (rad, or deg with --degrees)")
    p.add_argument("--degrees", action="store_true", default=None)
    p.add_argument("--gripper-m", type=float, dest="gripper_m", help="gripper opening, metres")
    p.add_argument("--timeout-s", type=float, dest="timeout_s")
    p.add_argument("--no-park", action="store_false", dest="park", default=None, help="disable where the arm is")
    p.add_argument("--yes", action="store_true", default=None, help="confirm disabling without parking")
    p.add_argument("--output", help="record: MCAP file; recover: the salvaged file")
    p.add_argument("--input", help="recover: the MCAP file a kill cut off")
    p.add_argument("--duration-s", type=float, dest="duration_s")
    p.add_argument("--state-hz", type=float, dest="state_hz")
    p.add_argument("--camera", action="append", dest="cameras", help="name=source (OpenCV index/path or synthetic)")
    p.add_argument("--camera-rate-hz", type=float, dest="camera_rate_hz")
    p.add_argument("--sim-duration-s", type=float, dest="sim_duration_s", help="sim: seconds to serve (0: forever)")
    args = vars(p.parse_args(argv))
    command, preset = args.pop("command"), args.pop("preset")
    base = PRESETS[preset] if preset else d
    overrides = {k: (tuple(v) if isinstance(v, list) else v) for k, v in args.items() if v is not None}
    return command, dataclasses.replace(base, **overrides)


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")

    def parse(args: list[str]):
        command, cfg = parse_args(args)
        return lambda: run_interruptible(command, cfg)

    return run_cli("robot-piper", parse, argv)


def run_interruptible(command: str, cfg: CliConfig) -> int:
    try:
        with sigterm_as_interrupt():
            return run(command, cfg)
    except KeyboardInterrupt as e:  # Ctrl-C or SIGTERM: the session has closed, holding an enabled arm
        print(f"robot-piper {command}: {describe(e)}; the arm is held, the log (if any) finalised", file=sys.stderr)
        return exit_code(e)


if __name__ == "__main__":
    raise SystemExit(main())
