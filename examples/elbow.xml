<!-- A user's own elbow model (no pneumatics): a forearm on a fixed upper arm.
     examples/make_elbow_pneumatic.py turns its hinge into a pneumatic SEA joint. -->
<mujoco model="elbow">
  <worldbody>
    <body name="upper_arm" pos="0 0 1.2">
      <geom type="capsule" fromto="0 0 0.3 0 0 0" size="0.035" contype="0" conaffinity="0" density="0"/>
      <body name="forearm">
        <joint name="elbow" type="hinge" axis="0 1 0"/>
        <inertial pos="0 0 -0.15" mass="1.2" diaginertia="0.01 0.01 0.002"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.3" size="0.03" contype="0" conaffinity="0" density="0"/>
      </body>
    </body>
  </worldbody>
</mujoco>
