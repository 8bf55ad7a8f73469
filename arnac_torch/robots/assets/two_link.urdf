<?xml version="1.0"?>
<!--
  Two-link planar arm of the ARNAC paper (Table 1; SPEC section 1), written by hand.

  * With the DEFAULT gravity of arnac_torch.robots.load_robot, (0, 0, -9.81) in the base frame,
    this file equals the paper's closed form (arnac_torch.robots.TwoLinkArm).
  * The arm moves in the x-z plane of base_link. Both joints are "continuous" (no position
    limits) with axis 0 -1 0, so a positive angle raises the link; q1 is the angle of link 1
    from the horizontal +x axis, q2 the angle of link 2 relative to link 1.
  * l1 = 0.8 m, l2 = 1.0 m; the rods link1 and link2 are massless.
  * Point masses with ZERO rotational inertia: m1 = 2 kg in link elbow_mass (fixed at
    xyz 0.8 0 0 of link1, the end of link 1) and m2 = 1 kg in link tip (fixed at xyz 1 0 0 of
    link2, the end of link 2). The end link (and payload link) is tip: the paper's mass change
    m2: 1 -> 1.5 kg (eq. 29) is a payload of 0.5 kg at tip.
  * <dynamics damping friction> are the viscous and Coulomb coefficients of eq. 28:
    F = [10 qd1 + 0.4 sgn qd1, 3 qd2 + 0.1 sgn qd2].
-->
<robot name="two_link">
  <link name="base_link"/>

  <joint name="joint1" type="continuous">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <dynamics damping="10" friction="0.4"/>
  </joint>

  <link name="link1"/>

  <joint name="elbow_mass_joint" type="fixed">
    <parent link="link1"/>
    <child link="elbow_mass"/>
    <origin xyz="0.8 0 0" rpy="0 0 0"/>
  </joint>

  <link name="elbow_mass">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="2"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>

  <joint name="joint2" type="continuous">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.8 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <dynamics damping="3" friction="0.1"/>
  </joint>

  <link name="link2"/>

  <joint name="tip_joint" type="fixed">
    <parent link="link2"/>
    <child link="tip"/>
    <origin xyz="1 0 0" rpy="0 0 0"/>
  </joint>

  <link name="tip">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
</robot>
