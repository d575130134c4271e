"""Emulated autopilot: modes, arming, offboard / guided rules, failsafes and inner loops.

Owns everything an autopilot decides, as pure logic with time injected: no sockets, no
clock reads, no randomness. The endpoint turns MAVLink messages into calls on an
`Autopilot` (`command`, `set_attitude_target`, `set_position_target_local_ned`,
`gcs_heartbeat`) and reads its observable state (`heartbeat`, `sys_status_sensors`,
`landed_state`, `attitude_target`, `events`) for telemetry; the bridge calls `update`
once per inner-loop step with the estimator output and applies the rotor commands.

Two personalities' rules, each as ``docs/protocol.md`` has them (the "Observed" rows win);
`sim_bridge.personality` names them and builds the right one (`Personality.build`):

- `Px4Autopilot` (PX4 v1.17): custom_mode = main << 16 | sub << 24; DO_SET_MODE OFFBOARD is
  accepted as a mode *intention* even without setpoints, but arming is then
  TEMPORARILY_REJECTED until the stream is live; proof of life = any accepted setpoint in
  any mode, applied only in OFFBOARD; losing it for COM_OF_LOSS_T triggers COM_OBL_RC_ACT
  (no RC, so Position/Altitude/Stabilized fall back to Return), ~1.6 s after the last
  setpoint as observed; after the failsafe lands and disarms, the heartbeat returns to the
  user-intended mode. SET_ATTITUDE_TARGET follows ``mavlink_receiver.cpp``: attitude path
  when bit 128 is clear (roll/pitch rates ignored, yaw rate as feed-forward, thrust_body with
  bit 32, thrust 0 with bit 64 and not 32), otherwise the rate path when roll and pitch
  rates are both given (an ignored yaw rate leaves yaw uncontrolled).
- `ArduCopterAutopilot` (ArduCopter 4.7): GUIDED / GUIDED_NOGPS accept SET_ATTITUDE_TARGET
  (silently ignored elsewhere); the quaternion must be unit length; partial rate masks are
  rejected; all given rates are feed-forward; thrust is a climb-rate command
  ((thrust - 0.5) x 2 x WPNAV_SPEED_UP/DN) unless GUID_OPTIONS bit 3; after GUID_TIMEOUT
  without setpoints it levels and holds altitude, staying in GUIDED. Refused arming is
  FAILED plus a STATUSTEXT "Arm: ...".

Inner loops are PX4's: quaternion attitude P with reduced-attitude yaw weighting
(`AttitudeControl`) and a rate PID with derivative on the measurement and a limited,
landed-frozen integrator (`RateControl`), whose normalised output is scaled by the mixer's
per-axis torque authority. A simple cascaded position / velocity controller serves HOLD,
TAKEOFF, LAND, RTL, ArduPilot's climb-rate thrust and SET_POSITION_TARGET_LOCAL_NED.

Conventions: NED / FRD, quaternion [w, x, y, z] body -> world, SI units inside. Normalised
thrust u in [0, 1] maps to newtons through `ThrustCurve` (PX4's THR_MDL_FAC curve); the hover
parameters MPC_THR_HOVER / MOT_THST_HOVER are initialised from the vehicle so that a client
seeding its thrust map from them starts right.
"""

from __future__ import annotations

from sim_bridge.autopilot.ardupilot import ArduCopterAutopilot
from sim_bridge.autopilot.base import Autopilot, CommandResult, Event, SetpointVerdict
from sim_bridge.autopilot.loops import AttitudeControl, RateControl, RateController, ThrustCurve
from sim_bridge.autopilot.modes import (
    CopterMode,
    Px4Mode,
    px4_custom_mode,
)
from sim_bridge.autopilot.params import ParamSpec, ParamStore
from sim_bridge.autopilot.px4 import Px4Autopilot

# The MAVLink numbers live in `autopilot.constants`, PX4 main / sub modes in `autopilot.modes`.
__all__ = [
    "ArduCopterAutopilot",
    "AttitudeControl",
    "Autopilot",
    "CommandResult",
    "CopterMode",
    "Event",
    "ParamSpec",
    "ParamStore",
    "Px4Autopilot",
    "Px4Mode",
    "RateControl",
    "RateController",
    "SetpointVerdict",
    "ThrustCurve",
    "px4_custom_mode",
]
