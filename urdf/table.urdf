<?xml version="1.0"?>
<!-- Table top in the robot base frame: surface at z = -0.1 m, borders at
     y = +-0.8 m. Shared by scenes, planner and simulator. -->
<robot name="table">
  <material name="wood"><color rgba="0.76 0.60 0.42 1"/></material>
  <link name="table">
    <visual>
      <origin xyz="0.8 0 -0.120" rpy="0 0 0"/>
      <geometry><box size="1.0 1.6 0.04"/></geometry>
      <material name="wood"/>
    </visual>
    <visual>
      <origin xyz="0.35 0.75 -0.47" rpy="0 0 0"/>
      <geometry><box size="0.04 0.04 0.7"/></geometry>
      <material name="wood"/>
    </visual>
    <visual>
      <origin xyz="0.35 -0.75 -0.47" rpy="0 0 0"/>
      <geometry><box size="0.04 0.04 0.7"/></geometry>
      <material name="wood"/>
    </visual>
    <visual>
      <origin xyz="1.25 0.75 -0.47" rpy="0 0 0"/>
      <geometry><box size="0.04 0.04 0.7"/></geometry>
      <material name="wood"/>
    </visual>
    <visual>
      <origin xyz="1.25 -0.75 -0.47" rpy="0 0 0"/>
      <geometry><box size="0.04 0.04 0.7"/></geometry>
      <material name="wood"/>
    </visual>
    <collision>
      <origin xyz="0.8 0 -0.120" rpy="0 0 0"/>
      <geometry><box size="1.0 1.6 0.04"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0.8 0 -0.120" rpy="0 0 0"/>
      <mass value="0"/>
      <inertia ixx="4.26933" ixy="0" ixz="0" iyy="1.66933" iyz="0" izz="5.93333"/>
    </inertial>
  </link>
</robot>
