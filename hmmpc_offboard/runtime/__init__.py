"""The offboard runtime: the "module" around the pure controllers (``docs/design.md``).

``sequence`` (the flight's phases and mode decisions: a pure, time-injected state machine,
observations in, actions out) and ``phases`` (its `Phase` codes, the logs' ``phase``
column); two executors of it: ``runner`` (the pymavlink backend: link I/O, ticks, ground
truth) and ``mavsdk_flight`` (the MAVSDK backend); ``supervisor`` (what both share: health,
limits, references, results, log rows); ``clock`` (autopilot time, scaled wall time, the
tick grid); ``flightlog`` (CSV, bounded loss) and ``logplots`` (its standard plots);
``missions`` (validated mission files and the take-off transition); ``config`` (typed
runner configuration); ``assembly`` (the parts of a flight both backends are built from)
and ``app`` (``hmmpc fly``: one assembly for both backends, Ctrl-C, progress); ``demo``
(``hmmpc demo``: the bundled SITL started and flown) and ``simlink`` (the bundled SITL
behind an in-memory MAVLink link, lockstep). Only ``demo`` and ``simlink`` import
`sim_bridge`.
"""
