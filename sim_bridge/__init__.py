"""sim_bridge: the bundled SITL (quadrotor plant, wind, emulated autopilot, MAVLink endpoint).

This package never imports hmmpc_offboard.
"""
