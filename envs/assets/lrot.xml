<!-- L-shape insertion-push-rotation, "LRot" (seed 002). A twist lock.

     The L: a rectangular foot (56 x 24 x 15 mm) with a cylindrical shaft standing
     on its rear end (a capsule, radius 6 mm: MJX has no cylinder-box collision).
     The body frame's origin is on the shaft's axis at the foot's mid-height; the
     foot points along body +x. A free body under Cartesian velocity tracking
     (envs/lrot.py), held by the shaft: mass and inertia are those of L + wrist.

     The hole (a mocap body, hole frame: z up, top of the plate at z = 0) has
     three layers:
       layer 2 (top, z in [-15, 0] mm): the insertion opening, 30 x 62 mm, which
         takes the foot pointing -y with the shaft at y = 0, and from it a 16 mm
         slot along +y that takes only the shaft, ending at y = 86 mm;
       layer 1 (z in [-35, -15] mm): a 30 mm channel along y under the opening and
         the slot, and at the slot's end a pocket on the +x side in which the foot
         can swing from -y to +x (only within about 3 mm of the end of the slot);
       the base (z = -35 mm), a plane.
     Insert the foot through the opening, push it along the channel until the shaft
     meets the end of the slot, then rotate it 90 degrees about z: the foot then lies
     under layer 2, locked. Goal: shaft at (0, 80 mm), foot on the base, pointing +x.
     Only primitive geoms and explicit contact pairs. -->
<mujoco model="lrot">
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
    <material name="layer2" rgba="0.55 0.55 0.6 0.6"/>
    <material name="layer1" rgba="0.45 0.5 0.6 1"/>
    <material name="base" rgba="0.35 0.4 0.45 1"/>
    <material name="peg" rgba="0.85 0.45 0.1 1"/>
  </asset>

  <worldbody>
    <light pos="0 -0.4 0.6" dir="0 0.5 -1"/>
    <body name="hole" mocap="true" pos="0 0 0">
      <!-- Both layers: left of the channel and behind the opening. -->
      <geom name="wall_left" type="box" size="0.0925 0.225 0.0175" pos="-0.1075 0.025 -0.0175" material="layer1"/>
      <geom name="wall_back" type="box" size="0.1075 0.0735 0.0175" pos="0.0925 -0.1265 -0.0175" material="layer1"/>
      <!-- Layer 2: right of the opening and slot, the slot's two sides, beyond the slot's end. -->
      <geom name="roof_right" type="box" size="0.0925 0.1515 0.0075" pos="0.1075 0.0985 -0.0075" material="layer2"/>
      <geom name="roof_slot_left" type="box" size="0.0035 0.0385 0.0075" pos="-0.0115 0.0475 -0.0075" material="layer2"/>
      <geom name="roof_slot_right" type="box" size="0.0035 0.0385 0.0075" pos="0.0115 0.0475 -0.0075" material="layer2"/>
      <geom name="roof_front" type="box" size="0.015 0.082 0.0075" pos="0 0.168 -0.0075" material="layer2"/>
      <!-- Layer 1: beyond the channel's end, right of the pocket, right of the channel before the pocket. -->
      <geom name="cavity_front" type="box" size="0.1075 0.077 0.01" pos="0.0925 0.173 -0.025" material="layer1"/>
      <geom name="cavity_right" type="box" size="0.073 0.0745 0.01" pos="0.127 0.0215 -0.025" material="layer1"/>
      <geom name="cavity_side" type="box" size="0.0195 0.0395 0.01" pos="0.0345 -0.0135 -0.025" material="layer1"/>
      <geom name="base" type="plane" size="0.25 0.25 0.01" pos="0 0 -0.035" material="base"/>
    </body>
    <body name="lpeg" pos="0 0 0.1">
      <freejoint name="lpeg"/>
      <inertial pos="0 0 0" mass="1.0" diaginertia="0.004 0.004 0.004"/>
      <geom name="foot" type="box" size="0.028 0.012 0.0075" pos="0.022 0 0" material="peg"/>
      <geom name="shaft" type="capsule" size="0.006" fromto="0 0 0.0135 0 0 0.0935" material="peg"/>
    </body>
  </worldbody>

  <contact>
    <pair geom1="foot" geom2="wall_left"/>
    <pair geom1="foot" geom2="wall_back"/>
    <pair geom1="foot" geom2="roof_right"/>
    <pair geom1="foot" geom2="roof_slot_left"/>
    <pair geom1="foot" geom2="roof_slot_right"/>
    <pair geom1="foot" geom2="roof_front"/>
    <pair geom1="foot" geom2="cavity_front"/>
    <pair geom1="foot" geom2="cavity_right"/>
    <pair geom1="foot" geom2="cavity_side"/>
    <pair geom1="foot" geom2="base"/>
    <pair geom1="shaft" geom2="roof_slot_left"/>
    <pair geom1="shaft" geom2="roof_slot_right"/>
    <pair geom1="shaft" geom2="roof_front"/>
    <pair geom1="shaft" geom2="roof_right"/>
    <pair geom1="shaft" geom2="wall_left"/>
    <pair geom1="shaft" geom2="wall_back"/>
  </contact>
</mujoco>
