<!-- A 7-DoF Franka Emika Panda arm with a fixed hand, torque-controlled through its joint motors, on a
     table: the arm of the insertion tasks on the arm (envs/insertion_arm.py builds each task's model from
     this file and the floating task's XML). A held part goes on the hand at the site "mount": its geoms
     become geoms of the hand in that site's frame, and the site takes the part's name.

     Sources of the numbers:
     - Kinematics: the modified (Craig) Denavit-Hartenberg table of the Franka
       Control Interface documentation, "robot and interface specifications":
         joint  a (m)     d (m)   alpha (rad)
           1    0         0.333    0
           2    0         0       -pi/2
           3    0         0.316    pi/2
           4    0.0825    0        pi/2
           5   -0.0825    0.384   -pi/2
           6    0         0        pi/2
           7    0.088     0        pi/2
        flange  0         0.107    0
       Frame i follows frame i-1 by RotX(alpha) TransX(a) TransZ(d) RotZ(q_i),
       so body i sits at pos = (a, -d sin(alpha), d cos(alpha)) with
       quat = (cos(alpha/2), sin(alpha/2), 0, 0), its hinge about its own z.
       The hand is mounted on the flange turned -pi/4 about z, its fingertip
       centre (TCP) 0.1034 m along the flange's z (same specifications).
     - Joint ranges (rad) and torque limits (N m): the same specifications.
     - Link masses (kg): approximate values (4.97, 0.65, 3.23, 3.59, 1.23,
       1.67, 0.74; hand 0.73). Each link's mass sits on one capsule spanning
       the link, and MuJoCo derives the inertia from it: the inertias are
       those of solid capsules, not identified ones. The controller uses this
       model's own bias forces, so its gravity compensation is exact here.
     - Joint damping and armature: modest values of this model's own, for
       stability at the 2.5 ms step; they are not Franka's.

     Collision: every arm geom has contype = conaffinity = 0; only a held part collides, through its
     task's explicit contact pairs. The world frame is the receptacle's: the arm's base stands on the
     table 0.5 m behind it. -->
<mujoco model="panda_arm">
  <compiler angle="radian" inertiafromgeom="true"/>

  <default>
    <!-- Contact parameters as the peg's (peg_insertion.xml), for a pair a task adds with an arm geom. -->
    <geom contype="0" conaffinity="0" condim="3" friction="0.4 0.005 0.0001"
          solref="0.005 1" solimp="0.95 0.99 0.0005"/>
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

  <!-- The table's texture and material are the insertion tasks' floor's: where a task defines them by
       these names, the task's are used. -->
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.2 0.3 0.4" rgb2="0.3 0.4 0.5" width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="8 8"/>
    <material name="arm" rgba="0.92 0.92 0.95 1"/>
    <material name="dark" rgba="0.2 0.2 0.22 1"/>
  </asset>

  <worldbody>
    <light pos="0 -0.6 1.2" dir="0 0.4 -1"/>
    <!-- Visual table only: it collides with nothing. -->
    <geom name="floor" type="plane" size="1 1 0.01" pos="-0.3 0 -0.0255" material="grid"/>
    <!-- The arm's base (link 0) stands on the table 0.5 m behind the receptacle: a geom of the world (a
         fixed body would only deepen the kinematic tree that MJX unrolls). -->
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
                    <!-- Mount: the held part's frame, 0.12 m from the flange (a 60 mm peg's top 25 mm
                         between the fingers), turned pi about x so that its z is up when the hand points
                         down. -->
                    <site name="mount" pos="0 0 0.12" quat="0 1 0 0" size="0.003"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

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
