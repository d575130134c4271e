"""hmmpc_common: the leaf package both sides build on.

Owns what the flight controller (`hmmpc_offboard`) and the bundled SITL (`sim_bridge`) must
agree on and neither should take from the other: quaternion maths (`quat`), the typed-config
machinery (`configschema`), the domain errors (`errors`), vehicle parameters (`vehicle`) and
the mixer's geometry (`mixer`), the MAVLink signing-key format (`signing`) and the command-line
argument types (`cliargs`). It imports nothing of either package, and nothing heavier than
numpy: ``hmmpc fly`` on a real vehicle loads no simulator and no numba.
"""
