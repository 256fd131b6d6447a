<?xml version="1.0"?>
<!--
  A static air-hockey table. The link frame is the centre of the playing
  surface, z = 0 on the surface, x along the length (the robot's goal at
  x < 0, the opponent's at x > 0).

  Playing surface 1.96 m x 1.02 m inside the rims. The rims are 0.05 m thick
  and 0.03 m above the surface (twice the puck's height, so a puck sliding
  into them bounces instead of jumping over). Each short side has a goal gap
  0.25 m wide centred on y = 0, as on a tournament table; the surface ends at
  the goal line, so a puck through the gap leaves the table.
-->
<robot name="air_hockey_table">
  <material name="TableWhite">
    <color rgba="0.92 0.92 0.95 1.0"/>
  </material>
  <material name="RimBlue">
    <color rgba="0.1 0.3 0.7 1.0"/>
  </material>

  <link name="table">
    <!-- Mass 0: PyBullet treats the body as static. -->
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>

    <!-- playing surface -->
    <visual>
      <origin xyz="0 0 -0.025" rpy="0 0 0"/>
      <geometry><box size="1.96 1.02 0.05"/></geometry>
      <material name="TableWhite"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.025" rpy="0 0 0"/>
      <geometry><box size="1.96 1.02 0.05"/></geometry>
    </collision>

    <!-- long-side rims, y = +-(0.51 + 0.025), running past the corners -->
    <visual>
      <origin xyz="0 0.535 -0.01" rpy="0 0 0"/>
      <geometry><box size="2.06 0.05 0.08"/></geometry>
      <material name="RimBlue"/>
    </visual>
    <collision>
      <origin xyz="0 0.535 -0.01" rpy="0 0 0"/>
      <geometry><box size="2.06 0.05 0.08"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 -0.535 -0.01" rpy="0 0 0"/>
      <geometry><box size="2.06 0.05 0.08"/></geometry>
      <material name="RimBlue"/>
    </visual>
    <collision>
      <origin xyz="0 -0.535 -0.01" rpy="0 0 0"/>
      <geometry><box size="2.06 0.05 0.08"/></geometry>
    </collision>

    <!-- short-side rims, x = +-(0.98 + 0.025), each split by the goal gap:
         pieces span |y| from 0.125 to 0.51 -->
    <visual>
      <origin xyz="1.005 0.3175 -0.01" rpy="0 0 0"/>
      <geometry><box size="0.05 0.385 0.08"/></geometry>
      <material name="RimBlue"/>
    </visual>
    <collision>
      <origin xyz="1.005 0.3175 -0.01" rpy="0 0 0"/>
      <geometry><box size="0.05 0.385 0.08"/></geometry>
    </collision>
    <visual>
      <origin xyz="1.005 -0.3175 -0.01" rpy="0 0 0"/>
      <geometry><box size="0.05 0.385 0.08"/></geometry>
      <material name="RimBlue"/>
    </visual>
    <collision>
      <origin xyz="1.005 -0.3175 -0.01" rpy="0 0 0"/>
      <geometry><box size="0.05 0.385 0.08"/></geometry>
    </collision>
    <visual>
      <origin xyz="-1.005 0.3175 -0.01" rpy="0 0 0"/>
      <geometry><box size="0.05 0.385 0.08"/></geometry>
      <material name="RimBlue"/>
    </visual>
    <collision>
      <origin xyz="-1.005 0.3175 -0.01" rpy="0 0 0"/>
      <geometry><box size="0.05 0.385 0.08"/></geometry>
    </collision>
    <visual>
      <origin xyz="-1.005 -0.3175 -0.01" rpy="0 0 0"/>
      <geometry><box size="0.05 0.385 0.08"/></geometry>
      <material name="RimBlue"/>
    </visual>
    <collision>
      <origin xyz="-1.005 -0.3175 -0.01" rpy="0 0 0"/>
      <geometry><box size="0.05 0.385 0.08"/></geometry>
    </collision>

    <contact>
      <lateral_friction value="0.1"/>
      <restitution value="0.9"/>
    </contact>
  </link>
</robot>
