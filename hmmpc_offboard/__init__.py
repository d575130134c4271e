"""hmmpc-offboard: robust H-infinity dual-cascade MPC offboard control for quadrotors."""

__version__ = "0.1.0"
