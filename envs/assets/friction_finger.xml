<!-- Variable-friction two-finger hand (Yale OpenHand Model VF, seed 001), seen from the top.
     The hand works in the horizontal x-y plane: gravity (-z) is normal to it and, with planar joints,
     does no work; the object is carried by the grip alone, as in the thesis' top-view kinematic model.
     Left finger joint at (0, 0), right at (0.062, 0); each finger is a 115 mm box along its body x
     axis (the hinge angle is the finger's angle to the world x axis), its contact face 9 mm from the
     joint axis on the side facing the other finger. The 25 mm, 60 g square object moves on slide x,
     slide y and hinge z; it collides through four 2 mm corner spheres (its outline is exact, a flat
     face gives two contacts, a corner one), so there are 8 candidate contacts in all, as explicit
     pairs. Friction per pair is overwritten every step by envs/friction_finger.py (the finger
     surface's state); the values below are only the high-friction defaults. Explicit pairs do not
     inherit geom solref/solimp/friction, so they are set on each pair. -->
<mujoco model="friction_finger">
  <option timestep="0.002" iterations="4" ls_iterations="8" cone="elliptic" solver="Newton"
          gravity="0 0 -9.81">
    <flag warmstart="disable"/>
  </option>

  <default>
    <geom contype="0" conaffinity="0"/>
    <!-- Stiff contact: time constant 2.5 x timestep; the grip force is a few newtons. -->
    <pair condim="3" friction="1.2 1.2 0.005 0.0001 0.0001" solref="0.005 1" solimp="0.95 0.99 0.0005"/>
    <!-- Dynamixel XM430 through its gearbox: the reflected rotor inertia dominates the finger's. -->
    <joint armature="0.005" damping="0.01"/>
  </default>

  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <asset>
    <material name="finger" rgba="0.9 0.8 0.2 1"/>
    <material name="object" rgba="0.55 0.3 0.75 1"/>
    <material name="palm" rgba="0.4 0.4 0.45 1"/>
  </asset>

  <worldbody>
    <light pos="0.03 0.06 0.5" dir="0 0 -1"/>
    <geom name="palm" type="box" size="0.045 0.01 0.005" pos="0.031 -0.012 -0.01" material="palm"/>
    <body name="left_finger" pos="0 0 0">
      <joint name="left" type="hinge" axis="0 0 1" limited="true" range="10 170"/>
      <inertial pos="0.0575 0 0" mass="0.0375" diaginertia="1e-6 4.1e-5 4.1e-5"/>
      <geom name="left_pad" type="box" size="0.0575 0.009 0.009" pos="0.0575 0 0" material="finger"/>
    </body>
    <body name="right_finger" pos="0.062 0 0">
      <joint name="right" type="hinge" axis="0 0 1" limited="true" range="10 170"/>
      <inertial pos="0.0575 0 0" mass="0.0375" diaginertia="1e-6 4.1e-5 4.1e-5"/>
      <geom name="right_pad" type="box" size="0.0575 0.009 0.009" pos="0.0575 0 0" material="finger"/>
    </body>
    <body name="object" pos="0 0 0">
      <joint name="object_x" type="slide" axis="1 0 0" armature="0" damping="0"/>
      <joint name="object_y" type="slide" axis="0 1 0" armature="0" damping="0"/>
      <joint name="object_angle" type="hinge" axis="0 0 1" armature="0" damping="0"/>
      <!-- 25 mm cube, 60 g: I = m a^2 / 6. -->
      <inertial pos="0 0 0" mass="0.06" diaginertia="6.25e-6 6.25e-6 6.25e-6"/>
      <geom name="object" type="box" size="0.0125 0.0125 0.0125" material="object"/>
      <geom name="corner0" type="sphere" size="0.002" pos="0.0105 0.0105 0" material="object"/>
      <geom name="corner1" type="sphere" size="0.002" pos="-0.0105 0.0105 0" material="object"/>
      <geom name="corner2" type="sphere" size="0.002" pos="-0.0105 -0.0105 0" material="object"/>
      <geom name="corner3" type="sphere" size="0.002" pos="0.0105 -0.0105 0" material="object"/>
    </body>
    <body name="goal" mocap="true" pos="0 0.06 0">
      <geom name="goal" type="box" size="0.0125 0.0125 0.001" pos="0 0 -0.014" rgba="0.2 0.8 0.2 0.5"/>
    </body>
  </worldbody>

  <contact>
    <!-- Pair order matters: envs/friction_finger.py sets rows 0-3 (left) and 4-7 (right). -->
    <pair name="left0" geom1="corner0" geom2="left_pad"/>
    <pair name="left1" geom1="corner1" geom2="left_pad"/>
    <pair name="left2" geom1="corner2" geom2="left_pad"/>
    <pair name="left3" geom1="corner3" geom2="left_pad"/>
    <pair name="right0" geom1="corner0" geom2="right_pad"/>
    <pair name="right1" geom1="corner1" geom2="right_pad"/>
    <pair name="right2" geom1="corner2" geom2="right_pad"/>
    <pair name="right3" geom1="corner3" geom2="right_pad"/>
  </contact>

  <actuator>
    <!-- Torques computed by the env each physics step: PD on the leading finger, a closing torque on the other. -->
    <motor name="left" joint="left" gear="1"/>
    <motor name="right" joint="right" gear="1"/>
  </actuator>
</mujoco>
