<!-- Experiment 1 (thesis Ch. 4): a 2-DOF planar reacher in the XY plane at z = 0.2 m.
     Two capsule links (radius 0.1 m, length 0.75 m, density 10 kg/m^3); hinge joints about z,
     joint 1 unlimited, joint 2 within +-3 rad. Motors of gear 1 with ctrl in [-1, 1], so
     |tau| <= 1 N m; the 0.5 N m torque loss is the joints' frictionloss. RK4 at 0.05 s;
     the env takes 2 substeps per control step. -->
<mujoco model="reacher2d">
  <compiler angle="radian"/>
  <!-- At most 16 solver iterations of 16 line-search steps, stopping at tolerance 1e-6:
       MuJoCo's default of 1e-8 is finer than float32 resolves, so MJX's solver would never
       stop early and would run all 16 iterations on every step (1.1-1.3x the CPU time of an
       env step on an Intel Xeon core, 2.3x on an AMD EPYC core). In float64 MJX follows
       MuJoCo C to 1e-5 rad here (to 1e-15 at 1e-8). -->
  <option timestep="0.05" integrator="RK4" iterations="16" ls_iterations="16" tolerance="1e-6"/>
  <default>
    <joint type="hinge" axis="0 0 1" damping="0.1" armature="0.01" frictionloss="0.5"/>
    <geom density="10" friction="0.1 0.005 0.0001" contype="2" conaffinity="0" rgba="0.3 0.5 0.8 1"/>
    <motor gear="1" ctrllimited="true" ctrlrange="-1 1"/>
  </default>
  <worldbody>
    <light pos="0 0 4" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="2 2 0.1" contype="0" conaffinity="0" rgba="0.9 0.9 0.9 1"/>
    <body name="link1" pos="0 0 0.2">
      <joint name="joint1" limited="false"/>
      <geom name="link1" type="capsule" fromto="0 0 0 0.75 0 0" size="0.1"/>
      <body name="link2" pos="0.75 0 0">
        <joint name="joint2" limited="true" range="-3 3"/>
        <geom name="link2" type="capsule" fromto="0 0 0 0.75 0 0" size="0.1"/>
        <body name="fingertip" pos="0.85 0 0">
          <geom name="fingertip" type="sphere" size="0.1" rgba="0.9 0.3 0.3 1"/>
        </body>
      </body>
    </body>
    <!--OBSTACLES-->
  </worldbody>
  <actuator>
    <motor name="motor1" joint="joint1"/>
    <motor name="motor2" joint="joint2"/>
  </actuator>
</mujoco>
