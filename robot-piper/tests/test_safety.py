import math
import time

import can
import numpy as np
import pytest
from robot_piper import codec
from robot_piper.dh import pose_matrix
from robot_piper.driver import PiperDriver
from robot_piper.safety import ArmMode, JointFilter, SafeArm, SafetyConfig, SafetyError
from robot_piper.session import ArmSession
from robot_piper.sim import Fault


def test_filter_clamps_limits_and_steps_and_reports_raw_and_safe():
    f = JointFilter(SafetyConfig(max_step_rad=0.05, max_speed_rad_s=1.0))
    prev = np.zeros(6)
    cmd = f([5.0, 0.01, 0.0, 0.0, 0.0, 0.0], prev, dt_s=0.005)
    # J1 beyond its limit: first clamped to the limit, then to a 1 rad/s * 5 ms = 5 mrad step
    assert cmd.safe_rad[0] == pytest.approx(0.005)
    kinds = {(c.kind, c.joint) for c in cmd.clamps}
    assert ("limit", "joint1") in kinds and ("step", "joint1") in kinds and ("step", "joint2") in kinds
    limit = next(c for c in cmd.clamps if c.kind == "limit")
    assert limit.raw == 5.0 and limit.safe == pytest.approx(2.6179 - math.radians(1.0))
    # a long pause still caps the step at max_step_rad
    assert f([1.0] + [0.0] * 5, prev, dt_s=10.0).safe_rad[0] == pytest.approx(0.05)
    assert f(np.zeros(6), prev, 0.005).clamps == ()


def test_filter_limits_negative_and_positive_jumps_alike():
    f = JointFilter(SafetyConfig(max_step_rad=0.05, max_speed_rad_s=1.0))
    prev = (f.limits.lower() + f.limits.upper()) / 2  # 0.5 rad either way stays inside every joint's range
    for dt in (0.005, 0.02, 10.0):  # the step is odd-symmetric about prev
        up = f(prev + 0.5, prev, dt_s=dt).safe_rad - prev
        down = f(prev - 0.5, prev, dt_s=dt).safe_rad - prev
        assert np.allclose(up, -down) and np.all(up > 0) and np.all(up <= min(0.05, dt) + 1e-12)


@pytest.mark.parametrize(
    "field, value",
    [("max_speed_rad_s", -1.0), ("max_speed_rad_s", 0.0), ("max_step_rad", float("nan")), ("command_timeout_s", -0.1),
     ("feedback_timeout_s", float("inf")), ("stop_after_s", 0), ("watchdog_period_s", -1), ("enable_timeout_s", 0.0),
     ("max_gripper_effort_nm", 9.0), ("limit_margin_rad", -0.01), ("speed_pct", 0), ("speed_pct", 1000),
     ("speed_pct", 50.5)],
)  # fmt: skip
def test_every_safety_parameter_is_checked_where_the_config_is_built(field, value):
    with pytest.raises(ValueError, match=field):
        SafetyConfig(**{field: value})


def test_the_filter_never_leaves_the_joint_limits_whatever_its_parameters_and_targets():
    from types import SimpleNamespace

    from robot_piper.limits import SDK_LIMITS

    rng = np.random.default_rng(0)
    for _ in range(10_000):  # parameters no valid config allows too: the filter must hold by itself
        config = SimpleNamespace(limits=SDK_LIMITS, limit_margin_rad=abs(rng.normal(0, 0.05)),
                                 max_step_rad=rng.normal(0, 1), max_speed_rad_s=rng.normal(0, 5))  # fmt: skip
        shrunk = SDK_LIMITS.shrunk(config.limit_margin_rad)
        lo, hi = shrunk.lower(), shrunk.upper()
        prev = rng.uniform(SDK_LIMITS.lower() - 1, SDK_LIMITS.upper() + 1)  # even a previous target outside them
        target, dt = rng.normal(0, 4, 6), float(rng.uniform(-0.1, 1.0))
        safe = JointFilter(config)(target, prev, dt_s=dt).safe_rad
        assert np.all(safe >= lo - 1e-12) and np.all(safe <= hi + 1e-12), (config, prev, target, safe)
        step = max(0.0, min(config.max_step_rad, config.max_speed_rad_s * max(dt, 0.0)))
        inside = np.all(prev >= lo) and np.all(prev <= hi)
        assert not inside or np.all(np.abs(safe - prev) <= step + 1e-12)  # from inside, never more than one step


@pytest.mark.parametrize("bad", [[np.nan, 0, 0, 0, 0, 0], [0, np.inf, 0, 0, 0, 0], [0.0] * 5])
def test_filter_rejects_non_finite_and_wrong_shape(bad):
    with pytest.raises(SafetyError):
        JointFilter(SafetyConfig())(bad, np.zeros(6), 0.005)


