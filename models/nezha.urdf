<?xml version="1.0"?>
<!--
  A Nezha-like wheeled biped (SUSTech Nezha, as used in the W-SLIP jumping
  paper). Only the paper's robot facts are real (total mass 12.7 kg, hip/knee
  torque limits 60 N m, wheel 10 N m, floating base 0.79 m above the ground at
  the balanced start, standing height about 0.89 m); every other number is
  chosen and documented in models/README.md.

  Frames: every link frame sits on its parent joint's axis, x forward, y left,
  z up when all joint angles are zero (legs straight down). All joints are
  pitch joints about +y: a positive hip angle swings the thigh backward, a
  positive knee angle swings the shank backward (the knee points forward), a
  positive wheel angle rolls the robot forward.

  The torso is the root link (no world joint): Drake adds a floating joint.
-->
<robot name="nezha" xmlns:drake="http://drake.mit.edu">

  <material name="torso_blue">
    <color rgba="0.20 0.35 0.65 1.0"/>
  </material>
  <material name="motor_grey">
    <color rgba="0.35 0.35 0.38 1.0"/>
  </material>
  <material name="thigh_silver">
    <color rgba="0.75 0.75 0.78 1.0"/>
  </material>
  <material name="shank_orange">
    <color rgba="0.95 0.55 0.15 1.0"/>
  </material>
  <material name="tire_black">
    <color rgba="0.08 0.08 0.08 1.0"/>
  </material>
  <material name="hub_white">
    <color rgba="0.90 0.90 0.90 1.0"/>
  </material>

  <!-- ================================================================ -->
  <!-- Torso (floating base). Origin: midpoint of the two hip axes.      -->
  <!-- ================================================================ -->
  <link name="torso">
    <inertial>
      <!-- Battery and electronics sit high: CoM 5 cm above the hip axes. -->
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <mass value="7.9"/>
      <!-- Solid box 0.20 x 0.24 x 0.16 m. -->
      <inertia ixx="0.054773" ixy="0" ixz="0" iyy="0.043187" iyz="0" izz="0.064253"/>
    </inertial>
    <visual name="torso_box">
      <origin xyz="0 0 0.02" rpy="0 0 0"/>
      <geometry>
        <box size="0.20 0.24 0.16"/>
      </geometry>
      <material name="torso_blue"/>
    </visual>
    <visual name="left_hip_motor">
      <origin xyz="0 0.13 0" rpy="1.5707963 0 0"/>
      <geometry>
        <cylinder radius="0.049" length="0.02"/>
      </geometry>
      <material name="motor_grey"/>
    </visual>
    <visual name="right_hip_motor">
      <origin xyz="0 -0.13 0" rpy="1.5707963 0 0"/>
      <geometry>
        <cylinder radius="0.049" length="0.02"/>
      </geometry>
      <material name="motor_grey"/>
    </visual>
    <collision name="torso_collision">
      <origin xyz="0 0 0.02" rpy="0 0 0"/>
      <geometry>
        <box size="0.20 0.24 0.16"/>
      </geometry>
      <drake:proximity_properties>
        <drake:mu_dynamic value="1.0"/>
        <drake:mu_static value="1.0"/>
      </drake:proximity_properties>
    </collision>
  </link>

  <!-- ================================================================ -->
  <!-- Left leg (+y).                                                    -->
  <!-- ================================================================ -->
  <link name="left_thigh">
    <inertial>
      <!-- Rod (0.6 kg) plus hip bearing housing (0.2 kg): CoM 0.18 m below the hip. -->
      <origin xyz="0 0 -0.18" rpy="0 0 0"/>
      <mass value="0.8"/>
      <inertia ixx="0.013707" ixy="0" ixz="0" iyy="0.013805" iyz="0" izz="0.000312"/>
    </inertial>
    <visual name="left_thigh_bar">
      <origin xyz="0 0 -0.22" rpy="0 0 0"/>
      <geometry>
        <box size="0.05 0.04 0.44"/>
      </geometry>
      <material name="thigh_silver"/>
    </visual>
    <collision name="left_thigh_collision">
      <origin xyz="0 0 -0.22" rpy="0 0 0"/>
      <geometry>
        <drake:capsule radius="0.03" length="0.38"/>
      </geometry>
      <drake:proximity_properties>
        <drake:mu_dynamic value="1.0"/>
        <drake:mu_static value="1.0"/>
      </drake:proximity_properties>
    </collision>
  </link>

  <link name="left_shank">
    <inertial>
      <!-- Rod (0.25 kg) plus the wheel motor's stator at the axle (0.35 kg). -->
      <origin xyz="0 0 -0.348" rpy="0 0 0"/>
      <mass value="0.6"/>
      <inertia ixx="0.011355" ixy="0" ixz="0" iyy="0.011563" iyz="0" izz="0.000297"/>
    </inertial>
    <visual name="left_shank_bar">
      <origin xyz="0 0 -0.22" rpy="0 0 0"/>
      <geometry>
        <box size="0.04 0.03 0.44"/>
      </geometry>
      <material name="shank_orange"/>
    </visual>
    <visual name="left_knee_cap">
      <origin xyz="0 0 0" rpy="1.5707963 0 0"/>
      <geometry>
        <cylinder radius="0.03" length="0.035"/>
      </geometry>
      <material name="motor_grey"/>
    </visual>
    <collision name="left_shank_collision">
      <!-- Knee to 0.10 m above the axle, so it clears the ground in stance. -->
      <origin xyz="0 0 -0.17" rpy="0 0 0"/>
      <geometry>
        <drake:capsule radius="0.025" length="0.29"/>
      </geometry>
      <drake:proximity_properties>
        <drake:mu_dynamic value="1.0"/>
        <drake:mu_static value="1.0"/>
      </drake:proximity_properties>
    </collision>
  </link>

  <link name="left_wheel">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <!-- Solid cylinder r = 0.08 m, width 0.04 m, axis y. -->
      <inertia ixx="0.001733" ixy="0" ixz="0" iyy="0.0032" iyz="0" izz="0.001733"/>
    </inertial>
    <visual name="left_tire">
      <origin xyz="0 0 0" rpy="1.5707963 0 0"/>
      <geometry>
        <cylinder radius="0.08" length="0.04"/>
      </geometry>
      <material name="tire_black"/>
    </visual>
    <visual name="left_hub">
      <origin xyz="0 0.021 0" rpy="1.5707963 0 0"/>
      <geometry>
        <cylinder radius="0.035" length="0.004"/>
      </geometry>
      <material name="hub_white"/>
    </visual>
    <visual name="left_spoke">
      <!-- A spoke makes the wheel's rotation visible. -->
      <origin xyz="0 0.023 0.035" rpy="0 0 0"/>
      <geometry>
        <box size="0.012 0.004 0.07"/>
      </geometry>
      <material name="hub_white"/>
    </visual>
    <collision name="left_wheel_collision">
      <!-- A sphere, not a cylinder: a point-contact cylinder rides on its rim edge. -->
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry>
        <sphere radius="0.08"/>
      </geometry>
      <drake:proximity_properties>
        <drake:mu_dynamic value="1.0"/>
        <drake:mu_static value="1.0"/>
      </drake:proximity_properties>
    </collision>
  </link>

  <joint name="left_hip" type="revolute">
    <parent link="torso"/>
    <child link="left_thigh"/>
    <origin xyz="0 0.14 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="1.5" effort="60" velocity="25"/>
  </joint>

  <joint name="left_knee" type="revolute">
    <parent link="left_thigh"/>
    <child link="left_shank"/>
    <origin xyz="0 0.025 -0.44" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.0" upper="2.32" effort="60" velocity="25"/>
  </joint>

  <joint name="left_wheel" type="continuous">
    <parent link="left_shank"/>
    <child link="left_wheel"/>
    <origin xyz="0 0.035 -0.44" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit effort="10" velocity="60"/>
  </joint>

  <!-- ================================================================ -->
  <!-- Right leg (-y): the mirror image of the left leg.                 -->
  <!-- ================================================================ -->
  <link name="right_thigh">
    <inertial>
      <origin xyz="0 0 -0.18" rpy="0 0 0"/>
      <mass value="0.8"/>
      <inertia ixx="0.013707" ixy="0" ixz="0" iyy="0.013805" iyz="0" izz="0.000312"/>
    </inertial>
    <visual name="right_thigh_bar">
      <origin xyz="0 0 -0.22" rpy="0 0 0"/>
      <geometry>
        <box size="0.05 0.04 0.44"/>
      </geometry>
      <material name="thigh_silver"/>
    </visual>
    <collision name="right_thigh_collision">
      <origin xyz="0 0 -0.22" rpy="0 0 0"/>
      <geometry>
        <drake:capsule radius="0.03" length="0.38"/>
      </geometry>
      <drake:proximity_properties>
        <drake:mu_dynamic value="1.0"/>
        <drake:mu_static value="1.0"/>
      </drake:proximity_properties>
    </collision>
  </link>

  <link name="right_shank">
    <inertial>
      <origin xyz="0 0 -0.348" rpy="0 0 0"/>
      <mass value="0.6"/>
      <inertia ixx="0.011355" ixy="0" ixz="0" iyy="0.011563" iyz="0" izz="0.000297"/>
    </inertial>
    <visual name="right_shank_bar">
      <origin xyz="0 0 -0.22" rpy="0 0 0"/>
      <geometry>
        <box size="0.04 0.03 0.44"/>
      </geometry>
      <material name="shank_orange"/>
    </visual>
    <visual name="right_knee_cap">
      <origin xyz="0 0 0" rpy="1.5707963 0 0"/>
      <geometry>
        <cylinder radius="0.03" length="0.035"/>
      </geometry>
      <material name="motor_grey"/>
    </visual>
    <collision name="right_shank_collision">
      <origin xyz="0 0 -0.17" rpy="0 0 0"/>
      <geometry>
        <drake:capsule radius="0.025" length="0.29"/>
      </geometry>
      <drake:proximity_properties>
        <drake:mu_dynamic value="1.0"/>
        <drake:mu_static value="1.0"/>
      </drake:proximity_properties>
    </collision>
  </link>

  <link name="right_wheel">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.001733" ixy="0" ixz="0" iyy="0.0032" iyz="0" izz="0.001733"/>
    </inertial>
    <visual name="right_tire">
      <origin xyz="0 0 0" rpy="1.5707963 0 0"/>
      <geometry>
        <cylinder radius="0.08" length="0.04"/>
      </geometry>
      <material name="tire_black"/>
    </visual>
    <visual name="right_hub">
      <origin xyz="0 -0.021 0" rpy="1.5707963 0 0"/>
      <geometry>
        <cylinder radius="0.035" length="0.004"/>
      </geometry>
      <material name="hub_white"/>
    </visual>
    <visual name="right_spoke">
      <origin xyz="0 -0.023 0.035" rpy="0 0 0"/>
      <geometry>
        <box size="0.012 0.004 0.07"/>
      </geometry>
      <material name="hub_white"/>
    </visual>
    <collision name="right_wheel_collision">
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry>
        <sphere radius="0.08"/>
      </geometry>
      <drake:proximity_properties>
        <drake:mu_dynamic value="1.0"/>
        <drake:mu_static value="1.0"/>
      </drake:proximity_properties>
    </collision>
  </link>

  <joint name="right_hip" type="revolute">
    <parent link="torso"/>
    <child link="right_thigh"/>
    <origin xyz="0 -0.14 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="1.5" effort="60" velocity="25"/>
  </joint>

  <joint name="right_knee" type="revolute">
    <parent link="right_thigh"/>
    <child link="right_shank"/>
    <origin xyz="0 -0.025 -0.44" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.0" upper="2.32" effort="60" velocity="25"/>
  </joint>

  <joint name="right_wheel" type="continuous">
    <parent link="right_shank"/>
    <child link="right_wheel"/>
    <origin xyz="0 -0.035 -0.44" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit effort="10" velocity="60"/>
  </joint>

  <!-- ================================================================ -->
  <!-- Actuators, in the order of the station's actuation input port.    -->
  <!-- Drake names each actuator after <actuator name> and takes its     -->
  <!-- effort limit from the joint's <limit effort>.                     -->
  <!-- ================================================================ -->
  <transmission name="left_hip_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="left_hip">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="left_hip">
      <mechanicalReduction>1</mechanicalReduction>
    </actuator>
  </transmission>
  <transmission name="left_knee_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="left_knee">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="left_knee">
      <mechanicalReduction>1</mechanicalReduction>
    </actuator>
  </transmission>
  <transmission name="left_wheel_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="left_wheel">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="left_wheel">
      <mechanicalReduction>1</mechanicalReduction>
    </actuator>
  </transmission>
  <transmission name="right_hip_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="right_hip">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="right_hip">
      <mechanicalReduction>1</mechanicalReduction>
    </actuator>
  </transmission>
  <transmission name="right_knee_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="right_knee">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="right_knee">
      <mechanicalReduction>1</mechanicalReduction>
    </actuator>
  </transmission>
  <transmission name="right_wheel_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="right_wheel">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="right_wheel">
      <mechanicalReduction>1</mechanicalReduction>
    </actuator>
  </transmission>

  <!-- No self-collision: the legs stay in their own planes and the adjacent
       links overlap at the joints by design. Robot-vs-terrain contact only. -->
  <drake:collision_filter_group name="nezha_self">
    <drake:member link="torso"/>
    <drake:member link="left_thigh"/>
    <drake:member link="left_shank"/>
    <drake:member link="left_wheel"/>
    <drake:member link="right_thigh"/>
    <drake:member link="right_shank"/>
    <drake:member link="right_wheel"/>
    <drake:ignored_collision_filter_group name="nezha_self"/>
  </drake:collision_filter_group>
</robot>
