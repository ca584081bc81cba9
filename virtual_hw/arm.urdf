<?xml version="1.0"?>
<!--
  The TRUE arm of the virtual rig: Lanzon (1997) Chapter 5.1, a planar 2R arm in the horizontal plane.
  Link 1: 0.300 m, 0.484 kg; link 2: 0.270 m, 0.260 kg (thesis p. 63). The links are modelled as
  uniform rods (distributed mass): centre of mass at l/2, moment of inertia about the vertical axis
  through the centre of mass I = m l^2 / 12:
      link 1: 0.484 * 0.300^2 / 12 = 3.630e-3 kg m^2
      link 2: 0.260 * 0.270^2 / 12 = 1.5795e-3 kg m^2
  The controller's nominal model is Appendix D's lumped one (lc = l, I = 0); that mismatch is part of
  the experiment (thesis Section 5.2).

  Frame "base" is the base frame O of Appendix D (JointToTask): both joint axes are vertical (z), the
  arm moves in the x-y plane of O, so gravity (along -z) produces no joint torque (Appendix D's hh has
  no gravity term); the plant also sets gravity to zero. The compliance frame C (beta = -pi/2,
  CO = (-0.532, -0.210) m) is applied by virtual_hw.wall, not here. Frame "ee" is the tool point at
  the tip of link 2. Joint limits are wide (the pots read the card rail long before): they only exist
  because a URDF revolute joint needs them.
-->
<robot name="lanzon_arm">
  <link name="base"/>
  <link name="link1">
    <inertial>
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <mass value="0.484"/>
      <inertia ixx="1e-7" ixy="0" ixz="0" iyy="3.630e-3" iyz="0" izz="3.630e-3"/>
    </inertial>
  </link>
  <link name="link2">
    <inertial>
      <origin xyz="0.135 0 0" rpy="0 0 0"/>
      <mass value="0.260"/>
      <inertia ixx="1e-7" ixy="0" ixz="0" iyy="1.5795e-3" iyz="0" izz="1.5795e-3"/>
    </inertial>
  </link>
  <link name="ee"/>
  <joint name="joint1" type="revolute">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-12.6" upper="12.6" effort="20" velocity="100"/>
  </joint>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.30 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-12.6" upper="12.6" effort="5" velocity="100"/>
  </joint>
  <joint name="ee_fixed" type="fixed">
    <parent link="link2"/>
    <child link="ee"/>
    <origin xyz="0.27 0 0" rpy="0 0 0"/>
  </joint>
</robot>
