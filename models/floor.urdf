<?xml version="1.0"?>
<!-- A 6 m x 6 m x 0.02 m grey floor slab; the link origin is the centre of its top
     surface (z = 0 when welded to the world at the identity). -->
<robot name="floor">
  <material name="floor_grey"><color rgba="0.6 0.6 0.6 1"/></material>
  <link name="floor">
    <inertial>
      <origin xyz="0 0 -0.01" rpy="0 0 0"/>
      <mass value="100"/>
      <inertia ixx="300.0033" iyy="300.0033" izz="600" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <collision name="floor">
      <origin xyz="0 0 -0.01" rpy="0 0 0"/>
      <geometry><box size="6 6 0.02"/></geometry>
    </collision>
    <visual name="floor">
      <origin xyz="0 0 -0.01" rpy="0 0 0"/>
      <geometry><box size="6 6 0.02"/></geometry>
      <material name="floor_grey"/>
    </visual>
  </link>
</robot>
