<!--
  DeepRobotics Lite3, written from the published URDF numbers (src/guide/robot/lite3.py)
  (masses, joint placements, axes, limits, foot sphere radius); inertias are approximated from
  the link sizes (box / capsule / cylinder formulas). Collision shapes are primitives only.

  Frames: body x forward, y left, z up; joint order FL, FR, HL, HR x (HipX, HipY, Knee).
  HipX axis (-1, 0, 0), HipY and Knee axis (0, -1, 0), as in the URDF.
  Actuators are joint PD servos ("position": tau = kp (q* - q) - kv dq, clipped to +-30 Nm);
  the backend overwrites kp, kv, force range and timestep from MujocoConfig.
  Geom groups: 0 floor, 1 walls (added by the backend to body "walls"), 2 robot.
  Sensors: foot touch (normal force, N) x4, robot-wall contact count, torso-floor contact count.
  Collision bits: robot contype 1 conaffinity 0 (no self-collision); world contype 0 conaffinity 1.
-->
<mujoco model="lite3">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" integrator="implicitfast" iterations="20" ls_iterations="8">
    <flag energy="disable"/>
  </option>
  <default>
    <default class="robot">
      <geom contype="1" conaffinity="0" group="2" condim="3" friction="0.9 0.005 0.0001"
            solref="0.01 1" rgba="0.25 0.25 0.28 1"/>
      <joint damping="0.05" armature="0.01" frictionloss="0.05"/>
      <position kp="40" kv="1.0" forcerange="-30 30"/>
    </default>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 0.05" contype="0" conaffinity="1" group="0"
          friction="0.9 0.005 0.0001" rgba="0.6 0.6 0.6 1"/>
    <!-- static obstacles: the backend adds one box geom per wall / pillar to this body -->
    <body name="walls">
      <geom name="wall_pad" type="box" pos="0 0 -10" size="0.01 0.01 0.01" contype="0"
            conaffinity="1" group="1"/>
    </body>
    <body name="trunk" pos="0 0 0.33" childclass="robot">
      <freejoint name="root"/>
      <!-- torso box x in [-0.27, 0.28], y +-0.11, z in [-0.054, 0.073]; m 5.61 kg -->
      <inertial pos="0.005 0 0.0095" mass="5.61" diaginertia="0.0302 0.1490 0.1641"/>
      <geom name="torso" type="box" pos="0.005 0 0.0095" size="0.275 0.11 0.0635"/>
      <site name="imu" pos="0 0 0" size="0.01"/>

      <!-- FL -->
      <body name="FL_hip" pos="0.1745 0.062 0">
        <joint name="FL_HipX" axis="-1 0 0" range="-0.523 0.523"/>
        <inertial pos="0 0.04 0" mass="0.55" diaginertia="0.00060 0.00056 0.00060"/>
        <geom name="FL_hip" type="cylinder" pos="0 0.06 0" euler="1.5708 0 0" size="0.045 0.03"/>
        <body name="FL_thigh" pos="0 0.09735 0">
          <joint name="FL_HipY" axis="0 -1 0" range="-2.67 0.314"/>
          <inertial pos="0 0 -0.04" mass="0.86" diaginertia="0.0030 0.0030 0.0006"/>
          <geom name="FL_thigh" type="capsule" fromto="0 0 -0.03 0 0 -0.2" size="0.022"/>
          <body name="FL_shank" pos="0 0 -0.2">
            <joint name="FL_Knee" axis="0 -1 0" range="0.524 2.792"/>
            <inertial pos="0 0 -0.11" mass="0.173" diaginertia="0.00080 0.00080 0.00003"/>
            <geom name="FL_shank" type="capsule" fromto="0 0 -0.02 0 0 -0.17" size="0.014"/>
            <geom name="FL_foot" type="sphere" pos="0 0 -0.21012" size="0.022" friction="1.0 0.005 0.0001"/>
            <site name="FL_foot" pos="0 0 -0.21012" size="0.026"/>
          </body>
        </body>
      </body>

      <!-- FR -->
      <body name="FR_hip" pos="0.1745 -0.062 0">
        <joint name="FR_HipX" axis="-1 0 0" range="-0.523 0.523"/>
        <inertial pos="0 -0.04 0" mass="0.55" diaginertia="0.00060 0.00056 0.00060"/>
        <geom name="FR_hip" type="cylinder" pos="0 -0.06 0" euler="1.5708 0 0" size="0.045 0.03"/>
        <body name="FR_thigh" pos="0 -0.09735 0">
          <joint name="FR_HipY" axis="0 -1 0" range="-2.67 0.314"/>
          <inertial pos="0 0 -0.04" mass="0.86" diaginertia="0.0030 0.0030 0.0006"/>
          <geom name="FR_thigh" type="capsule" fromto="0 0 -0.03 0 0 -0.2" size="0.022"/>
          <body name="FR_shank" pos="0 0 -0.2">
            <joint name="FR_Knee" axis="0 -1 0" range="0.524 2.792"/>
            <inertial pos="0 0 -0.11" mass="0.173" diaginertia="0.00080 0.00080 0.00003"/>
            <geom name="FR_shank" type="capsule" fromto="0 0 -0.02 0 0 -0.17" size="0.014"/>
            <geom name="FR_foot" type="sphere" pos="0 0 -0.21012" size="0.022" friction="1.0 0.005 0.0001"/>
            <site name="FR_foot" pos="0 0 -0.21012" size="0.026"/>
          </body>
        </body>
      </body>

      <!-- HL -->
      <body name="HL_hip" pos="-0.1745 0.062 0">
        <joint name="HL_HipX" axis="-1 0 0" range="-0.523 0.523"/>
        <inertial pos="0 0.04 0" mass="0.55" diaginertia="0.00060 0.00056 0.00060"/>
        <geom name="HL_hip" type="cylinder" pos="0 0.06 0" euler="1.5708 0 0" size="0.045 0.03"/>
        <body name="HL_thigh" pos="0 0.09735 0">
          <joint name="HL_HipY" axis="0 -1 0" range="-2.67 0.314"/>
          <inertial pos="0 0 -0.04" mass="0.86" diaginertia="0.0030 0.0030 0.0006"/>
          <geom name="HL_thigh" type="capsule" fromto="0 0 -0.03 0 0 -0.2" size="0.022"/>
          <body name="HL_shank" pos="0 0 -0.2">
            <joint name="HL_Knee" axis="0 -1 0" range="0.524 2.792"/>
            <inertial pos="0 0 -0.11" mass="0.173" diaginertia="0.00080 0.00080 0.00003"/>
            <geom name="HL_shank" type="capsule" fromto="0 0 -0.02 0 0 -0.17" size="0.014"/>
            <geom name="HL_foot" type="sphere" pos="0 0 -0.21012" size="0.022" friction="1.0 0.005 0.0001"/>
            <site name="HL_foot" pos="0 0 -0.21012" size="0.026"/>
          </body>
        </body>
      </body>

      <!-- HR -->
      <body name="HR_hip" pos="-0.1745 -0.062 0">
        <joint name="HR_HipX" axis="-1 0 0" range="-0.523 0.523"/>
        <inertial pos="0 -0.04 0" mass="0.55" diaginertia="0.00060 0.00056 0.00060"/>
        <geom name="HR_hip" type="cylinder" pos="0 -0.06 0" euler="1.5708 0 0" size="0.045 0.03"/>
        <body name="HR_thigh" pos="0 -0.09735 0">
          <joint name="HR_HipY" axis="0 -1 0" range="-2.67 0.314"/>
          <inertial pos="0 0 -0.04" mass="0.86" diaginertia="0.0030 0.0030 0.0006"/>
          <geom name="HR_thigh" type="capsule" fromto="0 0 -0.03 0 0 -0.2" size="0.022"/>
          <body name="HR_shank" pos="0 0 -0.2">
            <joint name="HR_Knee" axis="0 -1 0" range="0.524 2.792"/>
            <inertial pos="0 0 -0.11" mass="0.173" diaginertia="0.00080 0.00080 0.00003"/>
            <geom name="HR_shank" type="capsule" fromto="0 0 -0.02 0 0 -0.17" size="0.014"/>
            <geom name="HR_foot" type="sphere" pos="0 0 -0.21012" size="0.022" friction="1.0 0.005 0.0001"/>
            <site name="HR_foot" pos="0 0 -0.21012" size="0.026"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="FL_HipX" joint="FL_HipX" class="robot"/>
    <position name="FL_HipY" joint="FL_HipY" class="robot"/>
    <position name="FL_Knee" joint="FL_Knee" class="robot"/>
    <position name="FR_HipX" joint="FR_HipX" class="robot"/>
    <position name="FR_HipY" joint="FR_HipY" class="robot"/>
    <position name="FR_Knee" joint="FR_Knee" class="robot"/>
    <position name="HL_HipX" joint="HL_HipX" class="robot"/>
    <position name="HL_HipY" joint="HL_HipY" class="robot"/>
    <position name="HL_Knee" joint="HL_Knee" class="robot"/>
    <position name="HR_HipX" joint="HR_HipX" class="robot"/>
    <position name="HR_HipY" joint="HR_HipY" class="robot"/>
    <position name="HR_Knee" joint="HR_Knee" class="robot"/>
  </actuator>

  <sensor>
    <touch name="FL_touch" site="FL_foot"/>
    <touch name="FR_touch" site="FR_foot"/>
    <touch name="HL_touch" site="HL_foot"/>
    <touch name="HR_touch" site="HR_foot"/>
    <contact name="wall_contact" subtree1="trunk" body2="walls" data="found"/>
    <contact name="torso_floor" geom1="torso" geom2="floor" data="found"/>
  </sensor>
</mujoco>
