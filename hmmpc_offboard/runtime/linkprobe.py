"""Know the link before arming, and watch it in flight (`[runner.link]`, `LinkConfig`).

Owns `LinkProbe`, the pymavlink runner's collaborator: once the estimate is healthy (every
stream flows then: ArduCopter sends no position before its EKF origin), and before anything
streams, it listens ``probe_s`` with TIMESYNC at 10 Hz and judges what the link carried
(round trip, loss from sequence numbers, the achieved rates and bytes/s of the streams the
autopilot agreed to; the verdict from `mavlink.linkhealth`): refuse, degrade (the fastest
attitude-output plan that fits, the streams asked again and measured again) or warn. In
flight it sends TIMESYNC at ``timesync_hz`` and warns, then fails safe, as the round trip
or the loss grows. Times are watchdog seconds (wall x time scale, `runtime.clock`).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np

from hmmpc_offboard.mavlink.linkhealth import (
    LinkBudget,
    LinkThresholds,
    StreamPlan,
    capacity_from_baud,
    degraded_plan,
    link_verdict,
)
from hmmpc_offboard.runtime.phases import FLYING, Phase

if TYPE_CHECKING:
    from hmmpc_offboard.runtime.runner import Runner

__all__ = ["LinkProbe"]

MSG_ATTITUDE_QUATERNION, MSG_LOCAL_POSITION_NED, MSG_HIGHRES_IMU = 31, 32, 105


class LinkProbe:
    """The link's verdict before arming and its watch in flight, for ``runner``."""

    def __init__(self, runner: Runner) -> None:
        self.r = runner
        self.ready = False  # judged (or no probe): the sequence may go on to the stream
        self.probe_end: float | None = None
        self.degraded = False
        self.warned = ""
        self.next_timesync = -math.inf
        self.report: dict[str, Any] = {}

    def plan(self) -> StreamPlan:
        r = self.r
        c = r.cfg
        return StreamPlan(c.rate_hz, c.position_rate_hz, imu_rate_hz=r._imu_hz, output=c.output)

    def _measure(self) -> tuple[Any, str]:
        """The verdict on what the link carried over the last probe window, and one line."""
        r = self.r
        link, scale = r.link, r.clock.time_scale
        now_s = link.wall() * scale
        plan = self.plan()
        # Only rates the autopilot agreed to are the link's to carry (one that ignores the
        # request, e.g. because it wants signed commands, streams at its own rate).
        ok = r._interval_ok
        requested = {
            name: hz
            for name, msg_id, hz in (
                ("ATTITUDE_QUATERNION", MSG_ATTITUDE_QUATERNION, plan.rate_hz),
                ("LOCAL_POSITION_NED", MSG_LOCAL_POSITION_NED, plan.position_rate_hz),
                ("HIGHRES_IMU", MSG_HIGHRES_IMU, plan.imu_rate_hz),
            )
            if hz > 0 and ok.get(msg_id, False)
        }
        # The streams were asked for before the probe: its window is theirs.
        fr = link.meter.rate_fractions(requested, now_s)
        loss = link.meter.loss_fraction(now_s=now_s)
        ts = link.timesync
        rtt = ts.rtt_p90_s if ts.samples else None
        down = link.meter.bytes_per_s(None, now_s)
        spec = getattr(link.transport, "spec", None)
        fits = None
        if spec is not None and spec.kind == "serial":
            fits = LinkBudget.for_plan(plan, capacity_from_baud(spec.baud)).fits
        lc = r.cfg.link
        th = LinkThresholds(lc.max_rtt_s, lc.max_loss, lc.min_rate_fraction, require_rtt=False)
        can_degrade = plan.output != "attitude" or plan.rate_hz > 25.0
        verdict = link_verdict(
            th, rtt_s=rtt, loss_fraction=loss, rate_fractions=fr, budget_fits=fits,
            can_degrade=can_degrade,
        )  # fmt: skip
        rates = ", ".join(f"{k} {v * requested[k]:.0f}/{requested[k]:g} Hz" for k, v in fr.items())
        rtt_txt = (
            f"round trip median {1e3 * ts.rtt_median_s:.0f} ms, p90 {1e3 * ts.rtt_p90_s:.0f} ms"
            if ts.samples
            else "no TIMESYNC reply (round trip unknown)"
        )
        summary = f"{rtt_txt}; loss {100 * loss:.1f} %; {rates}; {down / 1e3:.1f} kB/s down"
        self.report = {
            "rtt_median_s": ts.rtt_median_s if ts.samples else None,
            "rtt_p90_s": rtt,
            "loss": loss,
            "rate_fractions": fr,
            "downlink_bytes_s": down,
            "verdict": verdict.outcome,
            "reason": verdict.reason,
        }
        return verdict, summary

    def step(self, now: float) -> None:
        """Know the link before arming (`LinkConfig`), without blocking: once the estimate
        is healthy (every stream flows then: ArduCopter sends no position before its EKF
        origin) listen ``probe_s`` with TIMESYNC at 10 Hz, then judge. The sequence waits
        on the ground (`Observation.link_ready`) until it is judged."""
        r = self.r
        lc = r.cfg.link
        if self.ready or r.result is not None or r.phase != Phase.WAIT_ESTIMATE:
            return
        if lc.probe_s <= 0:
            self.ready = True
            return
        if self.probe_end is None:
            if r.est.state() is None:
                return
            self.probe_end = now + lc.probe_s
        if now >= self.next_timesync:
            self.next_timesync = now + 0.1
            r.link.send_timesync()
        if now < self.probe_end:
            return
        verdict, summary = self._measure()
        r._event(f"link: {summary}: {verdict.outcome}")
        if r.progress is not None and verdict.outcome != "ok":
            r.progress({"note": f"link: {summary}: {verdict.outcome}"})
        if verdict.outcome == "degrade" and lc.on_poor_link == "degrade" and not self.degraded:
            self.degraded = True
            if self._degrade():
                self.probe_end = now + lc.probe_s  # measure the degraded streams again
                return
        self._judge(verdict, summary)

    def _judge(self, verdict: Any, summary: str) -> None:
        r = self.r
        lc = r.cfg.link
        if verdict.outcome != "ok" and lc.on_poor_link != "warn":
            why = (
                f"link cannot carry the stream: {verdict.reason} ({summary}). For a radio or "
                "a slow link: --controller configs/controllers/hmmpc_radio.toml (attitude "
                "output at a lower rate, [runner.link] on_poor_link = 'degrade')"
                + r.link.signing_hint()
            )
            r._apply(r.seq.finish("refused", why))
            return
        if verdict.outcome != "ok":
            r._event(f"link: {verdict.reason}: flying anyway (on_poor_link = 'warn')")
        self._design_for_link()
        self.ready = True

    def _degrade(self) -> bool:
        """Fly the fastest attitude-output plan the measured link carries."""
        r = self.r
        link, scale = r.link, r.clock.time_scale
        cap = link.meter.bytes_per_s(None, link.wall() * scale)
        spec = getattr(link.transport, "spec", None)
        if spec is not None and spec.kind == "serial":
            cap = capacity_from_baud(spec.baud)
        dp = degraded_plan(self.plan(), max(cap, 1.0), headroom=0.6)
        if dp is None:
            return False
        p = dp.plan
        r._event(f"link: degraded to {p.describe()} ({dp.reason})")
        fs = r.cfg.failsafe
        period = 1.0 / p.rate_hz
        r.cfg = replace(
            r.cfg,
            rate_hz=p.rate_hz,
            position_rate_hz=p.position_rate_hz,
            output="attitude",
            failsafe=replace(
                fs,
                attitude_max_age_s=max(fs.attitude_max_age_s, 3.0 * period),
                position_max_age_s=max(fs.position_max_age_s, 3.0 / p.position_rate_hz),
            ),
        )
        r._imu_hz = p.imu_rate_hz
        r._rebuild_for_config()
        r._request_streams()
        # The round trips so far were measured through the queue the old streams filled.
        link.timesync.reset()
        link.rtt_recent.clear()
        return True

    def _design_for_link(self) -> None:
        """A slow link gets an angle loop designed for it: the measured round trip is part
        of the delay its design models; the hover-thrust estimator pairs each IMU sample
        with the command that was then in effect."""
        r = self.r
        ts = r.link.timesync
        if not (r.cfg.link.delay_into_design and ts.samples):
            return
        rtt = ts.rtt_median_s
        if r.hte is not None and rtt > 0.005:
            r.hte.set_command_delay(rtt)
        if rtt < 0.01:
            return  # loopback / wired: the design's own delay already covers it
        a = r.cfg.angle
        hi = 0.25
        delay = min(a.rate_delay_s + rtt, hi)
        r._event(
            f"angle loop designed for the link: rate_delay_s {a.rate_delay_s:g} + round trip "
            f"{rtt:.3f} = {delay:.3f} s" + (" (capped)" if delay >= hi else "")
        )
        r.cfg = replace(r.cfg, angle=replace(a, rate_delay_s=delay))
        r.seq.cfg = r.cfg
        r._build_controllers()

    def watch(self, now: float) -> None:
        """In flight: TIMESYNC at ``timesync_hz``; warn, then fail safe, as the round trip
        (median of the last replies) or the loss (sequence numbers, 2 s) grows."""
        r = self.r
        lc, link = r.cfg.link, r.link
        if lc.timesync_hz <= 0 or r.result is not None:
            return
        if now >= self.next_timesync:
            self.next_timesync = now + 1.0 / lc.timesync_hz
            link.send_timesync()
        if r.phase not in FLYING or not r.streaming:
            return
        rtts = list(link.rtt_recent)
        # Replies only: a lost request is loss (below), and silence is the outage rule's.
        rtt = float(np.median(rtts)) if rtts else 0.0
        loss = link.meter.loss_fraction(now_s=link.wall() * r.clock.time_scale)
        if rtt > lc.failsafe_rtt_s:
            r._failsafe(f"link round trip {rtt:.2f} s beyond {lc.failsafe_rtt_s:g} s", "level")
        elif loss > lc.failsafe_loss:
            r._failsafe(f"link loss {100 * loss:.0f} % beyond {100 * lc.failsafe_loss:.0f} %",
                        "level")  # fmt: skip
        elif rtt > lc.warn_rtt_s or loss > lc.max_loss:
            what = f"round trip {rtt:.2f} s, loss {100 * loss:.0f} %"
            if not self.warned:
                r._event(f"link degrading in flight: {what}")
            self.warned = what
