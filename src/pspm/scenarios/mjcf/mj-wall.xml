<!-- The paper's virtual wall (Fig. 6) in MuJoCo: a 1 g proxy on a slide joint along x, a rigid,
     frictionless wall whose surface the proxy's centre meets at x = 0.  Compare haptic-contact. -->
<mujoco model="mj-wall">
  <option timestep="0.0005" integrator="Euler" gravity="0 0 0"/>
  <default>
    <geom condim="1" solref="0.002 1" solimp="0.99 0.999 0.001"/>
  </default>
  <worldbody>
    <!-- face at x = 0.004 (the proxy's radius): contact starts with the proxy's centre at 0 -->
    <geom name="wall" type="box" pos="0.054 0 0" size="0.05 0.05 0.05" rgba="0.6 0.6 0.6 1"/>
    <body name="proxy" pos="-0.05 0 0">
      <joint name="proxy_x" type="slide" axis="1 0 0"/>
      <geom name="proxy" type="sphere" size="0.004" mass="0.001" rgba="0.8 0.2 0.2 1"/>
    </body>
  </worldbody>
</mujoco>
