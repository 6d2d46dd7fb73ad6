<?xml version="1.0"?>
<!-- KUKA LBR iiwa 7 R800, written by tools/make_iiwa7_urdf.py from published figures. -->
<robot name="iiwa7">
  <material name="kuka_orange"><color rgba="1.0 0.45 0.0 1.0"/></material>
  <link name="iiwa_link_0">
    <inertial><origin xyz="0 0 0.078750" rpy="0 0 0"/><mass value="5.0"/><inertia ixx="0.020461" ixy="0" ixz="0" iyy="0.020461" iyz="0" izz="0.020250"/></inertial>
    <visual><origin xyz="0 0 0.078750"/><geometry><cylinder radius="0.09" length="0.1575"/></geometry><material name="kuka_orange"/></visual>
    <collision><origin xyz="0 0 0.078750"/><geometry><cylinder radius="0.09" length="0.1575"/></geometry></collision>
  </link>
  <joint name="iiwa_joint_1" type="revolute">
    <parent link="iiwa_link_0"/><child link="iiwa_link_1"/>
    <origin xyz="0 0 0.1575" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.9670597284" upper="2.9670597284" effort="176" velocity="1.7104226670"/>
  </joint>
  <link name="iiwa_link_1">
    <inertial><origin xyz="0 0 0.091250" rpy="0 0 0"/><mass value="3.4"/><inertia ixx="0.013602" ixy="0" ixz="0" iyy="0.013602" iyz="0" izz="0.008330"/></inertial>
    <visual><origin xyz="0 0 0.091250"/><geometry><cylinder radius="0.07" length="0.1825"/></geometry><material name="kuka_orange"/></visual>
    <collision><origin xyz="0 0 0.091250"/><geometry><cylinder radius="0.07" length="0.1825"/></geometry></collision>
  </link>
  <joint name="iiwa_joint_2" type="revolute">
    <parent link="iiwa_link_1"/><child link="iiwa_link_2"/>
    <origin xyz="0 0 0.1825" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.0943951024" upper="2.0943951024" effort="176" velocity="1.7104226670"/>
  </joint>
  <link name="iiwa_link_2">
    <inertial><origin xyz="0 0 0.100000" rpy="0 0 0"/><mass value="3.4"/><inertia ixx="0.015498" ixy="0" ixz="0" iyy="0.015498" iyz="0" izz="0.008330"/></inertial>
    <visual><origin xyz="0 0 0.100000"/><geometry><cylinder radius="0.07" length="0.2"/></geometry><material name="kuka_orange"/></visual>
    <collision><origin xyz="0 0 0.100000"/><geometry><cylinder radius="0.07" length="0.2"/></geometry></collision>
  </link>
  <joint name="iiwa_joint_3" type="revolute">
    <parent link="iiwa_link_2"/><child link="iiwa_link_3"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.9670597284" upper="2.9670597284" effort="110" velocity="1.7453292520"/>
  </joint>
  <link name="iiwa_link_3">
    <inertial><origin xyz="0 0 0.100000" rpy="0 0 0"/><mass value="3.0"/><inertia ixx="0.013169" ixy="0" ixz="0" iyy="0.013169" iyz="0" izz="0.006338"/></inertial>
    <visual><origin xyz="0 0 0.100000"/><geometry><cylinder radius="0.065" length="0.2"/></geometry><material name="kuka_orange"/></visual>
    <collision><origin xyz="0 0 0.100000"/><geometry><cylinder radius="0.065" length="0.2"/></geometry></collision>
  </link>
  <joint name="iiwa_joint_4" type="revolute">
    <parent link="iiwa_link_3"/><child link="iiwa_link_4"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="-2.0943951024" upper="2.0943951024" effort="110" velocity="2.2689280276"/>
  </joint>
  <link name="iiwa_link_4">
    <inertial><origin xyz="0 0 0.100000" rpy="0 0 0"/><mass value="2.7"/><inertia ixx="0.011852" ixy="0" ixz="0" iyy="0.011852" iyz="0" izz="0.005704"/></inertial>
    <visual><origin xyz="0 0 0.100000"/><geometry><cylinder radius="0.065" length="0.2"/></geometry><material name="kuka_orange"/></visual>
    <collision><origin xyz="0 0 0.100000"/><geometry><cylinder radius="0.065" length="0.2"/></geometry></collision>
  </link>
  <joint name="iiwa_joint_5" type="revolute">
    <parent link="iiwa_link_4"/><child link="iiwa_link_5"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.9670597284" upper="2.9670597284" effort="110" velocity="2.4434609528"/>
  </joint>
  <link name="iiwa_link_5">
    <inertial><origin xyz="0 0 0.100000" rpy="0 0 0"/><mass value="1.7"/><inertia ixx="0.007197" ixy="0" ixz="0" iyy="0.007197" iyz="0" izz="0.003060"/></inertial>
    <visual><origin xyz="0 0 0.100000"/><geometry><cylinder radius="0.06" length="0.2"/></geometry><material name="kuka_orange"/></visual>
    <collision><origin xyz="0 0 0.100000"/><geometry><cylinder radius="0.06" length="0.2"/></geometry></collision>
  </link>
  <joint name="iiwa_joint_6" type="revolute">
    <parent link="iiwa_link_5"/><child link="iiwa_link_6"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.0943951024" upper="2.0943951024" effort="40" velocity="3.1415926536"/>
  </joint>
  <link name="iiwa_link_6">
    <inertial><origin xyz="0 0 0.045500" rpy="0 0 0"/><mass value="1.8"/><inertia ixx="0.002603" ixy="0" ixz="0" iyy="0.002603" iyz="0" izz="0.002723"/></inertial>
    <visual><origin xyz="0 0 0.045500"/><geometry><cylinder radius="0.055" length="0.091"/></geometry><material name="kuka_orange"/></visual>
    <collision><origin xyz="0 0 0.045500"/><geometry><cylinder radius="0.055" length="0.091"/></geometry></collision>
  </link>
  <joint name="iiwa_joint_7" type="revolute">
    <parent link="iiwa_link_6"/><child link="iiwa_link_7"/>
    <origin xyz="0 0 0.091" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.0543261910" upper="3.0543261910" effort="40" velocity="3.1415926536"/>
  </joint>
  <link name="iiwa_link_7">
    <inertial><origin xyz="0 0 0.017500" rpy="0 0 0"/><mass value="0.3"/><inertia ixx="0.000183" ixy="0" ixz="0" iyy="0.000183" iyz="0" izz="0.000304"/></inertial>
    <visual><origin xyz="0 0 0.017500"/><geometry><cylinder radius="0.045" length="0.035"/></geometry><material name="kuka_orange"/></visual>
    <collision><origin xyz="0 0 0.017500"/><geometry><cylinder radius="0.045" length="0.035"/></geometry></collision>
  </link>
  <joint name="iiwa_joint_flange" type="fixed"><parent link="iiwa_link_7"/><child link="iiwa_flange"/><origin xyz="0 0 0.035" rpy="0 0 0"/></joint>
  <link name="iiwa_flange">
    <inertial><mass value="0.001"/><inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/></inertial>
  </link>
  <joint name="ft_sensor_joint" type="fixed"><parent link="iiwa_flange"/><child link="ft_sensor"/><origin xyz="0 0 0.03" rpy="0 0 0"/></joint>
  <link name="ft_sensor">
    <inertial><mass value="0.001"/><inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/></inertial>
  </link>
  <joint name="chisel_tip_joint" type="fixed"><parent link="ft_sensor"/><child link="chisel_tip"/><origin xyz="0.084853 0 0.124853" rpy="0 0.7853981634 0"/></joint>
  <link name="chisel_tip">
    <inertial><mass value="0.001"/><inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/></inertial>
  </link>
  <joint name="gripper_tcp_joint" type="fixed"><parent link="iiwa_flange"/><child link="gripper_tcp"/><origin xyz="0 0 0.17" rpy="0 0 0"/></joint>
  <link name="gripper_tcp">
    <inertial><mass value="0.001"/><inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/></inertial>
  </link>
</robot>
