<!-- Placing (envs/placing.py): a floating end effector holds a capsule rigidly (the object is a child body
     without a joint) and must lower it onto a placement on a table. The hand moves on three world-aligned
     slide joints and a yaw hinge, driven by a Cartesian velocity controller that also cancels the weight of
     the hand and object; its frame's origin is the object's centre. No joint is limited, so the only
     constraint rows are the one contact pair (object with the table): a capsule on a plane touches at its
     two end caps, two contacts. One Newton iteration (MJX differentiates its solver only then), warm
     start off. The target is a mocap marker, visual only. -->
<mujoco model="placing">
  <option timestep="0.01" iterations="1" ls_iterations="4" integrator="Euler" cone="pyramidal">
    <flag warmstart="disable"/>
  </option>

  <default>
    <geom contype="0" conaffinity="0" condim="3" friction="0.8 0.005 0.0001" solref="0.02 1"/>
    <joint limited="false" damping="0" armature="0"/>
    <motor ctrllimited="false"/>
  </default>

  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <worldbody>
    <light pos="0 0 1.5" dir="0 0 -1"/>
    <camera name="side" pos="0.55 -0.55 0.4" xyaxes="0.707 0.707 0 -0.3 0.3 0.9"/>
    <geom name="table" type="plane" size="0.4 0.4 0.01" rgba="0.85 0.85 0.85 1"/>

    <body name="hand" pos="0 0 0">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="z" type="slide" axis="0 0 1"/>
      <joint name="yaw" type="hinge" axis="0 0 1"/>
      <geom name="palm" type="box" size="0.015 0.03 0.01" pos="0 0 0.035" mass="0.4" rgba="0.2 0.4 0.8 1"/>
      <geom name="fingers" type="box" size="0.012 0.025 0.012" pos="0 0 0.015" mass="0.05" rgba="0.3 0.3 0.3 1"/>
      <body name="object" pos="0 0 0">
        <!-- Half length 0.05 m along x, radius 0.02 m: its lowest point is 0.02 m below the hand's origin. -->
        <geom name="object" type="capsule" fromto="-0.05 0 0 0.05 0 0" size="0.02" mass="0.1" rgba="0.9 0.5 0.1 1"/>
      </body>
    </body>

    <body name="target" mocap="true" pos="0 0 0.02">
      <geom name="target" type="capsule" fromto="-0.05 0 0 0.05 0 0" size="0.02" rgba="0.1 0.8 0.2 0.35"/>
    </body>
  </worldbody>

  <contact>
    <pair geom1="object" geom2="table"/>
  </contact>

  <actuator>
    <motor name="fx" joint="x"/>
    <motor name="fy" joint="y"/>
    <motor name="fz" joint="z"/>
    <motor name="tyaw" joint="yaw"/>
  </actuator>
</mujoco>
