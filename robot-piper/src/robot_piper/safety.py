"""The safety layer: every motion of the arm goes through `SafeArm`, which checks, clamps, logs and watches.

- joint targets: NaN/inf rejected, clamped to the SDK soft limits minus a margin, slew-limited (max step per command
  and max joint speed); every clamp is logged with the raw and the safe value;
- Cartesian targets: rejected outside a workspace box, then IK, then the joint path above;
- enabling: refused while the joint state is unknown, stale or the arm reports an error; the measured position is the
  first target (enable at 1 % speed, pin the target, then raise the speed: no startup lunge);
- a watchdog: when commands stop it holds the last position; when feedback goes silent it holds, then quick-stops
  (a damped descent, never the falling disable/reset); an error status latches a fault that refuses further motion.
"""

from __future__ import annotations

import contextlib
import enum
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from deltawam_common.checks import require_positive

from .driver import PiperDriver
from .limits import (
    DEFAULT_WORKSPACE,
    JOINT_NAMES,
    N_JOINTS,
    SDK_LIMITS,
    JointLimits,
    Workspace,
    firmware_limit_problems,
)
from .state import Snapshot

log = logging.getLogger(__name__)
MAX_GRIPPER_EFFORT_NM = 5.0  # 0x159's effort field: 0..5 N*m


class SafetyError(RuntimeError):
    """A command the safety layer refused; the message says why. The arm is left held."""


class ArmMode(enum.Enum):
    CONNECTED = "connected"
    ENABLED = "enabled"  # enabled, target pinned to the measured position
    STREAMING = "streaming"  # commands arriving, watchdog armed
    HELD = "held"  # watchdog held the last position (commands stopped or feedback silent)
    STOPPED = "stopped"  # quick-stopped: damped descent; needs a resume (which drops the arm) to move again
    FAULT = "fault"  # the arm reports an error: no motion until cleared
    DISABLED = "disabled"


@dataclass(frozen=True)
class SafetyConfig:
    limits: JointLimits = field(default_factory=lambda: SDK_LIMITS)
    limit_margin_rad: float = math.radians(1.0)
    max_speed_rad_s: float = 1.0  # per joint, enforced on the stream of targets
    max_step_rad: float = 0.05  # largest change of target in one command
    workspace: Workspace = field(default_factory=lambda: DEFAULT_WORKSPACE)
    speed_pct: int = 50  # 0x151 speed once enabled (enable itself runs at 1 %)
    max_gripper_effort_nm: float = 2.0
    command_timeout_s: float = 0.2  # no command for this long while streaming: hold
    feedback_timeout_s: float = 0.05  # feedback older than this: hold
    stop_after_s: float = 0.5  # feedback silent this long: quick stop
    watchdog_period_s: float = 0.005
    enable_timeout_s: float = 2.0

    def __post_init__(self) -> None:
        """Every parameter is checked here, where the config is built, so a bad value fails before any frame is
        sent or the arm is enabled (a negative speed limit once inverted the slew clip into a lunge)."""
        positive = ("max_speed_rad_s", "max_step_rad", "max_gripper_effort_nm", "command_timeout_s",
                    "feedback_timeout_s", "stop_after_s", "watchdog_period_s", "enable_timeout_s")  # fmt: skip
        require_positive(self, *positive, label=lambda name: f"safety: {name}")
        if not (math.isfinite(self.limit_margin_rad) and 0 <= self.limit_margin_rad < 0.5):
            raise ValueError(f"safety: limit_margin_rad must be in [0, 0.5), got {self.limit_margin_rad!r}")
        if isinstance(self.speed_pct, bool) or not isinstance(self.speed_pct, int) or not 1 <= self.speed_pct <= 100:
            raise ValueError(f"safety: speed_pct must be an integer 1..100 (the firmware's range), got "
                             f"{self.speed_pct!r}")  # fmt: skip
        if self.max_gripper_effort_nm > MAX_GRIPPER_EFFORT_NM:
            raise ValueError(f"safety: max_gripper_effort_nm must be at most {MAX_GRIPPER_EFFORT_NM} (the gripper's "
                             f"range), got {self.max_gripper_effort_nm}")  # fmt: skip


@dataclass(frozen=True)
class Clamp:
    kind: str  # "limit", "step", "gripper"
    joint: str
    raw: float
    safe: float


@dataclass(frozen=True)
class SafeCommand:
    raw_rad: np.ndarray
    safe_rad: np.ndarray
    clamps: tuple[Clamp, ...]


