import pytest
from robot_piper.safety import SafetyConfig
from robot_piper.session import ArmConfig, ArmSession

# The CI machine is shared and loaded: feedback deadlines here are generous, behaviour is what the tests assert.
TEST_SAFETY = SafetyConfig(feedback_timeout_s=0.5, stop_after_s=1.5, command_timeout_s=0.3, speed_pct=100)


@pytest.fixture
def arm_config():
    return ArmConfig(robot="piper-sim", safety=TEST_SAFETY)


@pytest.fixture
def session(arm_config):
    with ArmSession(arm_config) as s:
        yield s
