<!--
  ABB YuMi IRB 14000, written for this project from the published kinematic facts
  (shared/yumi/KINEMATICS.md): chain origins, joint axes (local z), ranges and primitive sizes.
  Geometry is primitive (boxes, capsules, cylinders); masses are our own plausible choice
  (38.1 kg in all: body 20 kg, each arm 9.05 kg with its gripper), not the descriptions'
  placeholders. This file is the single source of truth: MuJoCo loads it directly and
  Pinocchio builds its model from it (robot/kinematics.py).

  Joint names: yumi_r_joint_{1,2,7,3,4,5,6} in chain order (ABB axis numbers), the same for
  the left arm (yumi_l_...); the fingers are prismatic (0 .. 0.025 m).
  Site "r_tool" is the flange origin: the point the controller logs as R-CART1..3.
  Site "r_tcp" is the gripper's tool-centre point, 0.13 m along the gripper's z axis.
-->
<mujoco model="abb_yumi">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.0025" integrator="implicitfast" gravity="0 0 -9.81"/>

  <default>
    <default class="yumi">
      <joint axis="0 0 1" damping="2.0" armature="0.05" frictionloss="0.0"/>
      <geom contype="0" conaffinity="0" group="1" rgba="0.85 0.86 0.88 1"/>
      <position kp="4000" kv="120" inheritrange="1"/>
      <default class="finger">
        <joint axis="0 1 0" type="slide" damping="5" armature="0.01"/>
        <geom rgba="0.25 0.25 0.27 1"/>
        <position kp="200" kv="10" inheritrange="1"/>
      </default>
    </default>
  </default>

  <custom>
    <!-- safety-filter facts, chain order (ABB axes 1, 2, 7, 3, 4, 5, 6) -->
    <numeric name="soft_lower" data="-2.84 -2.4 -2.84 -2.0 -4.9 -1.43 -3.89"/>
    <numeric name="soft_upper" data="2.84 0.65 2.84 1.29 4.9 2.3 3.89"/>
    <numeric name="max_speed" data="3.1416 3.1416 3.1416 3.1416 6.9813 6.9813 6.9813"/>
    <numeric name="home" data="0 -2.2689 -2.3562 0.5236 0 0.6981 0"/>
  </custom>

  <worldbody>
    <body name="yumi_base" pos="0 0 0.1" childclass="yumi">
      <body name="yumi_body">
        <inertial pos="-0.02 0 0.17" mass="20" diaginertia="0.8 0.68 0.67"/>
        <geom name="body_torso" type="box" pos="-0.05 0 0.1855" size="0.2 0.1995 0.2855"
              rgba="0.92 0.92 0.93 1"/>
        <geom name="body_head" type="box" pos="0.0 0 0.39" size="0.12 0.16 0.081"
              rgba="0.93 0.93 0.95 1"/>
        <geom name="body_plate" type="box" pos="0.05 0 -0.09" size="0.248 0.2 0.01"
              rgba="0.3 0.3 0.32 1"/>

        <!-- right arm -->
        <body name="yumi_r_link_1" gravcomp="1" pos="0.05355 -0.0725 0.41492" quat="0.21925 -0.40780 0.31429 -0.82877">
          <inertial pos="0.015 0 0.05" mass="2.0" diaginertia="0.0060 0.0060 0.0023"/>
          <joint name="yumi_r_joint_1" range="-2.94088 2.94088"/>
          <geom type="capsule" fromto="0 0 0.0 0 0 0.1" size="0.048"/>
          <geom type="capsule" fromto="0 0 0.1 0.03 0 0.1" size="0.048"/>
          <body name="yumi_r_link_2" gravcomp="1" pos="0.03 0 0.1" quat="0.70711 0.70711 0 0">
            <inertial pos="-0.015 0.086 0" mass="1.8" diaginertia="0.0055 0.0021 0.0055"/>
            <joint name="yumi_r_joint_2" range="-2.50455 0.75922"/>
            <geom type="capsule" fromto="0 0 0 -0.03 0.17283 0" size="0.048"/>
            <body name="yumi_r_link_3" gravcomp="1" pos="-0.03 0.17283 0" quat="0.70711 -0.70711 0 0">
              <inertial pos="-0.021 0 0.039" mass="1.6" diaginertia="0.0025 0.0025 0.0018"/>
              <joint name="yumi_r_joint_7" range="-2.94088 2.94088"/>
              <geom type="capsule" fromto="0 0 0 -0.04188 0 0.07873" size="0.046"/>
              <body name="yumi_r_link_4" gravcomp="1" pos="-0.04188 0 0.07873" quat="0.5 0.5 -0.5 0.5">
                <inertial pos="0.02 0.082 0" mass="1.4" diaginertia="0.0040 0.0016 0.0040"/>
                <joint name="yumi_r_joint_3" range="-2.15548 1.39626"/>
                <geom type="capsule" fromto="0 0 0 0.0405 0.16461 0" size="0.044"/>
                <body name="yumi_r_link_5" gravcomp="1" pos="0.0405 0.16461 0" quat="0.70711 -0.70711 0 0">
                  <inertial pos="-0.013 0 0.05" mass="1.0" diaginertia="0.0015 0.0015 0.0009"/>
                  <joint name="yumi_r_joint_4" range="-5.06145 5.06145"/>
                  <geom type="capsule" fromto="0 0 0 -0.027 0 0.10039" size="0.042"/>
                  <body name="yumi_r_link_6" gravcomp="1" pos="-0.027 0 0.10039" quat="0.70711 0.70711 0 0">
                    <inertial pos="0.013 0.015 0" mass="0.6" diaginertia="0.0005 0.0005 0.0004"/>
                    <joint name="yumi_r_joint_5" range="-1.53589 2.40855"/>
                    <geom type="capsule" fromto="0 0 0 0.027 0.029 0" size="0.038"/>
                    <body name="yumi_r_link_7" gravcomp="1" pos="0.027 0.029 0" quat="0.70711 -0.70711 0 0">
                      <inertial pos="0 0 -0.007" mass="0.3" diaginertia="0.0001 0.0001 0.00015"/>
                      <joint name="yumi_r_joint_6" range="-3.99680 3.99680"/>
                      <geom type="cylinder" pos="0 0 -0.007" size="0.0315 0.007" rgba="0.35 0.35 0.38 1"/>
                      <site name="r_tool" pos="0 0 0" size="0.008" rgba="1 0.2 0.1 1"/>
                      <body name="yumi_r_gripper" gravcomp="1" pos="0 0 0.007" quat="0 0 0 1">
                        <inertial pos="0 0 0.045" mass="0.31" diaginertia="0.00035 0.00030 0.00025"/>
                        <geom type="box" pos="0 0 0.0465" size="0.0415 0.0345 0.0465" rgba="0.3 0.3 0.32 1"/>
                        <site name="r_tcp" pos="0 0 0.13" size="0.006" rgba="0.1 0.6 1 1"/>
                        <body name="yumi_r_finger_r" gravcomp="1" pos="0 -0.0065 0.093" childclass="finger">
                          <inertial pos="0 0 0.026" mass="0.02" diaginertia="5e-6 5e-6 1e-6"/>
                          <joint name="yumi_r_gripper_joint" range="0 0.025" axis="0 -1 0"/>
                          <geom type="box" pos="0 0 0.026" size="0.0055 0.0105 0.026"/>
                        </body>
                        <body name="yumi_r_finger_l" gravcomp="1" pos="0 0.0065 0.093" childclass="finger">
                          <inertial pos="0 0 0.026" mass="0.02" diaginertia="5e-6 5e-6 1e-6"/>
                          <joint name="yumi_r_gripper_joint_m" range="0 0.025" axis="0 1 0"/>
                          <geom type="box" pos="0 0 0.026" size="0.0055 0.0105 0.026"/>
                        </body>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>

        <!-- left arm: the same links from the left shoulder -->
        <body name="yumi_l_link_1" gravcomp="1" pos="0.05355 0.0725 0.41492" quat="0.21763 0.40848 0.31344 0.82918">
          <inertial pos="0.015 0 0.05" mass="2.0" diaginertia="0.0060 0.0060 0.0023"/>
          <joint name="yumi_l_joint_1" range="-2.94088 2.94088"/>
          <geom type="capsule" fromto="0 0 0.0 0 0 0.1" size="0.048"/>
          <geom type="capsule" fromto="0 0 0.1 0.03 0 0.1" size="0.048"/>
          <body name="yumi_l_link_2" gravcomp="1" pos="0.03 0 0.1" quat="0.70711 0.70711 0 0">
            <inertial pos="-0.015 0.086 0" mass="1.8" diaginertia="0.0055 0.0021 0.0055"/>
            <joint name="yumi_l_joint_2" range="-2.50455 0.75922"/>
            <geom type="capsule" fromto="0 0 0 -0.03 0.17283 0" size="0.048"/>
            <body name="yumi_l_link_3" gravcomp="1" pos="-0.03 0.17283 0" quat="0.70711 -0.70711 0 0">
              <inertial pos="-0.021 0 0.039" mass="1.6" diaginertia="0.0025 0.0025 0.0018"/>
              <joint name="yumi_l_joint_7" range="-2.94088 2.94088"/>
              <geom type="capsule" fromto="0 0 0 -0.04188 0 0.07873" size="0.046"/>
              <body name="yumi_l_link_4" gravcomp="1" pos="-0.04188 0 0.07873" quat="0.5 0.5 -0.5 0.5">
                <inertial pos="0.02 0.082 0" mass="1.4" diaginertia="0.0040 0.0016 0.0040"/>
                <joint name="yumi_l_joint_3" range="-2.15548 1.39626"/>
                <geom type="capsule" fromto="0 0 0 0.0405 0.16461 0" size="0.044"/>
                <body name="yumi_l_link_5" gravcomp="1" pos="0.0405 0.16461 0" quat="0.70711 -0.70711 0 0">
                  <inertial pos="-0.013 0 0.05" mass="1.0" diaginertia="0.0015 0.0015 0.0009"/>
                  <joint name="yumi_l_joint_4" range="-5.06145 5.06145"/>
                  <geom type="capsule" fromto="0 0 0 -0.027 0 0.10039" size="0.042"/>
                  <body name="yumi_l_link_6" gravcomp="1" pos="-0.027 0 0.10039" quat="0.70711 0.70711 0 0">
                    <inertial pos="0.013 0.015 0" mass="0.6" diaginertia="0.0005 0.0005 0.0004"/>
                    <joint name="yumi_l_joint_5" range="-1.53589 2.40855"/>
                    <geom type="capsule" fromto="0 0 0 0.027 0.029 0" size="0.038"/>
                    <body name="yumi_l_link_7" gravcomp="1" pos="0.027 0.029 0" quat="0.70711 -0.70711 0 0">
                      <inertial pos="0 0 -0.007" mass="0.3" diaginertia="0.0001 0.0001 0.00015"/>
                      <joint name="yumi_l_joint_6" range="-3.99680 3.99680"/>
                      <geom type="cylinder" pos="0 0 -0.007" size="0.0315 0.007" rgba="0.35 0.35 0.38 1"/>
                      <site name="l_tool" pos="0 0 0" size="0.008" rgba="1 0.2 0.1 1"/>
                      <body name="yumi_l_gripper" gravcomp="1" pos="0 0 0.007" quat="0 0 0 1">
                        <inertial pos="0 0 0.045" mass="0.31" diaginertia="0.00035 0.00030 0.00025"/>
                        <geom type="box" pos="0 0 0.0465" size="0.0415 0.0345 0.0465" rgba="0.3 0.3 0.32 1"/>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position class="yumi" name="act_r_1" joint="yumi_r_joint_1"/>
    <position class="yumi" name="act_r_2" joint="yumi_r_joint_2"/>
    <position class="yumi" name="act_r_7" joint="yumi_r_joint_7"/>
    <position class="yumi" name="act_r_3" joint="yumi_r_joint_3"/>
    <position class="yumi" name="act_r_4" joint="yumi_r_joint_4" kp="1500" kv="40"/>
    <position class="yumi" name="act_r_5" joint="yumi_r_joint_5" kp="1500" kv="40"/>
    <position class="yumi" name="act_r_6" joint="yumi_r_joint_6" kp="1500" kv="40"/>
    <position class="finger" name="act_r_gripper" joint="yumi_r_gripper_joint"/>
    <position class="finger" name="act_r_gripper_m" joint="yumi_r_gripper_joint_m"/>
    <position class="yumi" name="act_l_1" joint="yumi_l_joint_1"/>
    <position class="yumi" name="act_l_2" joint="yumi_l_joint_2"/>
    <position class="yumi" name="act_l_7" joint="yumi_l_joint_7"/>
    <position class="yumi" name="act_l_3" joint="yumi_l_joint_3"/>
    <position class="yumi" name="act_l_4" joint="yumi_l_joint_4" kp="1500" kv="40"/>
    <position class="yumi" name="act_l_5" joint="yumi_l_joint_5" kp="1500" kv="40"/>
    <position class="yumi" name="act_l_6" joint="yumi_l_joint_6" kp="1500" kv="40"/>
  </actuator>
</mujoco>
