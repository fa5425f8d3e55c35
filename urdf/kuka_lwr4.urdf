<?xml version="1.0"?>
<!--
  KUKA LWR4+ for energy_safety_controller. Loads in Pinocchio and PyBullet without mesh packages.
  Kinematics: KUKA LWR4+ datasheet link lengths 0.3105 / 0.4 / 0.39 / 0.078 m (base to A2, A2 to A4,
    A4 to A6, A6 to flange), split at the joint housings as in the ISIR model (kuka-isir/rtt_lwr,
    lwr_description/urdf/lwr.urdf.xacro), axes z,-y,z,y,z,-y,z.
  Joint limits: KUKA LWR4+ datasheet: position A1..A7 +-170/120/170/120/170/120/170 deg;
    velocity 110/110/128/128/204/184/184 deg/s; torque 176/176/100/100/100/38/38 N.m.
  Inertial parameters: masses and centres of mass from the ISIR CAD export (kuka-isir/rtt_lwr, the
    lab of Meguenani et al.); tensors from the same file, three corrected by a power of ten where they
    are physically implausible, each noted at its link. Arm moving mass 12.4 kg, total 13.6 kg, plus a 1 kg gripper
    (datasheet: 16 kg with the electronics in the base).
  Collision: cylinders around each link, a sphere at the tool centre point.
