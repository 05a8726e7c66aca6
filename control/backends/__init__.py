"""Robot backends the control thread drives: the kinematic simulator and UR via ur-rtde."""
