<?xml version="1.0"?>
<!-- Written by `pliant urdf` from the robot description `thesis_arm` (robots/*.ron): edit that
     file and write this one again; a test fails when the two disagree. SI units (m, rad,
     rad/s). `effort` is not in the description and is written as 0. -->
<robot name="thesis_arm">
  <material name="arm"><color rgba="0.75 0.75 0.78 1"/></material>
  <material name="joint"><color rgba="0.2 0.2 0.25 1"/></material>
  <material name="sensor"><color rgba="0.9 0.55 0.1 1"/></material>
  <link name="base_link">
    <visual>
      <origin xyz="0 0 0.04" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.02"/></geometry>
      <material name="joint"/>
    </visual>
  </link>
  <link name="shoulder_1"/>
  <link name="shoulder_2">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.035"/></geometry>
      <material name="joint"/>
    </visual>
  </link>
  <link name="upper_arm">
    <visual>
      <origin xyz="0 0 -0.135" rpy="0 0 0"/>
      <geometry><cylinder radius="0.025" length="0.27"/></geometry>
      <material name="arm"/>
    </visual>
  </link>
  <link name="forearm">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.03"/></geometry>
      <material name="joint"/>
    </visual>
    <visual>
      <origin xyz="0 0 -0.126" rpy="0 0 0"/>
      <geometry><cylinder radius="0.02" length="0.252"/></geometry>
      <material name="arm"/>
    </visual>
  </link>
  <link name="wrist"/>
  <link name="ft_sensor">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.02"/></geometry>
      <material name="sensor"/>
    </visual>
  </link>
  <link name="tool"/>
  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder_1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="1.5079644737231006" effort="0"/>
  </joint>
  <joint name="joint2" type="revolute">
    <parent link="shoulder_1"/>
    <child link="shoulder_2"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.5235987755982988" upper="2.007128639793479" velocity="1.5079644737231006" effort="0"/>
  </joint>
  <joint name="joint3" type="revolute">
    <parent link="shoulder_2"/>
    <child link="upper_arm"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="6.031857894892402" effort="0"/>
  </joint>
  <joint name="joint4" type="revolute">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="0 0 -0.27" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.8325957145940461" upper="1.8325957145940461" velocity="1.6755160819145563" effort="0"/>
  </joint>
  <joint name="wrist_joint" type="fixed">
    <parent link="forearm"/>
    <child link="wrist"/>
    <origin xyz="0 0 -0.252" rpy="0 0 0"/>
  </joint>
  <joint name="sensor_mount" type="fixed">
    <parent link="wrist"/>
    <child link="ft_sensor"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="tool_mount" type="fixed">
    <parent link="ft_sensor"/>
    <child link="tool"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
</robot>
