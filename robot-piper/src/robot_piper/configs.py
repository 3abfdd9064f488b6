"""The configurations of the `robot-piper` commands, one dataclass per command, importable without python-can
(`robot-piper COMMAND --help` answers at once). The arm's own settings are `SafetyConfig` and `BusConfig`, built from
these by `ArmCommandConfig.arm_config` when the command runs."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, ClassVar, Literal

import tyro
from deltawam_common.checks import require_non_negative, require_positive
from deltawam_common.cli import UsageError

from .limits import N_JOINTS


@dataclass(frozen=True)
class ArmCommandConfig:
    """`status`, `enable`: an arm, real or simulated, and the safety layer's limits."""

    PRESETS: ClassVar[tuple[str, ...]] = ("sim", "can0")
    robot: Literal["piper", "piper-sim"] = "piper-sim"
    """piper-sim: a fresh simulated arm inside the command (on python-can's virtual bus)."""
    interface: str = "socketcan"
    """python-can interface of the arm (socketcan, udp_multicast, virtual, ...)."""
    channel: str = "can0"
    speed_pct: int = 50
    """The arm's own speed setting, 1..100."""
    max_speed_rad_s: float = 1.0
    """The safety layer's joint speed limit."""
    feedback_timeout_s: float = 0.05
    """Feedback older than this holds the arm and refuses commands."""
    connect_timeout_s: float = 2.0
    """How long to wait for the first complete feedback."""

    def __post_init__(self) -> None:
        require_positive(self, "connect_timeout_s")

    @classmethod
    def sim(cls):
        return cls()

    @classmethod
    def can0(cls):
        return cls(robot="piper", interface="socketcan", channel="can0")

    def arm_config(self):
        """The session's config; `SafetyConfig` refuses a bad limit here, before the bus is opened."""
        from .driver import BusConfig
        from .safety import SafetyConfig
        from .session import ArmConfig

        safety = SafetyConfig(
            speed_pct=self.speed_pct, max_speed_rad_s=self.max_speed_rad_s, feedback_timeout_s=self.feedback_timeout_s
        )
        bus = BusConfig(self.interface, self.channel)
        return ArmConfig(robot=self.robot, bus=bus, safety=safety, feedback_timeout_s=self.connect_timeout_s)


@dataclass(frozen=True)
class DisableConfig(ArmCommandConfig):
    park: bool = True
    """Move to the rest pose first; --no-park disables where the arm is (needs --yes)."""
    yes: bool = False
    """Confirm disabling without parking: a raised arm falls."""


@dataclass(frozen=True)
class MoveToConfig(ArmCommandConfig):
    """`move-to`: enable, set the gripper, move to `joints` through the safety layer and hold there."""

    joints_required: ClassVar[bool] = True
    joints: tuple[float, ...] = ()
    """Six joint targets, radians (degrees with --degrees)."""
    degrees: bool = False
    gripper_m: float | None = None
    """Gripper opening to set first, metres."""
    timeout_s: float = 20.0
    """Longest the move may take."""

    def __post_init__(self) -> None:
        super().__post_init__()
        require_positive(self, "timeout_s")

    def check_joints(self) -> None:
        """Six targets (none for a record without a move), refused before the bus is opened. Not in __post_init__:
        the presets' instances, which tyro starts from, have no joints yet."""
        if (self.joints_required or self.joints) and len(self.joints) != N_JOINTS:
            raise UsageError(f"--joints needs {N_JOINTS} values, got {len(self.joints)}")

    def joint_targets_rad(self):
        import numpy as np

        q = np.asarray(self.joints, dtype=float)
        return np.radians(q) if self.degrees else q


@dataclass(frozen=True)
class RecordConfig(MoveToConfig):
    """`record`: an MCAP log of the arm (and cameras) for `duration_s`, after an optional move to `joints`."""

    joints_required: ClassVar[bool] = False
    output: str = "piper.mcap"
    duration_s: float = 5.0
    state_hz: float = 50.0
    camera: Annotated[tuple[str, ...], tyro.conf.UseAppendAction] = ()
    """NAME=SOURCE, once per camera (as `deltawam deploy --camera`): an OpenCV index or path, or synthetic."""
    camera_rate_hz: float = 15.0

    def __post_init__(self) -> None:
        super().__post_init__()
        # A zero rate would kill a logging thread (1 / hz) and a zero duration end a command that did nothing.
        require_positive(self, "duration_s", "state_hz", "camera_rate_hz")

    def camera_configs(self):
        from .cameras import CameraConfig

        out = []
        for spec in self.camera:
            name, _, source = spec.partition("=")
            out.append(CameraConfig(name=name, source=source or "0", width=320, height=240))
        return out


@dataclass(frozen=True)
class ServeConfig:
    """`sim`: a simulated arm that outlives commands, on a bus other processes reach."""

    interface: str = "socketcan"
    channel: str = "can0"
    sim_duration_s: float = 0.0
    """Serve this long; 0: until interrupted."""

    def __post_init__(self) -> None:
        require_non_negative(self, "sim_duration_s", "until interrupted")


@dataclass(frozen=True)
class RecoverConfig:
    """`recover`: salvage a log (robot-piper's or deploy's) that a kill cut off; the input is kept as it is."""

    input: str
    output: str


@dataclass(frozen=True)
class BenchConfig:
    """`bench`: the control loop against the simulated arm, and the IK's time per pose."""

    rate_hz: float = 200.0
    duration_s: float = 10.0
    ik_poses: int = 300
    seed: int = 0
