"""A scripted fake autopilot behind an in-memory MAVLink link (no sockets, no threads).

Written from ``docs/protocol.md`` (PX4 v1.17 "Observed" rows, ArduCopter 4.7), not from the
bundled bridge, so a client bug cannot hide behind a matching bridge bug. Deliberately
small: a point-mass + first-order body-rate plant, PX4 / ArduCopter mode and arming rules,
PX4's duplicate DO_SET_MODE ACK and its offboard-loss RTL, the PARAM protocol, message
intervals, and knobs that script failures (refusals, telemetry dropouts, pilot mode
switches, link cuts).

The runner under test uses the fake's simulated time as its wall clock and the transport's
``on_wait`` hook to advance it: everything is deterministic.
"""

from __future__ import annotations

import collections
import math
import os
from dataclasses import dataclass, field

os.environ["MAVLINK20"] = "1"

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from hmmpc_offboard.frames import quat_mul, rot_from_quat
from hmmpc_offboard.mavlink.link import ClientLink, MemoryTransport, memory_pair

PX4_HOLD = (4 << 16) | (3 << 24)
PX4_RTL = (4 << 16) | (5 << 24)
PX4_LAND = (4 << 16) | (6 << 24)
PX4_OFFBOARD = 6 << 16
PX4_POSCTL = 3 << 16
AC_GUIDED, AC_LOITER, AC_LAND, AC_BRAKE, AC_STABILIZE = 4, 5, 9, 17, 0


@dataclass
class Script:
    refuse_offboard: bool = False
    refuse_arm: bool = False
    drop_position_after_s: float | None = None
    drop_all_telemetry_after_s: float | None = None
    cut_link_at_s: tuple[float, float] | None = None  # (from, to): nothing reaches the client
    pilot_mode_at: tuple[float, int] | None = None
    kick_rate_at_s: float | None = None
    push_at: tuple[float, float] | None = None  # (t, accel north m/s^2 for 3 s)
    hover_true: float = 0.42
    hover_param: float = 0.5
    guid_options: int = 8
    ready_at_s: float = 0.0  # SYS_STATUS PREARM_CHECK healthy from then on
    offboard_loss_mode: int = PX4_RTL  # PX4's COM_OBL_RC_ACT (RTL, or PX4_LAND for Land)
    reboot_at_s: float | None = None  # the clock restarts at 0, disarmed (a reboot)
    clock_jump_at: tuple[float, float] | None = None  # (t, seconds added to time_boot_ms)
    drop_heartbeats: tuple[float, float] | None = None  # (from, to): heartbeats not sent
    drop_down_fraction: float = 0.0  # of the frames it sends, lost at random (seeded)
    other_autopilot_sysid: int | None = None  # a second autopilot's heartbeat on the link
    foreign_setpoints: tuple[float, float] | None = None  # system 42 commands ours, (from, to)


