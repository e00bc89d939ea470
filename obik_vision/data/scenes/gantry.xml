<!-- gantry: two prismatic joints and a revolute one. A bridge runs along two fixed rails (y),
     a carriage runs along the bridge (x), and a tool below the carriage turns about the
     vertical. Keypoints: the corners of every box (rails 2 x 8 on the world, bridge, carriage,
     tool: 40). -->
<mujoco model="gantry">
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
    <joint damping="3" armature="0.001"/>
    <motor ctrllimited="true" ctrlrange="-50 50"/>
  </default>
  <worldbody>
    <!-- no hard shadows: a moving shadow edge drags KLT tracks across the table -->
    <light pos="0.5 -0.5 2.5" dir="-0.2 0.2 -1" diffuse="0.6 0.6 0.6" castshadow="false"/>
    <geom name="table" type="plane" size="1.5 1.5 0.01" material="table"/>
    <camera name="obik_camera" pos="0 -1.05 1.3" xyaxes="1 0 0 0 0.7431 0.6691" fovy="42"/>
    <geom name="rail_left" type="box" size="0.03 0.4 0.04" pos="-0.35 0 0.04" material="base"/>
    <geom name="rail_right" type="box" size="0.03 0.4 0.04" pos="0.35 0 0.04" material="base"/>
    <body name="bridge" pos="0 0 0.11">
      <joint name="travel" type="slide" axis="0 1 0" range="-0.28 0.28"/>
      <geom name="bridge" type="box" size="0.4 0.04 0.03" material="cyan"/>
      <body name="carriage" pos="0 0 0.061">
        <joint name="traverse" type="slide" axis="1 0 0" range="-0.25 0.25"/>
        <geom name="carriage" type="box" size="0.06 0.07 0.03" pos="0 0 0" material="red"/>
        <body name="tool" pos="0 -0.1 0">
          <joint name="spin" type="hinge" axis="0 0 1" damping="0.3"/>
          <geom name="tool" type="box" size="0.12 0.025 0.02" pos="0.06 0 0" material="green"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="travel" joint="travel"/>
    <motor name="traverse" joint="traverse"/>
    <motor name="spin" joint="spin" ctrlrange="-20 20"/>
  </actuator>
  <keyframe>
    <key name="home" qpos="0 0 0"/>
  </keyframe>
</mujoco>
