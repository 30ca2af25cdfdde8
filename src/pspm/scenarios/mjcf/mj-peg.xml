<!-- A peg into a hole: the proxy is a 20 g peg (an 8 mm x 8 mm square section, 40 mm long) on two
     slide joints (x, z) under gravity, above a block whose top is at z = 0, with a 10 mm wide, 40 mm
     deep hole centred on x = 0 (1 mm of clearance each side, its floor at z = -0.04).  The peg body's
     origin is its tip, which starts at x = -0.03, z = 0.03; friction 0.3 on every contact. -->
<mujoco model="mj-peg">
  <option timestep="0.001" integrator="Euler" gravity="0 0 -9.81"/>
  <default>
    <geom solref="0.004 1" solimp="0.95 0.99 0.001" friction="0.3 0.005 0.0001"/>
  </default>
  <worldbody>
    <!-- the block: two walls around the hole (z from -0.04 to 0) and its floor (top at z = -0.04) -->
    <geom name="left" type="box" pos="-0.035 0 -0.02" size="0.03 0.03 0.02" rgba="0.6 0.6 0.6 1"/>
    <geom name="right" type="box" pos="0.035 0 -0.02" size="0.03 0.03 0.02" rgba="0.6 0.6 0.6 1"/>
    <geom name="floor" type="box" pos="0 0 -0.05" size="0.065 0.03 0.01" rgba="0.5 0.5 0.5 1"/>
    <body name="peg" pos="-0.03 0 0.03">
      <joint name="peg_x" type="slide" axis="1 0 0"/>
      <joint name="peg_z" type="slide" axis="0 0 1"/>
      <geom name="peg" type="box" pos="0 0 0.02" size="0.004 0.004 0.02" mass="0.02" rgba="0.8 0.2 0.2 1"/>
    </body>
  </worldbody>
</mujoco>
