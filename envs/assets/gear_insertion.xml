<!-- Gear onto a double-flat shaft. The gear is the end effector: a free body driven by the
     task-space impedance controller of envs/insertion.py (wrench through xfrc_applied, damping
     as joint damping). The shaft is a mocap body so its pose is per-env data, not model.
     Shaft frame: z up, the shaft's end face at z = 0.

     Fit: the shaft is a 16 x 8 mm box (a double-flat "DD" shaft); the gear's bore, 16.6 x 8.6 mm,
     takes it with 0.3 mm clearance per side and about 2.1 degrees of yaw play, and only every
     180 degrees. The bore is blind: the gear seats when its hub cap reaches the shaft's end.
     Press fit: four soft bumps (spheres) on the shaft's flats stand 0.3 mm proud of the bore's long
     walls, 3.5 mm above where the walls' lower edge ends up. The walls must squeeze over them
     (a soft, frictionless contact: about 4 N of push) and stay squeezed down to the seat; without a
     firm push the gear stops on the bumps, 4.3 mm short of the seat.
     Only primitive geoms: five box-box and four sphere-box contact pairs. -->
<mujoco model="gear_insertion">
  <!-- As the peg's, but up to 4 Newton iterations (the solver stops once converged): at 2, a gear
       jammed askew on the tight shaft blew up in 13 of 1000 of the DMP prior's episodes, at 3 in 1;
       at 4 in none of 1000 expert and 1000 prior episodes (2% slower than 2 on a CPU). -->
  <option timestep="0.0025" iterations="4" ls_iterations="4" cone="pyramidal"
          solver="Newton" integrator="implicitfast">
    <flag eulerdamp="disable" warmstart="disable"/>
  </option>

  <default>
    <!-- Geoms collide only through the explicit pairs below. -->
    <geom contype="0" conaffinity="0"/>
    <!-- Stiff contacts (explicit pairs take their parameters from here, not from the geoms):
         time constant 4 x timestep and hard impedance, so the gear cannot sink past the 0.3 mm
         clearance or slide over the shaft's edge. -->
    <pair condim="3" friction="0.4 0.4 0.005 0.0001 0.0001" solref="0.01 1" solimp="0.95 0.99 0.0005"/>
  </default>

  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.2 0.3 0.4" rgb2="0.3 0.4 0.5" width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="8 8"/>
    <material name="plate" rgba="0.55 0.55 0.6 1"/>
    <material name="shaft" rgba="0.7 0.7 0.75 1"/>
    <material name="rib" rgba="0.8 0.3 0.3 1"/>
    <material name="gear" rgba="0.85 0.65 0.1 1"/>
  </asset>

  <worldbody>
    <light pos="0 -0.3 0.6" dir="0 0.4 -1"/>
    <!-- Visual floor only: it collides with nothing. -->
    <geom name="floor" type="plane" size="0.3 0.3 0.01" pos="0 0 -0.0305" material="grid"/>
    <!-- Gear: hub walls round a blind 16.6 x 8.6 mm bore, 16 mm long; origin at the ring's centre.
         Mass and inertia are those of gear plus wrist, what the impedance controller moves.
         The gear comes first so its free joint is qpos[:7]. -->
    <body name="gear" pos="0 0 0.1">
      <freejoint name="gear"/>
      <inertial pos="0 0 0" mass="1.0" diaginertia="0.004 0.004 0.004"/>
      <geom name="wall_py" type="box" size="0.0123 0.002 0.008" pos="0 0.0063 0" material="gear"/>
      <geom name="wall_ny" type="box" size="0.0123 0.002 0.008" pos="0 -0.0063 0" material="gear"/>
      <geom name="wall_px" type="box" size="0.002 0.0043 0.008" pos="0.0103 0 0" material="gear"/>
      <geom name="wall_nx" type="box" size="0.002 0.0043 0.008" pos="-0.0103 0 0" material="gear"/>
      <geom name="cap" type="box" size="0.0083 0.0043 0.0015" pos="0 0 0.0065" material="gear"/>
      <!-- Visual only: the gear's web and teeth (the web carries the gear's mass on the arm,
           envs/gear_insertion_arm.py). -->
      <geom name="web" type="cylinder" size="0.024 0.003" pos="0 0 0.005" material="gear"/>
      <geom type="box" size="0.0265 0.0025 0.003" pos="0 0 0.005" euler="0 0 0" material="gear"/>
      <geom type="box" size="0.0265 0.0025 0.003" pos="0 0 0.005" euler="0 0 30" material="gear"/>
      <geom type="box" size="0.0265 0.0025 0.003" pos="0 0 0.005" euler="0 0 60" material="gear"/>
      <geom type="box" size="0.0265 0.0025 0.003" pos="0 0 0.005" euler="0 0 90" material="gear"/>
      <geom type="box" size="0.0265 0.0025 0.003" pos="0 0 0.005" euler="0 0 120" material="gear"/>
      <geom type="box" size="0.0265 0.0025 0.003" pos="0 0 0.005" euler="0 0 150" material="gear"/>
    </body>
    <!-- Shaft: 16 x 8 mm, 30 mm tall, end face at z = 0 of the shaft frame, on a base plate. -->
    <body name="shaft" mocap="true" pos="0 0 0">
      <geom name="shaft" type="box" size="0.008 0.004 0.015" pos="0 0 -0.015" material="shaft"/>
      <!-- Press-fit bumps: radius 1.5 mm, 0.3 mm proud of the bore wall (y = 4.3 mm), centres at
           z = -9.5 mm. Soft and frictionless (see the contact pairs). -->
      <geom name="bump_py_l" type="sphere" size="0.0015" pos="-0.004 0.0031 -0.0095" material="rib"/>
      <geom name="bump_py_r" type="sphere" size="0.0015" pos="0.004 0.0031 -0.0095" material="rib"/>
      <geom name="bump_ny_l" type="sphere" size="0.0015" pos="-0.004 -0.0031 -0.0095" material="rib"/>
      <geom name="bump_ny_r" type="sphere" size="0.0015" pos="0.004 -0.0031 -0.0095" material="rib"/>
      <geom name="base" type="cylinder" size="0.04 0.002" pos="0 0 -0.0285" material="plate"/>
    </body>
  </worldbody>

  <contact>
    <pair geom1="wall_py" geom2="shaft"/>
    <pair geom1="wall_ny" geom2="shaft"/>
    <pair geom1="wall_px" geom2="shaft"/>
    <pair geom1="wall_nx" geom2="shaft"/>
    <pair geom1="cap" geom2="shaft"/>
    <!-- The press fit: soft and frictionless (condim 1). solref is direct (per unit mass):
         stiffness 2500/0.8^2 1/s^2, damping 300/0.8 1/s, about 3 x critical, so that a fast
         approach cannot coast over the bumps and the static push decides; impedance 0.8. -->
    <pair geom1="wall_py" geom2="bump_py_l" condim="1" solref="-2500 -300" solimp="0.8 0.8 0.001"/>
    <pair geom1="wall_py" geom2="bump_py_r" condim="1" solref="-2500 -300" solimp="0.8 0.8 0.001"/>
    <pair geom1="wall_ny" geom2="bump_ny_l" condim="1" solref="-2500 -300" solimp="0.8 0.8 0.001"/>
    <pair geom1="wall_ny" geom2="bump_ny_r" condim="1" solref="-2500 -300" solimp="0.8 0.8 0.001"/>
  </contact>
</mujoco>