class JointFilter:
    """Pure: raw joint target + previous target + elapsed time -> safe target and the clamps applied."""

    def __init__(self, config: SafetyConfig):
        self.config = config
        self.limits = config.limits.shrunk(config.limit_margin_rad)

    def __call__(self, q_raw, q_prev_rad: np.ndarray, dt_s: float) -> SafeCommand:
        q = np.asarray(q_raw, dtype=float).reshape(-1)
        if q.shape != (N_JOINTS,):
            raise SafetyError(f"joint target must have {N_JOINTS} values, got {q.shape[0]}")
        if not np.all(np.isfinite(q)):
            raise SafetyError(f"joint target is not finite: {q.tolist()}")
        clamps: list[Clamp] = []
        limited = self.limits.clip(q)
        for j in np.flatnonzero(limited != q):
            clamps.append(Clamp("limit", JOINT_NAMES[j], float(q[j]), float(limited[j])))
        max_step = max(0.0, min(self.config.max_step_rad, self.config.max_speed_rad_s * max(dt_s, 0.0)))
        stepped = np.clip(limited, q_prev_rad - max_step, q_prev_rad + max_step)
        for j in np.flatnonzero(stepped != limited):
            clamps.append(Clamp("step", JOINT_NAMES[j], float(limited[j]), float(stepped[j])))
        # The limits have the last word: from a previous target outside them (or any parameters) the step towards
        # them is taken, never a frame past them.
        return SafeCommand(q, self.limits.clip(stepped), tuple(clamps))


Event = Callable[[str, str], None]  # (level, message)


