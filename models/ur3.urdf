<?xml version="1.0"?>
<!--
  Universal Robots UR3 (CB3), built from the standard DH table (see
  shared/reference/facts.md) with primitive collision and visual shapes.

  Frames: joint i's fixed origin, expressed in link i-1, is
  Tz(d_{i-1}) Tx(a_{i-1}) Rx(alpha_{i-1}), i.e. xyz = (a, 0, d), rpy = (alpha, 0, 0),
  and every joint turns about its own z axis. Joint angles are the DH thetas with
  zero offsets, so the forward kinematics of base_link -> tool0 equal the DH
  forward kinematics exactly:
    d1 = 0.1519, a2 = -0.24365, a3 = -0.21325, d4 = 0.11235, d5 = 0.08535,
    d6 = 0.0819 m; alpha1 = pi/2, alpha4 = pi/2, alpha5 = -pi/2.
  base_link's origin is the bottom of the base (the mounting face) and the
  base's z axis points up. Link i's frame is DH frame i-1 turned by theta_i, so
  the upper arm and forearm lie along the links' -x axes and the lateral
  offsets (shoulder 0.12, forearm 0.035, wrist 1 0.11235 m) along their z axes.

  Masses 2.0, 3.42, 1.26, 0.8, 0.8, 0.35 kg (shoulder .. wrist 3; base 2.0 kg);
  centres of mass from Universal Robots' published DH dynamics, moved into these
  link frames; inertias are solid cylinders about the link's main axis.
  Limits: +-2 pi rad; pi rad/s (shoulder pan, shoulder lift, elbow),
  2 pi rad/s (wrists); effort 56, 56, 28, 12, 12, 12 N m (one actuator a joint,
  made from the transmissions). Geometry: cylinders and capsules only.
