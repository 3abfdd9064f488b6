import numpy as np
import pytest
from robot_piper.cameras import CameraConfig
from robot_piper.robot import GRIPPER_KEY, JOINT_KEYS, PiperRobot, PiperRobotConfig


def _config(arm_config, cameras=True):
    cams = {"front": CameraConfig("front", "synthetic", 32, 24), "wrist": CameraConfig("wrist", "synthetic", 32, 24)}
    return PiperRobotConfig(arm=arm_config, cameras=cams if cameras else {}, camera_rate_hz=20)


def test_features_work_while_disconnected(arm_config):
    robot = PiperRobot(_config(arm_config))
    assert not robot.is_connected
    assert list(robot.action_features) == [*JOINT_KEYS, GRIPPER_KEY]
    assert robot.observation_features["front"] == (24, 32, 3)
    with pytest.raises(ConnectionError):
        robot.get_observation()


def test_observation_and_action_round_trip(arm_config):
    with PiperRobot(_config(arm_config)) as robot:
        obs = robot.get_observation()
        assert set(obs) == set(robot.observation_features)
        assert obs["front"].shape == (24, 32, 3) and obs["front"].dtype == np.uint8
        action = {k: obs[k] for k in JOINT_KEYS} | {"joint1.pos": obs["joint1.pos"] + 1.0, GRIPPER_KEY: 0.5}
        sent = robot.send_action(action)
        # what was actually sent: slew-limited joint 1, gripper clamped to its 70 mm stroke
        assert 0 < sent["joint1.pos"] - obs["joint1.pos"] <= robot.config.arm.safety.max_step_rad + 1e-9
        assert sent[GRIPPER_KEY] == pytest.approx(0.07)
        with pytest.raises(ValueError, match="lacks"):
            robot.send_action({GRIPPER_KEY: 0.0})
    assert not robot.is_connected


def test_send_action_does_not_read_cameras(arm_config, monkeypatch):
    with PiperRobot(_config(arm_config)) as robot:
        obs = robot.get_observation()
        monkeypatch.setattr(robot.cameras, "latest", lambda: pytest.fail("send_action read the cameras"))
        robot.send_action({k: obs[k] for k in JOINT_KEYS})


def test_lerobot_plugin_builds_through_lerobots_factory(tmp_path):
    # lerobot comes with the [lerobot] extra, which the package test environment installs
    from lerobot.robots.utils import make_robot_from_config
    from robot_piper.lerobot_robot import Piper, PiperConfig

    cfg = PiperConfig(robot="piper-sim", calibration_dir=tmp_path, id="test", feedback_timeout_s=0.5)
    assert cfg.type == "piper"
    robot = make_robot_from_config(cfg)
    assert isinstance(robot, Piper)
    robot.connect()
    try:
        obs = robot.get_observation()
        sent = robot.send_action({k: obs[k] for k in JOINT_KEYS})
        assert set(sent) == set(JOINT_KEYS)
    finally:
        robot.disconnect()


def test_lerobot_command_line_selects_the_piper():
    from dataclasses import dataclass

    import draccus
    import robot_piper.lerobot_robot  # noqa: F401 (registers --robot.type=piper, as discover_packages_path does)
    from lerobot.robots.config import RobotConfig

    @dataclass
    class Cli:
        robot: RobotConfig

    args = [
        "--robot.type=piper",
        "--robot.robot=piper-sim",
        "--robot.speed_pct=30",
        '--robot.cameras={"front": {"name": "front", "source": "synthetic", "width": 64, "height": 48}}',
    ]
    cfg = draccus.parse(Cli, args=args).robot
    assert type(cfg).__name__ == "PiperConfig" and cfg.speed_pct == 30
    robot_cfg = cfg.robot_config()
    assert robot_cfg.arm.robot == "piper-sim" and robot_cfg.arm.safety.speed_pct == 30
    assert robot_cfg.cameras["front"].width == 64
