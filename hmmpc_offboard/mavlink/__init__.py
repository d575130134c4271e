"""MAVLink I/O side of the offboard runtime.

``connection`` (connection strings), ``profiles`` (PX4 / ArduPilot semantics: modes, arming,
type masks, parameters), ``thrust`` (newtons <-> normalised thrust and the online
hover-thrust estimator), ``encode`` / ``decode`` (pure message <-> value conversions),
``link`` (the pymavlink link: transports, heartbeat, commands, params, signing, only the
autopilot component believed) with ``commands`` (its COMMAND_LONG book-keeping) and
``sources`` (who is heard on the link: senders, clocks), ``linkhealth`` (pure link
accounting: budget, TIMESYNC, rates, loss, verdict), ``mavsdk_link`` (optional MAVSDK
backend).
Importing this package does not import pymavlink; ``link`` does (with MAVLink 2 forced).
"""
