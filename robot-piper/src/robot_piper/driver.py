"""The PiPER driver on any python-can bus: a Notifier thread keeps the latest state, methods send frames.

Motion methods here are unchecked: callers go through `robot_piper.safety.SafeArm`, which is the only path the
package's CLI, Robot and benchmarks use.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

import can

from . import codec
from .limits import N_JOINTS, SDK_LIMITS
from .state import Snapshot, StateCache

log = logging.getLogger(__name__)

# Kernel filters (socketcan): feedback 0x2A1-0x2A8, 0x251-0x256, 0x261-0x266, config replies 0x47x, firmware 0x4AF.
FEEDBACK_FILTERS = [
    {"can_id": 0x2A0, "can_mask": 0x7F0, "extended": False},
    {"can_id": 0x250, "can_mask": 0x7F0, "extended": False},
    {"can_id": 0x260, "can_mask": 0x7F0, "extended": False},
    {"can_id": 0x470, "can_mask": 0x7F0, "extended": False},
    {"can_id": 0x4AF, "can_mask": 0x7FF, "extended": False},
]


class EnableError(RuntimeError):
    """The arm did not report every joint enabled in time."""


@dataclass(frozen=True)
class BusConfig:
    interface: str = "socketcan"  # any python-can interface: socketcan, virtual, slcan, pcan, ...
    channel: str = "can0"
    bitrate: int = 1_000_000  # fixed on the PiPER; socketcan takes it from iproute2, others from here

    def open(self) -> can.BusABC:
        kwargs: dict = {"interface": self.interface, "channel": self.channel}
        if self.interface == "socketcan":
            kwargs["can_filters"] = FEEDBACK_FILTERS
        elif self.interface != "virtual":
            kwargs["bitrate"] = self.bitrate
        return can.Bus(**kwargs)


FrameHook = Callable[[can.Message], None]


class _Listener(can.Listener):
    def __init__(self, driver: PiperDriver):
        self.driver = driver

    def on_message_received(self, msg: can.Message) -> None:
        self.driver._on_rx(msg)

    def on_error(self, exc: Exception) -> None:  # keep reading: a bus error must not kill the receive thread
        log.warning("CAN receive error: %s", exc)


class PiperDriver:
    def __init__(self, bus: can.BusABC, owns_bus: bool = False, send_retries: int = 3):
        self.bus = bus
        self.owns_bus = owns_bus
        self.send_retries = send_retries
        self.state = StateCache()
        self.rx_hooks: list[FrameHook] = []
        self.tx_hooks: list[FrameHook] = []
        self.send_failures = 0
        self._notifier: can.Notifier | None = None

    # --- lifecycle -------------------------------------------------------------------------------------------
    def start(self) -> PiperDriver:
        if self._notifier is None:
            self._notifier = can.Notifier(self.bus, [_Listener(self)], timeout=0.1)
        return self

    def close(self) -> None:
        """Stop the receive thread (and the bus if owned). Leaves the arm as it is: held on its last target."""
        if self._notifier is not None:
            self._notifier.stop()
            self._notifier = None
        if self.owns_bus:
            self.bus.shutdown()

    def __enter__(self) -> PiperDriver:
        return self.start()

    def __exit__(self, *exc) -> None:
        snap = self.snapshot()
        if snap.q_rad is not None and snap.all_enabled:  # pin the target to where the arm is: no motion after us
            self.send_joint_targets(SDK_LIMITS.clip(snap.q_rad))
        self.close()

    # --- receive ---------------------------------------------------------------------------------------------
    def _on_rx(self, msg: can.Message) -> None:
        try:
            for hook in self.rx_hooks:
                hook(msg)
        except Exception as e:  # a logging hook must never stop state updates
            log.warning("rx hook failed: %s", e)
        if msg.is_error_frame:
            self.state.count_error_frame()
            return
        if msg.is_extended_id or msg.is_remote_frame:
            self.state.count_undecodable(msg.arbitration_id, unknown=True)
            return
        if msg.arbitration_id not in codec.KNOWN_IDS:
            self.state.count_undecodable(msg.arbitration_id, unknown=True)
            return
        try:
            frame = codec.decode_frame(msg.arbitration_id, msg.data)
        except codec.DecodeError:
            self.state.count_undecodable(msg.arbitration_id, unknown=False)
            return
        self.state.update(frame, time.monotonic())

    def snapshot(self) -> Snapshot:
        return self.state.snapshot()

    # --- send ------------------------------------------------------------------------------------------------
    def send(self, frame) -> None:
        msg = can.Message(arbitration_id=frame.can_id, data=frame.encode(), is_extended_id=False, dlc=codec.DLC)
        for attempt in range(self.send_retries + 1):
            try:
                self.bus.send(msg, timeout=0.01)
                break
            except can.CanOperationError:  # ENOBUFS on a full socketcan queue (python-can #2004): retry briefly
                self.send_failures += 1
                if attempt == self.send_retries:
                    raise
                time.sleep(0.001)
        for hook in self.tx_hooks:
            hook(msg)

    def send_joint_targets(self, q_rad) -> None:
        for frame in codec.joint_targets(q_rad):
            self.send(frame)

    def send_cartesian_target(self, xyz_m, rpy_rad) -> None:
        for frame in codec.cartesian_targets(xyz_m, rpy_rad):
            self.send(frame)

    def set_mode(self, speed_pct: int, move_mode: int = codec.MoveMode.J) -> None:
        self.send(codec.ModeCtrl(codec.CtrlMode.CAN, move_mode, speed_pct, 0x00))

    def send_gripper(self, opening_m: float, effort_nm: float, enable: bool = True) -> None:
        self.send(codec.GripperCtrl(opening_m, effort_nm, 0x01 if enable else 0x00))

    def quick_stop(self) -> None:
        """0x150 quick e-stop: damped slow descent, the arm does not fall."""
        self.send(codec.MotionCtrl(codec.EStop.QUICK_STOP))

    def resume(self) -> None:
        """0x150 resume/reset: clears errors but the arm LOSES POWER AND FALLS if raised."""
        self.send(codec.MotionCtrl(codec.EStop.RESUME))

    def disable(self) -> None:
        """0x471 disable of all joints: the arm FALLS if raised."""
        self.send(codec.MotorEnable(7, False))

    # --- queries and sequences -------------------------------------------------------------------------------
    def wait_for_feedback(self, timeout_s: float = 1.0, max_age_s: float = 0.1) -> bool:
        """True once joints, status and all six motor frames are fresh."""

        def fresh(s: Snapshot) -> bool:
            now = time.monotonic()
            return s.q_rad is not None and s.feedback_age_s(now) < max_age_s and now - s.low_speed_t_s < 1.0

        return self.state.wait_for(fresh, timeout_s)

    def query_firmware(self, timeout_s: float = 0.5) -> str | None:
        self.state.reset_firmware()
        self.send(codec.FirmwareQuery())
        self.state.wait_for(lambda s: s.firmware is not None, timeout_s)
        return self.snapshot().firmware

    def query_limits(self, timeout_s: float = 0.5) -> dict[int, codec.LimitReply]:
        self.state.reset_limits()
        for motor in range(1, N_JOINTS + 1):
            self.send(codec.LimitQuery(motor, 0x01))
        self.state.wait_for(lambda s: len(s.limit_replies) >= N_JOINTS, timeout_s)
        return self.snapshot().limit_replies

    def enable(self, timeout_s: float = 2.0, period_s: float = 0.01) -> None:
        """Send 0x471 enable every `period_s` until all six joints report their enabled bit (as the SDK does)."""
        deadline = time.monotonic() + timeout_s
        since = time.monotonic()
        while time.monotonic() < deadline:
            self.send(codec.MotorEnable(7, True))
            s = self.snapshot()
            if s.all_enabled and s.low_speed_t_s > since:
                return
            time.sleep(period_s)
        missing = [j + 1 for j, ok in enumerate(self.snapshot().enabled_joints) if not ok]
        raise EnableError(f"joints {missing} did not report enabled within {timeout_s:.1f} s")
