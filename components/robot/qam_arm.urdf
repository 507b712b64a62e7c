<?xml version="1.0"?>
<!--
  qam inspection robot: an ABB IRB 4600-60/2.05 on a 5800 mm linear track, with the sensor kit of
  the paper (Fig. 2b) on its flange.

  Arm kinematics are ABB's published dimensions for the IRB 4600-60/2.05 (product specification,
  as also used by ROS-Industrial's abb_irb4600_support): axis 2 is 175 mm out and 495 mm up from
  the base, upper arm 900 mm, 175 mm elbow offset, 960 mm forearm to the wrist centre, 135 mm
  wrist centre to flange. Joint limits and speeds are ABB's (axes 4 and 6 limited to +-180 and
  +-360 degrees here; ABB allows +-400). Link shapes are simple solids that enclose the real
  links, for collision checking; masses and inertias are rough (the arm is position-controlled).

  Frames: world z up, track along world x. tool0 is the flange, z out of it. Sensor *_optical
  frames follow the camera convention (z forward, x right, y down); laser frames have z along the beam.
  Every sensor's extrinsics are its joint origin below (the "calibration" of the kit).
-->
<robot name="qam_arm">
  <material name="track_grey"><color rgba="0.35 0.35 0.38 1"/></material>
  <material name="abb_orange"><color rgba="0.93 0.45 0.10 1"/></material>
  <material name="dark"><color rgba="0.15 0.15 0.17 1"/></material>
  <material name="kit"><color rgba="0.25 0.27 0.30 1"/></material>

  <link name="world"/>
  <link name="track_base">
    <visual><origin xyz="2.9 0 0.075"/><geometry><box size="6.4 0.6 0.15"/></geometry><material name="track_grey"/></visual>
    <collision><origin xyz="2.9 0 0.075"/><geometry><box size="6.4 0.6 0.15"/></geometry></collision>
    <inertial><origin xyz="2.9 0 0.075"/><mass value="500"/><inertia ixx="20" iyy="1700" izz="1700" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="world_to_track" type="fixed"><parent link="world"/><child link="track_base"/></joint>

  <link name="carriage">
    <visual><origin xyz="0 0 0.075"/><geometry><box size="0.8 0.8 0.15"/></geometry><material name="dark"/></visual>
    <collision><origin xyz="0 0 0.075"/><geometry><box size="0.8 0.8 0.15"/></geometry></collision>
    <inertial><origin xyz="0 0 0.075"/><mass value="150"/><inertia ixx="8" iyy="8" izz="16" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="track" type="prismatic">
    <parent link="track_base"/><child link="carriage"/>
    <origin xyz="0 0 0.15"/><axis xyz="1 0 0"/>
    <limit lower="0.0" upper="5.8" effort="5000" velocity="1.0"/>
  </joint>

  <link name="base_link">
    <visual><origin xyz="0 0 0.11"/><geometry><cylinder radius="0.33" length="0.22"/></geometry><material name="abb_orange"/></visual>
    <collision><origin xyz="0 0 0.11"/><geometry><cylinder radius="0.33" length="0.22"/></geometry></collision>
    <inertial><origin xyz="0 0 0.11"/><mass value="120"/><inertia ixx="3.7" iyy="3.7" izz="6.5" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="carriage_to_base" type="fixed"><parent link="carriage"/><child link="base_link"/><origin xyz="0 0 0.15"/></joint>

  <link name="link_1">
    <visual><origin xyz="0.06 0 0.36"/><geometry><box size="0.46 0.42 0.28"/></geometry><material name="abb_orange"/></visual>
    <collision><origin xyz="0.06 0 0.36"/><geometry><box size="0.46 0.42 0.28"/></geometry></collision>
    <inertial><origin xyz="0.06 0 0.36"/><mass value="120"/><inertia ixx="2.5" iyy="2.9" izz="3.9" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="joint_1" type="revolute">
    <parent link="base_link"/><child link="link_1"/><origin xyz="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.1416" upper="3.1416" effort="10000" velocity="3.0543"/>
  </joint>

  <link name="link_2">
    <visual><origin xyz="0 0 0.45"/><geometry><box size="0.2 0.26 1.06"/></geometry><material name="abb_orange"/></visual>
    <collision><origin xyz="0 0 0.45"/><geometry><box size="0.2 0.26 1.06"/></geometry></collision>
    <inertial><origin xyz="0 0 0.45"/><mass value="60"/><inertia ixx="5.9" iyy="5.8" izz="0.5" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="joint_2" type="revolute">
    <parent link="link_1"/><child link="link_2"/><origin xyz="0.175 0 0.495"/><axis xyz="0 1 0"/>
    <limit lower="-1.5708" upper="2.6180" effort="10000" velocity="3.0543"/>
  </joint>

  <link name="link_3">
    <visual><origin xyz="0.05 0 0.09"/><geometry><box size="0.36 0.26 0.3"/></geometry><material name="abb_orange"/></visual>
    <collision><origin xyz="0.05 0 0.09"/><geometry><box size="0.36 0.26 0.3"/></geometry></collision>
    <inertial><origin xyz="0.05 0 0.09"/><mass value="40"/><inertia ixx="0.5" iyy="0.7" izz="0.7" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="joint_3" type="revolute">
    <parent link="link_2"/><child link="link_3"/><origin xyz="0 0 0.9"/><axis xyz="0 1 0"/>
    <limit lower="-3.1416" upper="1.3090" effort="10000" velocity="3.0543"/>
  </joint>

  <link name="link_4">
    <visual><origin xyz="0.5 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="0.09" length="0.72"/></geometry><material name="abb_orange"/></visual>
    <collision><origin xyz="0.5 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="0.09" length="0.72"/></geometry></collision>
    <inertial><origin xyz="0.5 0 0"/><mass value="25"/><inertia ixx="0.1" iyy="1.1" izz="1.1" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="joint_4" type="revolute">
    <parent link="link_3"/><child link="link_4"/><origin xyz="0 0 0.175"/><axis xyz="1 0 0"/>
    <limit lower="-3.1416" upper="3.1416" effort="3000" velocity="4.3633"/>
  </joint>

  <link name="link_5">
    <visual><origin xyz="0.02 0 0" rpy="1.5708 0 0"/><geometry><cylinder radius="0.075" length="0.16"/></geometry><material name="abb_orange"/></visual>
    <collision><origin xyz="0.02 0 0" rpy="1.5708 0 0"/><geometry><cylinder radius="0.075" length="0.16"/></geometry></collision>
    <inertial><origin xyz="0.02 0 0"/><mass value="8"/><inertia ixx="0.05" iyy="0.05" izz="0.05" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="joint_5" type="revolute">
    <parent link="link_4"/><child link="link_5"/><origin xyz="0.96 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.1817" upper="2.0944" effort="3000" velocity="4.3633"/>
  </joint>

  <link name="link_6">
    <visual><origin xyz="0.12 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="0.05" length="0.03"/></geometry><material name="dark"/></visual>
    <collision><origin xyz="0.12 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="0.05" length="0.03"/></geometry></collision>
    <inertial><origin xyz="0.12 0 0"/><mass value="2"/><inertia ixx="0.003" iyy="0.003" izz="0.003" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="joint_6" type="revolute">
    <parent link="link_5"/><child link="link_6"/><origin xyz="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-6.2832" upper="6.2832" effort="1000" velocity="6.2832"/>
  </joint>

  <link name="tool0"><inertial><mass value="0.01"/><inertia ixx="1e-6" iyy="1e-6" izz="1e-6" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="link_6_to_tool0" type="fixed"><parent link="link_6"/><child link="tool0"/><origin xyz="0.135 0 0" rpy="0 1.5708 0"/></joint>

  <!-- the sensor kit: a plate on the flange carrying everything, looking along tool0 z -->
  <link name="kit_plate">
    <visual><origin xyz="0 0 0.01"/><geometry><box size="0.30 0.22 0.02"/></geometry><material name="kit"/></visual>
    <collision><origin xyz="0 0 0.06"/><geometry><box size="0.32 0.24 0.12"/></geometry></collision>
    <inertial><origin xyz="0 0 0.05"/><mass value="3"/><inertia ixx="0.02" iyy="0.03" izz="0.04" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="tool0_to_kit" type="fixed"><parent link="tool0"/><child link="kit_plate"/></joint>

  <!-- Kinect V2 (exploration), above the plate's centre -->
  <link name="kinect_link">
    <visual><origin xyz="0 0 0.0225"/><geometry><box size="0.25 0.066 0.045"/></geometry><material name="dark"/></visual>
    <inertial><mass value="0.3"/><inertia ixx="1e-6" iyy="1e-6" izz="1e-6" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="kit_to_kinect" type="fixed"><parent link="kit_plate"/><child link="kinect_link"/><origin xyz="0 -0.075 0.02"/></joint>
  <link name="kinect_optical"><inertial><mass value="0.01"/><inertia ixx="1e-6" iyy="1e-6" izz="1e-6" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="kinect_to_optical" type="fixed"><parent link="kinect_link"/><child link="kinect_optical"/><origin xyz="0 0 0.045" rpy="0 0 -1.5708"/></joint>

  <!-- Intel RealSense D415 (inspection, colour and depth registered to colour) -->
  <link name="d415_link">
    <visual><origin xyz="0 0 0.01"/><geometry><box size="0.099 0.023 0.020"/></geometry><material name="dark"/></visual>
    <inertial><mass value="0.3"/><inertia ixx="1e-6" iyy="1e-6" izz="1e-6" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="kit_to_d415" type="fixed"><parent link="kit_plate"/><child link="d415_link"/><origin xyz="0 0.04 0.02"/></joint>
  <link name="d415_optical"><inertial><mass value="0.01"/><inertia ixx="1e-6" iyy="1e-6" izz="1e-6" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="d415_to_optical" type="fixed"><parent link="d415_link"/><child link="d415_optical"/><origin xyz="0 0 0.02" rpy="0 0 -1.5708"/></joint>

  <!-- three laser range finders around the D415, parallel to its optical axis -->
  <link name="lrf_0"><inertial><mass value="0.01"/><inertia ixx="1e-6" iyy="1e-6" izz="1e-6" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="kit_to_lrf_0" type="fixed"><parent link="kit_plate"/><child link="lrf_0"/><origin xyz="-0.09 0.04 0.03"/></joint>
  <link name="lrf_1"><inertial><mass value="0.01"/><inertia ixx="1e-6" iyy="1e-6" izz="1e-6" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="kit_to_lrf_1" type="fixed"><parent link="kit_plate"/><child link="lrf_1"/><origin xyz="0.09 0.04 0.03"/></joint>
  <link name="lrf_2"><inertial><mass value="0.01"/><inertia ixx="1e-6" iyy="1e-6" izz="1e-6" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="kit_to_lrf_2" type="fixed"><parent link="kit_plate"/><child link="lrf_2"/><origin xyz="0 0.09 0.03"/></joint>

  <!-- laser cross-line module: points at defects for the inspector -->
  <link name="laser_cross"><inertial><mass value="0.01"/><inertia ixx="1e-6" iyy="1e-6" izz="1e-6" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="kit_to_laser_cross" type="fixed"><parent link="kit_plate"/><child link="laser_cross"/><origin xyz="0.12 -0.075 0.03"/></joint>
</robot>
