<!-- 3r: three revolute joints in a chain, a spatial arm without gravity. A turret turns about
     the vertical on a fixed base; an upper arm (0.35 m) and a forearm (0.3 m) pitch about
     horizontal axes. Keypoints: the corners of every box (4 bodies x 8 = 32). -->
<mujoco model="3r">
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
    <camera name="obik_camera" pos="0.1 -1.2 1.15" xyaxes="1 0 0 0 0.6402 0.7682" fovy="45"/>
    <body name="base" pos="0 0 0.05">
      <geom name="base" type="box" size="0.1 0.1 0.05" material="base"/>
      <body name="turret" pos="0 0 0.051">
        <joint name="yaw" type="hinge" axis="0 0 1" range="-2.5 2.5"/>
        <geom name="turret" type="box" size="0.05 0.05 0.08" pos="0 0 0.08" material="green"/>
        <body name="upper_arm" pos="0 0 0.19">
          <joint name="shoulder" type="hinge" axis="0 1 0" range="-1.2 1.2"/>
          <geom name="upper_arm" type="box" size="0.175 0.025 0.025" pos="0.15 -0.08 0" material="red"/>
          <body name="forearm" pos="0.3 -0.08 0">
            <joint name="elbow" type="hinge" axis="0 1 0" range="-1.6 1.6"/>
            <geom name="forearm" type="box" size="0.15 0.025 0.025" pos="0.125 -0.051 0" material="blue"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="yaw" joint="yaw"/>
    <motor name="shoulder" joint="shoulder"/>
    <motor name="elbow" joint="elbow"/>
  </actuator>
  <keyframe>
    <key name="home" qpos="0 -0.3 0.6"/>
  </keyframe>
</mujoco>
