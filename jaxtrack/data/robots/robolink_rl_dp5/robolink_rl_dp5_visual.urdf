<?xml version="1.0"?>
<!-- igus robolink RL-DP5, jaxtrack's primitive *visual* model: the kinematics of
     robolink_rl_dp5.urdf (same joints, origins, axes, limits) with rounded links (hubs and
     tubes) that lie inside that file's collision boxes, so a simulated camera sees a surface
     that differs from the model the tracker filters with. The simulator draws it (scenario key
     render_robot) when the manufacturer's visual meshes are not available. -->
<robot name="robolink_rl_dp5_visual">
  <link name="base_link">
    <visual>  <!-- base plate, chamfered smaller than its collision box -->
      <origin xyz="-0.08 0 0.0025" rpy="0 0 0"/>
      <geometry><box size="0.32 0.25 0.005"/></geometry>
    </visual>
    <visual>  <!-- centre disc -->
      <origin xyz="0 0 0.00825" rpy="0 0 0"/>
      <geometry><cylinder radius="0.044" length="0.0066"/></geometry>
    </visual>
  </link>
  <link name="link_1">
    <visual>  <!-- turntable drum -->
      <origin xyz="0 0 0.1187" rpy="0 0 0"/>
      <geometry><cylinder radius="0.084" length="0.232"/></geometry>
    </visual>
    <visual>  <!-- motor at the back -->
      <origin xyz="-0.15925 0 0.082" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.033" length="0.145"/></geometry>
    </visual>
  </link>
  <link name="link_2">
    <visual>  <!-- shoulder hub -->
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.075" length="0.145"/></geometry>
    </visual>
    <visual>  <!-- upper arm beam -->
      <origin xyz="0 0 0.175" rpy="0 0 0"/>
      <geometry><box size="0.12 0.11 0.35"/></geometry>
    </visual>
    <visual>  <!-- elbow hub -->
      <origin xyz="0 0 0.35" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.07" length="0.14"/></geometry>
    </visual>
  </link>
  <link name="link_5">
    <visual>  <!-- elbow hub -->
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.06" length="0.114"/></geometry>
    </visual>
    <visual>  <!-- forearm tube -->
      <origin xyz="0 0 0.16" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.33"/></geometry>
    </visual>
  </link>
  <link name="link_6">
    <visual>  <!-- wrist hub -->
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.05" length="0.078"/></geometry>
    </visual>
    <visual>  <!-- wrist tube -->
      <origin xyz="0 0 0.12" rpy="0 0 0"/>
      <geometry><cylinder radius="0.039" length="0.115"/></geometry>
    </visual>
  </link>
  <link name="link_7">
    <visual>  <!-- flange disc -->
      <origin xyz="0 0 0.0055" rpy="0 0 0"/>
      <geometry><cylinder radius="0.03" length="0.011"/></geometry>
    </visual>
  </link>
  <link name="flange"/>
  <link name="tool0"/>
  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link_1"/>
    <origin xyz="0 0 0.0095" rpy="0 0 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-2.443460952792061" upper="2.443460952792061" effort="330.0" velocity="2.16"/>
  </joint>
  <joint name="joint2" type="revolute">
    <parent link="link_1"/>
    <child link="link_2"/>
    <origin xyz="0 0 0.145" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.8726646259971648" upper="1.5707963267948966" effort="330.0" velocity="2.16"/>
  </joint>
  <joint name="joint3" type="revolute">
    <parent link="link_2"/>
    <child link="link_5"/>
    <origin xyz="0 0 0.350" rpy="0 1.57 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.577924966588375" upper="0.4363323129985824" effort="330.0" velocity="2.16"/>
  </joint>
  <joint name="joint4" type="revolute">
    <parent link="link_5"/>
    <child link="link_6"/>
    <origin xyz="0 0 0.270" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.7453292519943295" upper="1.7453292519943295" effort="330.0" velocity="2.16"/>
  </joint>
  <joint name="joint5" type="revolute">
    <parent link="link_6"/>
    <child link="link_7"/>
    <origin xyz="0 0 0.1785" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.12413936106985" upper="3.12413936106985" effort="330.0" velocity="2.16"/>
  </joint>
  <joint name="joint6" type="fixed">
    <parent link="link_7"/>
    <child link="flange"/>
    <origin xyz="0 0 0.0115" rpy="0 -1.5707963267948966 0"/>
  </joint>
  <joint name="flange_to_tool0" type="fixed">
    <parent link="flange"/>
    <child link="tool0"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
</robot>
