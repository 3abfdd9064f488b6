import math
import time

import can
import numpy as np
import pytest
from robot_piper import codec
from robot_piper.driver import BusConfig, EnableError, PiperDriver
from robot_piper.limits import SDK_LIMITS
from robot_piper.sim import Fault, SimConfig, SimulatedPiper


@pytest.fixture
def sim_driver(request):
    channel = f"drv-{request.node.name}"
    with (
        SimulatedPiper(SimConfig(channel=channel)) as sim,
        PiperDriver(BusConfig("virtual", channel).open(), True) as d,
    ):
        assert d.wait_for_feedback(2.0)
        yield sim, d, channel


def test_feedback_firmware_and_limits(sim_driver):
    sim, d, channel = sim_driver
    assert d.query_firmware() == "S-V1.8-8"
    limits = d.query_limits()
    assert sorted(limits) == [1, 2, 3, 4, 5, 6]
    assert math.degrees(limits[1].max_angle_rad) == pytest.approx(150.0, abs=0.1)
    s = d.snapshot()
    assert s.status.ctrl_mode == 0 and s.end_pose_xyz_rpy is not None
    np.testing.assert_allclose(s.end_pose_xyz_rpy[:3], [0.056128, 0.0, 0.213266], atol=1e-5)


def test_feedback_rates_are_the_real_ones(sim_driver):
    _, d, _ = sim_driver
    c0 = dict(d.state.counters.per_id)
    time.sleep(1.0)
    c1 = d.state.counters.per_id
    joint_hz = c1[0x2A5] - c0.get(0x2A5, 0)
    low_hz = c1[0x261] - c0.get(0x261, 0)
    assert 60 < joint_hz < 260  # 200 Hz nominal, loose for a loaded machine
    assert 12 < low_hz < 55  # 40 Hz nominal


def test_enable_verifies_every_joint(sim_driver):
    sim, d, channel = sim_driver
    d.set_mode(50)
    d.send_joint_targets(SDK_LIMITS.clip(d.snapshot().q_rad))  # measured q at a 0 bound reads past it
    d.enable()
    assert d.snapshot().all_enabled
    d.send_joint_targets([0.3, 0.4, -0.4, 0.0, 0.0, 0.0])
    # while moving, the high-speed frames report the joint speed (50 % of 3 rad/s)
    assert d.state.wait_for(lambda s: s.high_speed[0] is not None and s.high_speed[0].speed_rad_s > 1.0, 1.0)
    assert d.state.wait_for(lambda s: abs(s.q_rad[0] - 0.3) < 1e-3, 3.0)


def test_enable_names_the_joint_that_will_not_enable(sim_driver):
    sim, d, channel = sim_driver
    sim.inject(Fault.JOINT_WILL_NOT_ENABLE, 3)
    with pytest.raises(EnableError, match=r"\[4\]"):
        d.enable(timeout_s=0.3)


def test_error_and_malformed_frames_are_skipped_and_counted(sim_driver):
    sim, d, channel = sim_driver
    sim.inject(Fault.MALFORMED_FRAMES)
    inject = can.Bus(interface="virtual", channel=channel)
    try:
        inject.send(can.Message(arbitration_id=0x2A5, data=b"\0" * 8, is_error_frame=True))
        time.sleep(0.3)
    finally:
        inject.shutdown()
    c = d.state.counters
    assert c.undecodable > 10 and c.error_frames >= 1
    assert d.wait_for_feedback(1.0)  # good frames keep flowing through
    assert np.all(np.abs(d.snapshot().q_rad) < 1e-3)  # the garbled 0x2A6 (0x7f7f7f7f) never reached the state


def test_context_manager_pins_target_to_measured_position():
    channel = "drv-exit"
    with SimulatedPiper(SimConfig(channel=channel)) as sim:
        with PiperDriver(BusConfig("virtual", channel).open(), True) as d:
            assert d.wait_for_feedback(2.0)
            d.set_mode(100)
            d.send_joint_targets(SDK_LIMITS.clip(d.snapshot().q_rad))  # measured q at a 0 bound reads past it
            d.enable()
            d.send_joint_targets([1.0, 1.0, -1.0, 0.0, 0.0, 0.0])
            assert d.state.wait_for(lambda s: s.q_rad[0] > 0.2, 2.0)
        q_exit = sim.q_rad()
        time.sleep(0.3)
        assert np.max(np.abs(sim.q_rad() - q_exit)) < 0.02  # stopped where it was, not still heading to 1 rad


def test_send_uses_standard_ids_and_dlc_8():
    bus = can.Bus(interface="virtual", channel="drv-std")
    spy = can.Bus(interface="virtual", channel="drv-std")
    try:
        d = PiperDriver(bus)
        d.send(codec.MotorEnable(7, True))
        msg = spy.recv(1.0)
        assert msg.arbitration_id == 0x471 and not msg.is_extended_id and msg.dlc == 8
        d.send_cartesian_target((0.2, 0.0, 0.3), (0.0, math.pi / 2, 0.0))
        frames = [spy.recv(1.0) for _ in range(3)]
        assert [f.arbitration_id for f in frames] == [0x152, 0x153, 0x154]
        z, rx = codec.decode_frame(0x153, frames[1].data).values
        assert z == pytest.approx(0.3) and rx == pytest.approx(0.0)
    finally:
        bus.shutdown()
        spy.shutdown()


@pytest.mark.parametrize(("firmware", "variant"), [("S-V1.8-8", "current"), ("S-V1.6-2", "legacy")])
def test_session_picks_the_kinematics_of_the_firmware(firmware, variant):
    from robot_piper.session import ArmConfig, ArmSession

    with ArmSession(ArmConfig(sim=SimConfig(firmware=firmware, q0_rad=(0.3, 0.9, -0.8, 0.2, 0.3, 0.1)))) as s:
        assert s.firmware == firmware and s.arm.kinematics.config.variant == variant
        snap = s.driver.snapshot()
        fk = s.arm.kinematics.fk(snap.q_rad, "link6")[:3, 3]
        assert np.linalg.norm(fk - snap.end_pose_xyz_rpy[:3]) < 5e-4  # URDF FK = the arm's reported flange pose


class _FlakyBus(can.BusABC):
    """Fails the first `failures` sends with ENOBUFS, as a full socketcan TX queue does (python-can #2004)."""

    def __init__(self, failures):
        super().__init__(channel="flaky")
        self.failures, self.sent = failures, []

    def send(self, msg, timeout=None):
        if self.failures > 0:
            self.failures -= 1
            raise can.CanOperationError("No buffer space available", 105)
        self.sent.append(msg)

    def _recv_internal(self, timeout):
        return None, False


def test_send_retries_a_full_tx_queue_then_gives_up():
    bus = _FlakyBus(failures=2)
    d = PiperDriver(bus, send_retries=3)
    d.send(codec.MotorEnable(7, True))
    assert len(bus.sent) == 1 and d.send_failures == 2
    with pytest.raises(can.CanOperationError):
        PiperDriver(_FlakyBus(failures=10), send_retries=3).send(codec.MotorEnable(7, True))
