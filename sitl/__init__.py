"""Flight side of lawn-hil: the JSBSim F450, the ArduCopter-compatible autopilot and its MAVLink endpoint."""
