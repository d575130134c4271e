"""Who chose the autopilot's mode, from what the wire showed (``Finish.chosen_by``).

hmmpc (a request of ours, confirmed), the autopilot's failsafe (a CRITICAL / EMERGENCY
heartbeat or a failsafe text on the wire), the pilot or a GCS (a mode change on a healthy
link without either), "unknown" when it changed while the link was down and the wire said
nothing more, or the autopilot's reboot.
"""

from __future__ import annotations

from hmmpc_offboard.runtime.sequence.vocabulary import Observation

CHOSEN_BY_US = "hmmpc"
CHOSEN_BY_FAILSAFE = "autopilot failsafe"
CHOSEN_BY_PILOT = "pilot or GCS"
CHOSEN_BY_UNKNOWN = "unknown (changed while the link was down)"
CHOSEN_BY_REBOOT = "autopilot reboot"

MAV_STATE_CRITICAL = 5  # and EMERGENCY 6: the autopilot's failsafe is acting


def who_chose(obs: Observation, *, link_was_down: bool) -> str:
    """Who chose a mode the heartbeat shows and we did not request. ``link_was_down``: the
    link is, or lately was, down (an outage, a lost link), so the change may have gone
    unseen."""
    hb = obs.heartbeat
    if (hb is not None and hb.system_status >= MAV_STATE_CRITICAL) or obs.autopilot_failsafe_text:
        return CHOSEN_BY_FAILSAFE
    if link_was_down:
        return CHOSEN_BY_UNKNOWN
    return CHOSEN_BY_PILOT
