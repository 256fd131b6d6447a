<?xml version="1.0"?>
<!--
  An air-hockey mallet on a rod, to be attached rigidly to a robot flange.

  The root link "mallet_mount" stands for the flange it is attached to: the
  environment merges this file into the arm's URDF by re-parenting the joint
  "mallet_mount_joint" onto the arm's last link, so PyBullet simulates one
  rigid multibody and the symbolic kinematics reads the very same joints.
  The mount frame is the iiwa's lbr_iiwa_link_7 frame; the iiwa's flange face
  lies 0.045 m along its z axis.

  "mallet_tip" is the bottom centre of the striking disk: the point whose
  height the table constraints and the cost are written for.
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
    <child link="mallet"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>

  <!-- Rod from the flange face (z = 0.045) to the disk (z = 0.17), then the
       disk: radius 0.04815 m as the air-hockey challenge's mallet, 0.03 m tall
       so it covers the puck's 0.0149 m whenever its bottom is in the band. -->
  <link name="mallet">
    <inertial>
      <origin xyz="0 0 0.16" rpy="0 0 0"/>
      <mass value="0.2"/>
      <inertia ixx="5e-4" ixy="0" ixz="0" iyy="5e-4" iyz="0" izz="1.5e-4"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.1075" rpy="0 0 0"/>
      <geometry>
        <cylinder radius="0.0125" length="0.125"/>
      </geometry>
      <material name="RodGrey"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.185" rpy="0 0 0"/>
      <geometry>
        <cylinder radius="0.04815" length="0.03"/>
      </geometry>
      <material name="MalletRed"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.1075" rpy="0 0 0"/>
      <geometry>
        <cylinder radius="0.0125" length="0.125"/>
      </geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.185" rpy="0 0 0"/>
      <geometry>
        <cylinder radius="0.04815" length="0.03"/>
      </geometry>
    </collision>
    <contact>
      <lateral_friction value="0.2"/>
      <restitution value="0.8"/>
    </contact>
  </link>

  <joint name="mallet_tip_joint" type="fixed">
    <parent link="mallet"/>
    <child link="mallet_tip"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/>
  </joint>

  <!-- A marker frame: a tiny mass keeps PyBullet from giving it the default 1 kg. -->
  <link name="mallet_tip">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1e-4"/>
      <inertia ixx="1e-9" ixy="0" ixz="0" iyy="1e-9" iyz="0" izz="1e-9"/>
    </inertial>
  </link>
</robot>
