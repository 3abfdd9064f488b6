"""Open the whole stack for one arm: bus, (simulated arm), driver, safety layer; close it in the safe order."""

from __future__ import annotations

import dataclasses
import itertools
import os
from dataclasses import dataclass, field

from .dh import dh_variant
from .driver import BusConfig, PiperDriver
from .kinematics import KinematicsConfig, PiperKinematics
from .safety import SafeArm, SafetyConfig
from .sim import SimConfig, SimulatedPiper

ROBOTS = ("piper", "piper-sim")
_sim_channels = itertools.count()


@dataclass(frozen=True)
class ArmConfig:
    robot: str = "piper-sim"  # "piper": a real arm on `bus`; "piper-sim": the simulated arm on a virtual bus
    bus: BusConfig = field(default_factory=BusConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    kinematics: KinematicsConfig = field(default_factory=KinematicsConfig)
    feedback_timeout_s: float = 2.0  # how long connect waits for the first complete feedback


class ArmSession:
    """Context manager: `with ArmSession(cfg) as s: s.arm.enable()`. On exit the arm is held, never disabled."""

    def __init__(self, config: ArmConfig | None = None):
        self.config = config or ArmConfig()
        if self.config.robot not in ROBOTS:
            raise ValueError(f"robot must be one of {ROBOTS}, got {self.config.robot!r}")
        self.sim: SimulatedPiper | None = None
        self.driver: PiperDriver | None = None
        self.arm: SafeArm | None = None
        self.firmware: str | None = None
        self.limit_replies: dict = {}

    def open(self) -> ArmSession:
        cfg = self.config
        bus_cfg = cfg.bus
        if cfg.robot == "piper-sim":
            # a private virtual channel per session so that parallel sessions in one process never cross-talk
            channel = f"{cfg.sim.channel}-{os.getpid()}-{next(_sim_channels)}"
            self.sim = SimulatedPiper(dataclasses.replace(cfg.sim, channel=channel)).start()
            bus_cfg = BusConfig("virtual", channel, cfg.bus.bitrate)
        try:
            self.driver = PiperDriver(bus_cfg.open(), owns_bus=True).start()
            if not self.driver.wait_for_feedback(cfg.feedback_timeout_s):
                raise ConnectionError(
                    f"no complete feedback from the arm on {bus_cfg.interface}:{bus_cfg.channel} within "
                    f"{cfg.feedback_timeout_s:.1f} s (powered? CAN up at 1 Mbit/s? follower mode?)"
                )
            self.firmware = self.driver.query_firmware()
            self.limit_replies = self.driver.query_limits()
            kin_cfg = cfg.kinematics
            if kin_cfg.variant == "auto":  # the J2/J3 DH offsets changed with S-V1.6-3
                kin_cfg = dataclasses.replace(kin_cfg, variant=dh_variant(self.firmware))
            self.arm = SafeArm(self.driver, cfg.safety, PiperKinematics(kin_cfg))
        except BaseException:
            self.close()
            raise
        return self

    def close(self) -> None:
        if self.arm is not None:
            self.arm.close()
        if self.driver is not None:
            self.driver.close()
        if self.sim is not None:
            self.sim.stop()

    def __enter__(self) -> ArmSession:
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()
