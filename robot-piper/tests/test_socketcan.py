"""The same driver and simulated arm over a kernel socketcan interface (vcan0), when the machine has one."""

import os

import pytest
from robot_piper.driver import BusConfig, PiperDriver
from robot_piper.limits import SDK_LIMITS
from robot_piper.sim import SimConfig, SimulatedPiper

CHANNEL = os.environ.get("ROBOT_PIPER_VCAN", "vcan0")
pytestmark = pytest.mark.skipif(
    not os.path.exists(f"/sys/class/net/{CHANNEL}"), reason=f"no CAN interface {CHANNEL} (modprobe vcan; ip link add)"
)


def test_driver_and_sim_over_socketcan():
    sim = SimulatedPiper(SimConfig(interface="socketcan", channel=CHANNEL))
    with sim, PiperDriver(BusConfig("socketcan", CHANNEL).open(), owns_bus=True) as d:
        assert d.wait_for_feedback(2.0)
        assert d.query_firmware() == "S-V1.8-8"
        d.set_mode(50)
        d.send_joint_targets(SDK_LIMITS.clip(d.snapshot().q_rad))  # measured q at a 0 bound reads past it
        d.enable()
        assert d.snapshot().all_enabled
