<!-- The pneumatic SEA in a scene for viewing: floor, light and camera around the model.
     Physics is the model's alone (the floor is static, contacts are off in the model). -->
<mujoco model="pneumatic_sea scene">
  <include file="pneumatic_sea.xml"/>

  <visual>
    <global offwidth="800" offheight="600" azimuth="90" elevation="-15"/>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.2 0.3 0.4" rgb2="0.1 0.2 0.3"
             width="512" height="512" mark="edge" markrgb="0.8 0.8 0.8"/>
    <material name="grid" texture="grid" texrepeat="1 1" texuniform="true" reflectance="0.1"/>
  </asset>

  <worldbody>
    <light pos="0 -1 1.5" dir="0 1 -1"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="grid" contype="0" conaffinity="0"/>
    <camera name="side" pos="0.2 -1.4 0.5" xyaxes="1 0 0 0 0 1"/>
  </worldbody>
</mujoco>
