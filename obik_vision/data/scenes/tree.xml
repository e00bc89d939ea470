<!-- tree: a base carrying two independent branches. On the left, a two-link planar arm
     (revolute, revolute) turning about the vertical; on the right, a lever pitching about a
     horizontal axis. Keypoints: the corners of every box (4 bodies x 8 = 32). -->
<mujoco model="tree">
  <compiler angle="radian" texturedir="."/>
  <option gravity="0 0 0" timestep="0.002"/>
  <visual>
    <global offwidth="1280" offheight="960"/>
    <map znear="0.05" zfar="20"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5"/>
  </visual>
  <include file="common-assets.xml"/>
  <default>
    <geom contype="0" conaffinity="0" density="2700"/>
    <joint damping="0.3" armature="0.001"/>
    <motor ctrllimited="true" ctrlrange="-20 20"/>
  </default>
  <worldbody>
    <!-- no hard shadows: a moving shadow edge drags KLT tracks across the table -->
    <light pos="0.5 -0.5 2.5" dir="-0.2 0.2 -1" diffuse="0.6 0.6 0.6" castshadow="false"/>
    <geom name="table" type="plane" size="1.5 1.5 0.01" material="table"/>
    <camera name="obik_camera" pos="0 -1.15 1.2" xyaxes="1 0 0 0 0.7071 0.7071" fovy="45"/>
    <body name="base" pos="0 0 0.05">
      <geom name="base" type="box" size="0.18 0.08 0.05" material="base"/>
      <body name="left_upper" pos="-0.14 0 0.051">
        <joint name="left_shoulder" type="hinge" axis="0 0 1" range="-1.4 1.4"/>
        <geom name="left_upper" type="box" size="0.14 0.025 0.025" pos="-0.115 0 0.025" material="red"/>
        <body name="left_fore" pos="-0.23 0 0.051">
          <joint name="left_elbow" type="hinge" axis="0 0 1" range="-2 2"/>
          <geom name="left_fore" type="box" size="0.12 0.025 0.025" pos="-0.095 0 0.025" material="blue"/>
        </body>
      </body>
      <body name="right_lever" pos="0.14 0 0.08">
        <joint name="right_pitch" type="hinge" axis="0 1 0" range="-1.2 1.2"/>
        <geom name="right_lever" type="box" size="0.15 0.025 0.025" pos="0.125 0 0" material="yellow"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="left_shoulder" joint="left_shoulder"/>
    <motor name="left_elbow" joint="left_elbow"/>
    <motor name="right_pitch" joint="right_pitch"/>
  </actuator>
  <keyframe>
    <key name="home" qpos="0 0.5 -0.4"/>
  </keyframe>
</mujoco>
