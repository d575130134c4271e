"""Scripted extra sources on the link: the datagrams an `Injection` sends."""

from __future__ import annotations

import os

import numpy as np

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink: injections speak MAVLink 2

from pymavlink.dialects.v20 import ardupilotmega as _dialect

from sim_bridge.link.framing import encode_set_attitude_target
from sim_bridge.relay.case import Injection


class _Injector:
    def __init__(self, spec: Injection, rng: np.random.Generator) -> None:
        self.spec = spec
        self.rng = rng
        self.next_t = spec.start_s
        self.mav = _dialect.MAVLink(None, srcSystem=spec.sysid, srcComponent=spec.compid)
        self.sent = 0

    def build(self, t: float) -> bytes:
        s = self.spec
        if s.kind == "heartbeat":
            msg = self.mav.heartbeat_encode(
                s.mav_type, s.autopilot, s.base_mode, s.custom_mode, s.system_status
            )
            out = bytes(msg.pack(self.mav))
            self.mav.seq = (self.mav.seq + 1) % 256  # pack() leaves that to send()
            return out
        if s.kind == "set_attitude_target":
            return encode_set_attitude_target(
                self.mav,
                int(t * 1000) & 0xFFFFFFFF,
                s.target_system,
                s.target_component,
                s.type_mask,
                tuple(s.q),  # type: ignore[arg-type]
                tuple(s.body_rates),  # type: ignore[arg-type]
                s.thrust,
            )
        if s.kind == "garbage":
            return self.rng.integers(0, 256, s.size, dtype=np.uint8).tobytes()
        return bytes.fromhex(s.hex)
