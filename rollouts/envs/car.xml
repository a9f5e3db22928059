<!--
  A 1/10-scale rear-wheel-drive car (BARC figures, see docs/CAR.md) for MuJoCo / MJX.

  Frame: chassis origin at the centre of gravity, x forward, y left, z up; wheel centres at
  x = +-lf = +-0.125 m, y = +-0.10 m, at the height of the CoG. Angles are in radians.
  Only wheel-ground contacts exist: the floor has conaffinity 1 / contype 0, the wheels
  contype 1 / conaffinity 0, everything else 0 / 0. Wheels are spheres (one contact each;
  MJX has no cylinder-box or cylinder-plane pair worth its cost).
  Mass budget: chassis 1.74 + 2 knuckles 0.02 + 4 wheels 0.05 = 1.98 kg;
  yaw inertia about the CoG: 0.017648 + wheels and knuckles (parallel axis) = 0.0240 kg m^2.
-->
<mujoco model="jlmpc_car">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" integrator="implicitfast" cone="elliptic" solver="Newton"
          iterations="4" ls_iterations="8">
    <flag eulerdamp="disable"/>
  </option>
  <default>
    <geom contype="0" conaffinity="0" friction="0.8 0.005 0.0001" solref="0.02 1"/>
    <default class="wheel">
      <geom type="sphere" size="0.05" mass="0.05" contype="1" conaffinity="0" condim="3"
            rgba="0.1 0.1 0.1 1"/>
    </default>
    <default class="knuckle">
      <joint type="hinge" axis="0 0 1" range="-0.5 0.5" damping="0" armature="0.002"/>
    </default>
  </default>

  <worldbody>
    <geom name="floor" type="plane" size="0 0 0.05" contype="0" conaffinity="1" condim="3"
          rgba="0.8 0.8 0.8 1"/>
    <body name="chassis" pos="0 0 0.05">
      <freejoint name="root"/>
      <inertial pos="-0.002874 0 0" mass="1.74" diaginertia="0.004 0.017 0.017648"/>
      <geom name="body" type="box" size="0.17 0.08 0.02" rgba="0.2 0.3 0.8 1" mass="0"/>
      <body name="knuckle_fl" pos="0.125 0.10 0">
        <joint name="steer_fl" class="knuckle"/>
        <inertial pos="0 0 0" mass="0.02" diaginertia="1e-6 1e-6 1e-6"/>
        <body name="wheel_fl">
          <joint name="spin_fl" type="hinge" axis="0 1 0"/>
          <geom name="wheel_fl" class="wheel"/>
        </body>
      </body>
      <body name="knuckle_fr" pos="0.125 -0.10 0">
        <joint name="steer_fr" class="knuckle"/>
        <inertial pos="0 0 0" mass="0.02" diaginertia="1e-6 1e-6 1e-6"/>
        <body name="wheel_fr">
          <joint name="spin_fr" type="hinge" axis="0 1 0"/>
          <geom name="wheel_fr" class="wheel"/>
        </body>
      </body>
      <body name="wheel_rl" pos="-0.125 0.10 0">
        <joint name="spin_rl" type="hinge" axis="0 1 0"/>
        <geom name="wheel_rl" class="wheel"/>
      </body>
      <body name="wheel_rr" pos="-0.125 -0.10 0">
        <joint name="spin_rr" type="hinge" axis="0 1 0"/>
        <geom name="wheel_rr" class="wheel"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- steering servos (targets from the Ackermann map in car.py) -->
    <position name="steer_fl" joint="steer_fl" kp="5" kv="0.15" ctrlrange="-0.5 0.5"/>
    <position name="steer_fr" joint="steer_fr" kp="5" kv="0.15" ctrlrange="-0.5 0.5"/>
    <!-- rear-wheel drive: torque in N m (car.py maps the acceleration command to it) -->
    <motor name="drive_rl" joint="spin_rl" gear="1" ctrlrange="-1 1"/>
    <motor name="drive_rr" joint="spin_rr" gear="1" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
