"""A simulated PiPER on a python-can bus (virtual in tests): same frames, real feedback rates, injectable faults.

Modelled on AgileX's own fake arm (pyAgxArm tests/slaves/piper_can_slave.py) plus the behaviours that matter for
safety: the joint target survives disable/enable (the startup lunge), disable and reset make raised joints fall,
quick stop descends slowly, and targets beyond the firmware limits raise arm_status 4.
"""

from __future__ import annotations

import enum
import math
import threading
import time
from dataclasses import dataclass, field

import can
import numpy as np

from . import codec
from .dh import dh_fk, dh_variant, rpy_from_matrix
from .limits import N_JOINTS, SDK_LIMITS, JointLimits

FALLING_JOINTS = (1, 2)  # J2 and J3 carry the arm's weight; unpowered they drop to their rest at 0


class Fault(enum.Enum):
    ERROR_STATUS = "error_status"  # 0x2A1 reports arm_status (default 5, joint communication error)
    SILENCE = "silence"  # no feedback at all
    JOINT_WILL_NOT_ENABLE = "joint_will_not_enable"  # one joint never sets its enabled bit
    MALFORMED_FRAMES = "malformed_frames"  # every tick also sends truncated/garbled frames on feedback IDs
    CORRUPT_LIMITS = "corrupt_limits"  # 0x473 replies -0.1 degree for both limits (pyAgxArm #55)


@dataclass(frozen=True)
class SimConfig:
    channel: str = "piper-sim"
    interface: str = "virtual"
    feedback_hz: float = 200.0  # 0x2A1-0x2A8 and 0x251-0x256
    low_speed_divider: int = 5  # 0x261-0x266 at feedback_hz / 5 = 40 Hz (3040 frames/s in all)
    max_speed_rad_s: float = 3.0  # at speed 100 %
    fall_speed_rad_s: float = 1.5
    quick_stop_speed_rad_s: float = 0.1
    gripper_speed_m_s: float = 0.1
    firmware: str = "S-V1.8-8"
    hardware: str = "H-V1.2-1"
    limits: JointLimits = SDK_LIMITS
    q0_rad: tuple[float, ...] = (0.0,) * N_JOINTS
    seed: int = 0


@dataclass
class _ArmModel:
    q: np.ndarray
    target: np.ndarray
    enabled: np.ndarray = field(default_factory=lambda: np.zeros(N_JOINTS, bool))
    qd: np.ndarray = field(default_factory=lambda: np.zeros(N_JOINTS))
    ctrl_mode: int = 0
    move_mode: int = codec.MoveMode.P
    speed_pct: int = 0
    arm_status: int = 0
    quick_stopped: bool = False
    gripper_m: float = 0.0
    gripper_target_m: float = 0.0
    gripper_enabled: bool = False
    gripper_effort_nm: float = 0.0


