<!-- The gear onto its double-flat shaft on a 7-DoF arm: the arm of peg_insertion_arm.xml (the same
     Franka Emika Panda model: bodies, joints, limits, masses and motors; the sources of its numbers
     are given there), its fixed hand holding the gear of gear_insertion.xml
     rigidly, driven by an operational-space impedance controller through the arm's joint motors
     (envs/arm.py). The shaft, its geometry and the contact pairs and parameters are those of
     gear_insertion.xml (see there for the fit): a mocap body at the world origin, the
     arm's base on the table 0.5 m behind it. Only the part collides, through the explicit pairs
     below; every arm geom has contype = conaffinity = 0. -->
<mujoco model="gear_insertion_arm">
  <compiler angle="radian" inertiafromgeom="true"/>
  <!-- As gear_insertion.xml's: up to 4 Newton iterations (the solver stops once converged): at 2, a gear
       jammed askew on the tight shaft blew up in 13 of 1000 of the DMP prior's episodes, at 3 in 1;
       at 4 in none of 1000 expert and 1000 prior episodes (2% slower than 2 on a CPU). -->
  <option timestep="0.0025" iterations="4" ls_iterations="4" cone="pyramidal"
          solver="Newton" integrator="implicitfast">
    <flag eulerdamp="disable" warmstart="disable"/>
  </option>

  <default>
    <geom contype="0" conaffinity="0" condim="3" friction="0.4 0.005 0.0001"
          solref="0.005 1" solimp="0.95 0.99 0.0005"/>
    <!-- Stiff contacts (explicit pairs take their parameters from here, not from the geoms):
         time constant 4 x timestep and hard impedance, so the gear cannot sink past the 0.3 mm
         clearance or slide over the shaft's edge. -->
    <pair condim="3" friction="0.4 0.4 0.005 0.0001 0.0001" solref="0.01 1" solimp="0.95 0.99 0.0005"/>
    <default class="panda">
      <!-- Stiff joint limits (time constant 2 x timestep, as the contacts): at the wrist's full 12 N m
           a joint passes the end of its range by about 2 mrad, not 30. -->
      <joint type="hinge" axis="0 0 1" limited="true" damping="1.0" armature="0.1" solreflimit="0.005 1"/>
      <geom type="capsule" size="0.05" material="arm"/>
      <default class="wrist">
        <joint damping="0.2" armature="0.05"/>
        <geom size="0.04"/>
      </default>
    </default>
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
    <material name="arm" rgba="0.92 0.92 0.95 1"/>
    <material name="dark" rgba="0.2 0.2 0.22 1"/>
  </asset>

  <worldbody>
    <light pos="0 -0.6 1.2" dir="0 0.4 -1"/>
    <!-- Visual table only: it collides with nothing. -->
    <geom name="floor" type="plane" size="1 1 0.01" pos="-0.3 0 -0.0255" material="grid"/>
    <!-- Shaft: as gear_insertion.xml, at the world origin: 16 x 8 mm, 30 mm tall, end face at z = 0 of
         the shaft frame, on a base plate. -->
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

    <!-- The arm's base (link 0) stands on the table 0.5 m behind the hole: a geom of the world (a fixed
         body would only deepen the kinematic tree that MJX unrolls). -->
    <geom name="link0" type="capsule" fromto="-0.54 0 0.0045 -0.5 0 0.1745" size="0.07" material="arm"/>
    <!-- DH row 1: a 0, d 0.333, alpha 0 (from the base at -0.5 0 -0.0255). q1 in +-2.8973 rad, 87 N m. -->
    <body name="link1" pos="-0.5 0 0.3075" childclass="panda">
      <joint name="joint1" range="-2.8973 2.8973"/>
      <geom name="link1" fromto="0 0 -0.2 0 0 0" mass="4.97"/>
      <!-- DH row 2: a 0, d 0, alpha -pi/2. q2 in +-1.7628 rad, 87 N m. -->
      <body name="link2" pos="0 0 0" quat="0.70710678 -0.70710678 0 0">
        <joint name="joint2" range="-1.7628 1.7628"/>
        <geom name="link2" fromto="0 0 0 0 -0.08 0" mass="0.65"/>
        <!-- DH row 3: a 0, d 0.316, alpha pi/2. q3 in +-2.8973 rad, 87 N m. -->
        <body name="link3" pos="0 -0.316 0" quat="0.70710678 0.70710678 0 0">
          <joint name="joint3" range="-2.8973 2.8973"/>
          <geom name="link3" fromto="0 0 -0.2 0.0825 0 0" mass="3.23"/>
          <!-- DH row 4: a 0.0825, d 0, alpha pi/2. q4 in [-3.0718, -0.0698] rad, 87 N m. -->
          <body name="link4" pos="0.0825 0 0" quat="0.70710678 0.70710678 0 0">
            <joint name="joint4" range="-3.0718 -0.0698"/>
            <geom name="link4" fromto="0 0 0 -0.0825 0.2 0" mass="3.59"/>
            <!-- DH row 5: a -0.0825, d 0.384, alpha -pi/2. q5 in +-2.8973 rad, 12 N m. -->
            <body name="link5" pos="-0.0825 0.384 0" quat="0.70710678 -0.70710678 0 0">
              <joint name="joint5" class="wrist" range="-2.8973 2.8973"/>
              <geom name="link5" class="wrist" fromto="0 0 -0.22 0 0.03 -0.05" mass="1.23"/>
              <!-- DH row 6: a 0, d 0, alpha pi/2. q6 in [-0.0175, 3.7525] rad, 12 N m. -->
              <body name="link6" pos="0 0 0" quat="0.70710678 0.70710678 0 0">
                <joint name="joint6" class="wrist" range="-0.0175 3.7525"/>
                <geom name="link6" class="wrist" fromto="0 0 0 0.088 0 0" mass="1.67"/>
                <!-- DH row 7: a 0.088, d 0, alpha pi/2. q7 in +-2.8973 rad, 12 N m. -->
                <body name="link7" pos="0.088 0 0" quat="0.70710678 0.70710678 0 0">
                  <joint name="joint7" class="wrist" range="-2.8973 2.8973"/>
                  <geom name="link7" class="wrist" fromto="0 0 0 0 0 0.08" mass="0.74"/>
                  <!-- Flange: d 0.107 along link 7's z; the hand turned -pi/4 about it.
                       A fixed hand: its fingers are closed on the part, no finger joints. -->
                  <body name="hand" pos="0 0 0.107" quat="0.92387953 0 0 -0.38268343">
                    <geom name="hand" type="box" size="0.03 0.1 0.029" pos="0 0 0.029" mass="0.73" material="dark"/>
                    <geom name="finger_l" type="box" size="0.01 0.006 0.026" pos="0 0.016 0.084" mass="0.0" material="dark"/>
                    <geom name="finger_r" type="box" size="0.01 0.006 0.026" pos="0 -0.016 0.084" mass="0.0" material="dark"/>
                    <!-- TCP: the fingertip centre, 0.1034 m from the flange. -->
                    <site name="tcp" pos="0 0 0.1034" size="0.003"/>
                    <!-- Gear: the geoms of gear_insertion.xml's gear (its bore's walls and hub cap, the web and
                         teeth visual only), 0.1 kg on its web, as the peg of peg_insertion_arm.xml:
                         geoms of the hand (held rigidly; no body of their own, which would deepen the
                         tree), in a frame turned pi about x at the peg's place, so its z is up when the
                         hand points down. The site of that frame is the part's frame. The floating
                         part's 1 kg is part plus wrist; here the arm's links are the wrist. -->
                    <frame pos="0 0 0.12" quat="0 1 0 0">
                      <geom mass="0" name="wall_py" type="box" size="0.0123 0.002 0.008" pos="0 0.0063 0" material="gear"/>
                      <geom mass="0" name="wall_ny" type="box" size="0.0123 0.002 0.008" pos="0 -0.0063 0" material="gear"/>
                      <geom mass="0" name="wall_px" type="box" size="0.002 0.0043 0.008" pos="0.0103 0 0" material="gear"/>
                      <geom mass="0" name="wall_nx" type="box" size="0.002 0.0043 0.008" pos="-0.0103 0 0" material="gear"/>
                      <geom mass="0" name="cap" type="box" size="0.0083 0.0043 0.0015" pos="0 0 0.0065" material="gear"/>
                      <!-- Visual only: the gear's web and teeth. -->
                      <geom mass="0.1" type="cylinder" size="0.024 0.003" pos="0 0 0.005" material="gear"/>
                      <geom mass="0" type="box" size="0.0265 0.0025 0.003" pos="0 0 0.005" euler="0 0 0" material="gear"/>
                      <geom mass="0" type="box" size="0.0265 0.0025 0.003" pos="0 0 0.005" euler="0 0 30" material="gear"/>
                      <geom mass="0" type="box" size="0.0265 0.0025 0.003" pos="0 0 0.005" euler="0 0 60" material="gear"/>
                      <geom mass="0" type="box" size="0.0265 0.0025 0.003" pos="0 0 0.005" euler="0 0 90" material="gear"/>
                      <geom mass="0" type="box" size="0.0265 0.0025 0.003" pos="0 0 0.005" euler="0 0 120" material="gear"/>
                      <geom mass="0" type="box" size="0.0265 0.0025 0.003" pos="0 0 0.005" euler="0 0 150" material="gear"/>
                      <site name="gear" size="0.003"/>
                    </frame>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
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

  <!-- Joint torque motors, ctrlrange the torque limits (N m) of the specifications. -->
  <actuator>
    <motor name="joint1" joint="joint1" ctrlrange="-87 87" ctrllimited="true"/>
    <motor name="joint2" joint="joint2" ctrlrange="-87 87" ctrllimited="true"/>
    <motor name="joint3" joint="joint3" ctrlrange="-87 87" ctrllimited="true"/>
    <motor name="joint4" joint="joint4" ctrlrange="-87 87" ctrllimited="true"/>
    <motor name="joint5" joint="joint5" ctrlrange="-12 12" ctrllimited="true"/>
    <motor name="joint6" joint="joint6" ctrlrange="-12 12" ctrllimited="true"/>
    <motor name="joint7" joint="joint7" ctrlrange="-12 12" ctrllimited="true"/>
  </actuator>
</mujoco>
