"""A fake autopilot whose telemetry can be replaced by garbage, and one that falls quiet.

Built on `fakes.fake_autopilot.FakeAutopilot` (written from ``docs/protocol.md``, not from the
bundled bridge): `Garbage` says what replaces the honest telemetry from when; a rogue
component (system 1, component 100) can claim a tilt; `QuietAfterArm` stops all telemetry
the moment the vehicle arms. Shared by the in-memory and the UDP hostile tests.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from fakes.fake_autopilot import FakeAutopilot, Script
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.runtime.config import RunnerConfig
from hmmpc_offboard.runtime.missions import Mission
from hmmpc_offboard.trajectory import Hover

MODEL = NominalModel(
    mass_kg=1.0,
    gravity_m_s2=9.80665,
    inertia_kg_m2=np.array([0.01, 0.01, 0.02]),
    max_thrust_n=2.0 * 9.80665,
    torque_max_nm=np.array([0.5, 0.5, 0.1]),
    motor_tau_s=0.03,
)
CFG = RunnerConfig(controller="hmmpc", settle_s=1.0, takeoff_speed_m_s=1.5)
HOVER = Mission("hover", Hover((0.0, 0.0, -3.0)), 6.0)
NAN, INF = float("nan"), float("inf")


@dataclass
class Garbage:
    """What replaces the honest telemetry from ``from_s`` on (None: keep it)."""

    from_s: float = math.inf
    q: tuple[float, float, float, float] | None = None
    pos: tuple[float, float, float] | None = None
    omega: tuple[float, float, float] | None = None
    foreign_tilt_rad: float | None = None  # component 100 of system 1 sends this roll


class HostileAutopilot(FakeAutopilot):
    def __init__(self, garbage: Garbage, script: Script | None = None) -> None:
        super().__init__(script=script or Script())
        self.garbage = garbage
        self.setpoints: list[tuple[float, float, float, float]] = []  # rates..., thrust
        self.ever_armed = False
        self.rogue = mavlink.MAVLink(self, srcSystem=1, srcComponent=100)

    def _handle(self, m) -> None:
        if m.get_type() == "SET_ATTITUDE_TARGET":
            self.setpoints.append((m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate, m.thrust))
        super()._handle(m)
        self.ever_armed |= self.armed

    def _telemetry(self) -> None:
        g = self.garbage
        if self.t < g.from_s:
            super()._telemetry()
            return
        honest = (self.q, self.pos, self.omega)
        if g.q is not None:
            self.q = np.array(g.q, float)
        if g.pos is not None:
            self.pos = np.array(g.pos, float)
        if g.omega is not None:
            self.omega = np.array(g.omega, float)
        try:
            super()._telemetry()
        finally:
            self.q, self.pos, self.omega = honest
        if g.foreign_tilt_rad is not None and self._due_rogue():
            h = 0.5 * g.foreign_tilt_rad
            self.rogue.send(
                self.rogue.attitude_quaternion_encode(
                    round(self.t * 1000), math.cos(h), math.sin(h), 0.0, 0.0, 0.0, 0.0, 0.0
                )
            )

    def _due_rogue(self) -> bool:
        k = round(self.t / 0.01)
        if k != getattr(self, "_rogue_k", None):
            self._rogue_k = k
            return True
        return False

    def assert_every_setpoint_was_sane(self) -> None:
        for sp in self.setpoints:
            assert all(math.isfinite(x) for x in sp), sp
            assert 0.0 <= sp[3] <= 0.9, sp


class QuietAfterArm(HostileAutopilot):
    """All telemetry stops (heartbeats go on) the moment the vehicle arms."""

    def _telemetry(self) -> None:
        if self.armed and self.script.drop_all_telemetry_after_s is None:
            self.script.drop_all_telemetry_after_s = self.t
        super()._telemetry()
