<!-- 3-D cube insertion (seed 002). A 40 mm cube on a free joint, driven by a
     Cartesian velocity-tracking controller (envs/cube_insertion_3d.py applies
     D * v_des + gravity compensation through xfrc_applied; the free joint's
     damping D supplies the -D * v term implicitly). The hole is a mocap body:
     44 mm square opening (2 mm clearance per side), 30 mm deep, rim at z = 0 of
     the hole frame. Only primitive geoms and five explicit contact pairs. -->
<mujoco model="cube_insertion_3d">
  <option timestep="0.004" iterations="2" ls_iterations="4" cone="pyramidal"
          solver="Newton" integrator="implicitfast">
    <flag eulerdamp="disable" warmstart="disable"/>
  </option>

  <default>
    <!-- Stiff contacts: time constant 2 x timestep, hard impedance. -->
    <geom contype="0" conaffinity="0" condim="3" friction="0.4 0.005 0.0001"
          solref="0.008 1" solimp="0.95 0.99 0.0005"/>
  </default>

  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <asset>
    <material name="plate" rgba="0.55 0.55 0.6 1"/>
    <material name="cube" rgba="0.85 0.45 0.1 1"/>
  </asset>

  <worldbody>
    <light pos="0 -0.4 0.6" dir="0 0.5 -1"/>
    <body name="hole" mocap="true" pos="0 0 0">
      <!-- A 0.44 m square plate with the hole in its middle; its top (z = 0) is the table. -->
      <geom name="wall_px" type="box" size="0.1 0.222 0.015" pos="0.122 0 -0.015" material="plate"/>
      <geom name="wall_nx" type="box" size="0.1 0.222 0.015" pos="-0.122 0 -0.015" material="plate"/>
      <geom name="wall_py" type="box" size="0.022 0.1 0.015" pos="0 0.122 -0.015" material="plate"/>
      <geom name="wall_ny" type="box" size="0.022 0.1 0.015" pos="0 -0.122 -0.015" material="plate"/>
      <!-- The bottom is a plane (plane-box is cheaper than box-box); the plate keeps the
           cube off it everywhere but inside the hole. -->
      <geom name="bottom" type="plane" size="0.25 0.25 0.01" pos="0 0 -0.03" material="plate"/>
    </body>
    <!-- Mass and inertia: cube plus the wrist that holds it, what the controller moves. -->
    <body name="cube" pos="0 0 0.1">
      <freejoint name="cube"/>
      <inertial pos="0 0 0" mass="1.0" diaginertia="0.004 0.004 0.004"/>
      <geom name="cube" type="box" size="0.02 0.02 0.02" material="cube"/>
    </body>
  </worldbody>

  <contact>
    <pair geom1="cube" geom2="wall_px"/>
    <pair geom1="cube" geom2="wall_nx"/>
    <pair geom1="cube" geom2="wall_py"/>
    <pair geom1="cube" geom2="wall_ny"/>
    <pair geom1="cube" geom2="bottom"/>
  </contact>
</mujoco>
