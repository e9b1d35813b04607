<!-- Quadrotor OBB on a free joint and a rectangular gate frame (SPEC §3, §4.2).
     The gate is a mocap body: its pose lives in mjx.Data (mocap_pos / mocap_quat), so every
     environment of a vmapped batch carries its own gate without rebuilding or vmapping the model.
     The constraint solver is disabled: MJX still detects contacts, but they never push the drone. -->
<mujoco model="quadrotor_gate">
  <compiler angle="radian"/>
  <option timestep="0.001" integrator="Euler" gravity="0 0 -9.81">
    <flag constraint="disable"/>
  </option>
  <visual>
    <quality shadowsize="1024"/>
    <global offwidth="640" offheight="480"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.25 0.28 0.32" rgb2="0.32 0.35 0.40" width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="8 8" reflectance="0.05"/>
    <material name="frame" rgba="0.95 0.45 0.05 1"/>
    <material name="drone" rgba="0.1 0.5 0.9 0.85"/>
  </asset>
  <worldbody>
    <light pos="0 0 6" dir="0 0 -1" directional="true"/>
    <!-- floor is visual only (contype/conaffinity 0): the only contacts are drone against gate -->
    <geom name="floor" type="plane" size="10 10 0.1" material="grid" contype="0" conaffinity="0"/>
    <body name="drone" pos="-2 0 1.4">
      <freejoint name="drone_free"/>
      <!-- full size 0.36 x 0.36 x 0.12 m; mass is overwritten from PlantParams -->
      <!-- isotropic inertia: the gyroscopic term w x (I w) vanishes, so setting qvel[3:6] each substep
           integrates the kinematic attitude exactly; body_mass is overwritten from PlantParams -->
      <inertial pos="0 0 0" mass="1.279" diaginertia="0.01 0.01 0.01"/>
      <geom name="drone_box" type="box" size="0.18 0.18 0.06" material="drone" contype="1" conaffinity="2"/>
      <!-- SPEC §8 cameras for checking the analytic masks; MuJoCo cameras look along -z, so
           xyaxes maps image right (-y_cam) and image up (+z_cam) of the SPEC camera frame. -->
      <camera name="cam_left" pos="0.10 0.042 0.029" fovy="88.2507" resolution="150 84"
              xyaxes="0.70710678 -0.70710678 0 0 0 1"/>
      <camera name="cam_right" pos="0.10 -0.042 0.029" fovy="88.2507" resolution="150 84"
              xyaxes="-0.70710678 -0.70710678 0 0 0 1"/>
    </body>
    <body name="gate" mocap="true" pos="0 0 1.4">
      <!-- opening 0.48 x 0.25 m, bars 0.10 m wide, slab 0.05 m thick (gate x) -->
      <geom name="bar_top" type="box" pos="0 0 0.175" size="0.025 0.34 0.05" material="frame" contype="2" conaffinity="1"/>
      <geom name="bar_bottom" type="box" pos="0 0 -0.175" size="0.025 0.34 0.05" material="frame" contype="2" conaffinity="1"/>
      <geom name="bar_left" type="box" pos="0 0.29 0" size="0.025 0.05 0.125" material="frame" contype="2" conaffinity="1"/>
      <geom name="bar_right" type="box" pos="0 -0.29 0" size="0.025 0.05 0.125" material="frame" contype="2" conaffinity="1"/>
    </body>
    <body name="goal" mocap="true" pos="1.5 0 1.4">
      <geom name="goal_marker" type="sphere" size="0.05" rgba="0.1 0.9 0.2 0.6" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
</mujoco>
