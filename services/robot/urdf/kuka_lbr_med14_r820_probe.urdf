<?xml version="1.0"?>
<!-- KUKA LBR Med 14 R820 with an ultrasound probe as a fixed tool.
     Kinematics from KUKA's published dimensions for the LBR Med 14 R820 (same kinematics as the
     LBR iiwa 14 R820): base to A2 0.360 m, A2 to A4 0.420 m, A4 to A6 0.400 m, A6 to flange
     0.126 m; axes A1 z, A2 y, A3 z, A4 -y, A5 z, A6 y, A7 z (zero position: arm straight up).
     Axis limits A1/A3/A5 ±170°, A2/A4/A6 ±120°, A7 ±175°; speeds from the datasheet.
     Probe: holder + convex probe, 0.160 m from the flange to the centre of the probe face;
     the TCP frame `probe_tcp` has z along the central beam (flange z).
     Collision geometry (primitives, for whole-body distances): a sphere at each link's joint and
     a cylinder from it to the next joint, radius = the link's outline from the datasheet drawing
     + 10 mm margin; on the flange, the probe holder (cylinder, r 45 mm, 60 mm long) and the probe
     (its 75 × 35 mm footprint inside a cylinder of r 42 mm, to the probe face at the TCP). -->
<robot name="kuka_lbr_med14_r820_probe">
  <link name="lbr_link_0">
    <collision name="lbr_link_0_joint"><geometry><sphere radius="0.11"/></geometry></collision>
    <collision name="lbr_link_0_segment"><origin xyz="0 0 0.07875" rpy="0 0 0"/><geometry><cylinder radius="0.11" length="0.1575"/></geometry></collision>
  </link>
  <link name="lbr_link_1">
    <collision name="lbr_link_1_joint"><geometry><sphere radius="0.095"/></geometry></collision>
    <collision name="lbr_link_1_segment"><origin xyz="0 0 0.10125" rpy="0 0 0"/><geometry><cylinder radius="0.095" length="0.2025"/></geometry></collision>
  </link>
  <link name="lbr_link_2">
    <collision name="lbr_link_2_joint"><geometry><sphere radius="0.095"/></geometry></collision>
    <collision name="lbr_link_2_segment"><origin xyz="0 0 0.10225" rpy="0 0 0"/><geometry><cylinder radius="0.095" length="0.2045"/></geometry></collision>
  </link>
  <link name="lbr_link_3">
    <collision name="lbr_link_3_joint"><geometry><sphere radius="0.085"/></geometry></collision>
    <collision name="lbr_link_3_segment"><origin xyz="0 0 0.10775" rpy="0 0 0"/><geometry><cylinder radius="0.085" length="0.2155"/></geometry></collision>
  </link>
  <link name="lbr_link_4">
    <collision name="lbr_link_4_joint"><geometry><sphere radius="0.085"/></geometry></collision>
    <collision name="lbr_link_4_segment"><origin xyz="0 0 0.09225" rpy="0 0 0"/><geometry><cylinder radius="0.085" length="0.1845"/></geometry></collision>
  </link>
  <link name="lbr_link_5">
    <collision name="lbr_link_5_joint"><geometry><sphere radius="0.075"/></geometry></collision>
    <collision name="lbr_link_5_segment"><origin xyz="0 0 0.10775" rpy="0 0 0"/><geometry><cylinder radius="0.075" length="0.2155"/></geometry></collision>
  </link>
  <link name="lbr_link_6">
    <collision name="lbr_link_6_joint"><geometry><sphere radius="0.07"/></geometry></collision>
    <collision name="lbr_link_6_segment"><origin xyz="0 0 0.0405" rpy="0 0 0"/><geometry><cylinder radius="0.07" length="0.081"/></geometry></collision>
  </link>
  <link name="lbr_link_7">
    <collision name="lbr_link_7_joint"><geometry><sphere radius="0.055"/></geometry></collision>
    <collision name="lbr_link_7_segment"><origin xyz="0 0 0.0225" rpy="0 0 0"/><geometry><cylinder radius="0.055" length="0.045"/></geometry></collision>
  </link>
  <link name="lbr_flange">
    <collision name="probe_holder"><origin xyz="0 0 0.03" rpy="0 0 0"/><geometry><cylinder radius="0.045" length="0.06"/></geometry></collision>
    <collision name="probe"><origin xyz="0 0 0.11" rpy="0 0 0"/><geometry><cylinder radius="0.042" length="0.1"/></geometry></collision>
  </link>
  <link name="probe_tcp"/>
  <joint name="lbr_A1" type="revolute">
    <parent link="lbr_link_0"/><child link="lbr_link_1"/>
    <origin xyz="0 0 0.1575" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.9671" upper="2.9671" effort="320" velocity="1.4835"/>
  </joint>
  <joint name="lbr_A2" type="revolute">
    <parent link="lbr_link_1"/><child link="lbr_link_2"/>
    <origin xyz="0 0 0.2025" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.0944" upper="2.0944" effort="320" velocity="1.4835"/>
  </joint>
  <joint name="lbr_A3" type="revolute">
    <parent link="lbr_link_2"/><child link="lbr_link_3"/>
    <origin xyz="0 0 0.2045" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.9671" upper="2.9671" effort="176" velocity="1.7453"/>
  </joint>
  <joint name="lbr_A4" type="revolute">
    <parent link="lbr_link_3"/><child link="lbr_link_4"/>
    <origin xyz="0 0 0.2155" rpy="0 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="-2.0944" upper="2.0944" effort="176" velocity="1.3090"/>
  </joint>
  <joint name="lbr_A5" type="revolute">
    <parent link="lbr_link_4"/><child link="lbr_link_5"/>
    <origin xyz="0 0 0.1845" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.9671" upper="2.9671" effort="110" velocity="2.2689"/>
  </joint>
  <joint name="lbr_A6" type="revolute">
    <parent link="lbr_link_5"/><child link="lbr_link_6"/>
    <origin xyz="0 0 0.2155" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.0944" upper="2.0944" effort="40" velocity="2.3562"/>
  </joint>
  <joint name="lbr_A7" type="revolute">
    <parent link="lbr_link_6"/><child link="lbr_link_7"/>
    <origin xyz="0 0 0.081" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.0543" upper="3.0543" effort="40" velocity="2.3562"/>
  </joint>
  <joint name="lbr_flange_joint" type="fixed">
    <parent link="lbr_link_7"/><child link="lbr_flange"/>
    <origin xyz="0 0 0.045" rpy="0 0 0"/>
  </joint>
  <joint name="probe_mount" type="fixed">
    <parent link="lbr_flange"/><child link="probe_tcp"/>
    <origin xyz="0 0 0.160" rpy="0 0 0"/>
  </joint>
</robot>
