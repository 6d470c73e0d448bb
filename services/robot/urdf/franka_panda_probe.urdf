<?xml version="1.0"?>
<!-- Franka Emika Panda with an ultrasound probe as a fixed tool.
     Kinematics from Franka's published Denavit–Hartenberg parameters (modified DH, Craig):
       a = [0, 0, 0, 0.0825, -0.0825, 0, 0.088] m, d = [0.333, 0, 0.316, 0, 0.384, 0, 0] m,
       alpha = [0, -pi/2, pi/2, pi/2, -pi/2, pi/2, pi/2], flange d = 0.107 m;
     joint limits from Franka's datasheet (rad, rad/s).
     Probe: a holder and convex probe, 0.145 m from the flange to the centre of the probe face;
     the TCP frame `probe_tcp` has z along the central beam (flange z).
     Collision geometry (primitives, for whole-body distances): a sphere at each link's joint and
     a cylinder from it to the next joint, radius = the link's outline from the datasheet drawing
     + 10 mm margin; on the flange, the probe holder (cylinder, r 45 mm, 60 mm long) and the probe
     (its 75 × 35 mm footprint inside a cylinder of r 42 mm, to the probe face at the TCP). -->
<robot name="franka_panda_probe">
  <link name="panda_link0">
    <collision name="panda_link0_joint"><geometry><sphere radius="0.09"/></geometry></collision>
    <collision name="panda_link0_segment"><origin xyz="0 0 0.1665" rpy="0 0 0"/><geometry><cylinder radius="0.09" length="0.333"/></geometry></collision>
  </link>
  <link name="panda_link1">
    <collision name="panda_link1_joint"><geometry><sphere radius="0.08"/></geometry></collision>
  </link>
  <link name="panda_link2">
    <collision name="panda_link2_joint"><geometry><sphere radius="0.08"/></geometry></collision>
    <collision name="panda_link2_segment"><origin xyz="0 -0.158 0" rpy="0 1.570796 -1.570796"/><geometry><cylinder radius="0.08" length="0.316"/></geometry></collision>
  </link>
  <link name="panda_link3">
    <collision name="panda_link3_joint"><geometry><sphere radius="0.07"/></geometry></collision>
    <collision name="panda_link3_segment"><origin xyz="0.04125 0 0" rpy="0 1.570796 0"/><geometry><cylinder radius="0.07" length="0.0825"/></geometry></collision>
  </link>
  <link name="panda_link4">
    <collision name="panda_link4_joint"><geometry><sphere radius="0.07"/></geometry></collision>
    <collision name="panda_link4_segment"><origin xyz="-0.04125 0.192 0" rpy="0 1.570796 1.782423"/><geometry><cylinder radius="0.07" length="0.392762"/></geometry></collision>
  </link>
  <link name="panda_link5">
    <collision name="panda_link5_joint"><geometry><sphere radius="0.065"/></geometry></collision>
  </link>
  <link name="panda_link6">
    <collision name="panda_link6_joint"><geometry><sphere radius="0.06"/></geometry></collision>
    <collision name="panda_link6_segment"><origin xyz="0.044 0 0" rpy="0 1.570796 0"/><geometry><cylinder radius="0.06" length="0.088"/></geometry></collision>
  </link>
  <link name="panda_link7">
    <collision name="panda_link7_joint"><geometry><sphere radius="0.05"/></geometry></collision>
    <collision name="panda_link7_segment"><origin xyz="0 0 0.0535" rpy="0 0 0"/><geometry><cylinder radius="0.05" length="0.107"/></geometry></collision>
  </link>
  <link name="panda_link8">
    <collision name="probe_holder"><origin xyz="0 0 0.03" rpy="0 0 0"/><geometry><cylinder radius="0.045" length="0.06"/></geometry></collision>
    <collision name="probe"><origin xyz="0 0 0.1025" rpy="0 0 0"/><geometry><cylinder radius="0.042" length="0.085"/></geometry></collision>
  </link>
  <link name="probe_tcp"/>
  <joint name="panda_joint1" type="revolute">
    <parent link="panda_link0"/><child link="panda_link1"/>
    <origin xyz="0 0 0.333" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="87" velocity="2.1750"/>
  </joint>
  <joint name="panda_joint2" type="revolute">
    <parent link="panda_link1"/><child link="panda_link2"/>
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-1.7628" upper="1.7628" effort="87" velocity="2.1750"/>
  </joint>
  <joint name="panda_joint3" type="revolute">
    <parent link="panda_link2"/><child link="panda_link3"/>
    <origin xyz="0 -0.316 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="87" velocity="2.1750"/>
  </joint>
  <joint name="panda_joint4" type="revolute">
    <parent link="panda_link3"/><child link="panda_link4"/>
    <origin xyz="0.0825 0 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.0718" upper="-0.0698" effort="87" velocity="2.1750"/>
  </joint>
  <joint name="panda_joint5" type="revolute">
    <parent link="panda_link4"/><child link="panda_link5"/>
    <origin xyz="-0.0825 0.384 0" rpy="-1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="12" velocity="2.6100"/>
  </joint>
  <joint name="panda_joint6" type="revolute">
    <parent link="panda_link5"/><child link="panda_link6"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-0.0175" upper="3.7525" effort="12" velocity="2.6100"/>
  </joint>
  <joint name="panda_joint7" type="revolute">
    <parent link="panda_link6"/><child link="panda_link7"/>
    <origin xyz="0.088 0 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="12" velocity="2.6100"/>
  </joint>
  <joint name="panda_joint8" type="fixed">
    <parent link="panda_link7"/><child link="panda_link8"/>
    <origin xyz="0 0 0.107" rpy="0 0 0"/>
  </joint>
  <joint name="probe_mount" type="fixed">
    <parent link="panda_link8"/><child link="probe_tcp"/>
    <origin xyz="0 0 0.145" rpy="0 0 0"/>
  </joint>
</robot>