-->
<robot name="ur3" xmlns:drake="http://drake.mit.edu">
  <material name="ur_grey"><color rgba="0.82 0.82 0.84 1"/></material>
  <material name="ur_blue"><color rgba="0.35 0.55 0.75 1"/></material>
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.043" rpy="0 0 0"/>
      <mass value="2"/>
      <inertia ixx="3.280667e-03" iyy="3.280667e-03" izz="4.096000e-03" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <collision name="base">
      <origin xyz="0 0 0.043" rpy="0 0 0"/>
      <geometry><cylinder radius="0.064" length="0.086"/></geometry>
    </collision>
    <visual name="base">
      <origin xyz="0 0 0.043" rpy="0 0 0"/>
      <geometry><cylinder radius="0.064" length="0.086"/></geometry>
      <material name="ur_blue"/>
    </visual>
  </link>
  <link name="shoulder_link">
    <inertial>
      <origin xyz="0 0 0.1319" rpy="0 0 0"/>
      <mass value="2"/>
      <inertia ixx="3.492667e-03" iyy="3.492667e-03" izz="2.500000e-03" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <collision name="shoulder_pan_housing">
      <origin xyz="0 0 0.144" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.116"/></geometry>
    </collision>
    <visual name="shoulder_pan_housing">
      <origin xyz="0 0 0.144" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.116"/></geometry>
      <material name="ur_grey"/>
    </visual>
  </link>
  <link name="upper_arm_link">
    <inertial>
      <origin xyz="-0.11365 0 0.1157" rpy="0 0 0"/>
      <mass value="3.42"/>
      <inertia ixx="2.736000e-03" iyy="1.828712e-02" izz="1.828712e-02" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <collision name="shoulder_lift_housing">
      <origin xyz="0 0 0.11" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.12"/></geometry>
    </collision>
    <visual name="shoulder_lift_housing">
      <origin xyz="0 0 0.11" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.12"/></geometry>
      <material name="ur_blue"/>
    </visual>
    <collision name="upper_arm_tube">
      <origin xyz="-0.121825 0 0.12" rpy="0 1.5707963267948966 0"/>
      <geometry><capsule radius="0.04" length="0.24365"/></geometry>
    </collision>
    <visual name="upper_arm_tube">
      <origin xyz="-0.121825 0 0.12" rpy="0 1.5707963267948966 0"/>
      <geometry><capsule radius="0.04" length="0.24365"/></geometry>
      <material name="ur_grey"/>
    </visual>
  </link>
  <link name="forearm_link">
    <inertial>
      <origin xyz="-0.16325 0 0.0238" rpy="0 0 0"/>
      <mass value="1.26"/>
      <inertia ixx="7.717500e-04" iyy="5.160809e-03" izz="5.160809e-03" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <collision name="elbow_housing">
      <origin xyz="0 0 0.09" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.14"/></geometry>
    </collision>
    <visual name="elbow_housing">
      <origin xyz="0 0 0.09" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.14"/></geometry>
      <material name="ur_blue"/>
    </visual>
    <collision name="forearm_tube">
      <origin xyz="-0.106625 0 0.035" rpy="0 1.5707963267948966 0"/>
      <geometry><capsule radius="0.035" length="0.21325"/></geometry>
    </collision>
    <visual name="forearm_tube">
      <origin xyz="-0.106625 0 0.035" rpy="0 1.5707963267948966 0"/>
      <geometry><capsule radius="0.035" length="0.21325"/></geometry>
      <material name="ur_grey"/>
    </visual>
  </link>
  <link name="wrist_1_link">
    <inertial>
      <origin xyz="0 -0.01 0.11235" rpy="0 0 0"/>
      <mass value="0.8"/>
      <inertia ixx="1.280000e-03" iyy="1.280000e-03" izz="6.400000e-04" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <collision name="wrist_1_housing">
      <origin xyz="0 0 0.08" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.12"/></geometry>
    </collision>
    <visual name="wrist_1_housing">
      <origin xyz="0 0 0.08" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.12"/></geometry>
      <material name="ur_blue"/>
    </visual>
  </link>
  <link name="wrist_2_link">
    <inertial>
      <origin xyz="0 0.01 0.08535" rpy="0 0 0"/>
      <mass value="0.8"/>
      <inertia ixx="1.361667e-03" iyy="1.361667e-03" izz="6.400000e-04" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <collision name="wrist_2_housing">
      <origin xyz="0 0 0.0625" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.125"/></geometry>
    </collision>
    <visual name="wrist_2_housing">
      <origin xyz="0 0 0.0625" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.125"/></geometry>
      <material name="ur_blue"/>
    </visual>
  </link>
  <link name="wrist_3_link">
    <inertial>
      <origin xyz="0 0 0.0619" rpy="0 0 0"/>
      <mass value="0.35"/>
      <inertia ixx="1.872022e-04" iyy="1.872022e-04" izz="2.460938e-04" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <collision name="wrist_3_housing">
      <origin xyz="0 0 0.05845" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0375" length="0.0469"/></geometry>
    </collision>
    <visual name="wrist_3_housing">
      <origin xyz="0 0 0.05845" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0375" length="0.0469"/></geometry>
      <material name="ur_grey"/>
    </visual>
  </link>
  <!-- The flange: Tz(d6) after wrist_3_link; tool z axis out of the flange. -->
  <link name="tool0"/>
  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="3.141592653589793" effort="56"/>
  </joint>
  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="shoulder_link"/>
    <child link="upper_arm_link"/>
    <origin xyz="0 0 0.1519" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="3.141592653589793" effort="56"/>
  </joint>
  <joint name="elbow_joint" type="revolute">
    <parent link="upper_arm_link"/>
    <child link="forearm_link"/>
    <origin xyz="-0.24365 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="3.141592653589793" effort="28"/>
  </joint>
  <joint name="wrist_1_joint" type="revolute">
    <parent link="forearm_link"/>
    <child link="wrist_1_link"/>
    <origin xyz="-0.21325 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="6.283185307179586" effort="12"/>
  </joint>
  <joint name="wrist_2_joint" type="revolute">
    <parent link="wrist_1_link"/>
    <child link="wrist_2_link"/>
    <origin xyz="0 0 0.11235" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="6.283185307179586" effort="12"/>
  </joint>
  <joint name="wrist_3_joint" type="revolute">
    <parent link="wrist_2_link"/>
    <child link="wrist_3_link"/>
    <origin xyz="0 0 0.08535" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="6.283185307179586" effort="12"/>
  </joint>
  <joint name="wrist_3_link-tool0_fixed_joint" type="fixed">
    <parent link="wrist_3_link"/>
    <child link="tool0"/>
    <origin xyz="0 0 0.0819" rpy="0 0 0"/>
  </joint>
  <transmission name="shoulder_pan_trans">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="shoulder_pan_joint">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="shoulder_pan_motor">
      <mechanicalReduction>1</mechanicalReduction>
    </actuator>
  </transmission>
  <transmission name="shoulder_lift_trans">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="shoulder_lift_joint">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="shoulder_lift_motor">
      <mechanicalReduction>1</mechanicalReduction>
    </actuator>
  </transmission>
  <transmission name="elbow_trans">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="elbow_joint">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="elbow_motor">
      <mechanicalReduction>1</mechanicalReduction>
    </actuator>
  </transmission>
  <transmission name="wrist_1_trans">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="wrist_1_joint">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="wrist_1_motor">
      <mechanicalReduction>1</mechanicalReduction>
    </actuator>
  </transmission>
  <transmission name="wrist_2_trans">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="wrist_2_joint">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="wrist_2_motor">
      <mechanicalReduction>1</mechanicalReduction>
    </actuator>
  </transmission>
  <transmission name="wrist_3_trans">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="wrist_3_joint">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="wrist_3_motor">
      <mechanicalReduction>1</mechanicalReduction>
    </actuator>
  </transmission>
</robot>
