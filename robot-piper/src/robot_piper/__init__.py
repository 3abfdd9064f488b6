"""The AgileX PiPER arm over CAN: codec, driver, safety layer, PlaCo IK, a simulated arm, MCAP logs.

Start from `robot_piper.session.ArmSession` (Python), `robot-piper` (CLI) or `robot_piper.robot.PiperRobot` (LeRobot
shape). Submodules are imported on demand so `import robot_piper.codec` stays light (no PlaCo, no OpenCV).
"""

__version__ = "0.1.0"
