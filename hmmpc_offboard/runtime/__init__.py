"""The offboard runtime: the "module" around the pure controllers (DESIGN.md section 1).

``runner`` (state machine, watchdogs, failsafes), ``supervisor`` (what the pymavlink runner
and the MAVSDK backend share: health, limits, references, results, log rows), ``clock``
(autopilot time, scaled wall time, the tick grid), ``flightlog`` (CSV, bounded loss),
``missions`` (references and the take-off transition), ``config`` (typed runner
configuration).
"""
