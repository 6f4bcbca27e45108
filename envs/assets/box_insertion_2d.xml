<!-- 2-D box insertion (seed 002). A 40 mm square box moves in the x-z plane only:
     two slides (x, z) and a hinge about y, so y is locked by construction.
     The box is driven by a Cartesian velocity-tracking controller
     (envs/box_insertion_2d.py applies D * v_des + gravity compensation through
     xfrc_applied; the joints' damping D supplies the -D * v term implicitly).
     The hole is a mocap body: 44 mm wide (2 mm clearance per side), 30 mm deep,
     rim at z = 0 of the hole frame. Only primitive geoms, three contact pairs. -->
<mujoco model="box_insertion_2d">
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
    <material name="box" rgba="0.85 0.45 0.1 1"/>
  </asset>

  <worldbody>
    <light pos="0 -0.5 0.6" dir="0 0.6 -1"/>
    <body name="hole" mocap="true" pos="0 0 0">
      <!-- Walls: their tops (z = 0) are the table; 0.2 m wide on each side of the hole. -->
      <geom name="wall_left" type="box" size="0.1 0.05 0.015" pos="-0.122 0 -0.015" material="plate"/>
      <geom name="wall_right" type="box" size="0.1 0.05 0.015" pos="0.122 0 -0.015" material="plate"/>
      <geom name="bottom" type="plane" size="0.25 0.05 0.01" pos="0 0 -0.03" material="plate"/>
    </body>
    <!-- Mass and inertia: box plus the wrist that holds it, what the controller moves. -->
    <body name="box" pos="0 0 0">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="z" type="slide" axis="0 0 1"/>
      <joint name="rot_y" type="hinge" axis="0 1 0"/>
      <inertial pos="0 0 0" mass="1.0" diaginertia="0.004 0.004 0.004"/>
      <geom name="box" type="box" size="0.02 0.02 0.02" material="box"/>
    </body>
  </worldbody>

  <contact>
    <pair geom1="box" geom2="wall_left"/>
    <pair geom1="box" geom2="wall_right"/>
    <pair geom1="box" geom2="bottom"/>
  </contact>
</mujoco>
