"""MAVLink I/O side of the offboard runtime.

``connection`` (connection strings), ``profiles`` (PX4 / ArduPilot semantics and the thrust
map), ``encode`` / ``decode`` (pure message <-> value conversions), ``link`` (the pymavlink
link: transports, heartbeat, commands, params, signing), ``mavsdk_link`` (optional backend).
Importing this package does not import pymavlink; ``link`` does (with MAVLink 2 forced).
"""