def test_enable_pins_the_measured_position_no_startup_lunge(arm_config):
    # a previous run left a far-away target in the controller; enabling must not jump to it
    with ArmSession(arm_config) as s:
        s.driver.send_joint_targets([1.5, 1.5, -1.5, 1.0, 1.0, 1.5])
        time.sleep(0.05)
        q0 = s.arm.enable()
        time.sleep(0.5)
        assert np.max(np.abs(s.sim.q_rad() - q0)) < 0.01
        assert s.arm.mode == ArmMode.ENABLED
        assert s.driver.snapshot().status.mode_feed == codec.MoveMode.J


def test_move_to_reaches_goal_through_the_slew_limit(session):
    arm = session.arm
    arm.enable()
    events = []
    arm.event_hooks.append(lambda level, msg: events.append(msg))
    goal = np.array([0.3, 0.6, -0.5, 0.2, -0.2, 0.4])
    q = arm.move_to(goal, timeout_s=10.0)
    assert np.max(np.abs(q - goal)) < math.radians(0.2)
    assert any("clamp step" in e and "raw" in e and "safe" in e for e in events)


def test_targets_beyond_limits_are_clamped_and_logged(session):
    arm = session.arm
    arm.enable()
    events = []
    arm.event_hooks.append(lambda level, msg: events.append(msg))
    cmd = arm.move_joints([0.0, -1.0, 0.5, 0.0, 0.0, 0.0])  # J2 below 0, J3 above 0
    assert cmd.safe_rad[1] >= 0.0 and cmd.safe_rad[2] <= 0.0
    assert any("clamp limit joint2: raw -1.00000" in e for e in events)


def test_enable_refused_while_joint_state_unknown(arm_config):
    sent = []
    with PiperDriver(can.Bus(interface="virtual", channel="safety-nobody"), owns_bus=True) as driver:
        driver.tx_hooks.append(sent.append)
        arm = SafeArm(driver, arm_config.safety)
        with pytest.raises(SafetyError, match="joint state unknown"):
            arm.enable()
        arm.close()
    assert sent == []  # not a single frame went out


def test_enable_refused_while_joint_state_stale(arm_config):
    with ArmSession(arm_config) as s:
        s.sim.inject(Fault.SILENCE)
        time.sleep(0.8)
        with pytest.raises(SafetyError, match="stale"):
            s.arm.enable()
        assert not s.driver.snapshot().all_enabled


def test_error_status_refuses_motion_with_the_reason(session):
    arm = session.arm
    arm.enable()
    session.sim.inject(Fault.ERROR_STATUS, 7)
    assert session.driver.state.wait_for(lambda s: s.status.arm_status == 7, 2.0)
    with pytest.raises(SafetyError, match="collision"):
        arm.move_joints(arm.last_target_rad + 0.01)
    assert arm.mode == ArmMode.FAULT and "collision" in arm.reason
    session.sim.clear(Fault.ERROR_STATUS)
    assert session.driver.state.wait_for(lambda s: s.status.arm_status == 0, 2.0)
    arm.clear_fault()
    assert arm.mode == ArmMode.ENABLED
    arm.move_joints(arm.last_target_rad)


def test_watchdog_holds_when_commands_stop(session):
    arm = session.arm
    arm.enable()
    goal = np.array([1.0, 1.0, -1.0, 0.0, 0.0, 0.0])
    for _ in range(20):
        arm.move_joints(goal)
        time.sleep(0.005)
    assert arm.mode == ArmMode.STREAMING
    deadline = time.monotonic() + 3.0
    while arm.mode != ArmMode.HELD and time.monotonic() < deadline:
        time.sleep(0.02)
    assert arm.mode == ArmMode.HELD and "no command" in arm.reason
    q_held = session.sim.q_rad()
    time.sleep(0.4)
    assert np.max(np.abs(session.sim.q_rad() - q_held)) < 0.01  # not drifting on toward the goal
    arm.move_joints(arm.last_target_rad)  # a new command resumes streaming from the held target
    assert arm.mode == ArmMode.STREAMING


def test_watchdog_holds_then_quick_stops_when_feedback_goes_silent(session):
    arm = session.arm
    arm.enable()
    arm.move_to([0.2, 0.8, -0.6, 0.0, 0.0, 0.0], timeout_s=10.0)
    seen, refused = [], []
    arm.event_hooks.append(lambda level, msg: seen.append(msg))
    session.sim.inject(Fault.SILENCE)
    deadline = time.monotonic() + 6.0
    while arm.mode != ArmMode.STOPPED and time.monotonic() < deadline:
        try:  # the policy keeps streaming; the safety layer refuses once feedback is stale
            arm.move_joints(arm.last_target_rad)
        except SafetyError as e:
            refused.append(str(e))
        time.sleep(0.005)
    assert arm.mode == ArmMode.STOPPED and "silent" in arm.reason
    assert any("stale" in r for r in refused)
    assert any("feedback stale" in m and "holding" in m for m in seen)  # it held before it stopped
    deadline = time.monotonic() + 1.0
    while not session.sim.arm.quick_stopped and time.monotonic() < deadline:  # the 0x150 frame is in flight
        time.sleep(0.01)
    assert session.sim.arm.quick_stopped  # the damped quick stop, not a disable: the arm does not fall
    assert session.sim.arm.enabled.all()
    with pytest.raises(SafetyError, match="stopped"):
        arm.move_joints(arm.last_target_rad)


