"""The offboard runtime: the "module" around the pure controllers (DESIGN.md section 1).

``runner`` (state machine, watchdogs, failsafes), ``clock`` (autopilot time, scaled wall
time, the tick grid), ``flightlog`` (CSV, bounded loss), ``missions`` (references and the
take-off transition), ``config`` (typed runner configuration).
"""
