<!-- Square peg-in-hole. The peg is the end effector: a free body driven by a
     task-space impedance controller (envs/peg_insertion.py applies the wrench
     through xfrc_applied; joint damping supplies the implicit damping term).
     The hole is a mocap body so its pose is per-env data, not model.
     Only primitive boxes and five explicit contact pairs. -->
<mujoco model="peg_insertion">
  <option timestep="0.0025" iterations="2" ls_iterations="4" cone="pyramidal"
          solver="Newton" integrator="implicitfast">
    <flag eulerdamp="disable" warmstart="disable"/>
  </option>

  <default>
    <!-- Stiff contacts: time constant 2 x timestep, hard impedance, so a
         peg resting on the rim cannot sink past the 0.5 mm clearance. -->
    <geom contype="0" conaffinity="0" condim="3" friction="0.4 0.005 0.0001"
          solref="0.005 1" solimp="0.95 0.99 0.0005"/>
  </default>

  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.2 0.3 0.4" rgb2="0.3 0.4 0.5" width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="8 8"/>
    <material name="plate" rgba="0.55 0.55 0.6 1"/>
    <material name="peg" rgba="0.85 0.45 0.1 1"/>
  </asset>

  <worldbody>
    <light pos="0 -0.3 0.6" dir="0 0.4 -1"/>
    <!-- Visual floor only: it collides with nothing. -->
    <geom name="floor" type="plane" size="0.3 0.3 0.01" pos="0 0 -0.0255" material="grid"/>
    <!-- Hole: 21 mm square opening (peg 20 mm: 0.5 mm clearance per side),
         25 mm deep, rim at z = 0 of the hole frame. -->
    <body name="hole" mocap="true" pos="0 0 0">
      <geom name="wall_px" type="box" size="0.01475 0.04 0.0125" pos="0.02525 0 -0.0125" material="plate"/>
      <geom name="wall_nx" type="box" size="0.01475 0.04 0.0125" pos="-0.02525 0 -0.0125" material="plate"/>
      <geom name="wall_py" type="box" size="0.0105 0.01475 0.0125" pos="0 0.02525 -0.0125" material="plate"/>
      <geom name="wall_ny" type="box" size="0.0105 0.01475 0.0125" pos="0 -0.02525 -0.0125" material="plate"/>
      <!-- The bottom is a plane (plane-box collision is cheaper than box-box); the walls keep
           the peg off it everywhere but inside the hole. -->
      <geom name="bottom" type="plane" size="0.04 0.04 0.01" pos="0 0 -0.025" material="plate"/>
    </body>
    <!-- Peg: 20 x 20 x 60 mm. Mass and inertia are those of peg plus wrist,
         what the impedance controller moves. -->
    <body name="peg" pos="0 0 0.1">
      <freejoint name="peg"/>
      <inertial pos="0 0 0" mass="1.0" diaginertia="0.004 0.004 0.004"/>
      <geom name="peg" type="box" size="0.01 0.01 0.03" material="peg"/>
    </body>
  </worldbody>

  <contact>
    <pair geom1="peg" geom2="wall_px"/>
    <pair geom1="peg" geom2="wall_nx"/>
    <pair geom1="peg" geom2="wall_py"/>
    <pair geom1="peg" geom2="wall_ny"/>
    <pair geom1="peg" geom2="bottom"/>
  </contact>
</mujoco>
