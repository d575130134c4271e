"""Flights against real autopilot SITLs (PX4 SIH, ArduCopter SITL): outside the flight path.

What the real-SITL benchmarks (``benchmarks/real_sitl.py``, ``benchmarks/real_ardupilot.py``)
and tests (``tests/real_sitl``) run, one module per responsibility:

- `process`: a real SITL as a process group of its own (start, wait for its console, stop
  by the pid started here) and the port checks before a start;
- `px4` / `ardupilot`: a clean PX4 SIH / ArduCopter SITL instance and one flight on it;
- `flights`: one flight by a controller (``hmmpc fly`` as a subprocess, or the autopilot's
  own controller) with the SITL started and stopped around it, scored from its log;
- `own_flight`: the autopilot's-own-controller client (position setpoints from hmmpc's
  mission reference);
- `campaign`: missions x runs x controllers, ``results.json`` and ``summary.md``;
- `metrics`, `doublets`, `bands`: what a flight log is scored by (MISSION rows).

The HIL flights (real PX4 on the bridge's physics) import the simulator, so they live in
`hmmpc_offboard.evaluation.hil_flight`. Nothing here is imported by ``hmmpc fly``.
"""
