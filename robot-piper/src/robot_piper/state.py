"""The latest decoded state of every feedback kind, each with the host time it arrived (thread-safe)."""

from __future__ import annotations

import threading
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from . import codec
from .limits import N_JOINTS


@dataclass(frozen=True)
class Stamped:
    value: object
    t_s: float  # host monotonic time (time.monotonic) of arrival


@dataclass
class Counters:
    frames: int = 0
    decoded: int = 0
    error_frames: int = 0
    undecodable: int = 0
    unknown_id: int = 0
    per_id: Counter = field(default_factory=Counter)


@dataclass(frozen=True)
class Snapshot:
    """A consistent copy of the state; `None` where nothing has arrived yet."""

    q_rad: np.ndarray | None  # (6,) only once all three joint frames have arrived
    q_t_s: float  # arrival of the oldest of the three frames (-inf when unknown)
    status: codec.ArmStatus | None
    status_t_s: float
    gripper: codec.GripperFeedback | None
    end_pose_xyz_rpy: np.ndarray | None  # (6,) metres, radians
    high_speed: tuple[codec.MotorHighSpeed | None, ...]
    low_speed: tuple[codec.MotorLowSpeed | None, ...]
    low_speed_t_s: float
    firmware: str | None
    limit_replies: dict[int, codec.LimitReply]

    @property
    def enabled_joints(self) -> tuple[bool, ...]:
        return tuple(bool(m and m.enabled) for m in self.low_speed)

    @property
    def all_enabled(self) -> bool:
        return all(self.enabled_joints)

    def feedback_age_s(self, now_s: float | None = None) -> float:
        now_s = time.monotonic() if now_s is None else now_s
        return now_s - min(self.q_t_s, self.status_t_s)


class StateCache:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.counters = Counters()
        self._joint_pairs: list[Stamped | None] = [None] * 3
        self._pose_pairs: list[Stamped | None] = [None] * 3
        self._status: Stamped | None = None
        self._gripper: Stamped | None = None
        self._high: list[codec.MotorHighSpeed | None] = [None] * N_JOINTS
        self._low: list[Stamped | None] = [None] * N_JOINTS
        self._firmware_burst = bytearray()
        self._firmware: str | None = None
        self._limits: dict[int, codec.LimitReply] = {}
        self.changed = threading.Condition(self._lock)

    def count_error_frame(self) -> None:
        with self._lock:
            self.counters.frames += 1
            self.counters.error_frames += 1

    def count_undecodable(self, can_id: int, unknown: bool) -> None:
        with self._lock:
            self.counters.frames += 1
            if unknown:
                self.counters.unknown_id += 1
            else:
                self.counters.undecodable += 1

    def update(self, frame: codec.Frame, t_s: float) -> None:
        with self._lock:
            c = self.counters
            c.frames += 1
            c.decoded += 1
            c.per_id[frame.can_id] += 1
            stamped = Stamped(frame, t_s)
            match frame:
                case codec.JointFeedback(pair=p):
                    self._joint_pairs[p] = stamped
                case codec.EndPoseFeedback(pair=p):
                    self._pose_pairs[p] = stamped
                case codec.ArmStatus():
                    self._status = stamped
                case codec.GripperFeedback():
                    self._gripper = stamped
                case codec.MotorHighSpeed(joint=j):
                    self._high[j] = frame
                case codec.MotorLowSpeed(joint=j):
                    self._low[j] = stamped
                case codec.LimitReply(motor=m):
                    self._limits[m] = frame
                case codec.FirmwareChunk(data=data):
                    self._firmware_burst += data
                    self._firmware = codec.parse_firmware(bytes(self._firmware_burst)) or self._firmware
            self.changed.notify_all()

    def reset_limits(self) -> None:
        with self._lock:
            self._limits.clear()

    def reset_firmware(self) -> None:
        with self._lock:
            self._firmware_burst.clear()
            self._firmware = None

    def snapshot(self) -> Snapshot:
        with self._lock:
            q, q_t = None, -np.inf
            if all(self._joint_pairs):
                q = np.array([v for s in self._joint_pairs for v in s.value.values])
                q_t = min(s.t_s for s in self._joint_pairs)
            pose = None
            if all(self._pose_pairs):
                pose = np.array([v for s in self._pose_pairs for v in s.value.values])
            low_t = min((s.t_s for s in self._low if s), default=-np.inf) if all(self._low) else -np.inf
            return Snapshot(
                q_rad=q,
                q_t_s=q_t,
                status=self._status.value if self._status else None,
                status_t_s=self._status.t_s if self._status else -np.inf,
                gripper=self._gripper.value if self._gripper else None,
                end_pose_xyz_rpy=pose,
                high_speed=tuple(self._high),
                low_speed=tuple(s.value if s else None for s in self._low),
                low_speed_t_s=low_t,
                firmware=self._firmware,
                limit_replies=dict(self._limits),
            )

    def wait_for(self, predicate, timeout_s: float) -> bool:
        """Block until predicate(snapshot) holds or the timeout passes."""
        deadline = time.monotonic() + timeout_s
        while True:
            if predicate(self.snapshot()):
                return True
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            with self._lock:
                self.changed.wait(min(remaining, 0.05))
