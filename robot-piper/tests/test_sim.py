"""The simulated arm reproduces the dangers the safety layer exists for (so the safety tests mean something)."""

import time

import numpy as np
from robot_piper.driver import BusConfig, PiperDriver
from robot_piper.limits import SDK_LIMITS
from robot_piper.sim import SimConfig, SimulatedPiper


def _pair(name):
    sim = SimulatedPiper(SimConfig(channel=name, q0_rad=(0.0, 1.2, -1.0, 0.0, 0.0, 0.0))).start()
    d = PiperDriver(BusConfig("virtual", name).open(), owns_bus=True).start()
    assert d.wait_for_feedback(2.0)
    return sim, d


def test_raw_enable_lunges_to_a_stale_target():
    sim, d = _pair("sim-lunge")
    try:
        d.send_joint_targets([0.8, 1.2, -1.0, 0.0, 0.0, 0.0])  # left over from "a previous run"
        d.set_mode(100)
        d.enable()
        time.sleep(0.5)
        assert sim.q_rad()[0] > 0.5  # without the safety layer's pinned first target the arm jumps
    finally:
        d.close()
        sim.stop()


def test_disable_drops_a_raised_arm_and_quick_stop_descends_slowly():
    sim, d = _pair("sim-fall")
    try:
        d.set_mode(100)
        d.send_joint_targets(SDK_LIMITS.clip(d.snapshot().q_rad))  # measured q at a 0 bound reads past it
        d.enable()
        d.quick_stop()
        time.sleep(0.3)
        q_stop = sim.q_rad()
        assert 1.0 < q_stop[1] <= 1.2  # damped: a few centiradians in 0.3 s
        assert d.snapshot().status.arm_status == 1
        d.disable()
        assert d.state.wait_for(lambda s: s.q_rad[1] < 0.1, 3.0)  # unpowered: falls to rest at 1.5 rad/s
        assert not any(d.snapshot().enabled_joints)
    finally:
        d.close()
        sim.stop()


def test_target_beyond_firmware_limits_raises_status_4():
    sim, d = _pair("sim-limit")
    try:
        d.send_joint_targets([3.0, 1.2, -1.0, 0.0, 0.0, 0.0])
        assert d.state.wait_for(lambda s: s.status.arm_status == 4, 1.0)
        assert d.snapshot().status.is_error
        np.testing.assert_allclose(sim.arm.target[0], 0.0)
    finally:
        d.close()
        sim.stop()
