<?xml version="1.0"?>
<!-- A work table: top 1.2 m (x) x 0.8 m (y) x 0.04 m, top surface 0.75 m above the
     link origin, which is the floor point under the centre of the top; four legs
     0.05 m square, inset 0.05 m. -->
<robot name="table">
  <material name="table_top"><color rgba="0.72 0.6 0.45 1"/></material>
  <material name="table_leg"><color rgba="0.3 0.3 0.32 1"/></material>
  <link name="table_link">
    <inertial>
      <origin xyz="0 0 0.73" rpy="0 0 0"/>
      <mass value="28"/>
      <inertia ixx="1.49707" iyy="3.36373" izz="4.85333" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <collision name="top">
      <origin xyz="0 0 0.73" rpy="0 0 0"/>
      <geometry><box size="1.2 0.8 0.04"/></geometry>
    </collision>
    <visual name="top">
      <origin xyz="0 0 0.73" rpy="0 0 0"/>
      <geometry><box size="1.2 0.8 0.04"/></geometry>
      <material name="table_top"/>
    </visual>
    <collision name="leg_0">
      <origin xyz="0.55 0.35 0.355" rpy="0 0 0"/>
      <geometry><box size="0.05 0.05 0.71"/></geometry>
    </collision>
    <visual name="leg_0">
      <origin xyz="0.55 0.35 0.355" rpy="0 0 0"/>
      <geometry><box size="0.05 0.05 0.71"/></geometry>
      <material name="table_leg"/>
    </visual>
    <collision name="leg_1">
      <origin xyz="0.55 -0.35 0.355" rpy="0 0 0"/>
      <geometry><box size="0.05 0.05 0.71"/></geometry>
    </collision>
    <visual name="leg_1">
      <origin xyz="0.55 -0.35 0.355" rpy="0 0 0"/>
      <geometry><box size="0.05 0.05 0.71"/></geometry>
      <material name="table_leg"/>
    </visual>
    <collision name="leg_2">
      <origin xyz="-0.55 0.35 0.355" rpy="0 0 0"/>
      <geometry><box size="0.05 0.05 0.71"/></geometry>
    </collision>
    <visual name="leg_2">
      <origin xyz="-0.55 0.35 0.355" rpy="0 0 0"/>
      <geometry><box size="0.05 0.05 0.71"/></geometry>
      <material name="table_leg"/>
    </visual>
    <collision name="leg_3">
      <origin xyz="-0.55 -0.35 0.355" rpy="0 0 0"/>
      <geometry><box size="0.05 0.05 0.71"/></geometry>
    </collision>
    <visual name="leg_3">
      <origin xyz="-0.55 -0.35 0.355" rpy="0 0 0"/>
      <geometry><box size="0.05 0.05 0.71"/></geometry>
      <material name="table_leg"/>
    </visual>
  </link>
</robot>
