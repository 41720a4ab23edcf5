<!-- Experiment 2 (thesis Ch. 5): a 1-DOF arm in the XY plane at z = 0.2 m, and two free boxes
     in its path. One capsule link (radius 0.1 m, length 0.75 m, density 10 kg/m^3) hinged at
     one end about z, unlimited. A motor of 3 N m per unit of ctrl, ctrl in [-1, 1], so
     |tau| <= 3 N m; the 0.5 N m torque loss is the joint's frictionloss. RK4 at 0.01 s; the
     env takes 5 substeps per control step (0.05 s).
     The motor is written as gain 3 on gear 1 rather than MuJoCo's <motor gear="3">: the
     joint torque is the same, but MuJoCo's data.actuator_force is gain * ctrl in the
     actuator's own units and the joint gets gear * actuator_force, so only with gear 1 is
     actuator_force (what NEBWrapper charges the tank with) the joint torque tau in N m.
     Boxes: half-sizes 0.1 x 0.1 x 0.2 m resting on the floor, centres at angles +-pi/4 and
     radius 0.5 sqrt 2 m (about (0.5, +-0.5)), axis-aligned. The mass written here (1 kg) is
     only the nominal one: the env replaces each box's mass (and, scaled with it, its
     inertia and inverse weights) per episode, drawn U(0.2, 4) kg.
     Collision bits: the arm (contype 2) touches the boxes (conaffinity 2); the boxes
     (contype 1) touch the floor (conaffinity 1); the arm never touches the floor and the boxes
     never touch each other (they start 1 m apart and the arm pushes them apart).
     Friction 0.1 on every geom; MuJoCo takes the larger of the two geoms' coefficients, so
     box-floor and arm-box friction are both 0.1. -->
<mujoco model="arm1d">
  <compiler angle="radian"/>
  <!-- Solver: Newton to a tolerance of 1e-6. MuJoCo's default 1e-8 is rarely reached in
       float32, so MJX ran every solve to its iteration cap (1.6 times slower on a CPU). At
       1e-6 the solve stops within 8 iterations here (caps of 8, 16 and 32 give the same
       trajectories), so the cap of 32 is only a bound; 8 line-search steps. -->
  <option timestep="0.01" integrator="RK4" iterations="32" ls_iterations="8" tolerance="1e-6"/>
  <default>
    <geom friction="0.1 0.005 0.0001"/>
  </default>
  <worldbody>
    <light pos="0 0 4" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="2 2 0.1" contype="0" conaffinity="1" rgba="0.9 0.9 0.9 1"/>
    <body name="arm" pos="0 0 0.2">
      <joint name="hinge" type="hinge" axis="0 0 1" limited="false" damping="0.1" armature="0.01" frictionloss="0.5"/>
      <geom name="arm" type="capsule" fromto="0 0 0 0.75 0 0" size="0.1" density="10" contype="2" conaffinity="0" rgba="0.3 0.5 0.8 1"/>
      <site name="tip" pos="0.85 0 0" size="0.02"/>
    </body>
    <!-- The target: at angle pi, where the arm's tip (0.85 m from the hinge) points. -->
    <site name="target" pos="-0.85 0 0.2" size="0.05" rgba="0.9 0.3 0.3 1"/>
    <body name="box_pos" pos="0.5 0.5 0.2">
      <freejoint name="box_pos"/>
      <geom name="box_pos" type="box" size="0.1 0.1 0.2" mass="1" contype="1" conaffinity="2" rgba="0.45 0.45 0.45 1"/>
    </body>
    <body name="box_neg" pos="0.5 -0.5 0.2">
      <freejoint name="box_neg"/>
      <geom name="box_neg" type="box" size="0.1 0.1 0.2" mass="1" contype="1" conaffinity="2" rgba="0.45 0.45 0.45 1"/>
    </body>
  </worldbody>
  <actuator>
    <general name="motor" joint="hinge" gear="1" gainprm="3" ctrllimited="true" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