@dataclass
class FakeAutopilot:
    personality: str = "px4"
    script: Script = field(default_factory=Script)
    mass_kg: float = 1.0
    g: float = 9.80665
    dt_s: float = 0.002

    def __post_init__(self) -> None:
        self.client_end, self.ap_end = memory_pair()
        self.mav = mavlink.MAVLink(self, srcSystem=1, srcComponent=1)
        self.mav.robust_parsing = True
        self.t = 0.0
        self.pos = np.zeros(3)
        self.vel = np.zeros(3)
        self.q = np.array([1.0, 0.0, 0.0, 0.0])
        self.omega = np.zeros(3)
        self.armed = False
        px4 = self.personality == "px4"
        self.custom_mode = PX4_HOLD if px4 else AC_STABILIZE
        self.sp_rates = np.zeros(3)
        self.sp_thrust = 0.0
        self.sp_t = -math.inf
        self.sp_count = 0
        self.sp_ignored = 0
        self.mode_log: list[tuple[float, int]] = []
        self.acks_sent: list[tuple[int, int]] = []
        self.intervals = {31: 0.02, 32: 1 / 30, 105: 0.02, 245: 0.2, 0: 1.0, 1: 0.5, 901: 0.02}
        self._next = {k: 0.0 for k in self.intervals}
        self.gcs_heartbeats = 0
        self.failsafe_active = False
        self.boot_t = 0.0  # time_boot_ms counts from here (a reboot moves it)
        self._rng = np.random.default_rng(7)
        self._other = mavlink.MAVLink(self, srcSystem=script_sysid(self.script), srcComponent=1)
        self._foreign = mavlink.MAVLink(self, srcSystem=42, srcComponent=1)
        self._next_other = 0.3
        self._sp_times: collections.deque[float] = collections.deque(maxlen=200)
        self.hb_log: list[tuple[float, int, int]] = []
        self.client_end.on_wait = self.advance

    # pymavlink writes through this
    def write(self, data: bytes) -> None:
        cut = self.script.cut_link_at_s
        if cut is not None and cut[0] <= self.t < cut[1]:
            return
        if (
            self.script.drop_down_fraction > 0
            and self._rng.random() < self.script.drop_down_fraction
        ):
            return
        self.ap_end.write(data)

    @property
    def px4(self) -> bool:
        return self.personality == "px4"

    def wall(self) -> float:
        return self.t

    def make_link(self, **kw) -> ClientLink:
        return ClientLink(self.client_end, wall=self.wall, unix_time=lambda: 1.7e9 + self.t, **kw)

    # -- time ------------------------------------------------------------------------------
    def advance(self, seconds: float) -> None:
        n = max(1, round(seconds / self.dt_s))
        for _ in range(n):
            self.step()

    def step(self) -> None:
        data = self.ap_end.read()
        cut = self.script.cut_link_at_s
        if data and not (cut is not None and cut[0] <= self.t < cut[1]):
            for m in self.mav.parse_buffer(data) or []:
                self._handle(m)
        self._rules()
        self._physics(self.dt_s)
        self.t += self.dt_s
        self._telemetry()

    # -- rules -------------------------------------------------------------------------------
    def set_mode(self, cm: int) -> None:
        if cm != self.custom_mode:
            self.custom_mode = cm
            self.mode_log.append((self.t, cm))

    @property
    def offboard_cm(self) -> int:
        return PX4_OFFBOARD if self.px4 else AC_GUIDED

    def _rules(self) -> None:
        s = self.script
        if s.pilot_mode_at is not None and self.t >= s.pilot_mode_at[0]:
            self.set_mode(s.pilot_mode_at[1])
            s.pilot_mode_at = None
        if self.px4 and self.armed and self.custom_mode == PX4_OFFBOARD:
            if self.t - self.sp_t > 1.6:  # observed: ~1.6 s after the last setpoint
                self.set_mode(s.offboard_loss_mode)
                self.failsafe_active = True  # observed: system_status CRITICAL
        if self.px4 and self.failsafe_active and self.custom_mode == s.offboard_loss_mode:
            # Observed on real SIH v1.17: setpoints back -> OFFBOARD again (~0.5 s), the
            # failsafe framework restoring the user's intended mode.
            if self.t - self.sp_t < 0.05 and self.sp_count_since_failsafe() > 25:
                self.set_mode(PX4_OFFBOARD)
                self.failsafe_active = False
        if s.reboot_at_s is not None and self.t >= s.reboot_at_s:
            s.reboot_at_s = None
            self.boot_t += self.t  # time_boot_ms restarts near 0
            self.armed = False
            self.custom_mode = PX4_HOLD if self.px4 else AC_STABILIZE
            self.mode_log.append((self.t, self.custom_mode))
            self.failsafe_active = False
        if s.clock_jump_at is not None and self.t >= s.clock_jump_at[0]:
            self.boot_t -= s.clock_jump_at[1]
            s.clock_jump_at = None
        if self.armed and self.custom_mode in (PX4_LAND, PX4_RTL, AC_LAND) and self.landed:
            self.armed = False

    def sp_count_since_failsafe(self) -> int:
        t_fs = next(
            (t for t, cm in reversed(self.mode_log) if cm == self.script.offboard_loss_mode), None
        )
        if t_fs is None:
            return 0
        return sum(1 for t in self._sp_times if t > t_fs)

    @property
    def landed(self) -> bool:
        return self.pos[2] >= -0.01 and abs(self.vel[2]) < 0.3

    def _physics(self, dt: float) -> None:
        s = self.script
        cm = self.custom_mode
        flying_sp = self.armed and cm == self.offboard_cm and self.t - self.sp_t < 0.5
        if flying_sp:
            self.omega += (self.sp_rates - self.omega) * min(1.0, dt / 0.03)
            if s.kick_rate_at_s is not None and s.kick_rate_at_s <= self.t < s.kick_rate_at_s + 0.3:
                self.omega[0] = 12.0
            r = rot_from_quat(self.q)
            if not self.px4 and not s.guid_options & 8:
                # ArduCopter climb-rate reading: (thrust - 0.5) x 2 x WPNAV_SPEED_UP (2.5 m/s)
                v_up = (self.sp_thrust - 0.5) * 2 * 2.5
                acc_d = (-v_up - self.vel[2]) * 3.0
                thrust = self.mass_kg * (self.g - acc_d) / max(r[2, 2], 0.5)
            else:
                thrust = self.sp_thrust / s.hover_true * self.mass_kg * self.g
            acc = r @ np.array([0.0, 0.0, -thrust / self.mass_kg])
            acc[2] += self.g
            acc -= 0.3 * self.vel
            if s.push_at is not None and s.push_at[0] <= self.t < s.push_at[0] + 3.0:
                acc[0] += s.push_at[1]
        elif self.armed and cm in (PX4_LAND, PX4_RTL, AC_LAND):
            self.omega[:] = 0.0
            self._level()
            acc = (np.array([0.0, 0.0, 1.0]) - self.vel) * 2.0
        elif self.armed and not self.landed:  # hold modes
            self.omega[:] = 0.0
            self._level()
            acc = -self.vel * 2.0
        else:
            self.omega[:] = 0.0
            acc = np.zeros(3) if not self.armed else np.array([0.0, 0.0, self.g]) * 0
        self.vel += acc * dt
        self.pos += self.vel * dt
        w = self.omega
        dq = np.array([1.0, 0.5 * w[0] * dt, 0.5 * w[1] * dt, 0.5 * w[2] * dt])
        self.q = quat_mul(self.q, dq)
        self.q /= np.linalg.norm(self.q)
        if self.pos[2] > 0.0:
            self.pos[2] = 0.0
            self.vel[:] = 0.0
        self._acc_last = acc

    def _level(self) -> None:
        w, x, y, z = self.q
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        self.q = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])

    # -- messages ----------------------------------------------------------------------------
    def _ack(self, cmd: int, result: int, m) -> None:
        self.mav.send(
            self.mav.command_ack_encode(cmd, result, 0, 0, m.get_srcSystem(), m.get_srcComponent())
        )
        self.acks_sent.append((cmd, result))

    def _text(self, text: str) -> None:
        self.mav.send(self.mav.statustext_encode(4, text.encode()))

    def _handle(self, m) -> None:
        t = m.get_type()
        if t == "HEARTBEAT":
            self.gcs_heartbeats += 1
        elif t == "SET_ATTITUDE_TARGET":
            self.sp_t = self.t
            self._sp_times.append(self.t)
            self.sp_count += 1
            if self.custom_mode != self.offboard_cm:
                self.sp_ignored += 1
            self.sp_rates = np.array([m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate])
            self.sp_thrust = m.thrust
            self.sp_mask = m.type_mask
        elif t == "PARAM_REQUEST_READ":
            name = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
            vals = {
                "MPC_THR_HOVER": self.script.hover_param,
                "MOT_THST_HOVER": self.script.hover_param,
                "GUID_OPTIONS": float(self.script.guid_options),
            }
            if name in vals:
                # an unsolicited PARAM_VALUE first: the client must match on param_id
                self.mav.send(self.mav.param_value_encode(b"SYS_AUTOSTART", 4001.0, 9, 500, 1))
                self.mav.send(self.mav.param_value_encode(name.encode(), vals[name], 9, 500, 2))
        elif t == "COMMAND_LONG":
            self._command(m)

    def _command(self, m) -> None:
        c = m.command
        if c == 511:
            mid, us = int(m.param1), m.param2
            if us > 0:
                self.intervals[mid] = us * 1e-6
                self._next.setdefault(mid, self.t)
            self._ack(c, 0, m)
        elif c == 176:
            if self.px4:
                cm = (int(m.param2) << 16) | (int(m.param3) << 24)
            else:
                cm = int(m.param2)
            if cm == self.offboard_cm and self.script.refuse_offboard:
                self._ack(c, 1 if self.px4 else 4, m)
                return
            self.set_mode(cm)
            self.failsafe_active = False
            self._ack(c, 0, m)
            if self.px4:
                self._ack(c, 0, m)  # observed: PX4 v1.17 ACKs DO_SET_MODE twice
        elif c == 400:
            if m.param1 == 1.0:
                live = self.t - self.sp_t < 0.5
                ready = self.t >= self.script.ready_at_s
                if self.script.refuse_arm or (self.px4 and not live) or not ready:
                    self._ack(c, 1 if self.px4 else 4, m)
                    self._text("Arm: Resolve system health failures first")
                    return
                self.armed = True
            else:
                self.armed = False
            self._ack(c, 0, m)
        else:
            self._ack(c, 3, m)  # UNSUPPORTED, never silence

    def _due(self, mid: int) -> bool:
        if self.t + 1e-9 >= self._next.get(mid, math.inf):
            self._next[mid] += self.intervals[mid]
            if self._next[mid] < self.t:
                self._next[mid] = self.t + self.intervals[mid]
            return True
        return False

    def _telemetry(self) -> None:
        s = self.script
        t_ms = round((self.t - self.boot_t) * 1000)
        hb_quiet = s.drop_heartbeats is not None and (
            s.drop_heartbeats[0] <= self.t < s.drop_heartbeats[1]
        )
        if self._due(0) and not hb_quiet:
            base = 1 | (128 if self.armed else 0)
            status = 4 if self.armed else (3 if self.t >= s.ready_at_s else 0)
            if self.armed and self.failsafe_active:
                status = 5
            self.mav.send(
                self.mav.heartbeat_encode(2, 12 if self.px4 else 3, base, self.custom_mode, status)
            )
            self.hb_log.append((self.t, self.custom_mode, self.sp_count))
        if self.t >= self._next_other:
            self._next_other += 1.0
            if s.other_autopilot_sysid is not None:
                self._other.send(self._other.heartbeat_encode(2, 12, 1, PX4_HOLD, 3))
        fs = s.foreign_setpoints
        if fs is not None and fs[0] <= self.t < fs[1] and self._due(901):
            self._foreign.send(
                self._foreign.set_attitude_target_encode(
                    t_ms, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.5
                )
            )
        quiet = s.drop_all_telemetry_after_s is not None and self.t >= s.drop_all_telemetry_after_s
        if quiet:
            return
        if self._due(31):
            q = self.q
            self.mav.send(
                self.mav.attitude_quaternion_encode(
                    t_ms, *[float(x) for x in q], *[float(x) for x in self.omega]
                )
            )
        if self._due(32):
            if s.drop_position_after_s is None or self.t < s.drop_position_after_s:
                p, v = self.pos, self.vel
                self.mav.send(
                    self.mav.local_position_ned_encode(t_ms, *map(float, p), *map(float, v))
                )
        if self._due(105):
            acc = getattr(self, "_acc_last", np.zeros(3))
            f_ned = acc - np.array([0.0, 0.0, self.g])
            f_frd = rot_from_quat(self.q).T @ f_ned
            self.mav.send(
                self.mav.highres_imu_encode(
                    round((self.t - self.boot_t) * 1e6),
                    *map(float, f_frd),
                    *map(float, self.omega),
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                )
            )
        if self._due(1):
            prearm = 268435456
            health = 3 | (prearm if self.t >= s.ready_at_s else 0)
            self.mav.send(
                self.mav.sys_status_encode(
                    3 | prearm, 3 | prearm, health, 500, 12000, -1, 90, 0, 0, 0, 0, 0, 0
                )
            )
        if self._due(245):
            ls = 1 if self.landed and not self.armed else (1 if self.landed else 2)
            self.mav.send(self.mav.extended_sys_state_encode(0, ls))


def script_sysid(script: Script) -> int:
    return script.other_autopilot_sysid or 2


def client_transport(ap: FakeAutopilot) -> MemoryTransport:
    return ap.client_end
