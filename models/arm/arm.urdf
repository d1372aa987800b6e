<?xml version="1.0"?>
<robot name="projservo_arm">
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.15"/>
      <mass value="8.0"/>
      <inertia ixx="0.0762" ixy="0" ixz="0" iyy="0.0762" iyz="0" izz="0.0324"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.15"/>
      <geometry><cylinder radius="0.09" length="0.3"/></geometry>
      <material name="base_link_color"><color rgba="0.3 0.3 0.35 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0.15"/>
      <geometry><cylinder radius="0.09" length="0.3"/></geometry>
    </collision>
  </link>
  <link name="link1">
    <inertial>
      <origin xyz="0 0 0.075"/>
      <mass value="6.0"/>
      <inertia ixx="0.02085" ixy="0" ixz="0" iyy="0.02085" iyz="0" izz="0.0192"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.075"/>
      <geometry><cylinder radius="0.08" length="0.15"/></geometry>
      <material name="link1_color"><color rgba="0.9 0.55 0.1 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0.075"/>
      <geometry><cylinder radius="0.08" length="0.15"/></geometry>
    </collision>
  </link>
  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 0.3"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967060" upper="2.967060"
           velocity="2.5" effort="150"/>
    <dynamics damping="0.5"/>
  </joint>
  <transmission name="joint1_tr">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="joint1"><hardwareInterface>EffortJointInterface</hardwareInterface></joint>
    <actuator name="joint1_motor"><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>
  <link name="link2">
    <inertial>
      <origin xyz="0 0 0.225"/>
      <mass value="5.0"/>
      <inertia ixx="0.088875" ixy="0" ixz="0" iyy="0.088875" iyz="0" izz="0.009"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.225"/>
      <geometry><cylinder radius="0.06" length="0.45"/></geometry>
      <material name="link2_color"><color rgba="0.9 0.55 0.1 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0.225"/>
      <geometry><cylinder radius="0.06" length="0.45"/></geometry>
    </collision>
  </link>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 0 0.15"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.094395" upper="2.094395"
           velocity="2.5" effort="150"/>
    <dynamics damping="0.5"/>
  </joint>
  <transmission name="joint2_tr">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="joint2"><hardwareInterface>EffortJointInterface</hardwareInterface></joint>
    <actuator name="joint2_motor"><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>
  <link name="link3">
    <inertial>
      <origin xyz="0 0 0.1"/>
      <mass value="2.5"/>
      <inertia ixx="0.00989583" ixy="0" ixz="0" iyy="0.00989583" iyz="0" izz="0.003125"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.1"/>
      <geometry><cylinder radius="0.05" length="0.2"/></geometry>
      <material name="link3_color"><color rgba="0.9 0.55 0.1 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0.1"/>
      <geometry><cylinder radius="0.05" length="0.2"/></geometry>
    </collision>
  </link>
  <joint name="joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0 0 0.45"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.617994" upper="2.617994"
           velocity="3.0" effort="80"/>
    <dynamics damping="0.5"/>
  </joint>
  <transmission name="joint3_tr">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="joint3"><hardwareInterface>EffortJointInterface</hardwareInterface></joint>
    <actuator name="joint3_motor"><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>
  <link name="link4">
    <inertial>
      <origin xyz="0 0 0.125"/>
      <mass value="1.5"/>
      <inertia ixx="0.00857187" ixy="0" ixz="0" iyy="0.00857187" iyz="0" izz="0.00151875"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.125"/>
      <geometry><cylinder radius="0.045" length="0.25"/></geometry>
      <material name="link4_color"><color rgba="0.9 0.55 0.1 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0.125"/>
      <geometry><cylinder radius="0.045" length="0.25"/></geometry>
    </collision>
  </link>
  <joint name="joint4" type="revolute">
    <parent link="link3"/>
    <child link="link4"/>
    <origin xyz="0 0 0.2"/>
    <axis xyz="0 0 1"/>
    <limit lower="-4.712389" upper="4.712389"
           velocity="4.0" effort="30"/>
    <dynamics damping="0.5"/>
  </joint>
  <transmission name="joint4_tr">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="joint4"><hardwareInterface>EffortJointInterface</hardwareInterface></joint>
    <actuator name="joint4_motor"><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>
  <link name="link5">
    <inertial>
      <origin xyz="0 0 0.0"/>
      <mass value="0.6"/>
      <inertia ixx="0.00036375" ixy="0" ixz="0" iyy="0.00036375" iyz="0" izz="0.0003675"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.0"/>
      <geometry><cylinder radius="0.035" length="0.06"/></geometry>
      <material name="link5_color"><color rgba="0.9 0.55 0.1 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0.0"/>
      <geometry><cylinder radius="0.035" length="0.06"/></geometry>
    </collision>
  </link>
  <joint name="joint5" type="revolute">
    <parent link="link4"/>
    <child link="link5"/>
    <origin xyz="0 0 0.25"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.094395" upper="2.094395"
           velocity="4.0" effort="30"/>
    <dynamics damping="0.5"/>
  </joint>
  <transmission name="joint5_tr">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="joint5"><hardwareInterface>EffortJointInterface</hardwareInterface></joint>
    <actuator name="joint5_motor"><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>
  <link name="link6">
    <inertial>
      <origin xyz="0 0 0.04"/>
      <mass value="0.3"/>
      <inertia ixx="0.0002275" ixy="0" ixz="0" iyy="0.0002275" iyz="0" izz="0.000135"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.04"/>
      <geometry><cylinder radius="0.03" length="0.08"/></geometry>
      <material name="link6_color"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0.04"/>
      <geometry><cylinder radius="0.03" length="0.08"/></geometry>
    </collision>
  </link>
  <joint name="joint6" type="revolute">
    <parent link="link5"/>
    <child link="link6"/>
    <origin xyz="0 0 0.0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-4.712389" upper="4.712389"
           velocity="5.0" effort="15"/>
    <dynamics damping="0.5"/>
  </joint>
  <transmission name="joint6_tr">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="joint6"><hardwareInterface>EffortJointInterface</hardwareInterface></joint>
    <actuator name="joint6_motor"><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>
  <link name="flange"/>
  <joint name="flange_joint" type="fixed">
    <parent link="link6"/>
    <child link="flange"/>
    <origin xyz="0 0 0.08"/>
  </joint>
</robot>
