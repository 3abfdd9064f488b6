"""The MJCF of the built-in pick-and-place scene, written in code so that nothing is downloaded.

A four-axis gantry gripper (x, y, z slides + yaw hinge, gravity-compensated, position-controlled) above a table with one
block and three coloured target pads. Rendering is tuned for llvmpipe: no shadows, no reflections, no multisampling.
"""

import numpy as np

TABLE_HALF = 0.35
BLOCK_HALF = 0.02
PAD_HALF = 0.045
HAND_HOME = np.array([0.0, 0.0, 0.30])  # gantry origin; the joints move the hand relative to it
TCP_OFFSET = -0.07  # the grasp point sits this far below the hand body
FINGER_OPEN, FINGER_CLOSED = 0.0, 0.04  # finger joint targets (closing displacement, metres)
PAD_COLORS = {"red": (0.85, 0.15, 0.15), "green": (0.15, 0.7, 0.2), "blue": (0.15, 0.3, 0.9)}
# The classes of `PickPlaceEnv.segment`: what each pixel shows (the labels of the backbone probe).
SEGMENTS = ("background", "block", *(f"pad_{c}" for c in PAD_COLORS), "gripper")
BLOCK_RGBA = "0.95 0.8 0.1 1"


def _look_at(pos, target) -> str:
    f = np.asarray(target, float) - np.asarray(pos, float)
    f /= np.linalg.norm(f)
    x = np.cross(f, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(x, f)
    return " ".join(f"{v:.5f}" for v in (*x, *y))


def scene_xml(max_resolution: int = 512) -> str:
    pads = "\n".join(
        f'<body name="pad_{name}" pos="0 0 0.0005"><geom name="pad_{name}" type="box" '
        f'size="{PAD_HALF} {PAD_HALF} 0.0005" rgba="{r} {g} {b} 1" contype="0" conaffinity="0"/></body>'
        for name, (r, g, b) in PAD_COLORS.items()
    )
    agent_pos = (0.62, 0.0, 0.52)
    return f"""
<mujoco model="deltawam_pick_place">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="{max_resolution}" offheight="{max_resolution}" fovy="45"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5" specular="0 0 0"/>
    <rgba haze="0.6 0.7 0.8 1"/>
  </visual>
  <default>
    <geom friction="1.5 0.01 0.001" solref="0.005 1"/>
    <position kp="1500" dampratio="1"/>
  </default>
  <worldbody>
    <light name="top" pos="0.2 0.3 1.5" dir="-0.1 -0.2 -1" directional="true" castshadow="false" diffuse="0.5 0.5 0.5"/>
    <geom name="floor" type="plane" pos="0 0 -0.75" size="3 3 0.1" rgba="0.35 0.37 0.4 1"/>
    <geom name="table" type="box" pos="0 0 -0.02" size="{TABLE_HALF} {TABLE_HALF} 0.02" rgba="0.6 0.48 0.36 1"/>
    <camera name="agentview" pos="{" ".join(map(str, agent_pos))}" xyaxes="{_look_at(agent_pos, (0, 0, 0.02))}"
            fovy="50"/>
    {pads}
    <body name="block" pos="0 0 {BLOCK_HALF}">
      <freejoint name="block"/>
      <geom name="block" type="box" size="{BLOCK_HALF} {BLOCK_HALF} {BLOCK_HALF}" mass="0.05" rgba="{BLOCK_RGBA}"/>
    </body>
    <body name="hand" pos="{" ".join(map(str, HAND_HOME))}" gravcomp="1">
      <joint name="x" type="slide" axis="1 0 0" range="-0.3 0.3" damping="5"/>
      <joint name="y" type="slide" axis="0 1 0" range="-0.3 0.3" damping="5"/>
      <joint name="z" type="slide" axis="0 0 1" range="-0.26 0.15" damping="5"/>
      <joint name="yaw" type="hinge" axis="0 0 1" range="-3.2 3.2" damping="1"/>
      <inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
      <geom name="palm" type="box" size="0.015 0.065 0.012" rgba="0.2 0.2 0.22 1"/>
      <geom name="wrist" type="cylinder" size="0.012 0.05" pos="0 0 0.06" rgba="0.3 0.3 0.32 1"
            contype="0" conaffinity="0"/>
      <site name="tcp" pos="0 0 {TCP_OFFSET}" size="0.005" rgba="1 0 0 0"/>
      <camera name="eye_in_hand" pos="-0.07 0 0.02" xyaxes="0 -1 0 0.8 0 0.6" fovy="75"/>
      <body name="finger_0" pos="0 0.052 -0.045" gravcomp="1">
        <joint name="finger_0" type="slide" axis="0 -1 0" range="0 0.05" damping="2"/>
        <geom name="finger_0" type="box" size="0.012 0.006 0.035" mass="0.05" rgba="0.75 0.75 0.78 1"/>
      </body>
      <body name="finger_1" pos="0 -0.052 -0.045" gravcomp="1">
        <joint name="finger_1" type="slide" axis="0 1 0" range="0 0.05" damping="2"/>
        <geom name="finger_1" type="box" size="0.012 0.006 0.035" mass="0.05" rgba="0.75 0.75 0.78 1"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position name="x" joint="x"/>
    <position name="y" joint="y"/>
    <position name="z" joint="z"/>
    <position name="yaw" joint="yaw" kp="50"/>
    <position name="finger_0" joint="finger_0" kp="300"/>
    <position name="finger_1" joint="finger_1" kp="300"/>
  </actuator>
</mujoco>
"""
