"""Is the vehicle file the vehicle the autopilot flies? Its hover thrust against the autopilot's.

Owns the check before take-off: the autopilot's hover-throttle parameter (PX4
MPC_THR_HOVER, ArduPilot MOT_THST_HOVER) against the hover thrust the vehicle file predicts.
Like is compared with like: both are the *normalised collective thrust* at hover, the value
SET_ATTITUDE_TARGET carries. The autopilot's thrust curve (PX4's THR_MDL_FAC, ArduPilot's
MOT_THST_EXPO) sits below that value, in its mixer, so the parameter is on the same linear
scale `mavlink.thrust.HoverThrustMap` flies; on that scale the vehicle file hovers at weight
/ max thrust (``model.hover_thrust_n / model.max_thrust_n``: `identify.hover_throttle`, the
map's own fallback seed, the bridge's and SIH's thrust). A vehicle file whose mass or rotor
limits are far from the vehicle's makes the controller's model wrong by as much (the thrust
map is seeded from the parameter, so hover itself holds; the model's accelerations,
inertia-scaled rates and thrust limits do not): more than `HOVER_MISMATCH` apart is a
warning, an event and a progress note naming both numbers. It never refuses: the online
hover estimator and a file measured with ``hmmpc identify`` are the fix.
"""

from __future__ import annotations

from typing import Any

__all__ = ["HOVER_MISMATCH", "check_vehicle_hover", "hover_mismatch"]

# Larger / smaller - 1: a file 25 % off either way.
HOVER_MISMATCH = 0.25
_USABLE = (0.05, 0.95)  # what the runner accepts as a hover parameter at all


def hover_mismatch(file_hover: float, autopilot_hover: float) -> float:
    """How far apart two normalised hover thrusts are: larger / smaller - 1."""
    lo, hi = sorted((file_hover, autopilot_hover))
    return hi / lo - 1.0


def check_vehicle_hover(flight: Any, param: str, value: float | None) -> str | None:
    """Compare ``flight.model``'s hover thrust with the autopilot's ``param = value`` (an
    unusable value is the set-up's to report); the warning (also an event and a progress
    note on ``flight``, a `FlightSupervisor`), or None when they agree."""
    if value is None or not _USABLE[0] <= value <= _USABLE[1]:
        return None
    model = flight.model
    predicted = model.hover_thrust_n / model.max_thrust_n
    apart = hover_mismatch(predicted, value)
    if apart <= HOVER_MISMATCH:
        return None
    text = (
        f"WARNING vehicle file vs autopilot: the vehicle file hovers at thrust {predicted:.3f} "
        f"(weight / max thrust), the autopilot's {param} is {value:.3f}: {100 * apart:.0f} % "
        f"apart (> {100 * HOVER_MISMATCH:.0f} %); is --vehicle this vehicle? (its mass, "
        "rotor_speed_max_rad_s; `hmmpc identify` fits them from a flight)"
    )
    flight._event(text)
    if flight.progress is not None:
        flight.progress({"note": text})
    return text
