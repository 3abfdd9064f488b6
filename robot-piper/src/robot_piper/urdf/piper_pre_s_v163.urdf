<?xml version="1.0"?>
<!-- AgileX PiPER, from agilexrobotics/Piper_ros_moveit (ros-humble-moveit) piper_description.urdf, MIT licence.
     Changes for robot-piper: STL meshes replaced by cylinders/boxes (PlaCo always loads geometry); joint1 upper limit
     2.168 -> 2.618 (a typo upstream); joint2/joint3 origins kept as upstream (-0.10095, -1.759): the
     variant for firmware BELOW S-V1.6-3, whose DH lacks the -2 degree offsets (piper.urdf is the current one);
     velocity limits set to the SDK's 3 rad/s; a fixed `tcp` link 0.145 m along link6 +z (the SDK's official-gripper TCP). -->
<robot name="piper">
  <link name="base_link">
    <visual><origin xyz="0 0 0.06" rpy="0 0 0"/><geometry><cylinder radius="0.05" length="0.12"/></geometry></visual>
  </link>
  <link name="link1">
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder radius="0.045" length="0.08"/></geometry></visual>
  </link>
  <link name="link2">
    <visual><origin xyz="0.1425 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="0.035" length="0.285"/></geometry></visual>
  </link>
  <link name="link3">
    <visual><origin xyz="-0.011 -0.125 0" rpy="1.5708 0 0"/><geometry><cylinder radius="0.03" length="0.25"/></geometry></visual>
  </link>
  <link name="link4">
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder radius="0.03" length="0.06"/></geometry></visual>
  </link>
  <link name="link5">
    <visual><origin xyz="0 -0.045 0" rpy="1.5708 0 0"/><geometry><cylinder radius="0.028" length="0.09"/></geometry></visual>
  </link>
  <link name="link6">
    <visual><origin xyz="0 0 0.01" rpy="0 0 0"/><geometry><cylinder radius="0.03" length="0.02"/></geometry></visual>
  </link>
  <link name="gripper_base">
    <visual><origin xyz="0 0 0.06" rpy="0 0 0"/><geometry><box size="0.05 0.09 0.1"/></geometry></visual>
  </link>
  <link name="link7">
    <visual><origin xyz="0 0.02 0" rpy="0 0 0"/><geometry><box size="0.01 0.04 0.02"/></geometry></visual>
  </link>
  <link name="link8">
    <visual><origin xyz="0 0.02 0" rpy="0 0 0"/><geometry><box size="0.01 0.04 0.02"/></geometry></visual>
  </link>
  <link name="tcp"/>

  <joint name="joint1" type="revolute">
    <origin xyz="0 0 0.123" rpy="0 0 0"/><parent link="base_link"/><child link="link1"/><axis xyz="0 0 1"/>
    <limit lower="-2.618" upper="2.618" effort="100" velocity="3"/>
  </joint>
  <joint name="joint2" type="revolute">
    <origin xyz="0 0 0" rpy="1.5708 -0.10095 -3.1416"/><parent link="link1"/><child link="link2"/><axis xyz="0 0 1"/>
    <limit lower="0" upper="3.14" effort="100" velocity="3"/>
  </joint>
  <joint name="joint3" type="revolute">
    <origin xyz="0.28503 0 0" rpy="0 0 -1.759"/><parent link="link2"/><child link="link3"/><axis xyz="0 0 1"/>
    <limit lower="-2.967" upper="0" effort="100" velocity="3"/>
  </joint>
  <joint name="joint4" type="revolute">
    <origin xyz="-0.021984 -0.25075 0" rpy="1.5708 0 0"/><parent link="link3"/><child link="link4"/><axis xyz="0 0 1"/>
    <limit lower="-1.745" upper="1.745" effort="100" velocity="3"/>
  </joint>
  <joint name="joint5" type="revolute">
    <origin xyz="0 0 0" rpy="-1.5708 0 0"/><parent link="link4"/><child link="link5"/><axis xyz="0 0 1"/>
    <limit lower="-1.22" upper="1.22" effort="100" velocity="3"/>
  </joint>
  <joint name="joint6" type="revolute">
    <origin xyz="8.8259e-05 -0.091 0" rpy="1.5708 0 0"/><parent link="link5"/><child link="link6"/><axis xyz="0 0 1"/>
    <limit lower="-2.0944" upper="2.0944" effort="100" velocity="3"/>
  </joint>
  <joint name="joint6_to_gripper_base" type="fixed">
    <origin xyz="0 0 0" rpy="0 0 0"/><parent link="link6"/><child link="gripper_base"/>
  </joint>
  <joint name="joint7" type="prismatic">
    <origin xyz="0 0 0.1358" rpy="1.5708 0 0"/><parent link="gripper_base"/><child link="link7"/><axis xyz="0 0 1"/>
    <limit lower="0" upper="0.035" effort="10" velocity="1"/>
  </joint>
  <joint name="joint8" type="prismatic">
    <origin xyz="0 0 0.1358" rpy="1.5708 0 -3.1416"/><parent link="gripper_base"/><child link="link8"/><axis xyz="0 0 -1"/>
    <limit lower="-0.035" upper="0" effort="10" velocity="1"/>
  </joint>
  <joint name="link6_to_tcp" type="fixed">
    <origin xyz="0 0 0.145" rpy="0 0 0"/><parent link="link6"/><child link="tcp"/>
  </joint>
</robot>