-->
<robot name="kuka_lwr4">
  <link name="lwr_base_link">
    <!-- ISIR CAD export, link_0 -->
    <inertial><origin xyz="-0.000638 0.000005 0.048229" rpy="0 0 0"/><mass value="1.21032454350876"/>
      <inertia ixx="0.0262561" ixy="0" ixz="0.0000378" iyy="0.0280725" iyz="0" izz="0.0306998"/></inertial>
    <visual><origin xyz="0 0 0.051" rpy="0 0 0"/><geometry><cylinder radius="0.07" length="0.102"/></geometry><material name="grey"><color rgba="0.5 0.5 0.5 1"/></material></visual>
    <collision><origin xyz="0 0 0.051" rpy="0 0 0"/><geometry><cylinder radius="0.07" length="0.102"/></geometry></collision>
  </link>
  <joint name="lwr_joint_1" type="revolute">
    <parent link="lwr_base_link"/><child link="lwr_link_1"/>
    <origin xyz="0 0 0.102" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <!-- datasheet: +-170 deg, 110 deg/s, 176 N.m -->
    <limit lower="-2.9670597284" upper="2.9670597284" velocity="1.9198621772" effort="176"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <link name="lwr_link_1">
    <!-- mass, com: ISIR CAD export link_1; inertia: ISIR CAD tensor divided by 10 (the published tensor is 10x that of the identical link_3) -->
    <inertial><origin xyz="0 0.0233273 0.1181463" rpy="0 0 0"/><mass value="2.30339938771869"/>
      <inertia ixx="0.0156081" ixy="0" ixz="0" iyy="0.0153468" iyz="0.0031917" izz="0.0044074"/></inertial>
    <visual><origin xyz="0 0 0.10425" rpy="0 0 0"/><geometry><cylinder radius="0.06" length="0.2085"/></geometry><material name="orange"><color rgba="1 0.5 0 1"/></material></visual>
    <collision><origin xyz="0 0 0.10425" rpy="0 0 0"/><geometry><cylinder radius="0.06" length="0.2085"/></geometry></collision>
  </link>
  <joint name="lwr_joint_2" type="revolute">
    <parent link="lwr_link_1"/><child link="lwr_link_2"/>
    <origin xyz="0 0 0.2085" rpy="0 0 0"/><axis xyz="0 -1 0"/>
    <!-- datasheet: +-120 deg, 110 deg/s, 176 N.m -->
    <limit lower="-2.0943951024" upper="2.0943951024" velocity="1.9198621772" effort="176"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <link name="lwr_link_2">
    <!-- mass, com: ISIR CAD export link_2; inertia: ISIR CAD tensor as published -->
    <inertial><origin xyz="0 -0.0327465 0.0736557" rpy="0 0 0"/><mass value="2.30343543179071"/>
      <inertia ixx="0.0142349" ixy="0" ixz="0" iyy="0.014132" iyz="0.0022809" izz="0.0042479"/></inertial>
    <visual><origin xyz="0 0 0.09575" rpy="0 0 0"/><geometry><cylinder radius="0.06" length="0.1915"/></geometry><material name="orange"><color rgba="1 0.5 0 1"/></material></visual>
    <collision><origin xyz="0 0 0.09575" rpy="0 0 0"/><geometry><cylinder radius="0.06" length="0.1915"/></geometry></collision>
  </link>
  <joint name="lwr_joint_3" type="revolute">
    <parent link="lwr_link_2"/><child link="lwr_link_3"/>
    <origin xyz="0 0 0.1915" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <!-- datasheet: +-170 deg, 128 deg/s, 100 N.m -->
    <limit lower="-2.9670597284" upper="2.9670597284" velocity="2.2340214426" effort="100"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <link name="lwr_link_3">
    <!-- mass, com: ISIR CAD export link_3; inertia: ISIR CAD tensor as published -->
    <inertial><origin xyz="0 -0.0233298 0.1181505" rpy="0 0 0"/><mass value="2.30342143971329"/>
      <inertia ixx="0.0156098" ixy="0" ixz="0" iyy="0.0153477" iyz="-0.0031922" izz="0.0044071"/></inertial>
    <visual><origin xyz="0 0 0.10425" rpy="0 0 0"/><geometry><cylinder radius="0.06" length="0.2085"/></geometry><material name="orange"><color rgba="1 0.5 0 1"/></material></visual>
    <collision><origin xyz="0 0 0.10425" rpy="0 0 0"/><geometry><cylinder radius="0.06" length="0.2085"/></geometry></collision>
  </link>
  <joint name="lwr_joint_4" type="revolute">
    <parent link="lwr_link_3"/><child link="lwr_link_4"/>
    <origin xyz="0 0 0.2085" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <!-- datasheet: +-120 deg, 128 deg/s, 100 N.m -->
    <limit lower="-2.0943951024" upper="2.0943951024" velocity="2.2340214426" effort="100"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <link name="lwr_link_4">
    <!-- mass, com: ISIR CAD export link_4; inertia: ISIR CAD tensor as published -->
    <inertial><origin xyz="0 0.0327442 0.0736588" rpy="0 0 0"/><mass value="2.30343586527606"/>
      <inertia ixx="0.0142337" ixy="0" ixz="0" iyy="0.0141316" iyz="-0.0022806" izz="0.0042482"/></inertial>
    <visual><origin xyz="0 0 0.09575" rpy="0 0 0"/><geometry><cylinder radius="0.06" length="0.1915"/></geometry><material name="orange"><color rgba="1 0.5 0 1"/></material></visual>
    <collision><origin xyz="0 0 0.09575" rpy="0 0 0"/><geometry><cylinder radius="0.06" length="0.1915"/></geometry></collision>
  </link>
  <joint name="lwr_joint_5" type="revolute">
    <parent link="lwr_link_4"/><child link="lwr_link_5"/>
    <origin xyz="0 0 0.1915" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <!-- datasheet: +-170 deg, 204 deg/s, 100 N.m -->
    <limit lower="-2.9670597284" upper="2.9670597284" velocity="3.5604716741" effort="100"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <link name="lwr_link_5">
    <!-- mass, com: ISIR CAD export link_5; inertia: ISIR CAD tensor as published -->
    <inertial><origin xyz="0 0.0207752 0.0862054" rpy="0 0 0"/><mass value="1.60059828363332"/>
      <inertia ixx="0.0088081" ixy="0" ixz="0" iyy="0.0081352" iyz="0.0026144" izz="0.0035971"/></inertial>
    <visual><origin xyz="0 0 0.09925" rpy="0 0 0"/><geometry><cylinder radius="0.06" length="0.1985"/></geometry><material name="orange"><color rgba="1 0.5 0 1"/></material></visual>
    <collision><origin xyz="0 0 0.09925" rpy="0 0 0"/><geometry><cylinder radius="0.06" length="0.1985"/></geometry></collision>
  </link>
  <joint name="lwr_joint_6" type="revolute">
    <parent link="lwr_link_5"/><child link="lwr_link_6"/>
    <origin xyz="0 0 0.1985" rpy="0 0 0"/><axis xyz="0 -1 0"/>
    <!-- datasheet: +-120 deg, 184 deg/s, 38 N.m -->
    <limit lower="-2.0943951024" upper="2.0943951024" velocity="3.2114058237" effort="38"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <link name="lwr_link_6">
    <!-- mass, com: ISIR CAD export link_6; inertia: ISIR CAD tensor divided by 10 (as published it implies a 0.22 m radius of gyration for a 0.07 m wrist) -->
    <inertial><origin xyz="0 -0.0045175 -0.0029532" rpy="0 0 0"/><mass value="1.49302436988808"/>
      <inertia ixx="0.0029854" ixy="0" ixz="0" iyy="0.0029983" iyz="-2.5e-06" izz="0.0032363"/></inertial>
    <visual><origin xyz="0 0 0.039" rpy="0 0 0"/><geometry><cylinder radius="0.06" length="0.078"/></geometry><material name="orange"><color rgba="1 0.5 0 1"/></material></visual>
    <collision><origin xyz="0 0 0.039" rpy="0 0 0"/><geometry><cylinder radius="0.06" length="0.078"/></geometry></collision>
  </link>
  <joint name="lwr_joint_7" type="revolute">
    <parent link="lwr_link_6"/><child link="lwr_link_7"/>
    <origin xyz="0 0 0.078" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <!-- datasheet: +-170 deg, 184 deg/s, 38 N.m -->
    <limit lower="-2.9670597284" upper="2.9670597284" velocity="3.2114058237" effort="38"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <link name="lwr_link_7">
    <!-- mass, com: ISIR CAD export link_7; inertia: ISIR CAD tensor divided by 1000 (as published it implies a 0.6 m radius of gyration for a 0.1 kg flange) -->
    <inertial><origin xyz="0 0 -0.0158147" rpy="0 0 0"/><mass value="0.108688241139613"/>
      <inertia ixx="4.18e-05" ixy="0" ixz="0" iyy="4.18e-05" iyz="0" izz="7.01e-05"/></inertial>
    <visual><origin xyz="0 0 -0.01" rpy="0 0 0"/><geometry><cylinder radius="0.04" length="0.02"/></geometry><material name="dark"><color rgba="0.2 0.2 0.2 1"/></material></visual>
    <collision><origin xyz="0 0 -0.01" rpy="0 0 0"/><geometry><cylinder radius="0.04" length="0.02"/></geometry></collision>
  </link>
  <!-- Notional 1 kg gripper on the flange (a typical parallel gripper's mass), modelled as a solid
       cylinder r = 0.04 m, L = 0.1 m: I = m(3r^2+L^2)/12 about x/y, m r^2/2 about z. -->
  <joint name="lwr_tool_joint" type="fixed"><parent link="lwr_link_7"/><child link="lwr_tool"/><origin xyz="0 0 0" rpy="0 0 0"/></joint>
  <link name="lwr_tool">
    <inertial><origin xyz="0 0 0.05" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.00123333" ixy="0" ixz="0" iyy="0.00123333" iyz="0" izz="0.0008"/></inertial>
    <visual><origin xyz="0 0 0.05" rpy="0 0 0"/><geometry><cylinder radius="0.04" length="0.1"/></geometry><material name="dark"/></visual>
    <collision><origin xyz="0 0 0.05" rpy="0 0 0"/><geometry><cylinder radius="0.04" length="0.1"/></geometry></collision>
  </link>
  <!-- tool centre point at the gripper tip: the control frame -->
  <joint name="lwr_ee_joint" type="fixed"><parent link="lwr_tool"/><child link="lwr_ee"/><origin xyz="0 0 0.1" rpy="0 0 0"/></joint>
  <link name="lwr_ee">
    <!-- nearly massless tip frame; PyBullet needs an inertial on every link -->
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.001"/><inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/></inertial>
    <visual><geometry><sphere radius="0.03"/></geometry><material name="dark"/></visual>
    <collision><geometry><sphere radius="0.03"/></geometry></collision>
  </link>
</robot>
