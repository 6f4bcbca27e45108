<!-- Parameterised reach through two waypoints (seed 000, HinDRL): a 0.5 kg end effector on three slide
     joints, driven by a Cartesian velocity controller (envs/reach_waypoints.py), in free space: no
     gravity to compensate (an arm's controller would), nothing to collide with, so no contact pairs at
     all. The two waypoints are mocap markers, visual only. -->
<mujoco model="reach_waypoints">
  <option timestep="0.002" iterations="1" ls_iterations="1" gravity="0 0 0" integrator="implicitfast">
    <flag contact="disable" warmstart="disable"/>
  </option>

  <default>
    <geom contype="0" conaffinity="0"/>
    <joint type="slide" limited="true" range="-0.4 0.4" damping="0" armature="0"/>
    <motor ctrllimited="true" ctrlrange="-40 40"/>
  </default>

  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <worldbody>
    <light pos="0 0 1.5" dir="0 0 -1"/>
    <camera name="side" pos="0.9 -0.9 0.6" xyaxes="0.707 0.707 0 -0.35 0.35 0.87"/>
    <geom name="floor" type="plane" size="0.6 0.6 0.01" pos="0 0 -0.45" rgba="0.85 0.85 0.85 1"/>
    <body name="hand" pos="0 0 0">
      <joint name="x" axis="1 0 0"/>
      <joint name="y" axis="0 1 0"/>
      <joint name="z" axis="0 0 1"/>
      <geom name="hand" type="sphere" size="0.015" mass="0.5" rgba="0.2 0.4 0.8 1"/>
    </body>
    <body name="waypoint_1" mocap="true">
      <geom type="sphere" size="0.03" rgba="0.9 0.6 0.1 0.4"/>
    </body>
    <body name="waypoint_2" mocap="true">
      <geom type="sphere" size="0.02" rgba="0.1 0.8 0.2 0.5"/>
    </body>
  </worldbody>

  <actuator>
    <motor name="fx" joint="x"/>
    <motor name="fy" joint="y"/>
    <motor name="fz" joint="z"/>
  </actuator>
</mujoco>
