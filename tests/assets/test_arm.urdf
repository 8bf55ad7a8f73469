<?xml version="1.0" encoding="utf-8"?>
<!--
  Test arm for tests/test_robots.py: every URDF feature the dynamics must get right.
  Chain base_link -> flange: j1 (revolute, rotated origin), j2 (continuous, unaligned axis
  0.3 0.5 0.8), a fixed joint mid-chain (l2 -> l2b), j3 (prismatic, unaligned axis), j4
  (revolute). Inertial origins with rpy and products of inertia. Off the chain, locked at 0 and
  lumped: a side branch on l1 (revolute side_joint -> side_link -> fixed side_tip), a tool
  fixed on l4 and a finger (revolute) hanging off the end link flange.
-->
<robot name="test_arm">
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <mass value="3.0"/>
      <inertia ixx="0.02" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.03"/>
    </inertial>
  </link>

  <joint name="j1" type="revolute">
    <parent link="base_link"/>
    <child link="l1"/>
    <origin xyz="0.1 0.2 0.3" rpy="0.3 -0.2 0.5"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.5" upper="2.5" effort="100" velocity="3"/>
    <dynamics damping="0.5" friction="0.2"/>
  </joint>

  <link name="l1">
    <inertial>
      <origin xyz="0.05 0.01 0.1" rpy="0.2 0.1 -0.3"/>
      <mass value="2.5"/>
      <inertia ixx="0.031" ixy="0.002" ixz="-0.003" iyy="0.027" iyz="0.0015" izz="0.018"/>
    </inertial>
  </link>

  <joint name="side_joint" type="revolute">
    <parent link="l1"/>
    <child link="side_link"/>
    <origin xyz="0 0.15 0.05" rpy="0.4 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1" upper="1" effort="10" velocity="1"/>
  </joint>

  <link name="side_link">
    <inertial>
      <origin xyz="0.02 0.03 0" rpy="0 0.5 0"/>
      <mass value="0.7"/>
      <inertia ixx="0.004" ixy="0.0005" ixz="0" iyy="0.005" iyz="0.0002" izz="0.006"/>
    </inertial>
  </link>

  <joint name="side_tip_joint" type="fixed">
    <parent link="side_link"/>
    <child link="side_tip"/>
    <origin xyz="0.1 0 0" rpy="0 0 0.3"/>
  </joint>

  <link name="side_tip">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.2"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>

  <joint name="j2" type="continuous">
    <parent link="l1"/>
    <child link="l2"/>
    <origin xyz="0 0 0.4" rpy="-1.2 0.3 0.1"/>
    <axis xyz="0.3 0.5 0.8"/>
    <dynamics damping="0.3" friction="0.1"/>
  </joint>

  <link name="l2">
    <inertial>
      <origin xyz="0.15 -0.02 0.03" rpy="-0.4 0.2 0.9"/>
      <mass value="1.8"/>
      <inertia ixx="0.012" ixy="-0.001" ixz="0.0008" iyy="0.021" iyz="-0.0012" izz="0.019"/>
    </inertial>
  </link>

  <joint name="l2_fixed" type="fixed">
    <parent link="l2"/>
    <child link="l2b"/>
    <origin xyz="0.3 0 0.05" rpy="0 0.7 0"/>
  </joint>

  <link name="l2b">
    <inertial>
      <origin xyz="0.02 0 0" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/>
    </inertial>
  </link>

  <joint name="j3" type="prismatic">
    <parent link="l2b"/>
    <child link="l3"/>
    <origin xyz="0.1 0 0" rpy="0.1 0.2 0.3"/>
    <axis xyz="1 0.2 0"/>
    <limit lower="-0.2" upper="0.3" effort="50" velocity="0.5"/>
    <dynamics damping="2.0"/>
  </joint>

  <link name="l3">
    <inertial>
      <origin xyz="0.05 0.02 -0.01" rpy="0.3 0 0.2"/>
      <mass value="1.1"/>
      <inertia ixx="0.006" ixy="0.0004" ixz="-0.0002" iyy="0.007" iyz="0.0003" izz="0.005"/>
    </inertial>
  </link>

  <joint name="j4" type="revolute">
    <parent link="l3"/>
    <child link="l4"/>
    <origin xyz="0.2 0.05 0" rpy="0 -0.5 0.25"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" effort="20" velocity="2"/>
  </joint>

  <link name="l4">
    <inertial>
      <origin xyz="0.03 0 0.04" rpy="0.1 0.1 0.1"/>
      <mass value="0.6"/>
      <inertia ixx="0.002" ixy="0.0001" ixz="0.0002" iyy="0.0025" iyz="0" izz="0.0015"/>
    </inertial>
  </link>

  <joint name="tool_joint" type="fixed">
    <parent link="l4"/>
    <child link="tool"/>
    <origin xyz="0 0.05 0.08" rpy="0.5 0 0"/>
  </joint>

  <link name="tool">
    <inertial>
      <origin xyz="0 0 0.02" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.0003" ixy="0" ixz="0" iyy="0.0003" iyz="0" izz="0.0002"/>
    </inertial>
  </link>

  <joint name="flange_joint" type="fixed">
    <parent link="l4"/>
    <child link="flange"/>
    <origin xyz="0 0 0.1" rpy="0 0 1.0"/>
  </joint>

  <link name="flange"/>

  <joint name="finger_joint" type="revolute">
    <parent link="flange"/>
    <child link="finger"/>
    <origin xyz="0.02 0 0.03" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0" upper="1" effort="1" velocity="1"/>
  </joint>

  <link name="finger">
    <inertial>
      <origin xyz="0.01 0 0.01" rpy="0 0 0"/>
      <mass value="0.05"/>
      <inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/>
    </inertial>
  </link>
</robot>