class SafeArm:
    """The one way to move the arm. Commands never block on feedback; the watchdog runs in its own thread."""

    def __init__(self, driver: PiperDriver, config: SafetyConfig | None = None, kinematics=None):
        self.driver = driver
        self.config = config or SafetyConfig()
        self.kinematics = kinematics  # a PiperKinematics for move_pose; None: Cartesian targets are refused
        self.filter = JointFilter(self.config)
        self.mode = ArmMode.CONNECTED
        self.reason = ""
        self.event_hooks: list[Event] = []
        self.command_hooks: list[Callable[[SafeCommand], None]] = []
        self.ik_hooks: list[Callable[[np.ndarray, object], None]] = []  # (T_target, IKResult)
        self.last_target_rad: np.ndarray | None = None
        self._last_command_t = -math.inf
        self._last_send_t = -math.inf
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._watchdog = threading.Thread(target=self._watch, name="piper-watchdog", daemon=True)
        self._watchdog.start()

    # --- reporting -------------------------------------------------------------------------------------------
    def _event(self, level: str, message: str) -> None:
        getattr(log, level)(message)
        for hook in self.event_hooks:
            hook(level, message)

    def _enter(self, mode: ArmMode, reason: str, level: str = "warning") -> None:
        if self.mode != mode or self.reason != reason:
            self.mode, self.reason = mode, reason
            self._event(level, f"{mode.value}: {reason}")

    # --- checks ----------------------------------------------------------------------------------------------
    def _fresh_state(self) -> Snapshot:
        s = self.driver.snapshot()
        if s.q_rad is None:
            raise SafetyError("joint state unknown: no joint feedback received")
        age = s.feedback_age_s()
        if age > self.config.feedback_timeout_s:
            raise SafetyError(f"joint feedback is stale ({age * 1000:.0f} ms old)")
        if s.status is not None and s.status.is_error:
            self._enter(ArmMode.FAULT, f"arm reports '{s.status.status_name}' (err_code {s.status.err_code:#06x})")
            raise SafetyError(f"arm reports an error: {self.reason}")
        return s

    def _pin(self, q_measured_rad: np.ndarray) -> np.ndarray:
        """A measured position as a target: clipped into the SDK limits, since encoder noise at a rest bound (J2, J3
        at 0) reads slightly beyond it and the firmware answers such a target with arm_status 4."""
        return self.config.limits.clip(q_measured_rad)

    def _require_motion_allowed(self) -> Snapshot:
        if self.mode in (ArmMode.FAULT, ArmMode.STOPPED, ArmMode.DISABLED, ArmMode.CONNECTED):
            raise SafetyError(f"arm is {self.mode.value}{': ' + self.reason if self.reason else ''}")
        return self._fresh_state()

    # --- lifecycle -------------------------------------------------------------------------------------------
    def enable(self) -> np.ndarray:
        """Enable with the measured position as the first target; returns that position."""
        with self._lock:
            s = self._fresh_state()
            problems = firmware_limit_problems(s.limit_replies)
            if problems:
                self._enter(ArmMode.FAULT, "firmware limits look corrupted: " + "; ".join(problems), "error")
                raise SafetyError(self.reason)
            self.driver.set_mode(1)  # creep speed while the stale target of a previous run may still be active
            self.driver.send_joint_targets(self._pin(s.q_rad))
            try:
                self.driver.enable(self.config.enable_timeout_s)
            except Exception as e:
                self._enter(ArmMode.FAULT, f"enable failed: {e}", "error")
                raise SafetyError(self.reason) from e
            try:  # the joints are powered from here on: whatever fails leaves the arm held, and says why
                q = self._pin(self._fresh_state().q_rad)
                self.driver.send_joint_targets(q)
                self.last_target_rad = q.copy()
                self.driver.set_mode(self.config.speed_pct)
            except Exception as e:
                reason = f"enable did not finish ({e}): held, no motion until enabled again"
                with contextlib.suppress(Exception):  # the bus may be what failed: the fault stands either way
                    self.hold(reason, "error")
                self._enter(ArmMode.FAULT, reason, "error")
                raise SafetyError(reason) from e
            self._last_send_t = time.monotonic()
            self._enter(ArmMode.ENABLED, "target pinned to the measured position", "info")
            return q

    def disable(self) -> None:
        """Disable all joints. WARNING: a raised arm falls. Prefer `park_and_disable`."""
        with self._lock:
            self._event("warning", "disabling: joints lose power, a raised arm falls")
            self.driver.disable()
            self.mode, self.reason = ArmMode.DISABLED, "disabled on request"

    def quick_stop(self, reason: str) -> None:
        with self._lock:
            self.driver.quick_stop()
            self._enter(ArmMode.STOPPED, reason, "error")

    def hold(self, reason: str, level: str = "warning") -> None:
        """Keep the arm where it is: the target is the last safe target (the measured position if none)."""
        with self._lock:
            q = self.last_target_rad
            if q is None and self.driver.snapshot().q_rad is not None:
                q = self._pin(self.driver.snapshot().q_rad)
            if q is not None:
                self.driver.send_joint_targets(q)
                self.last_target_rad = np.array(q)
            self._enter(ArmMode.HELD, reason, level)

    def close(self) -> None:
        """Stop the watchdog; the arm stays enabled and held at its last target."""
        if self.mode in (ArmMode.ENABLED, ArmMode.STREAMING) and self.last_target_rad is not None:
            self.driver.send_joint_targets(self.last_target_rad)
        self._stop.set()
        self._watchdog.join(timeout=1.0)

    # --- motion ----------------------------------------------------------------------------------------------
    def move_joints(self, q_rad) -> SafeCommand:
        """Send one joint target (non-blocking); raises SafetyError (arm held) if it must be refused."""
        with self._lock:
            self._require_motion_allowed()
            now = time.monotonic()
            try:
                cmd = self.filter(q_rad, self.last_target_rad, now - self._last_send_t)
            except SafetyError as e:
                self.hold(f"command refused: {e}")
                raise
            for c in cmd.clamps:
                self._event("info", f"clamp {c.kind} {c.joint}: raw {c.raw:.5f} -> safe {c.safe:.5f} rad")
            self.driver.send_joint_targets(cmd.safe_rad)
            self.last_target_rad = cmd.safe_rad
            self._last_command_t = self._last_send_t = now
            if self.mode != ArmMode.STREAMING:
                self._enter(ArmMode.STREAMING, "commands arriving", "info")
        for hook in self.command_hooks:
            hook(cmd)
        return cmd

    def clear_fault(self) -> None:
        """Leave FAULT once the arm reports normal again; the target is re-pinned to the measured position."""
        with self._lock:
            if self.mode != ArmMode.FAULT:
                return
            self.mode = ArmMode.ENABLED  # _fresh_state re-enters FAULT if the error persists
            try:
                q = self._pin(self._fresh_state().q_rad)
            except SafetyError:
                self.mode = ArmMode.FAULT
                raise
            self.driver.send_joint_targets(q)
            self.last_target_rad = q
            self._enter(ArmMode.ENABLED, "fault cleared, target pinned to the measured position", "info")

    def gripper(self, opening_m: float, effort_nm: float = 1.0) -> tuple[float, float]:
        """Command the gripper opening (m) and effort (N*m), clamped; returns what was sent."""
        with self._lock:
            self._require_motion_allowed()
            if not (math.isfinite(opening_m) and math.isfinite(effort_nm)):
                raise SafetyError(f"gripper command is not finite: {opening_m}, {effort_nm}")
            safe_open = min(max(opening_m, 0.0), self.config.limits.gripper_max_m)
            safe_effort = min(max(effort_nm, 0.0), self.config.max_gripper_effort_nm)
            for name, raw, safe in (("opening", opening_m, safe_open), ("effort", effort_nm, safe_effort)):
                if raw != safe:
                    self._event("info", f"clamp gripper {name}: raw {raw:.4f} -> safe {safe:.4f}")
            self.driver.send_gripper(safe_open, safe_effort)
            return safe_open, safe_effort

    def check_cartesian(self, xyz_m) -> None:
        p = np.asarray(xyz_m, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise SafetyError(f"Cartesian target is not a finite 3-vector: {p.tolist()}")
        if not self.config.workspace.contains(p):
            raise SafetyError(f"Cartesian target {np.round(p, 3).tolist()} m is outside the workspace box")

    def move_pose(self, T_target_tcp: np.ndarray) -> SafeCommand:
        """One Cartesian TCP target (4x4, base frame): workspace box, IK from the last target, then `move_joints`."""
        if self.kinematics is None:
            raise SafetyError("no kinematics configured: Cartesian targets are refused")
        T = np.asarray(T_target_tcp, dtype=float)
        self.check_cartesian(T[:3, 3] if T.shape == (4, 4) else [np.nan] * 3)
        with self._lock:
            seed = self.last_target_rad if self.last_target_rad is not None else self._fresh_state().q_rad
            result = self.kinematics.ik(T, seed)
        for hook in self.ik_hooks:
            hook(T, result)
        if not result.reachable:
            self.hold(f"IK: {result.message}")
            raise SafetyError(f"Cartesian target refused (held): {result.message}")
        return self.move_joints(result.q_rad)

    def move_to(
        self, q_goal_rad, rate_hz: float = 200.0, tolerance_rad: float = math.radians(0.1), timeout_s: float = 20.0
    ) -> np.ndarray:
        """Stream targets toward `q_goal_rad` (slew-limited) until the arm is within tolerance; returns the final q."""
        goal = self.filter.limits.clip(np.asarray(q_goal_rad, dtype=float))
        period = 1.0 / rate_hz
        deadline = time.monotonic() + timeout_s
        next_t = time.monotonic()
        while True:
            self.move_joints(goal)
            q = self.driver.snapshot().q_rad
            if np.max(np.abs(q - goal)) < tolerance_rad:
                return q
            if time.monotonic() > deadline:
                self.hold("move_to timed out")
                raise SafetyError(f"move_to did not reach the goal within {timeout_s:.0f} s (held)")
            next_t += period
            time.sleep(max(0.0, next_t - time.monotonic()))

    def park_and_disable(self, rest_rad=(0.0,) * N_JOINTS) -> None:
        """Move to the rest pose, then disable: the only disable that does not drop a raised arm."""
        self.move_to(rest_rad)
        self.disable()

    # --- watchdog --------------------------------------------------------------------------------------------
    def _watch(self) -> None:
        cfg = self.config
        while not self._stop.wait(cfg.watchdog_period_s):
            with self._lock:
                if self.mode not in (ArmMode.ENABLED, ArmMode.STREAMING, ArmMode.HELD):
                    continue
                s = self.driver.snapshot()
                now = time.monotonic()
                age = s.feedback_age_s(now)
                if s.status is not None and s.status.is_error:
                    self.hold(f"arm reports '{s.status.status_name}'")
                    self._enter(ArmMode.FAULT, f"arm reports '{s.status.status_name}' (err {s.status.err_code:#06x})")
                elif age > cfg.stop_after_s:
                    self.quick_stop(f"feedback silent for {age * 1000:.0f} ms: quick stop")
                elif age > cfg.feedback_timeout_s and self.mode != ArmMode.HELD:
                    self.hold(f"feedback stale ({age * 1000:.0f} ms): holding")
                elif self.mode == ArmMode.STREAMING and now - self._last_command_t > cfg.command_timeout_s:
                    self.hold(f"no command for {(now - self._last_command_t) * 1000:.0f} ms: holding", "info")
