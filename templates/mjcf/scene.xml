<mujoco model="$model">
  <compiler angle="radian" meshdir="assets" texturedir="assets" autolimits="true"/>

  <option timestep="0.002" integrator="implicitfast"/>

  <visual>
    <global offwidth="1280" offheight="960"/>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <rgba haze="0.15 0.25 0.35 1"/>
  </visual>

  <asset>
    <texture type="skybox" builtin="gradient" rgb1="0.3 0.5 0.7" rgb2="0 0 0" width="512" height="3072"/>
    <texture name="support" type="2d" builtin="checker" rgb1="0.45 0.42 0.38" rgb2="0.40 0.37 0.33" width="300" height="300"/>
    <material name="support" texture="support" texuniform="true" texrepeat="8 8" reflectance="0.05"/>
    <texture name="floor" type="2d" builtin="checker" rgb1="0.25 0.26 0.28" rgb2="0.21 0.22 0.24" width="300" height="300"/>
    <material name="floor" texture="floor" texuniform="true" texrepeat="2 2"/>
  </asset>

  <worldbody>
    <light pos="0 0 2.5" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" pos="0 0 $floor_z" material="floor"/>
    <geom name="support" type="$support_type" pos="$support_pos" size="$support_size" material="support" friction="$support_friction 0.005 0.0001"/>
$cameras  </worldbody>

$includes</mujoco>
