"""PiPER CAN frames: one dataclass per 8-byte frame, SI units on the Python side, vendor units on the wire.

Classic CAN 2.0A (11-bit IDs), DLC 8, big-endian, two's complement (piper_sdk `piper_protocol_base.py`). Every class
has `can_id`, `encode() -> bytes` and `decode(can_id, data)`; `decode_frame` dispatches on the ID for both
directions, so the driver decodes feedback and the simulated arm decodes commands with the same table.
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass, field
from typing import ClassVar

DLC = 8
MDEG_PER_RAD = 180_000.0 / math.pi  # 0.001 degree per radian (not the ROS node's 57324.84, see piper.md 1.2)
UM_PER_M = 1e6  # the wire's 0.001 mm per metre


class DecodeError(ValueError):
    """A frame that cannot be decoded: unknown ID, wrong length or a value the SDK would also drop."""


def rad_to_mdeg(rad: float) -> int:
    return round(rad * MDEG_PER_RAD)


def mdeg_to_rad(mdeg: int) -> float:
    return mdeg / MDEG_PER_RAD


def _pack(fmt: str, *values: int) -> bytes:
    try:
        return struct.pack(fmt, *values).ljust(DLC, b"\x00")
    except struct.error as e:  # an int32/int16 overflow means the caller skipped the safety layer's limits
        raise ValueError(f"value out of the wire range for {fmt}: {values}") from e


def _unpack(fmt: str, data: bytes) -> tuple:
    if len(data) != DLC:
        raise DecodeError(f"expected {DLC} data bytes, got {len(data)}")
    return struct.unpack_from(fmt, data)


# --- commands (host -> arm) ---------------------------------------------------------------------------------


class EStop(enum.IntEnum):
    NONE = 0x00
    QUICK_STOP = 0x01  # damped slow descent, the arm does not fall
    RESUME = 0x02  # reset: the arm loses power and FALLS


class CtrlMode(enum.IntEnum):
    STANDBY = 0x00
    CAN = 0x01
    ETHERNET = 0x03
    WIFI = 0x04
    OFFLINE_TRAJECTORY = 0x07


class MoveMode(enum.IntEnum):
    P = 0x00
    J = 0x01
    L = 0x02
    C = 0x03
    MIT_OLD = 0x04
    CPV = 0x05
    MIT = 0x06


@dataclass(frozen=True)
class MotionCtrl:
    """0x150: e-stop / resume (B0), trajectory and drag-teach control (B1, B2); the SDK sends B3..B7 = 0."""

    can_id: ClassVar[int] = 0x150
    emergency_stop: EStop = EStop.NONE
    track_ctrl: int = 0
    drag_teach: int = 0

    def encode(self) -> bytes:
        return _pack(">BBB", self.emergency_stop, self.track_ctrl, self.drag_teach)

    @classmethod
    def decode(cls, can_id: int, data: bytes) -> MotionCtrl:
        b0, b1, b2 = _unpack(">BBB", data)
        try:
            return cls(EStop(b0), b1, b2)
        except ValueError as e:
            raise DecodeError(f"0x150: unknown e-stop code {b0:#x}") from e


@dataclass(frozen=True)
class ModeCtrl:
    """0x151: control mode, move mode, speed %, MIT flag (0x00 position-velocity, 0xAD MIT), dwell, installation."""

    can_id: ClassVar[int] = 0x151
    ctrl_mode: int = CtrlMode.CAN
    move_mode: int = MoveMode.J
    speed_pct: int = 10
    mit_mode: int = 0x00
    residence_s: int = 0
    install_pos: int = 0

    def encode(self) -> bytes:
        if not 0 <= self.speed_pct <= 100:
            raise ValueError(f"speed_pct must be 0..100, got {self.speed_pct}")
        return _pack(
            ">BBBBBB",
            self.ctrl_mode,
            self.move_mode,
            self.speed_pct,
            self.mit_mode,
            self.residence_s,
            self.install_pos,
        )

    @classmethod
    def decode(cls, can_id: int, data: bytes) -> ModeCtrl:
        return cls(*_unpack(">BBBBBB", data))


@dataclass(frozen=True)
class _Pair:
    """Two int32 values in one frame; `pair` picks the ID within a family of three."""

    base_id: ClassVar[int]
    pair: int
    values: tuple[float, float]

    @property
    def can_id(self) -> int:
        return self.base_id + self.pair

    @classmethod
    def _scales(cls, pair: int) -> tuple[float, float]:
        raise NotImplementedError

    @classmethod
    def _bound(cls, pair: int) -> tuple[int, int]:
        """The largest raw magnitudes the SDK accepts for the two values (it drops frames beyond them)."""
        return (2**31 - 1, 2**31 - 1)

    def encode(self) -> bytes:
        sa, sb = self._scales(self.pair)
        return _pack(">ii", round(self.values[0] * sa), round(self.values[1] * sb))

    @classmethod
    def decode(cls, can_id: int, data: bytes):
        pair = can_id - cls.base_id
        raw = _unpack(">ii", data)
        for value, bound in zip(raw, cls._bound(pair), strict=True):
            if abs(value) > bound:
                raise DecodeError(f"{can_id:#x}: raw value {value} beyond {bound}")
        sa, sb = cls._scales(pair)
        return cls(pair, (raw[0] / sa, raw[1] / sb))


class _JointPair(_Pair):
    @classmethod
    def _scales(cls, pair: int) -> tuple[float, float]:
        return (MDEG_PER_RAD, MDEG_PER_RAD)


class _PosePair(_Pair):
    """X,Y / Z,RX / RY,RZ in metres and radians (wire: 0.001 mm and 0.001 degree)."""

    @classmethod
    def _scales(cls, pair: int) -> tuple[float, float]:
        return ((UM_PER_M, UM_PER_M), (UM_PER_M, MDEG_PER_RAD), (MDEG_PER_RAD, MDEG_PER_RAD))[pair]


@dataclass(frozen=True)
class JointTarget(_JointPair):
    """0x155-0x157: MOVE J targets for joints (2*pair+1, 2*pair+2), radians."""

    base_id: ClassVar[int] = 0x155


@dataclass(frozen=True)
class CartesianTarget(_PosePair):
    """0x152-0x154: MOVE P/L/C target (flange), metres and radians, Euler XYZ extrinsic."""

    base_id: ClassVar[int] = 0x152


@dataclass(frozen=True)
class GripperCtrl:
    """0x159: total opening (m), effort (N*m, 0..5), enable code, 0xAE to set the current position as zero."""

    can_id: ClassVar[int] = 0x159
    opening_m: float
    effort_nm: float = 1.0
    code: int = 0x01  # 0x00 disable, 0x01 enable, 0x02 disable + clear error, 0x03 enable + clear error
    set_zero: bool = False

    def encode(self) -> bytes:
        return _pack(
            ">iHBB",
            round(self.opening_m * UM_PER_M),
            round(self.effort_nm * 1000),
            self.code,
            0xAE if self.set_zero else 0x00,
        )

    @classmethod
    def decode(cls, can_id: int, data: bytes) -> GripperCtrl:
        opening, effort, code, zero = _unpack(">iHBB", data)
        return cls(opening / UM_PER_M, effort / 1000, code, zero == 0xAE)


@dataclass(frozen=True)
class MotorEnable:
    """0x471: B0 motor (1-6, 7 = all joints as both SDKs use it), B1 0x02 enable / 0x01 disable (the arm falls)."""

    can_id: ClassVar[int] = 0x471
    motor: int = 7
    enable: bool = True

    def encode(self) -> bytes:
        return _pack(">BB", self.motor, 0x02 if self.enable else 0x01)

    @classmethod
    def decode(cls, can_id: int, data: bytes) -> MotorEnable:
        motor, flag = _unpack(">BB", data)
        if flag not in (0x01, 0x02):
            raise DecodeError(f"0x471: unknown enable flag {flag:#x}")
        return cls(motor, flag == 0x02)


@dataclass(frozen=True)
class LimitQuery:
    """0x472: B0 motor 1-6; B1 0x01 asks for angle limits + max speed (reply 0x473), 0x02 for max accel (0x47C)."""

    can_id: ClassVar[int] = 0x472
    motor: int
    kind: int = 0x01

    def encode(self) -> bytes:
        return _pack(">BB", self.motor, self.kind)

    @classmethod
    def decode(cls, can_id: int, data: bytes) -> LimitQuery:
        return cls(*_unpack(">BB", data))


@dataclass(frozen=True)
class FirmwareQuery:
    """0x4AF with B0 = 0x01 asks for the firmware burst (replies use the same ID, see FirmwareChunk)."""

    can_id: ClassVar[int] = 0x4AF

    def encode(self) -> bytes:
        return _pack(">B", 0x01)


# --- feedback (arm -> host) ---------------------------------------------------------------------------------

ARM_STATUS_NAMES = (
    "normal",
    "emergency stop",
    "no IK solution",
    "singularity",
    "target angle exceeds limit",
    "joint communication error",
    "brake not released",
    "collision",
    "over-speed in drag teach",
    "joint status error",
    "other error",
    "teach record",
    "teach execution",
    "teach pause",
    "main controller NTC over-temperature",
    "release resistor NTC over-temperature",
)


@dataclass(frozen=True)
class ArmStatus:
    """0x2A1: control mode, arm status (0 normal), mode feedback, teach state, motion status, trajectory point, error
    bits (bits 8-13: joint 1-6 angle limit exceeded; bits 0-5: joint 1-6 communication error)."""

    can_id: ClassVar[int] = 0x2A1
    ctrl_mode: int = 0
    arm_status: int = 0
    mode_feed: int = 0
    teach_status: int = 0
    motion_status: int = 0
    trajectory_point: int = 0
    err_code: int = 0

    def encode(self) -> bytes:
        return _pack(
            ">BBBBBBH",
            self.ctrl_mode,
            self.arm_status,
            self.mode_feed,
            self.teach_status,
            self.motion_status,
            self.trajectory_point,
            self.err_code,
        )

    @classmethod
    def decode(cls, can_id: int, data: bytes) -> ArmStatus:
        return cls(*_unpack(">BBBBBBH", data))

    @property
    def status_name(self) -> str:
        if self.arm_status < len(ARM_STATUS_NAMES):
            return ARM_STATUS_NAMES[self.arm_status]
        return f"unknown status {self.arm_status}"

    @property
    def joint_limit_exceeded(self) -> tuple[bool, ...]:
        return tuple(bool(self.err_code >> (8 + j) & 1) for j in range(6))

    @property
    def joint_comm_error(self) -> tuple[bool, ...]:
        return tuple(bool(self.err_code >> j & 1) for j in range(6))

    @property
    def is_error(self) -> bool:
        """Any arm status other than normal or the teach states, or any error bit."""
        return self.arm_status not in (0, 11, 12, 13) or any(self.joint_limit_exceeded) or any(self.joint_comm_error)


@dataclass(frozen=True)
class EndPoseFeedback(_PosePair):
    """0x2A2-0x2A4: measured flange pose, metres and radians. The SDK drops |xyz| > 1 m and |rpy| > 361 degrees."""

    base_id: ClassVar[int] = 0x2A2

    @classmethod
    def _bound(cls, pair: int) -> tuple[int, int]:
        return ((1_000_000, 1_000_000), (1_000_000, 361_000), (361_000, 361_000))[pair]


@dataclass(frozen=True)
class JointFeedback(_JointPair):
    """0x2A5-0x2A7: measured joint angles, radians. The SDK drops |angle| > 300 degrees."""

    base_id: ClassVar[int] = 0x2A5

    @classmethod
    def _bound(cls, pair: int) -> tuple[int, int]:
        return (300_000, 300_000)


@dataclass(frozen=True)
class GripperFeedback:
    """0x2A8: opening (m), effort (N*m), status bits (b6 enabled)."""

    can_id: ClassVar[int] = 0x2A8
    opening_m: float
    effort_nm: float = 0.0
    status: int = 0

    def encode(self) -> bytes:
        return _pack(">ihB", round(self.opening_m * UM_PER_M), round(self.effort_nm * 1000), self.status)

    @classmethod
    def decode(cls, can_id: int, data: bytes) -> GripperFeedback:
        opening, effort, status = _unpack(">ihB", data)
        if abs(opening) > 150_000:
            raise DecodeError(f"0x2A8: opening {opening} um beyond 150 mm")
        return cls(opening / UM_PER_M, effort / 1000, status)

    @property
    def enabled(self) -> bool:
        return bool(self.status >> 6 & 1)

    @property
    def faults(self) -> tuple[str, ...]:
        names = ("low voltage", "motor over-temperature", "over-current", "driver over-temperature", "sensor", "driver")
        return tuple(name for bit, name in enumerate(names) if self.status >> bit & 1)


@dataclass(frozen=True)
class MotorHighSpeed:
    """0x251-0x256: joint `joint` (0-based) speed (rad/s), current (A, signed as the SDK decodes it), position (rad)."""

    base_id: ClassVar[int] = 0x251
    joint: int
    speed_rad_s: float
    current_a: float
    position_rad: float

    @property
    def can_id(self) -> int:
        return self.base_id + self.joint

    def encode(self) -> bytes:
        return _pack(
            ">hhi", round(self.speed_rad_s * 1000), round(self.current_a * 1000), round(self.position_rad * 1000)
        )

    @classmethod
    def decode(cls, can_id: int, data: bytes) -> MotorHighSpeed:
        speed, current, position = _unpack(">hhi", data)
        return cls(can_id - cls.base_id, speed / 1000, current / 1000, position / 1000)


LOW_SPEED_FAULTS = ("under-voltage", "motor over-temperature", "over-current", "driver over-temperature")


@dataclass(frozen=True)
class MotorLowSpeed:
    """0x261-0x266: joint `joint` (0-based) bus voltage (V), temperatures (C), status bits (b6 enabled), current (A)."""

    base_id: ClassVar[int] = 0x261
    joint: int
    voltage_v: float = 48.0
    driver_temp_c: int = 25
    motor_temp_c: int = 25
    status: int = 0
    bus_current_a: float = 0.0

    @property
    def can_id(self) -> int:
        return self.base_id + self.joint

    def encode(self) -> bytes:
        return _pack(
            ">HhbBH",
            round(self.voltage_v * 10),
            self.driver_temp_c,
            self.motor_temp_c,
            self.status,
            round(self.bus_current_a * 1000),
        )

    @classmethod
    def decode(cls, can_id: int, data: bytes) -> MotorLowSpeed:
        voltage, driver_t, motor_t, status, current = _unpack(">HhbBH", data)
        return cls(can_id - cls.base_id, voltage / 10, driver_t, motor_t, status, current / 1000)

    @property
    def enabled(self) -> bool:
        return bool(self.status >> 6 & 1)

    @property
    def faults(self) -> tuple[str, ...]:
        names = (*LOW_SPEED_FAULTS, "collision protection", "driver error", "", "stall protection")
        return tuple(name for bit, name in enumerate(names) if name and self.status >> bit & 1)


@dataclass(frozen=True)
class LimitReply:
    """0x473: motor 1-6, max/min angle (rad, wire 0.1 degree), max speed (rad/s, wire 0.001 rad/s per the SDK doc)."""

    can_id: ClassVar[int] = 0x473
    motor: int
    max_angle_rad: float
    min_angle_rad: float
    max_speed_rad_s: float

    def encode(self) -> bytes:
        return _pack(
            ">BhhH",
            self.motor,
            round(math.degrees(self.max_angle_rad) * 10),
            round(math.degrees(self.min_angle_rad) * 10),
            round(self.max_speed_rad_s * 1000),
        )

    @classmethod
    def decode(cls, can_id: int, data: bytes) -> LimitReply:
        motor, hi, lo, speed = _unpack(">BhhH", data)
        return cls(motor, math.radians(hi / 10), math.radians(lo / 10), speed / 1000)


@dataclass(frozen=True)
class FirmwareChunk:
    """0x4AF reply: 8 raw bytes of the firmware burst (11 frames; the software version is 'S-V' + 5 characters)."""

    can_id: ClassVar[int] = 0x4AF
    data: bytes = field(default=b"\x00" * DLC)

    def encode(self) -> bytes:
        return bytes(self.data).ljust(DLC, b"\x00")[:DLC]

    @classmethod
    def decode(cls, can_id: int, data: bytes) -> FirmwareChunk:
        if len(data) != DLC:
            raise DecodeError(f"expected {DLC} data bytes, got {len(data)}")
        return cls(bytes(data))


def parse_firmware(burst: bytes) -> str | None:
    """The software version ('S-V1.8-8') found in an assembled firmware burst, or None while incomplete."""
    at = burst.find(b"S-V")
    if at < 0 or len(burst) < at + 8:
        return None
    return burst[at : at + 8].decode("ascii", errors="replace")


Frame = (
    MotionCtrl
    | ModeCtrl
    | CartesianTarget
    | JointTarget
    | GripperCtrl
    | MotorEnable
    | LimitQuery
    | ArmStatus
    | EndPoseFeedback
    | JointFeedback
    | GripperFeedback
    | MotorHighSpeed
    | MotorLowSpeed
    | LimitReply
    | FirmwareChunk
)

_DECODERS: dict[int, type] = {
    0x150: MotionCtrl,
    0x151: ModeCtrl,
    **{0x152 + i: CartesianTarget for i in range(3)},
    **{0x155 + i: JointTarget for i in range(3)},
    0x159: GripperCtrl,
    0x471: MotorEnable,
    0x472: LimitQuery,
    0x2A1: ArmStatus,
    **{0x2A2 + i: EndPoseFeedback for i in range(3)},
    **{0x2A5 + i: JointFeedback for i in range(3)},
    0x2A8: GripperFeedback,
    **{0x251 + i: MotorHighSpeed for i in range(6)},
    **{0x261 + i: MotorLowSpeed for i in range(6)},
    0x473: LimitReply,
    0x4AF: FirmwareChunk,  # the host's query and the arm's replies share the ID; only the arm's are decoded
}
KNOWN_IDS = frozenset(_DECODERS)


def decode_frame(can_id: int, data: bytes | bytearray) -> Frame:
    """Decode one frame; raises DecodeError for anything it cannot represent."""
    cls = _DECODERS.get(can_id)
    if cls is None:
        raise DecodeError(f"unknown CAN id {can_id:#x}")
    try:
        return cls.decode(can_id, bytes(data))
    except DecodeError:
        raise
    except (struct.error, ValueError, TypeError) as e:
        raise DecodeError(f"{can_id:#x}: {e}") from e


def joint_targets(q_rad) -> list[JointTarget]:
    """The three 0x155-0x157 frames for six joint targets."""
    return [JointTarget(p, (float(q_rad[2 * p]), float(q_rad[2 * p + 1]))) for p in range(3)]


def cartesian_targets(xyz_m, rpy_rad) -> list[CartesianTarget]:
    """The three 0x152-0x154 frames for a flange pose."""
    x, y, z = (float(v) for v in xyz_m)
    rx, ry, rz = (float(v) for v in rpy_rad)
    return [CartesianTarget(0, (x, y)), CartesianTarget(1, (z, rx)), CartesianTarget(2, (ry, rz))]
