<!-- Bimanual insertion (HinDRL): two floating end effectors (envs/bimanual_insertion.py), no arms and no
     table. Each is one free body that the task drives by an applied wrench at its centre of mass (a
     Cartesian controller that also cancels its weight, as an arm's would). The peg hand's frame has its
     origin at the peg's tip and +x along the peg; the socket hand's frame has its origin at the centre of
     the hole's mouth and +x into the hole. At yaw 0 both x axes are world +x: the peg hand starts on the
     -x side, the socket hand on the +x side, the mouth facing the peg.
     The peg is a 20 mm square box, 70 mm long; the hole is 25 mm square (2.5 mm clearance per side) and
     35 mm deep, four box walls and a bottom. Contacts: only the listed pairs, the peg with each wall and
     the bottom (box-box: four candidate contacts each); every other geom is visual (contype 0). -->
<mujoco model="bimanual_insertion">
  <option timestep="0.002" iterations="4" ls_iterations="4" integrator="implicitfast" cone="pyramidal" impratio="10">
    <flag warmstart="disable"/>
  </option>

  <default>
    <geom contype="0" conaffinity="0" condim="3" friction="0.3 0.005 0.0001" solref="0.005 1"/>
  </default>

  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <worldbody>
    <light pos="0 0 1.5" dir="0 0 -1"/>
    <camera name="side" pos="0 -0.6 0.45" xyaxes="1 0 0 0 0.45 0.9"/>

    <body name="peg_hand" pos="-0.1 0 0.3">
      <freejoint name="peg_hand"/>
      <!-- The peg's front face is centred on the frame's origin: the tip. -->
      <geom name="peg" type="box" size="0.035 0.01 0.01" pos="-0.035 0 0" mass="0.05" rgba="0.9 0.5 0.1 1"/>
      <geom name="peg_palm" type="box" size="0.01 0.03 0.03" pos="-0.08 0 0" mass="0.45" rgba="0.2 0.4 0.8 1"/>
    </body>

    <body name="socket_hand" pos="0.1 0 0.3">
      <freejoint name="socket_hand"/>
      <geom name="wall_left" type="box" size="0.0175 0.0025 0.015" pos="0.0175 0.015 0" mass="0.02"
            rgba="0.3 0.7 0.3 1"/>
      <geom name="wall_right" type="box" size="0.0175 0.0025 0.015" pos="0.0175 -0.015 0" mass="0.02"
            rgba="0.3 0.7 0.3 1"/>
      <geom name="wall_top" type="box" size="0.0175 0.0125 0.0025" pos="0.0175 0 0.015" mass="0.02"
            rgba="0.3 0.7 0.3 1"/>
      <geom name="wall_bottom" type="box" size="0.0175 0.0125 0.0025" pos="0.0175 0 -0.015" mass="0.02"
            rgba="0.3 0.7 0.3 1"/>
      <geom name="socket_floor" type="box" size="0.0025 0.0175 0.0175" pos="0.0375 0 0" mass="0.02"
            rgba="0.2 0.5 0.2 1"/>
      <geom name="socket_palm" type="box" size="0.01 0.03 0.03" pos="0.05 0 0" mass="0.4" rgba="0.2 0.4 0.8 1"/>
    </body>
  </worldbody>

  <contact>
    <pair geom1="peg" geom2="wall_left"/>
    <pair geom1="peg" geom2="wall_right"/>
    <pair geom1="peg" geom2="wall_top"/>
    <pair geom1="peg" geom2="wall_bottom"/>
    <pair geom1="peg" geom2="socket_floor"/>
  </contact>
</mujoco>
