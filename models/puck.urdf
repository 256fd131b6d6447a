<?xml version="1.0"?>
<!--
  An air-hockey puck: radius 0.03165 m and height 0.0149 m as in the air-hockey
  challenge and the ROSCOM paper, 15 g of plastic. The link frame is the
  centre of the cylinder, so a reset at z = table + 0.00745 sets it flat on
  the surface. Low friction stands in for the air cushion; linear damping is
  set by the environment.
-->
<robot name="puck">
  <material name="PuckBlack">
    <color rgba="0.1 0.1 0.1 1.0"/>
  </material>
  <link name="puck">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.015"/>
      <!-- solid cylinder: ixx = m(3r^2 + h^2)/12, izz = m r^2 / 2 -->
      <inertia ixx="4.03e-6" ixy="0" ixz="0" iyy="4.03e-6" iyz="0" izz="7.51e-6"/>
    </inertial>
    <visual>
      <geometry>
        <cylinder radius="0.03165" length="0.0149"/>
      </geometry>
      <material name="PuckBlack"/>
    </visual>
    <collision>
      <geometry>
        <cylinder radius="0.03165" length="0.0149"/>
      </geometry>
    </collision>
    <contact>
      <lateral_friction value="0.1"/>
      <rolling_friction value="0"/>
      <spinning_friction value="0"/>
      <restitution value="0.9"/>
    </contact>
  </link>
</robot>
