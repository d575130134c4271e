"""The link verdict (pure): thresholds + measurements -> "ok" | "degrade" | "refuse".

`link_verdict` weighs the round trip, the loss, the achieved stream rates and the budget
(`LinkThresholds`) and says, in one line, whether to fly, fly a lower-rate plan, or refuse.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

__all__ = ["LinkThresholds", "LinkVerdict", "link_verdict"]


@dataclass(frozen=True)
class LinkThresholds:
    """What a link must show before arming (and keep in flight)."""

    max_rtt_s: float = 0.25  # round trip (p90) above this is too slow to fly
    max_loss_fraction: float = 0.10
    min_rate_fraction: float = 0.8  # achieved / requested, every requested stream
    require_rtt: bool = True  # no TIMESYNC reply at all -> refuse


@dataclass(frozen=True)
class LinkVerdict:
    outcome: Literal["ok", "degrade", "refuse"]
    reason: str


def link_verdict(
    thresholds: LinkThresholds,
    *,
    rtt_s: float | None,
    loss_fraction: float | None,
    rate_fractions: Mapping[str, float],
    budget_fits: bool | None = None,
    can_degrade: bool = False,
) -> LinkVerdict:
    """Thresholds + measurements -> "ok" | "degrade" | "refuse", with one line why.

    Streams below their rate or a budget that does not fit are a bandwidth problem:
    lower rates fix it ("degrade", if ``can_degrade``: a degraded plan exists and is not
    already flown; else "refuse"). A slow round trip counts as bandwidth (queueing) when
    such a problem is present, else as a slow link; a slow link and too much loss are not
    fixed by lower rates: "refuse".
    """
    th = thresholds
    bandwidth: list[str] = []
    hard: list[str] = []
    low = {k: v for k, v in rate_fractions.items() if not v >= th.min_rate_fraction}
    if low:
        worst = sorted(low.items(), key=lambda kv: kv[1])
        txt = ", ".join(f"{k} {100 * v:.0f} %" for k, v in worst[:3])
        more = f" (+{len(worst) - 3} more)" if len(worst) > 3 else ""
        bandwidth.append(
            f"streams below {100 * th.min_rate_fraction:.0f} % of the requested rate: {txt}{more}"
        )
    if budget_fits is False:
        bandwidth.append("the requested streams exceed the link's budget")
    if rtt_s is None or not math.isfinite(rtt_s):
        if th.require_rtt:
            hard.append("no round trip measured (no TIMESYNC reply)")
    elif rtt_s > th.max_rtt_s:
        txt = f"round trip {1e3 * rtt_s:.0f} ms > {1e3 * th.max_rtt_s:.0f} ms"
        (bandwidth if bandwidth else hard).append(txt)
    if loss_fraction is not None and loss_fraction > th.max_loss_fraction:
        hard.append(f"loss {100 * loss_fraction:.1f} % > {100 * th.max_loss_fraction:.0f} %")
    if hard:
        return LinkVerdict("refuse", "; ".join(hard + bandwidth))
    if bandwidth:
        if can_degrade:
            return LinkVerdict("degrade", "; ".join(bandwidth) + ": degrading the streams")
        return LinkVerdict("refuse", "; ".join(bandwidth) + " (no lower-rate plan left)")
    parts = []
    if rtt_s is not None and math.isfinite(rtt_s):
        parts.append(f"round trip {1e3 * rtt_s:.0f} ms")
    if loss_fraction is not None:
        parts.append(f"loss {100 * loss_fraction:.1f} %")
    if rate_fractions:
        parts.append(f"streams >= {100 * min(rate_fractions.values()):.0f} % of requested")
    return LinkVerdict("ok", ", ".join(parts) if parts else "nothing measured against")
