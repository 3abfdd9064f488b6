"""The scripted expert of the built-in task: a waypoint state machine on the simulator's true state.

It is a policy like any other (``reset(instruction)``, ``act(observation)``) that ``bind(env)`` gives access to the
environment it drives; ``evaluate`` calls ``bind`` in the worker that owns the environment. If the block slips out of
the gripper it starts over from the approach.
"""

import numpy as np

from .convention import GRIPPER_CLOSED, GRIPPER_OPEN
from .pickplace import POS_SCALE, YAW_SCALE
from .pickplace_scene import BLOCK_HALF

CRUISE_Z = 0.12
CLOSE_STEPS, OPEN_STEPS = 6, 4


class PickPlaceExpert:
    """`turn=False`: the gripper keeps its yaw. The opening (9.2 cm) takes the block (4 cm, 5.7 cm across corners) at
    any yaw, so a demonstrator that never turns still succeeds, and a policy imitating it has one thing less to read
    from the images."""

    def __init__(self, turn: bool = True):
        self.turn = turn
        self.env = None
        self.phase, self.timer = 0, 0

    def bind(self, env) -> None:
        if not hasattr(env.unwrapped, "block_pos"):
            raise TypeError(f"PickPlaceExpert drives the built-in task only, not {type(env.unwrapped).__name__}")
        self.env = env.unwrapped

    def reset(self, instruction: str) -> None:
        self.phase, self.timer = 0, 0

    def act(self, observation) -> np.ndarray:
        env = self.env
        if env is None:
            raise RuntimeError("PickPlaceExpert needs bind(env) before act()")
        tcp, block, pad = env.tcp_pos(), env.block_pos(), env.target_xy()
        grip_z = block[2]
        if self.phase in (3, 4, 5) and np.linalg.norm(block[:2] - tcp[:2]) > 0.03:  # dropped it
            self.phase, self.timer = 0, 0
        goal, gripper = tcp.copy(), GRIPPER_OPEN
        if self.phase == 0:  # above the block, aligned
            goal = np.array([*block[:2], CRUISE_Z])
            if _near(tcp, goal, 0.008, 0.02) and (not self.turn or abs(self._yaw_error()) < 0.05):
                self.phase = 1
        elif self.phase == 1:  # down to it
            goal = np.array([*block[:2], grip_z])
            if _near(tcp, goal, 0.006, 0.006):
                self.phase = 2
        elif self.phase == 2:  # close
            goal, gripper = np.array([*block[:2], grip_z]), GRIPPER_CLOSED
            self.timer += 1
            if self.timer >= CLOSE_STEPS:
                self.phase, self.timer = 3, 0
        elif self.phase == 3:  # lift
            goal, gripper = np.array([*tcp[:2], CRUISE_Z]), GRIPPER_CLOSED
            if abs(tcp[2] - CRUISE_Z) < 0.02:
                self.phase = 4
        elif self.phase == 4:  # over the pad
            goal, gripper = np.array([*pad, CRUISE_Z]), GRIPPER_CLOSED
            if _near(tcp, goal, 0.006, 0.03):
                self.phase = 5
        elif self.phase == 5:  # lower it
            goal, gripper = np.array([*pad, BLOCK_HALF + 0.004]), GRIPPER_CLOSED
            if _near(tcp, goal, 0.006, 0.006):
                self.phase = 6
        elif self.phase == 6:  # release
            self.timer += 1
            if self.timer >= OPEN_STEPS:
                self.phase = 7
        else:  # back off upwards
            goal = np.array([*tcp[:2], CRUISE_Z])
        action = np.zeros(7)
        action[:3] = np.clip((goal - tcp) / POS_SCALE, -1, 1)
        if self.turn and self.phase <= 1:
            action[5] = np.clip(self._yaw_error() / YAW_SCALE, -1, 1)
        action[6] = gripper
        return action

    def _yaw_error(self) -> float:
        # The block is square: any multiple of 90 degrees grasps it, so turn the shortest way.
        err = self.env.block_yaw() - self.env.hand_yaw()
        return float((err + np.pi / 4) % (np.pi / 2) - np.pi / 4)


def _near(p, goal, tol_xy, tol_z) -> bool:
    return bool(np.linalg.norm(p[:2] - goal[:2]) < tol_xy and abs(p[2] - goal[2]) < tol_z)
