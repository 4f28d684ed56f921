<?xml version="1.0"?>
<!--
  A parallel gripper sized like the Robotiq 2F-85, from primitive boxes and a
  cylinder. gripper_base's origin is the mounting face (weld it to ur3::tool0),
  its z axis the approach direction. Total mass 0.9 kg (body 0.8, fingers 0.05
  each); fingertips at z = 0.1628 m; frame `tcp` at the fingertip centre,
  z = 0.1628 m, axes parallel to gripper_base.

  Fingers slide along y. Each finger joint is the travel from fully open
  towards the centre, 0 .. 0.0425 m: pads at y = +-(0.0425 - q), so the opening
  is 0.085 - q_left - q_right (0.085 m open, 0 closed); 0.15 m/s, 100 N, one
  actuator a finger (transmissions).
-->
<robot name="gripper_2f85" xmlns:drake="http://drake.mit.edu">
  <material name="gripper_black"><color rgba="0.15 0.15 0.15 1"/></material>
  <material name="gripper_grey"><color rgba="0.55 0.55 0.58 1"/></material>
  <link name="gripper_base">
    <inertial>
      <origin xyz="0 0 0.058" rpy="0 0 0"/>
      <mass value="0.8"/>
      <inertia ixx="1.695000e-03" iyy="1.016667e-03" izz="1.241667e-03" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <collision name="coupling">
      <origin xyz="0 0 0.007" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0375" length="0.014"/></geometry>
    </collision>
    <visual name="coupling">
      <origin xyz="0 0 0.007" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0375" length="0.014"/></geometry>
      <material name="gripper_grey"/>
    </visual>
    <collision name="body">
      <origin xyz="0 0 0.0595" rpy="0 0 0"/>
      <geometry><box size="0.065 0.12 0.091"/></geometry>
    </collision>
    <visual name="body">
      <origin xyz="0 0 0.0595" rpy="0 0 0"/>
      <geometry><box size="0.065 0.12 0.091"/></geometry>
      <material name="gripper_black"/>
    </visual>
  </link>
  <!-- Frame at the pad face, level with the bottom of the body. -->
  <link name="left_finger">
    <inertial>
      <origin xyz="0 0.006 0.028900000000000002" rpy="0 0 0"/>
      <mass value="0.05"/>
      <inertia ixx="1.452017e-05" iyy="1.593683e-05" izz="2.616667e-06" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <collision name="left_finger">
      <origin xyz="0 0.006 0.028900000000000002" rpy="0 0 0"/>
      <geometry><box size="0.022 0.012 0.057800000000000004"/></geometry>
    </collision>
    <visual name="left_finger">
      <origin xyz="0 0.006 0.028900000000000002" rpy="0 0 0"/>
      <geometry><box size="0.022 0.012 0.057800000000000004"/></geometry>
      <material name="gripper_grey"/>
    </visual>
  </link>
  <joint name="left_finger_joint" type="prismatic">
    <parent link="gripper_base"/>
    <child link="left_finger"/>
    <origin xyz="0 0.0425 0.105" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0" upper="0.0425" velocity="0.15" effort="100"/>
  </joint>
  <transmission name="left_finger_trans">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="left_finger_joint">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="left_finger_motor">
      <mechanicalReduction>1</mechanicalReduction>
    </actuator>
  </transmission>
  <!-- Frame at the pad face, level with the bottom of the body. -->
  <link name="right_finger">
    <inertial>
      <origin xyz="0 -0.006 0.028900000000000002" rpy="0 0 0"/>
      <mass value="0.05"/>
      <inertia ixx="1.452017e-05" iyy="1.593683e-05" izz="2.616667e-06" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <collision name="right_finger">
      <origin xyz="0 -0.006 0.028900000000000002" rpy="0 0 0"/>
      <geometry><box size="0.022 0.012 0.057800000000000004"/></geometry>
    </collision>
    <visual name="right_finger">
      <origin xyz="0 -0.006 0.028900000000000002" rpy="0 0 0"/>
      <geometry><box size="0.022 0.012 0.057800000000000004"/></geometry>
      <material name="gripper_grey"/>
    </visual>
  </link>
  <joint name="right_finger_joint" type="prismatic">
    <parent link="gripper_base"/>
    <child link="right_finger"/>
    <origin xyz="0 -0.0425 0.105" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="0.0425" velocity="0.15" effort="100"/>
  </joint>
  <transmission name="right_finger_trans">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="right_finger_joint">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="right_finger_motor">
      <mechanicalReduction>1</mechanicalReduction>
    </actuator>
  </transmission>
  <link name="tcp"/>
  <joint name="gripper_base-tcp_fixed_joint" type="fixed">
    <parent link="gripper_base"/>
    <child link="tcp"/>
    <origin xyz="0 0 0.1628" rpy="0 0 0"/>
  </joint>
</robot>
