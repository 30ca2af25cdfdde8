<!-- A 0.5 kg box pushed across a table with friction (mu = 0.5: 2.45 N to slide it).  The proxy, a
     20 g sphere on a slide joint along x at the box's mid-height, pushes the box's -x face; the box
     is a free body under gravity.  The proxy's centre meets the box at x = 0. -->
<mujoco model="mj-box">
  <option timestep="0.004" integrator="Euler" gravity="0 0 -9.81"/>
  <default>
    <geom solref="0.008 1" solimp="0.95 0.99 0.001"/>
  </default>
  <worldbody>
    <geom name="table" type="plane" size="1 1 0.1" friction="0.5 0.005 0.0001" rgba="0.7 0.6 0.5 1"/>
    <body name="box" pos="0.04 0 0.03">
      <freejoint name="box"/>
      <geom name="box" type="box" size="0.03 0.03 0.03" mass="0.5" friction="0.5 0.005 0.0001"
            rgba="0.3 0.5 0.8 1"/>
    </body>
    <body name="proxy" pos="-0.05 0 0.03">
      <joint name="proxy_x" type="slide" axis="1 0 0"/>
      <geom name="proxy" type="sphere" size="0.01" mass="0.02" condim="1" rgba="0.8 0.2 0.2 1"/>
    </body>
  </worldbody>
</mujoco>
