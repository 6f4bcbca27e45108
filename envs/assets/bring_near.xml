<!-- Bring near (HinDRL): a floating parallel gripper over a table (envs/bring_near.py). The hand moves
     on three world-aligned slide joints and a yaw hinge, driven by a Cartesian velocity controller that
     also cancels the hand's weight (an arm's controller would); its frame's origin is the grasp centre,
     between the pads. Each finger slides along the hand's y axis under a force set by the grip command.
     The object is a free box on the table (the task makes it a cube, or a bar for the orient variant, and
     drops the yaw hinge where orientation does not matter). The target is a mocap marker, visual only.
     Contacts: only the listed pairs (each pad with the object, the object with the table); the hand's
     z limit keeps the pads above the table, so they need no pair with it. -->
<mujoco model="bring_near">
  <option timestep="0.002" iterations="4" ls_iterations="4" integrator="implicitfast" cone="pyramidal" impratio="20">
    <flag warmstart="disable"/>
  </option>

  <default>
    <geom contype="0" conaffinity="0" condim="3" friction="1 0.005 0.0001" solref="0.01 1"/>
    <joint limited="true" damping="0" armature="0"/>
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
      <joint name="x" type="slide" axis="1 0 0" range="-0.3 0.3"/>
      <joint name="y" type="slide" axis="0 1 0" range="-0.3 0.3"/>
      <!-- The pads reach 2 cm below the grasp centre: z >= 0.022 keeps them off the table. -->
      <joint name="z" type="slide" axis="0 0 1" range="0.022 0.35"/>
      <joint name="yaw" type="hinge" axis="0 0 1" limited="false"/>
      <geom name="palm" type="box" size="0.012 0.055 0.008" pos="0 0 0.03" mass="0.4" rgba="0.2 0.4 0.8 1"/>
      <!-- Finger joints: 0 is fully open (the pads' inner faces 4 cm either side of the centre), positive
           closes; 0.038 leaves the pads 2 mm apart. -->
      <body name="finger_left" pos="0 0.045 0">
        <joint name="finger_left" type="slide" axis="0 -1 0" range="0 0.038" damping="20"/>
        <geom name="pad_left" type="box" size="0.012 0.005 0.02" mass="0.05" friction="1.5 0.005 0.0001"
              rgba="0.3 0.3 0.3 1"/>
      </body>
      <body name="finger_right" pos="0 -0.045 0">
        <joint name="finger_right" type="slide" axis="0 1 0" range="0 0.038" damping="20"/>
        <geom name="pad_right" type="box" size="0.012 0.005 0.02" mass="0.05" friction="1.5 0.005 0.0001"
              rgba="0.3 0.3 0.3 1"/>
      </body>
    </body>

    <body name="object" pos="0 0 0.02">
      <freejoint name="object"/>
      <geom name="object" type="box" size="0.02 0.02 0.02" mass="0.05" rgba="0.9 0.5 0.1 1"/>
    </body>

    <body name="target" mocap="true" pos="0 0 0.15">
      <geom name="target" type="box" size="0.02 0.02 0.02" rgba="0.1 0.8 0.2 0.35"/>
    </body>
  </worldbody>

  <contact>
    <pair geom1="pad_left" geom2="object"/>
    <pair geom1="pad_right" geom2="object"/>
    <pair geom1="object" geom2="table"/>
  </contact>

  <actuator>
    <motor name="fx" joint="x"/>
    <motor name="fy" joint="y"/>
    <motor name="fz" joint="z"/>
    <motor name="tyaw" joint="yaw"/>
    <motor name="grip_left" joint="finger_left"/>
    <motor name="grip_right" joint="finger_right"/>
  </actuator>
</mujoco>
