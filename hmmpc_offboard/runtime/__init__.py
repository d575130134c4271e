"""The offboard runtime: the "module" around the pure controllers (DESIGN.md section 1).

``runner`` (the pymavlink backend: state machine, watchdogs, failsafes), ``mavsdk_flight``
(the MAVSDK backend), ``supervisor`` (what both backends share: health, limits, references,
results, log rows), ``clock`` (autopilot time, scaled wall time, the tick grid),
``flightlog`` (CSV, bounded loss) and ``logplots`` (its standard plots), ``missions``
(validated mission files and the take-off transition), ``config`` (typed runner
configuration), ``app`` (``hmmpc fly``'s assembly of a flight), ``demo`` (``hmmpc demo``:
the bundled SITL started and flown) and ``simlink`` (the bundled SITL behind an in-memory
MAVLink link, lockstep). Only ``demo`` and ``simlink`` import `sim_bridge`.
"""