class SimulatedPiper:
    """Run with `start()`/`stop()` or as a context manager; thread-safe fault injection."""

    def __init__(self, config: SimConfig | None = None):
        self.config = config or SimConfig()
        q0 = np.asarray(self.config.q0_rad, dtype=float)
        self.arm = _ArmModel(q=q0.copy(), target=q0.copy())
        self._faults: dict[Fault, object] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._bus: can.BusABC | None = None
        self._rng = np.random.default_rng(self.config.seed)
        self.received = 0
        self.frames_sent = 0

    # --- lifecycle -------------------------------------------------------------------------------------------
    def start(self) -> SimulatedPiper:
        self._bus = can.Bus(interface=self.config.interface, channel=self.config.channel)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="piper-sim", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._bus is not None:
            self._bus.shutdown()
            self._bus = None

    def __enter__(self) -> SimulatedPiper:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # --- faults ----------------------------------------------------------------------------------------------
    def inject(self, fault: Fault, value: object = True) -> None:
        """ERROR_STATUS: an arm_status code; JOINT_WILL_NOT_ENABLE: a 0-based joint; others: True."""
        with self._lock:
            self._faults[fault] = value

    def clear(self, fault: Fault | None = None) -> None:
        with self._lock:
            if fault is None:
                self._faults.clear()
            else:
                self._faults.pop(fault, None)

    def q_rad(self) -> np.ndarray:
        with self._lock:
            return self.arm.q.copy()

    # --- loop ------------------------------------------------------------------------------------------------
    def _run(self) -> None:
        dt = 1.0 / self.config.feedback_hz
        next_t = time.perf_counter()
        tick = 0
        while not self._stop.is_set():
            while (msg := self._bus.recv(timeout=0)) is not None:
                self._handle(msg)
            with self._lock:
                self._step(dt)
                frames = self._feedback(tick)
            for frame in frames:
                self._send(frame)
            tick += 1
            next_t += dt
            delay = next_t - time.perf_counter()
            if delay > 0:
                # wait on the bus so commands are taken as they arrive, not only once per tick
                while (msg := self._bus.recv(timeout=max(0.0, next_t - time.perf_counter()))) is not None:
                    self._handle(msg)
                    if time.perf_counter() >= next_t:
                        break
            else:
                next_t = time.perf_counter()  # overloaded host: skip the backlog instead of bursting

    def _send(self, frame: codec.Frame | can.Message) -> None:
        if isinstance(frame, can.Message):
            msg = frame
        else:
            msg = can.Message(arbitration_id=frame.can_id, data=frame.encode(), is_extended_id=False)
        try:
            self._bus.send(msg)
            self.frames_sent += 1
        except can.CanError:
            pass

    def _handle(self, msg: can.Message) -> None:
        self.received += 1
        if msg.is_error_frame or msg.is_extended_id:
            return
        try:
            frame = codec.decode_frame(msg.arbitration_id, msg.data)
        except codec.DecodeError:
            return
        replies: list[codec.Frame] = []
        with self._lock:
            a = self.arm
            match frame:
                case codec.MotorEnable(motor=motor, enable=enable):
                    joints = range(N_JOINTS) if motor in (7, 0xFF) else [motor - 1] if 1 <= motor <= 6 else []
                    for j in joints:
                        a.enabled[j] = enable and self._faults.get(Fault.JOINT_WILL_NOT_ENABLE) != j
                case codec.ModeCtrl(ctrl_mode=ctrl, move_mode=move, speed_pct=speed):
                    a.ctrl_mode = ctrl
                    if move != 0xFF:
                        a.move_mode = move
                    a.speed_pct = speed
                case codec.JointTarget(pair=p, values=values):
                    # the controller keeps the latest target whatever the state: the startup lunge
                    for k, v in enumerate(values):
                        j = 2 * p + k
                        lo, hi = self.config.limits.lower_rad[j], self.config.limits.upper_rad[j]
                        if not lo - 2e-5 <= v <= hi + 2e-5:  # strict but for the 1 mdeg wire step
                            a.arm_status = 4
                        else:
                            a.target[j] = v
                case codec.GripperCtrl(opening_m=opening, effort_nm=effort, code=code):
                    a.gripper_enabled = code in (0x01, 0x03)
                    a.gripper_target_m = min(max(opening, 0.0), self.config.limits.gripper_max_m)
                    a.gripper_effort_nm = effort
                case codec.MotionCtrl(emergency_stop=codec.EStop.QUICK_STOP):
                    a.quick_stopped, a.arm_status = True, 1
                case codec.MotionCtrl(emergency_stop=codec.EStop.RESUME):
                    a.quick_stopped, a.arm_status = False, 0
                    a.enabled[:] = False  # reset cuts power: a raised arm falls
                    a.ctrl_mode = 0
                case codec.LimitQuery(motor=motor, kind=0x01) if 1 <= motor <= N_JOINTS:
                    lim = self.config.limits
                    hi, lo = lim.upper_rad[motor - 1], lim.lower_rad[motor - 1]
                    if self._faults.get(Fault.CORRUPT_LIMITS):
                        hi = lo = -0.1 * math.pi / 180
                    replies.append(codec.LimitReply(motor, hi, lo, self.config.max_speed_rad_s))
                case codec.FirmwareChunk(data=data) if data[:1] == b"\x01":
                    burst = bytearray(88)
                    burst[0:8] = self.config.hardware.encode()[:8].ljust(8, b"\x00")
                    burst[60:68] = self.config.firmware.encode()[:8].ljust(8, b"\x00")
                    burst[68:74] = b"260101"
                    replies.extend(codec.FirmwareChunk(bytes(burst[i : i + 8])) for i in range(0, 88, 8))
        for reply in replies:
            self._send(reply)

    def _step(self, dt: float) -> None:
        a, cfg = self.arm, self.config
        following = a.ctrl_mode == codec.CtrlMode.CAN and a.move_mode == codec.MoveMode.J and a.arm_status == 0
        max_step = cfg.max_speed_rad_s * max(a.speed_pct, 1) / 100.0 * dt
        q_before = a.q.copy()
        for j in range(N_JOINTS):
            if not a.enabled[j]:
                if j in FALLING_JOINTS:
                    a.q[j] += np.clip(-a.q[j], -cfg.fall_speed_rad_s * dt, cfg.fall_speed_rad_s * dt)
            elif a.quick_stopped:
                if j in FALLING_JOINTS:
                    a.q[j] += np.clip(-a.q[j], -cfg.quick_stop_speed_rad_s * dt, cfg.quick_stop_speed_rad_s * dt)
            elif following:
                a.q[j] += np.clip(a.target[j] - a.q[j], -max_step, max_step)
        a.qd = (a.q - q_before) / dt
        if a.gripper_enabled:
            step = cfg.gripper_speed_m_s * dt
            a.gripper_m += float(np.clip(a.gripper_target_m - a.gripper_m, -step, step))

    def _feedback(self, tick: int) -> list:
        if self._faults.get(Fault.SILENCE):
            return []
        a = self.arm
        status = self._faults.get(Fault.ERROR_STATUS)
        arm_status = int(status) if status not in (None, False) else a.arm_status
        q_meas = a.q + self._rng.normal(0.0, 2e-5, N_JOINTS)  # encoder noise: a few millidegrees
        moving = bool(np.any(np.abs(a.target - a.q) > 1e-4))
        T = dh_fk(a.q, dh_variant(self.config.firmware))
        pose = (*T[:3, 3], *rpy_from_matrix(T[:3, :3]))
        frames: list = [
            codec.ArmStatus(a.ctrl_mode, arm_status, a.move_mode, 0, int(moving), 0, 0),
            *(codec.EndPoseFeedback(p, (pose[2 * p], pose[2 * p + 1])) for p in range(3)),
            *(codec.JointFeedback(p, (q_meas[2 * p], q_meas[2 * p + 1])) for p in range(3)),
            codec.GripperFeedback(
                a.gripper_m, a.gripper_effort_nm if a.gripper_enabled else 0.0, 0x40 if a.gripper_enabled else 0x00
            ),
            *(codec.MotorHighSpeed(j, a.qd[j], 0.1 if a.enabled[j] else 0.0, a.q[j]) for j in range(N_JOINTS)),
        ]
        if tick % self.config.low_speed_divider == 0:
            frames += [codec.MotorLowSpeed(j, 48.0, 25, 25, 0x40 if a.enabled[j] else 0x00) for j in range(N_JOINTS)]
        if self._faults.get(Fault.MALFORMED_FRAMES):
            frames.append(can.Message(arbitration_id=0x2A5, data=b"\x01\x02\x03", is_extended_id=False))
            frames.append(can.Message(arbitration_id=0x2A6, data=bytes([0x7F] * 8), is_extended_id=False))
        return frames
