"""The flight sequence: one pure, time-injected state machine (observations in, actions out).

Owns every phase transition of a flight and every decision about the autopilot's modes::

    WAIT_ESTIMATE -> PRESTREAM -> SET_MODE -> ARM -> TAKEOFF -> MISSION -> LAND -> DONE
    (any phase)   -> FAILSAFE | LINK_LOST | DISARM -> DONE

A backend builds an `Observation` from what it has heard (heartbeat, health, ACKs of the
commands it sent for the sequence, the estimator's freshness, Ctrl-C count) and executes the
`Action`s the sequence returns, in order: request a mode, arm or disarm, start / change /
stop the setpoint stream, hold, begin the take-off, start the mission, finish. The
sequence never touches a link, a clock or the controller: time comes in the observation
(``now_s``: watchdog seconds, scaled wall time; ``t_s``: autopilot time), so a test can
drive it step by step, and every backend runs the same decisions.

What it decides, and why (the facts are in ``docs/protocol.md``):

- a mode change or an arm is confirmed from the autopilot's HEARTBEAT, never from its ACK
  alone (PX4 v1.17 ACKs DO_SET_MODE twice and accepts OFFBOARD it cannot fly yet); refused
  steps are retried ``mode_attempts`` / ``arm_attempts`` times, RETRY_INTERVAL_S apart;
- a mode the sequence did not request (the pilot, a GCS, the autopilot's own failsafe) ends
  the flight at once: the stream stops and the sequence never fights it;
- an abort on the ground after an arm command disarms and confirms it by a heartbeat that
  left after the first DISARM (an older "disarmed" may predate a late ARM);
- the link is alive while any frame of the autopilot decodes (heartbeats alone miss two in
  a row every ~25 s at 20 % loss); an **outage** (nothing heard for
  ``telemetry_timeout_s``) cancels every pending request and its link-layer retries, and
  after it nothing is requested until a heartbeat from after the outage shows the mode: a
  retry landing late would fight the mode the autopilot's own failsafe chose meanwhile;
- a lost link (nothing heard for ``link_timeout_s``) stops the stream (the autopilot's own
  offboard-loss failsafe acts) and, if the link returns still in offboard, requests the
  safe mode;
- every end names who chose the final mode (``Finish.chosen_by``): hmmpc (a request of
  ours, confirmed), the autopilot's failsafe (a CRITICAL / EMERGENCY heartbeat or a failsafe
  text on the wire), the pilot or a GCS (a mode change on a healthy link without either),
  or "unknown" when it changed while the link was down and the wire said nothing more;
- a reboot of the autopilot (its clock went back) ends the flight under that name, once a
  heartbeat from after it shows what the autopilot is now; a second vehicle with our
  autopilot's ids, or another controller commanding it, refuses the arm and is a failsafe
  in flight (``Observation.vehicle_problem``).

Units SI; ``*_s`` durations in the time base named in the field's doc.

The package: ``vocabulary`` (the `Observation` and the `Action`s, `schedule_step`),
``flight`` (`FlightSequence`: the phases, mode requests, landing, failsafes, hand-overs),
``state`` (`FlightState`: the phase, stream and pending request its parts share, and the
actions queued), ``requests`` (a mode request's retries; `Arming`: arm, disarm, aborts on
the ground), ``outage`` (`LinkWatch`: outages, stalls, a lost link, a reboot, a second
vehicle) and ``chooser`` (who chose the final mode).
"""

from hmmpc_offboard.runtime.sequence.chooser import (
    CHOSEN_BY_FAILSAFE,
    CHOSEN_BY_PILOT,
    CHOSEN_BY_REBOOT,
    CHOSEN_BY_UNKNOWN,
    CHOSEN_BY_US,
)
from hmmpc_offboard.runtime.sequence.flight import FlightSequence
from hmmpc_offboard.runtime.sequence.outage import OUTAGE_FRACTION
from hmmpc_offboard.runtime.sequence.vocabulary import (
    Action,
    Arm,
    BeginTakeoff,
    CancelCommands,
    CommandView,
    DisarmIfGrounded,
    Enter,
    Finish,
    HeartbeatView,
    Hold,
    MarkTexts,
    Observation,
    Say,
    SetMode,
    StartMission,
    Stream,
    schedule_step,
)

__all__ = [
    "CHOSEN_BY_FAILSAFE",
    "CHOSEN_BY_PILOT",
    "CHOSEN_BY_REBOOT",
    "CHOSEN_BY_UNKNOWN",
    "CHOSEN_BY_US",
    "OUTAGE_FRACTION",
    "Action",
    "Arm",
    "BeginTakeoff",
    "CancelCommands",
    "CommandView",
    "DisarmIfGrounded",
    "Enter",
    "Finish",
    "FlightSequence",
    "HeartbeatView",
    "Hold",
    "MarkTexts",
    "Observation",
    "Say",
    "SetMode",
    "StartMission",
    "Stream",
    "schedule_step",
]
