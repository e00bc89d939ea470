<!-- rp: a revolute joint, then a prismatic one: a slewing boom on a mast with a sliding link
     (a telescopic jib). Keypoints: the corners of every box (3 bodies x 8 = 24). -->
<mujoco model="rp">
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
    <camera name="obik_camera" pos="0 -1.1 1.25" xyaxes="1 0 0 0 0.7071 0.7071" fovy="42"/>
    <body name="mast" pos="0 0 0.1">
      <geom name="mast" type="box" size="0.06 0.06 0.1" material="base"/>
      <body name="boom" pos="0 0 0.101">
        <joint name="slew" type="hinge" axis="0 0 1" range="-2.2 2.2"/>
        <geom name="boom" type="box" size="0.22 0.04 0.03" pos="0.16 0 0.03" material="yellow"/>
        <body name="jib" pos="0.1 0 0.061">
          <!-- A return spring holds the jib against the centrifugal pull of the slewing boom. -->
          <joint name="extend" type="slide" axis="1 0 0" range="0 0.3" damping="5" stiffness="150" springref="0.15"/>
          <geom name="jib" type="box" size="0.15 0.025 0.02" pos="0.15 0 0.02" material="purple"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="slew" joint="slew"/>
    <motor name="extend" joint="extend" ctrlrange="-50 50"/>
  </actuator>
  <keyframe>
    <key name="home" qpos="0 0.15"/>
  </keyframe>
</mujoco>
