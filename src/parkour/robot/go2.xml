<!--
  Unitree Go2, written for curriculum-parkour from the numbers in shared/go2_facts.md
  (parameters from Unitree go2_description / MuJoCo Menagerie, BSD-3-Clause, Unitree Robotics).
  Primitive collision geoms only: four foot spheres, a trunk capsule, a lidar sphere, and a thigh
  and a shin capsule per leg (class "leg", switched on by parkour.sim.build_model).
  Robot geoms have contype 0 / conaffinity 1 and terrain geoms contype 1 (box 3) / conaffinity 0,
  so the robot only ever touches the terrain (no self-collision pairs are generated).
  Leg capsules: thigh r 0.017 over the 0.213 m link (go2_facts 5a: box 0.0245 x 0.034); shin
  r 0.015 from the knee to the lower shin (upper + lower shin cylinders, r 0.011-0.013).
  The box geom is compiled at its largest size; each environment shrinks it through the batched
  model fields geom_size / geom_pos (see parkour.terrain).
-->
<mujoco model="go2">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" iterations="2" ls_iterations="6" cone="pyramidal" impratio="1"
          integrator="Euler">
    <flag eulerdamp="disable"/>
  </option>
  <size memory="1M"/>
  <default>
    <default class="go2">
      <joint armature="0.01" damping="0.05" frictionloss="0.2"/>
      <geom contype="0" conaffinity="1" condim="3" friction="0.8 0.02 0.01" group="3"/>
      <motor ctrlrange="-23.7 23.7"/>
      <default class="visual">
        <geom contype="0" conaffinity="0" group="2" density="0" rgba="0.2 0.2 0.2 1"/>
      </default>
      <default class="foot">
        <geom type="sphere" size="0.022" priority="1" condim="3" friction="0.8 0.02 0.01"/>
      </default>
      <default class="leg">
        <!-- Thigh and shin capsules. Inert as compiled (contype = conaffinity = 0);
             parkour.sim.build_model switches them on (SimConfig.leg_collision). Frictionless
             (condim 1, as every non-foot geom of the menagerie Go2), and priority 1 so that
             their condim, not the terrain's 3, sets the contact's: 1 constraint row each. -->
        <geom type="capsule" contype="0" conaffinity="0" condim="1" priority="1"/>
      </default>
      <default class="terrain">
        <geom contype="1" conaffinity="0" condim="3" friction="0.8 0.02 0.01" group="0"/>
      </default>
    </default>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.25 0.3 0.35" rgb2="0.3 0.35 0.4"
             width="300" height="300" mark="edge" markrgb="0.2 0.2 0.2"/>
    <material name="grid" texture="grid" texrepeat="6 6" reflectance="0.1"/>
  </asset>
  <worldbody>
    <light name="sun" pos="0 0 4" dir="0 0 -1" directional="true"/>
    <!-- 6 m x 6 m arena; the plane collides everywhere, its size only sets the drawing. -->
    <geom name="floor" class="terrain" type="plane" size="3 3 0.05" material="grid"/>
    <!-- Box: half sizes at the largest footprint (0.8 m x 0.8 m) and height 0.45 m. -->
    <geom name="box" class="terrain" contype="3" type="box" size="0.8 0.8 0.225" pos="1.5 0 0.225"
          rgba="0.55 0.55 0.6 1"/>
    <body name="base" pos="0 0 0.33" childclass="go2">
      <freejoint name="root"/>
      <inertial pos="0.021112 0 -0.005366" mass="6.921"
                quat="-0.000543471 0.713435 -0.00173769 0.700719"
                diaginertia="0.107027 0.0980771 0.0244531"/>
      <geom name="trunk_visual" class="visual" type="box" size="0.1881 0.04675 0.057"/>
      <!-- Table V nominal trunk capsule: radius 0.075 (0.05-0.1), half-length 0.1 (0.05-0.15). -->
      <geom name="trunk" type="capsule" size="0.075 0.1" quat="0.707107 0 0.707107 0"/>
      <geom name="lidar" type="sphere" size="0.03" pos="0.28945 0 -0.046825"/>
      <site name="imu" pos="-0.02557 0 0.04232"/>
      <site name="lidar" pos="0.28945 0 -0.046825" quat="0.131 0 0.991 0"/>
      <body name="FL_hip" pos="0.1934 0.0465 0">
        <inertial pos="-0.0054 0.00194 -0.000105" mass="0.678"
                  quat="0.497014 0.499245 0.505462 0.498237"
                  diaginertia="0.00088403 0.000596003 0.000479967"/>
        <joint name="FL_hip_joint" axis="1 0 0" range="-1.0472 1.0472"/>
        <geom class="visual" type="cylinder" size="0.046 0.02" pos="0 0.08 0"
              quat="0.707107 0.707107 0 0"/>
        <body name="FL_thigh" pos="0 0.0955 0">
          <inertial pos="-0.00374 -0.0223 -0.0327" mass="1.152" quat="0.829533 0.0847635 -0.0200632 0.551623"
                    diaginertia="0.00594973 0.00584149 0.000878787"/>
          <joint name="FL_thigh_joint" axis="0 1 0" range="-1.5708 3.4907"/>
          <geom class="visual" type="capsule" size="0.015" fromto="0 0 0 0 0 -0.213"/>
          <geom name="FL_thigh" class="leg" size="0.017" fromto="0 0 -0.02 0 0 -0.2"/>
          <body name="FL_calf" pos="0 0 -0.213">
            <inertial pos="0.00629595 -0.000622121 -0.141417" mass="0.241352"
                      quat="0.710672 0.00154099 -0.00450087 0.703508" diaginertia="0.0014901 0.00146356 5.31397e-05"/>
            <joint name="FL_calf_joint" axis="0 1 0" range="-2.7227 -0.83776"/>
            <geom class="visual" type="capsule" size="0.012" fromto="0 0 0 -0.002 0 -0.2"/>
            <geom name="FL_shin" class="leg" size="0.015" fromto="0.002 0 -0.01 0.02 0 -0.17"/>
            <geom name="FL" class="foot" pos="-0.002 0 -0.213"/>
            <site name="FL_foot" pos="-0.002 0 -0.213"/>
          </body>
        </body>
      </body>
      <body name="FR_hip" pos="0.1934 -0.0465 0">
        <inertial pos="-0.0054 -0.00194 -0.000105" mass="0.678"
                  quat="0.498237 0.505462 0.499245 0.497014"
                  diaginertia="0.00088403 0.000596003 0.000479967"/>
        <joint name="FR_hip_joint" axis="1 0 0" range="-1.0472 1.0472"/>
        <geom class="visual" type="cylinder" size="0.046 0.02" pos="0 -0.08 0"
              quat="0.707107 0.707107 0 0"/>
        <body name="FR_thigh" pos="0 -0.0955 0">
          <inertial pos="-0.00374 0.0223 -0.0327" mass="1.152" quat="0.551623 -0.0200632 0.0847635 0.829533"
                    diaginertia="0.00594973 0.00584149 0.000878787"/>
          <joint name="FR_thigh_joint" axis="0 1 0" range="-1.5708 3.4907"/>
          <geom class="visual" type="capsule" size="0.015" fromto="0 0 0 0 0 -0.213"/>
          <geom name="FR_thigh" class="leg" size="0.017" fromto="0 0 -0.02 0 0 -0.2"/>
          <body name="FR_calf" pos="0 0 -0.213">
            <inertial pos="0.00629595 0.000622121 -0.141417" mass="0.241352"
                      quat="0.703508 -0.00450087 0.00154099 0.710672" diaginertia="0.0014901 0.00146356 5.31397e-05"/>
            <joint name="FR_calf_joint" axis="0 1 0" range="-2.7227 -0.83776"/>
            <geom class="visual" type="capsule" size="0.012" fromto="0 0 0 -0.002 0 -0.2"/>
            <geom name="FR_shin" class="leg" size="0.015" fromto="0.002 0 -0.01 0.02 0 -0.17"/>
            <geom name="FR" class="foot" pos="-0.002 0 -0.213"/>
            <site name="FR_foot" pos="-0.002 0 -0.213"/>
          </body>
        </body>
      </body>
      <body name="RL_hip" pos="-0.1934 0.0465 0">
        <inertial pos="0.0054 0.00194 -0.000105" mass="0.678"
                  quat="0.505462 0.498237 0.497014 0.499245"
                  diaginertia="0.00088403 0.000596003 0.000479967"/>
        <joint name="RL_hip_joint" axis="1 0 0" range="-1.0472 1.0472"/>
        <geom class="visual" type="cylinder" size="0.046 0.02" pos="0 0.08 0"
              quat="0.707107 0.707107 0 0"/>
        <body name="RL_thigh" pos="0 0.0955 0">
          <inertial pos="-0.00374 -0.0223 -0.0327" mass="1.152" quat="0.829533 0.0847635 -0.0200632 0.551623"
                    diaginertia="0.00594973 0.00584149 0.000878787"/>
          <joint name="RL_thigh_joint" axis="0 1 0" range="-0.5236 4.5379"/>
          <geom class="visual" type="capsule" size="0.015" fromto="0 0 0 0 0 -0.213"/>
          <geom name="RL_thigh" class="leg" size="0.017" fromto="0 0 -0.02 0 0 -0.2"/>
          <body name="RL_calf" pos="0 0 -0.213">
            <inertial pos="0.00629595 -0.000622121 -0.141417" mass="0.241352"
                      quat="0.710672 0.00154099 -0.00450087 0.703508" diaginertia="0.0014901 0.00146356 5.31397e-05"/>
            <joint name="RL_calf_joint" axis="0 1 0" range="-2.7227 -0.83776"/>
            <geom class="visual" type="capsule" size="0.012" fromto="0 0 0 -0.002 0 -0.2"/>
            <geom name="RL_shin" class="leg" size="0.015" fromto="0.002 0 -0.01 0.02 0 -0.17"/>
            <geom name="RL" class="foot" pos="-0.002 0 -0.213"/>
            <site name="RL_foot" pos="-0.002 0 -0.213"/>
          </body>
        </body>
      </body>
      <body name="RR_hip" pos="-0.1934 -0.0465 0">
        <inertial pos="0.0054 -0.00194 -0.000105" mass="0.678"
                  quat="0.499245 0.497014 0.498237 0.505462"
                  diaginertia="0.00088403 0.000596003 0.000479967"/>
        <joint name="RR_hip_joint" axis="1 0 0" range="-1.0472 1.0472"/>
        <geom class="visual" type="cylinder" size="0.046 0.02" pos="0 -0.08 0"
              quat="0.707107 0.707107 0 0"/>
        <body name="RR_thigh" pos="0 -0.0955 0">
          <inertial pos="-0.00374 0.0223 -0.0327" mass="1.152" quat="0.551623 -0.0200632 0.0847635 0.829533"
                    diaginertia="0.00594973 0.00584149 0.000878787"/>
          <joint name="RR_thigh_joint" axis="0 1 0" range="-0.5236 4.5379"/>
          <geom class="visual" type="capsule" size="0.015" fromto="0 0 0 0 0 -0.213"/>
          <geom name="RR_thigh" class="leg" size="0.017" fromto="0 0 -0.02 0 0 -0.2"/>
          <body name="RR_calf" pos="0 0 -0.213">
            <inertial pos="0.00629595 0.000622121 -0.141417" mass="0.241352"
                      quat="0.703508 -0.00450087 0.00154099 0.710672" diaginertia="0.0014901 0.00146356 5.31397e-05"/>
            <joint name="RR_calf_joint" axis="0 1 0" range="-2.7227 -0.83776"/>
            <geom class="visual" type="capsule" size="0.012" fromto="0 0 0 -0.002 0 -0.2"/>
            <geom name="RR_shin" class="leg" size="0.015" fromto="0.002 0 -0.01 0.02 0 -0.17"/>
            <geom name="RR" class="foot" pos="-0.002 0 -0.213"/>
            <site name="RR_foot" pos="-0.002 0 -0.213"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="FL_hip" joint="FL_hip_joint" class="go2"/>
    <motor name="FL_thigh" joint="FL_thigh_joint" class="go2"/>
    <motor name="FL_calf" joint="FL_calf_joint" class="go2" ctrlrange="-45.43 45.43"/>
    <motor name="FR_hip" joint="FR_hip_joint" class="go2"/>
    <motor name="FR_thigh" joint="FR_thigh_joint" class="go2"/>
    <motor name="FR_calf" joint="FR_calf_joint" class="go2" ctrlrange="-45.43 45.43"/>
    <motor name="RL_hip" joint="RL_hip_joint" class="go2"/>
    <motor name="RL_thigh" joint="RL_thigh_joint" class="go2"/>
    <motor name="RL_calf" joint="RL_calf_joint" class="go2" ctrlrange="-45.43 45.43"/>
    <motor name="RR_hip" joint="RR_hip_joint" class="go2"/>
    <motor name="RR_thigh" joint="RR_thigh_joint" class="go2"/>
    <motor name="RR_calf" joint="RR_calf_joint" class="go2" ctrlrange="-45.43 45.43"/>
  </actuator>
</mujoco>
