<!-- paper-2r: the OBIK paper's Fig. 1. A static base and two links joined by revolute joints
     about the vertical, a planar arm on a table with no gravity. Link 1 is 0.4 m long, link 2
     0.3 m, both 5 cm square in section (aluminium density); the base is a 0.2 m square block.
     Keypoints: the 23 sites kp_* at the bodies' vertices (the paper's ground-truth keypoints):
     8 + 8 on the links and 7 on the base, less one of its two bottom far corners. Both rest on
     the table facing away from the camera; the one kept (kp_base_2) is never seen, as some of
     the paper's keypoints were not: identification must exclude it. -->
<mujoco model="paper-2r">
  <compiler angle="radian" texturedir="."/>
  <option gravity="0 0 0" timestep="0.002"/>
  <visual>
    <global offwidth="1280" offheight="960"/>
    <map znear="0.05" zfar="20"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5"/>
  </visual>
  <include file="common-assets.xml"/>
  <custom>
    <!-- The paper's excitation: constant torques, each joint turning once in 100 frames. -->
    <text name="obik_excitation" data="paper"/>
  </custom>
  <default>
    <geom contype="0" conaffinity="0" density="2700"/>
    <joint damping="0.3" armature="0.001"/>
    <site type="sphere" size="0.004" rgba="1 0 0 1" group="4"/>
    <motor ctrllimited="true" ctrlrange="-20 20"/>
  </default>
  <worldbody>
    <!-- no hard shadows: a moving shadow edge drags KLT tracks across the table -->
    <light pos="0.5 -0.5 2.5" dir="-0.2 0.2 -1" diffuse="0.6 0.6 0.6" castshadow="false"/>
    <geom name="table" type="plane" size="1.2 1.2 0.01" material="table"/>
    <!-- The camera: 1.5 m from the base, looking down at 45 degrees; the arm's reach fills the view. -->
    <camera name="obik_camera" pos="0 -1.15 1.15" xyaxes="1 0 0 0 0.7071 0.7071" fovy="41"/>
    <body name="base" pos="0 0 0.05">
      <geom name="base" type="box" size="0.1 0.1 0.05" material="base"/>
      <site name="kp_base_0" pos="-0.1 -0.1 -0.05"/>
      <site name="kp_base_1" pos="0.1 -0.1 -0.05"/>
      <site name="kp_base_2" pos="-0.1 0.1 -0.05"/>
      <site name="kp_base_3" pos="-0.1 -0.1 0.05"/>
      <site name="kp_base_4" pos="0.1 -0.1 0.05"/>
      <site name="kp_base_5" pos="-0.1 0.1 0.05"/>
      <site name="kp_base_6" pos="0.1 0.1 0.05"/>
      <body name="link1" pos="0 0 0.051">
        <joint name="shoulder" type="hinge" axis="0 0 1"/>
        <geom name="link1" type="box" size="0.2 0.025 0.025" pos="0.175 0 0.025" material="red"/>
        <site name="kp_link1_0" pos="-0.025 -0.025 0"/>
        <site name="kp_link1_1" pos="0.375 -0.025 0"/>
        <site name="kp_link1_2" pos="-0.025 0.025 0"/>
        <site name="kp_link1_3" pos="0.375 0.025 0"/>
        <site name="kp_link1_4" pos="-0.025 -0.025 0.05"/>
        <site name="kp_link1_5" pos="0.375 -0.025 0.05"/>
        <site name="kp_link1_6" pos="-0.025 0.025 0.05"/>
        <site name="kp_link1_7" pos="0.375 0.025 0.05"/>
        <body name="link2" pos="0.35 0 0.051">
          <joint name="elbow" type="hinge" axis="0 0 1"/>
          <geom name="link2" type="box" size="0.15 0.025 0.025" pos="0.125 0 0.025" material="blue"/>
          <site name="kp_link2_0" pos="-0.025 -0.025 0"/>
          <site name="kp_link2_1" pos="0.275 -0.025 0"/>
          <site name="kp_link2_2" pos="-0.025 0.025 0"/>
          <site name="kp_link2_3" pos="0.275 0.025 0"/>
          <site name="kp_link2_4" pos="-0.025 -0.025 0.05"/>
          <site name="kp_link2_5" pos="0.275 -0.025 0.05"/>
          <site name="kp_link2_6" pos="-0.025 0.025 0.05"/>
          <site name="kp_link2_7" pos="0.275 0.025 0.05"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="shoulder" joint="shoulder"/>
    <motor name="elbow" joint="elbow"/>
  </actuator>
  <keyframe>
    <key name="home" qpos="0 0"/>
  </keyframe>
</mujoco>
