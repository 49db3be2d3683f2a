<?xml version="1.0"?>
<!-- SPDX-License-Identifier: Apache-2.0 -->
<!--
  RR manipulator of J. A. Tenreiro Machado and A. M. S. F. Galhano, "Customized Direct Dynamics
  of Mechanical Manipulators", 3rd Int. Workshop on Advanced Motion Control, Berkeley, 1994,
  Fig. 1 and Eq. (6):
    J(q) = [[(m1+m2) r1^2 + m2 r2^2 + 2 m2 r1 r2 C2 + J1,  m2 r2^2 + m2 r1 r2 C2],
            [m2 r2^2 + m2 r1 r2 C2,                       m2 r2^2 + J2]]
    C(q, qd) = [-m2 r1 r2 S2 qd2^2 - 2 m2 r1 r2 S2 qd1 qd2,  m2 r1 r2 S2 qd1^2]
    G(q) = [g (m1 r1 C1 + m2 r1 C1 + m2 r2 C12),  g m2 r2 C12]
  i.e. two point masses m1, m2 at distances r1 (end of link 1, which has length r1) and r2 from
  the joints, with the rotor inertias J1, J2 acting only on their own joint (diagonal terms:
  Pinocchio's "armature", set in rr_manipulator.yaml). Angles are measured from the horizontal
  in the vertical x-z plane; both joints rotate about -y so that a positive angle raises the
  arm against gravity (0, 0, -g).
  Parameter values: the 1994 paper prints none ("robot parameters ... similar to those adopted
  in the previous section", which gives no numbers). We use
    m1 = 0.5 kg, m2 = 6.25 kg, r1 = 1.0 m, r2 = 0.8 m, J1 = J2 = 1.0 kg m^2,
  the values the same group used for this RR arm in later studies (e.g. Machado & Azenha on
  fractional-order control of manipulators, 1998) as we recall them; they could not be checked
  against a source text here, so treat them as representative, not as the paper's.
  The point masses carry a zero rotational inertia, exactly as in Eq. (6).
-->
<robot name="rr_manipulator">
  <link name="base"/>
  <link name="link1">
    <inertial>
      <origin xyz="1.0 0 0" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
  <link name="link2">
    <inertial>
      <origin xyz="0.8 0 0" rpy="0 0 0"/>
      <mass value="6.25"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
  <joint name="joint1" type="revolute">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit effort="200" lower="-6.2832" upper="6.2832" velocity="10"/>
  </joint>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="1.0 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit effort="100" lower="-6.2832" upper="6.2832" velocity="10"/>
  </joint>
</robot>
