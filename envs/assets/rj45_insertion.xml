<!-- RJ-45-like connector into its socket. The plug is the end effector: a free body driven by the
     task-space impedance controller of envs/insertion.py (wrench through xfrc_applied, damping as
     joint damping). The socket is a mocap body so its pose is per-env data, not model.
     Socket frame: z up, the socket's face (rim) at z = 0, its floor at z = -14 mm.

     Fit: a 12 x 8 mm plug body (20 mm long, 14 mm of it goes in) into a 12.6 x 8.6 mm opening,
     0.3 mm clearance per side. A latch tab (3 x 2.5 x 5 mm) on the plug's +y face, starting 4 mm
     above its tip, runs in a 3.4 mm slot in the socket's +y wall (0.2 mm clearance per side): the
     plug goes in one way round only (turned 180 degrees the tab lands on the -y wall), with about
     1.8 degrees of yaw play.
     Latch: two soft bumps (spheres, radius 1 mm) in the slot's sides stand 0.3 mm into the tab's
     path just above where the tab's top ends up. The tab must push them aside (a soft,
     frictionless contact: about 4.5 N of push); the plug stops on them 6 mm short of the floor
     unless it is pushed firmly, and once past, the bumps snap over the tab's top edge and hold
     the plug down.
     Only primitive geoms: eight box-box, one plane-box and two sphere-box contact pairs. -->
<mujoco model="rj45_insertion">
  <!-- As the peg's, but up to 4 Newton iterations (the solver stops once converged): at 2, the tab
       rattling in its slot against the soft latch blew up in 3 of 1000 expert episodes, at 3 in 4 of
       1000 of the DMP prior's; at 4 in none of 1000 of each (15% slower than 2 on a CPU). -->
  <option timestep="0.0025" iterations="4" ls_iterations="4" cone="pyramidal"
          solver="Newton" integrator="implicitfast">
    <flag eulerdamp="disable" warmstart="disable"/>
  </option>

  <default>
    <!-- Geoms collide only through the explicit pairs below. -->
    <geom contype="0" conaffinity="0"/>
    <!-- Stiff contacts (explicit pairs take their parameters from here, not from the geoms):
         time constant 4 x timestep and hard impedance, so the plug cannot sink past the
         clearance or slide over the socket's edge. -->
    <pair condim="3" friction="0.4 0.4 0.005 0.0001 0.0001" solref="0.01 1" solimp="0.95 0.99 0.0005"/>
  </default>

  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.2 0.3 0.4" rgb2="0.3 0.4 0.5" width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="8 8"/>
    <material name="socket" rgba="0.25 0.25 0.28 1"/>
    <material name="bump" rgba="0.8 0.3 0.3 1"/>
    <material name="plug" rgba="0.8 0.85 0.9 0.9"/>
    <material name="cable" rgba="0.2 0.4 0.8 1"/>
  </asset>

  <worldbody>
    <light pos="0 -0.3 0.6" dir="0 0.4 -1"/>
    <!-- Visual floor only: it collides with nothing. -->
    <geom name="floor" type="plane" size="0.3 0.3 0.01" pos="0 0 -0.0145" material="grid"/>
    <!-- Plug: origin at the body's centre. Mass and inertia are those of plug plus wrist, what
         the impedance controller moves. The plug comes first so its free joint is qpos[:7]. -->
    <body name="plug" pos="0 0 0.1">
      <freejoint name="plug"/>
      <inertial pos="0 0 0" mass="1.0" diaginertia="0.004 0.004 0.004"/>
      <geom name="plug" type="box" size="0.006 0.004 0.01" material="plug"/>
      <geom name="tab" type="box" size="0.0015 0.00125 0.0025" pos="0 0.00525 -0.0035" material="plug"/>
      <!-- Visual only: the cable boot. -->
      <geom type="capsule" size="0.003 0.01" pos="0 0 0.02" material="cable"/>
    </body>
    <!-- Socket: walls 14 mm deep round the opening, the tab's slot in the +y wall. -->
    <body name="socket" mocap="true" pos="0 0 0">
      <geom name="wall_px" type="box" size="0.002 0.0083 0.007" pos="0.0083 0 -0.007" material="socket"/>
      <geom name="wall_nx" type="box" size="0.002 0.0083 0.007" pos="-0.0083 0 -0.007" material="socket"/>
      <geom name="wall_ny" type="box" size="0.0063 0.002 0.007" pos="0 -0.0063 -0.007" material="socket"/>
      <geom name="wall_py_l" type="box" size="0.0023 0.002 0.007" pos="-0.004 0.0063 -0.007" material="socket"/>
      <geom name="wall_py_r" type="box" size="0.0023 0.002 0.007" pos="0.004 0.0063 -0.007" material="socket"/>
      <!-- The floor is a plane (plane-box collision is cheaper than box-box); the walls keep the
           plug off it everywhere but inside the socket. -->
      <geom name="bottom" type="plane" size="0.02 0.02 0.01" pos="0 0 -0.014" material="socket"/>
      <!-- Latch bumps: radius 1 mm, in the slot's sides (x = +-1.7 mm), 0.3 mm into the tab's
           path (tab sides at x = +-1.5 mm), centres 0.5 mm above the seated tab's top edge. -->
      <geom name="bump_l" type="sphere" size="0.001" pos="-0.0022 0.00525 -0.0045" material="bump"/>
      <geom name="bump_r" type="sphere" size="0.001" pos="0.0022 0.00525 -0.0045" material="bump"/>
    </body>
  </worldbody>

  <contact>
    <pair geom1="plug" geom2="wall_px"/>
    <pair geom1="plug" geom2="wall_nx"/>
    <pair geom1="plug" geom2="wall_ny"/>
    <pair geom1="plug" geom2="wall_py_l"/>
    <pair geom1="plug" geom2="wall_py_r"/>
    <pair geom1="tab" geom2="wall_py_l"/>
    <pair geom1="tab" geom2="wall_py_r"/>
    <pair geom1="tab" geom2="wall_ny"/>
    <pair geom1="plug" geom2="bottom"/>
    <!-- The latch: soft and frictionless (condim 1). solref is direct (per unit mass):
         stiffness 2500/0.9^2 1/s^2, damping 300/0.9 1/s, about 3 x critical, so that a fast
         approach cannot coast over the bumps and the static push decides; impedance 0.9. -->
    <pair geom1="tab" geom2="bump_l" condim="1" solref="-2500 -300" solimp="0.9 0.9 0.001"/>
    <pair geom1="tab" geom2="bump_r" condim="1" solref="-2500 -300" solimp="0.9 0.9 0.001"/>
  </contact>
</mujoco>
