<!--
  Single-joint pneumatic series elastic actuator (paper Section 2, Table 1).
  A motor drives the piston (slide "piston_slide", B = 1.5 kg); two sealed air circuits carry
  its motion to the exoskeleton link (hinge "link_hinge", I = 0.04 kg m^2 about the axis,
  gravity torque -mgh sin(theta) with mgh = 2 N m, theta = 0 hanging down).
  The gas coupling, friction and disturbances are applied by pneuseal_mj's passive-force
  callback from the parameters in <custom>; see README.md in this folder.
-->
<mujoco model="pneumatic_sea">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="1e-4" integrator="RK4" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>

  <custom>
    <text name="pneuseal:sea" data="slide=piston_slide hinge=link_hinge"/>
    <!-- A1 A2 [m^2]  V10 V20 [m^3]  m1 m2 [kg]  R [J/(kg K)]  T [K]  delta r_out r_in [m]  P_atm [Pa] -->
    <numeric name="pneuseal:sea:gas"
             data="0.0011 0.0009 0.0003 0.0003 3.6123e-4 3.6123e-4 287 293 0.03 0.02 0.01 101325"/>
    <!-- hinge viscous [N m s/rad], hinge Coulomb [N m], piston viscous [N s/m], piston Coulomb [N] -->
    <numeric name="pneuseal:sea:friction" data="0.02 0.02 2 2"/>
    <!-- D1 = a sin(w t + phi) on the hinge [N m], D2 on the piston [N]: a w phi (hinge), a w phi (piston) -->
    <numeric name="pneuseal:sea:disturbance" data="0.61 60 0 1 60 1.5707963267948966"/>
  </custom>

  <default>
    <geom contype="0" conaffinity="0" density="0"/>
  </default>

  <worldbody>
    <!-- master cylinder housing (static) -->
    <geom name="cylinder_housing" type="cylinder" pos="0 0 0.6" euler="0 1.5707963267948966 0"
          size="0.0187 0.12" rgba="0.7 0.7 0.75 0.3"/>
    <body name="piston" pos="0 0 0.6">
      <joint name="piston_slide" type="slide" axis="1 0 0"/>
      <inertial pos="0 0 0" mass="1.5" diaginertia="1e-3 1e-3 1e-3"/>
      <geom name="piston_head" type="cylinder" euler="0 1.5707963267948966 0" size="0.0185 0.01"
            rgba="0.2 0.4 0.8 1"/>
      <geom name="piston_rod" type="capsule" fromto="-0.16 0 0 -0.01 0 0" size="0.008"
            rgba="0.5 0.5 0.5 1"/>
    </body>
    <!-- rotary vane transmission housing on the exoskeleton joint (static) -->
    <geom name="vane_housing" type="cylinder" pos="0.4 0 0.4" euler="1.5707963267948966 0 0"
          size="0.02 0.045" rgba="0.7 0.7 0.75 0.4"/>
    <body name="link" pos="0.4 0 0.4">
      <joint name="link_hinge" type="hinge" axis="0 1 0"/>
      <!-- mgh = 2 N m with h = 0.1 m; inertia about the hinge axis 0.019612.. + m h^2 = 0.04 -->
      <inertial pos="0 0 -0.1" mass="2.038735983690112"
                diaginertia="0.019612640163098875 0.019612640163098875 0.019612640163098875"/>
      <geom name="link_arm" type="capsule" fromto="0 0 0 0 0 -0.3" size="0.015" rgba="0.9 0.5 0.2 1"/>
      <geom name="link_cuff" type="box" pos="0 0 -0.25" size="0.03 0.04 0.03" rgba="0.9 0.7 0.3 1"/>
    </body>
  </worldbody>

  <actuator>
    <!-- motor force F_m [N] on the piston; unclamped, as in the paper -->
    <motor name="piston_motor" joint="piston_slide" gear="1"/>
  </actuator>
</mujoco>