def test_joint_that_will_not_enable_leaves_a_fault_and_a_message(arm_config):
    with ArmSession(arm_config) as s:
        s.sim.inject(Fault.JOINT_WILL_NOT_ENABLE, 1)
        cfg_timeout = s.arm.config.enable_timeout_s
        t = time.monotonic()
        with pytest.raises(SafetyError, match=r"joints \[2\] did not report enabled"):
            s.arm.enable()
        assert time.monotonic() - t >= cfg_timeout * 0.9
        assert s.arm.mode == ArmMode.FAULT
        with pytest.raises(SafetyError):
            s.arm.move_joints(np.zeros(6))


def test_a_failure_after_the_joints_are_enabled_leaves_the_arm_held(session, monkeypatch):
    arm = session.arm
    sent = []
    monkeypatch.setattr(session.driver, "set_mode", lambda pct: sent.append(pct) or (_ for _ in ()).throw(
        OSError("CAN write failed")) if pct != 1 else None)  # fmt: skip
    with pytest.raises(SafetyError, match="enable did not finish.*CAN write failed"):
        arm.enable()
    assert sent == [arm.config.speed_pct] and arm.mode == ArmMode.FAULT and "held" in arm.reason
    assert arm.last_target_rad is not None  # held at the measured position, not at whatever the controller had
    assert np.max(np.abs(session.sim.q_rad() - arm.last_target_rad)) < 0.01
    with pytest.raises(SafetyError):
        arm.move_joints(np.zeros(6))  # nothing moves until enabled again


def test_malformed_frames_do_not_disturb_control(session):
    arm = session.arm
    arm.enable()
    session.sim.inject(Fault.MALFORMED_FRAMES)
    q = arm.move_to([0.1, 0.3, -0.3, 0.0, 0.0, 0.0], timeout_s=10.0)
    assert np.max(np.abs(q - [0.1, 0.3, -0.3, 0.0, 0.0, 0.0])) < math.radians(0.2)
    assert session.driver.state.counters.undecodable > 0


def test_workspace_and_gripper_checks(session):
    arm = session.arm
    arm.enable()
    with pytest.raises(SafetyError, match="outside the workspace"):
        arm.check_cartesian([0.0, 0.0, -0.2])
    with pytest.raises(SafetyError, match="finite"):
        arm.check_cartesian([np.nan, 0.0, 0.2])
    arm.check_cartesian([0.3, 0.0, 0.3])
    assert arm.gripper(0.5, 9.0) == (0.07, arm.config.max_gripper_effort_nm)
    with pytest.raises(SafetyError):
        arm.gripper(float("nan"))


def test_motion_refused_before_enable(session):
    with pytest.raises(SafetyError, match="connected"):
        session.arm.move_joints(np.zeros(6))


def test_park_and_disable_lands_before_power_off(session):
    arm = session.arm
    arm.enable()
    arm.move_to([0.0, 1.2, -1.0, 0.0, 0.0, 0.0], timeout_s=10.0)
    arm.park_and_disable()
    assert arm.mode == ArmMode.DISABLED
    assert np.max(np.abs(session.sim.q_rad())) < math.radians(0.2)


def test_enable_refused_when_firmware_limits_look_corrupted(session):
    session.sim.inject(Fault.CORRUPT_LIMITS)
    session.driver.query_limits()
    with pytest.raises(SafetyError, match="corrupted"):
        session.arm.enable()
    assert not session.driver.snapshot().all_enabled


def test_move_pose_goes_through_ik_and_the_joint_filter(session):
    arm = session.arm
    arm.enable()
    q_goal = np.array([0.3, 1.0, -0.9, 0.2, 0.4, -0.2])
    T = arm.kinematics.fk(q_goal)
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        arm.move_pose(T)
        if np.linalg.norm(arm.kinematics.fk(session.driver.snapshot().q_rad)[:3, 3] - T[:3, 3]) < 1e-3:
            break
        time.sleep(0.005)
    assert np.linalg.norm(arm.kinematics.fk(session.driver.snapshot().q_rad)[:3, 3] - T[:3, 3]) < 1e-3
    with pytest.raises(SafetyError, match="workspace"):
        arm.move_pose(pose_matrix((0.3, 0.0, -0.1), (0.0, 0.0, 0.0)))  # below the table
