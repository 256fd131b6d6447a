<?xml version="1.0"?>
<!--
  An air-hockey mallet on an angled rod, to be attached rigidly to a robot
  flange.

  The root link "mallet_mount" stands for the flange: the environment merges
  this file into the arm's URDF by re-parenting "mallet_mount_joint" onto the
  arm's last link, so PyBullet simulates one rigid multibody and the symbolic
  kinematics reads the very same joints. The mount frame is the iiwa's
  lbr_iiwa_link_7 frame, whose flange face lies 0.045 m along z.

  The striking disk is tilted 30 degrees about the rod, so with the disk flat
  on the table the rod leans 30 degrees. Leaning forward it moves the wrist
  back and up, which extends the iiwa's reach along the table by about 0.2 m
  (the air-hockey challenge's striker leans for the same reason).

  "mallet_tip" is the bottom centre of the disk, its z axis pointing out of
  the bottom face: the point whose height the table constraints and the cost
  are written for.
-->
<robot name="mallet">
  <material name="MalletRed">
    <color rgba="0.8 0.1 0.1 1.0"/>
  </material>
  <material name="RodGrey">
    <color rgba="0.6 0.6 0.6 1.0"/>
  </material>

  <link name="mallet_mount"/>

  <joint name="mallet_mount_joint" type="fixed">
    <parent link="mallet_mount"/>
    <child link="mallet_rod"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>

  <!-- from the flange face (z = 0.045) to the disk (z = 0.27) -->
  <link name="mallet_rod">
    <inertial>
      <origin xyz="0 0 0.1575" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="4.3e-4" ixy="0" ixz="0" iyy="4.3e-4" iyz="0" izz="8e-6"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.1575" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0125" length="0.225"/></geometry>
      <material name="RodGrey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.1575" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0125" length="0.225"/></geometry>
    </collision>
  </link>

  <joint name="mallet_disk_joint" type="fixed">
    <parent link="mallet_rod"/>
    <child link="mallet_disk"/>
    <origin xyz="0 0 0.27" rpy="0 0.5235987755982988 0"/>
  </joint>

  <!-- radius 0.04815 m as the air-hockey challenge's mallet; 0.03 m tall, so
       it covers the puck's 0.0149 m whenever its bottom is in the band -->
  <link name="mallet_disk">
    <inertial>
      <origin xyz="0 0 0.015" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="6.5e-5" ixy="0" ixz="0" iyy="6.5e-5" iyz="0" izz="1.16e-4"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.015" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04815" length="0.03"/></geometry>
      <material name="MalletRed"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.015" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04815" length="0.03"/></geometry>
    </collision>
    <contact>
      <lateral_friction value="0.2"/>
      <restitution value="0.8"/>
    </contact>
  </link>

  <joint name="mallet_tip_joint" type="fixed">
    <parent link="mallet_disk"/>
    <child link="mallet_tip"/>
    <origin xyz="0 0 0.03" rpy="0 0 0"/>
  </joint>

  <!-- a marker frame; the tiny mass keeps PyBullet from giving it its default 1 kg -->
  <link name="mallet_tip">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1e-4"/>
      <inertia ixx="1e-9" ixy="0" ixz="0" iyy="1e-9" iyz="0" izz="1e-9"/>
    </inertial>
  </link>
</robot>
