"""pneuseal-mj: a pneumatic series elastic actuator simulated in MuJoCo."""
