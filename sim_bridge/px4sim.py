"""The bridge as PX4's simulator: serve real PX4 SITL's `simulator_mavlink` in lockstep.

Owns the socket and protocol side of `sim-bridge px4-sim` (the physics is
`sim_bridge.hil.HilCore`). PX4 started without SIH or Gazebo (airframe 10016 ``none_iris``,
`PX4_SIM_MODEL=none_iris`) runs ``simulator_mavlink start -c 4560``, which *connects* as a
TCP client to port 4560 + instance and retries every 0.5 ms until a simulator listens. Then,
as PX4's source and a recorded exchange show (`tests/data/px4_hil_exchange.bin`):

1. PX4 sends a COMMAND_LONG SET_MESSAGE_INTERVAL(HIL_STATE_QUATERNION, 5000 us) and a
   HEARTBEAT, in that order on the wire: it wants ground truth at 200 Hz (it republishes it
   as its *_groundtruth topics, which its MAVLink module streams to clients that ask for
   message 115, at the rate they ask).
2. The simulator sends HIL_SENSOR (IMU id 0: its ``time_usec`` *sets PX4's clock*),
   HIL_GPS and HIL_STATE_QUATERNION. PX4's time advances only when a HIL_SENSOR arrives.
3. Once PX4's control allocation runs, it answers every HIL_SENSOR with one
   HIL_ACTUATOR_CONTROLS (``time_usec`` = the sensor time it acted on, ``flags`` bit 0 =
   PX4 built with its lockstep scheduler, ``mode`` bit 7 = armed).

Lockstep: after the first HIL_ACTUATOR_CONTROLS, each step waits for PX4's answer to the
sensors it just sent before the plant advances, so a run does not depend on either
process's speed (reproducible up to PX4's own threads: see the numbers in docs/results.md). Before
the first answer (PX4 booting), sensors go out at real time. ``speed``: the wall-clock
pace in lockstep (N x real time; 0 = as fast as the CPU allows).

A malformed packet is dropped and counted (`stats`), never a crash. Units SI, NED / FRD.
"""

from __future__ import annotations

import csv
import logging
import math
import select
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from hmmpc_common.quat import euler_from_quat
from sim_bridge.hil import HilCore, HilStep
from sim_bridge.hil_sensors import ned_to_geodetic

__all__ = ["READY_LINE_PX4SIM", "Px4Sim", "Px4SimStats"]

READY_LINE_PX4SIM = "ready: waiting for PX4 on TCP"
log = logging.getLogger("sim_bridge.px4sim")

# HIL_SENSOR.fields_updated bits (PX4's SensorSource): accel, gyro, mag, baro.
_ACCEL, _GYRO, _MAG, _BARO = 0b111, 0b111000, 0b111000000, 0b1101000000000
_SYSID, _COMPID = 1, 51  # what simulators use; PX4 does not check them on this link
_TRUTH_LOG_EVERY = 5  # truth CSV at 50 Hz (every 5th 4 ms step)


class _Disconnected(Exception):
    """PX4 closed the link while the bridge was sending."""


@dataclass
class Px4SimStats:
    steps: int = 0
    controls_received: int = 0
    lockstep_timeouts: int = 0
    bad_packets: int = 0
    wall_s: float = 0.0
    sim_s: float = 0.0
    first_controls_sim_s: float | None = None
    other_messages: dict[str, int] = field(default_factory=dict)

    @property
    def realtime_factor(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else 0.0

    def as_dict(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        d["realtime_factor"] = round(self.realtime_factor, 3)
        return d


class Px4Sim:
    """A `HilCore` behind PX4's simulator TCP link."""

    def __init__(
        self,
        core: HilCore,
        *,
        port: int = 4560,
        speed: float = 1.0,
        lockstep_timeout_s: float = 1.0,
        truth_log: str | Path | None = None,
        max_sim_s: float | None = None,
        record: str | Path | None = None,
    ) -> None:
        if not (speed == 0 or 0.05 <= speed <= 1000):
            raise ValueError(f"speed = {speed!r}: allowed 0 (as fast as possible) or [0.05, 1000]")
        self.core = core
        self.port = port
        self.speed = speed
        self.lockstep_timeout_s = lockstep_timeout_s
        self.truth_log = Path(truth_log) if truth_log else None
        self.max_sim_s = max_sim_s
        self.stats = Px4SimStats()
        self._mav = mavlink2.MAVLink(None, srcSystem=_SYSID, srcComponent=_COMPID)
        self._mav.robust_parsing = True
        self._rx = mavlink2.MAVLink(None)
        self._rx.robust_parsing = True
        self._truth_every = 2  # 4 ms steps -> 125 Hz until PX4 asks for another interval
        self._stop = False
        self._lockstep = False
        self._got_controls = False
        self._fresh_controls = False
        self._waiting_for_us = 0
        self._server: socket.socket | None = None
        self._conn: socket.socket | None = None
        # The raw exchange, both directions (`write_exchange` format), for test fixtures.
        self._record = Path(record) if record else None
        self._chunks: list[tuple[int, bytes]] = []

    # -- connection ---------------------------------------------------------------------------
    def listen(self) -> int:
        """Bind 127.0.0.1:port (0 picks a free one); returns the port."""
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", self.port))
        s.listen(1)
        self._server = s
        self.port = s.getsockname()[1]
        return self.port

    def accept(self, timeout_s: float = 120.0) -> None:
        assert self._server is not None, "listen() first"
        self._server.settimeout(timeout_s)
        conn, peer = self._server.accept()
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.setblocking(False)
        self._conn = conn
        log.info("PX4 connected from %s:%d", *peer)

    def stop(self) -> None:
        self._stop = True

    def close(self) -> None:
        for s in (self._conn, self._server):
            if s is not None:
                try:
                    s.close()
                except OSError:
                    pass
        self._conn = self._server = None

    # -- messages -----------------------------------------------------------------------------
    def _send(self, msg: Any) -> None:
        assert self._conn is not None
        buf = msg.pack(self._mav)
        if self._record is not None:
            self._chunks.append((EXCHANGE_FROM_BRIDGE, bytes(buf)))
        view = memoryview(buf)
        while view:
            try:
                n = self._conn.send(view)
            except BlockingIOError:
                select.select([], [self._conn], [], 1.0)
                continue
            except OSError as exc:  # PX4 went away (stopped, crashed): the run ends
                raise _Disconnected from exc
            view = view[n:]

    def sensor_messages(self, s: HilStep) -> list[Any]:
        """The MAVLink messages for one step's sensors (HIL_SENSOR, and HIL_GPS when due)."""
        imu = s.imu
        fields = _ACCEL | _GYRO
        mag = imu.mag_frd_gauss
        if mag is not None:
            fields |= _MAG
        else:
            mag = (0.0, 0.0, 0.0)
        press = imu.abs_pressure_hpa
        if press is not None:
            fields |= _BARO
        a, g = imu.accel_frd_m_s2, imu.gyro_frd_rad_s
        out = [
            mavlink2.MAVLink_hil_sensor_message(
                s.time_us,
                float(a[0]),
                float(a[1]),
                float(a[2]),
                float(g[0]),
                float(g[1]),
                float(g[2]),
                float(mag[0]),
                float(mag[1]),
                float(mag[2]),
                float(press or 0.0),
                0.0,
                float(imu.pressure_alt_m),
                float(imu.temperature_c),
                fields,
                0,
            )
        ]
        if s.gps is not None:
            f = s.gps
            vn, ve, vd = (float(x) for x in f.vel_ned_m_s)
            ground = math.hypot(vn, ve)
            cog = round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100) if ground > 0.1 else 65535
            out.append(
                mavlink2.MAVLink_hil_gps_message(
                    s.time_us,
                    3,
                    f.lat_e7,
                    f.lon_e7,
                    f.alt_mm,
                    round(f.eph_m * 100),
                    round(f.epv_m * 100),
                    round(ground * 100),
                    round(vn * 100),
                    round(ve * 100),
                    round(vd * 100),
                    cog,
                    f.satellites,
                    0,
                    0,
                )
            )
        return out

    def truth_message(self) -> Any:
        c = self.core
        tr = c.truth()
        hs = c.sensors.config
        lat, lon, alt = ned_to_geodetic(
            tr["pos_ned"], hs.home_lat_deg, hs.home_lon_deg, hs.home_alt_m
        )
        q, w, v = tr["q_ned_frd"], tr["omega_frd"], tr["vel_ned"]
        acc_mg = (tr["accel_ned"] - np.array([0.0, 0.0, c.vehicle.gravity_m_s2])) / 9.80665 * 1000
        return mavlink2.MAVLink_hil_state_quaternion_message(
            c.time_us,
            [float(x) for x in q],
            float(w[0]),
            float(w[1]),
            float(w[2]),
            round(lat * 1e7),
            round(lon * 1e7),
            round(alt * 1000),
            round(float(v[0]) * 100),
            round(float(v[1]) * 100),
            round(float(v[2]) * 100),
            round(tr["airspeed_m_s"] * 100),
            round(tr["airspeed_m_s"] * 100),
            *(max(-32768, min(32767, round(float(x)))) for x in acc_mg),
        )

    def handle(self, msg: Any) -> None:
        """One message from PX4."""
        name = msg.get_type()
        if name == "HIL_ACTUATOR_CONTROLS":
            self.stats.controls_received += 1
            if not self._got_controls:
                self._got_controls = True
                self.stats.first_controls_sim_s = self.core.t_s
                log.info("first HIL_ACTUATOR_CONTROLS at t = %.3f s: lockstep on", self.core.t_s)
            self.core.set_controls(np.asarray(msg.controls, float), int(msg.mode))
            # PX4 stamps its answer with the sensor time it acted on: an answer to an older
            # sensor (possible once, as lockstep starts while sensors stream) is applied
            # but does not release the step that waits for the newest one.
            if int(msg.time_usec) >= self._waiting_for_us:
                self._fresh_controls = True
            return
        if name == "BAD_DATA":
            self.stats.bad_packets += 1
            return
        if name == "COMMAND_LONG" and int(msg.command) == 511 and int(msg.param1) == 115:
            interval_us = float(msg.param2)
            if interval_us > 0:
                self._truth_every = max(1, math.ceil(interval_us / (self.core.step_s * 1e6)))
        self.stats.other_messages[name] = self.stats.other_messages.get(name, 0) + 1

    def _receive(self, wait_s: float) -> bool:
        """Read what PX4 sent (waiting up to ``wait_s``); False when PX4 closed the link."""
        assert self._conn is not None
        r, _, _ = select.select([self._conn], [], [], wait_s)
        if not r:
            return True
        try:
            data = self._conn.recv(65536)
        except BlockingIOError:
            return True
        except (ConnectionResetError, OSError):
            return False
        if not data:
            return False
        if self._record is not None:
            self._chunks.append((EXCHANGE_FROM_PX4, data))
        try:
            msgs = self._rx.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some corrupt frames even when robust
            self.stats.bad_packets += 1
            return True
        for m in msgs:
            self.handle(m)
        return True

    # -- the loop -----------------------------------------------------------------------------
    def run(self) -> Px4SimStats:
        """Serve PX4 until it disconnects, `stop` is called or ``max_sim_s`` is reached."""
        writer = None
        fh = None
        if self.truth_log is not None:
            self.truth_log.parent.mkdir(parents=True, exist_ok=True)
            fh = self.truth_log.open("w", newline="")
            writer = csv.writer(fh)
            writer.writerow(_TRUTH_COLUMNS)
        t0 = time.monotonic()
        try:
            return self._loop(t0, writer, fh)
        except _Disconnected:
            return self._finish(t0, fh)
        finally:
            if fh is not None and not fh.closed:
                fh.close()

    def _loop(self, t0: float, writer: Any, fh: Any) -> Px4SimStats:
        core = self.core
        wall_start_lockstep = None
        sim_start_lockstep = 0.0
        while not self._stop:
            if self.max_sim_s is not None and core.t_s >= self.max_sim_s:
                break
            s = core.sample()
            for m in self.sensor_messages(s):
                self._send(m)
            if core.n % self._truth_every == 0:
                self._send(self.truth_message())
            if writer is not None and core.n % _TRUTH_LOG_EVERY == 0:
                writer.writerow(_truth_row(core))
            self._fresh_controls = False
            self._waiting_for_us = s.time_us
            if not self._got_controls and not self._receive(0.0):
                return self._finish(t0, fh)
            # (Re)checked after that receive: the first answer may arrive just now, for an
            # older sensor; this step then waits for its own like every later one.
            if self._got_controls:
                # Lockstep: PX4 answers this step's sensors before the plant moves on.
                deadline = time.monotonic() + self.lockstep_timeout_s
                while not self._fresh_controls:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        self.stats.lockstep_timeouts += 1
                        break
                    if not self._receive(left):
                        return self._finish(t0, fh)
                if wall_start_lockstep is None:
                    wall_start_lockstep, sim_start_lockstep = time.monotonic(), core.t_s
            core.step()
            self.stats.steps += 1
            # Pacing: real time while PX4 boots, `speed` x real time in lockstep.
            pace = self.speed if self._got_controls else 1.0
            if pace > 0:
                ref_wall = wall_start_lockstep if wall_start_lockstep is not None else t0
                ref_sim = sim_start_lockstep if wall_start_lockstep is not None else 0.0
                ahead = (core.t_s - ref_sim) / pace - (time.monotonic() - ref_wall)
                if ahead > 0:
                    if self._got_controls:
                        time.sleep(ahead)
                    elif not self._receive(ahead):
                        return self._finish(t0, fh)
        return self._finish(t0, fh)

    def _finish(self, t0: float, fh: Any) -> Px4SimStats:
        if fh is not None and not fh.closed:
            fh.close()
        if self._record is not None:
            write_exchange(self._record, self._chunks)
        self.stats.wall_s = time.monotonic() - t0
        self.stats.sim_s = self.core.t_s
        return self.stats


EXCHANGE_FROM_PX4, EXCHANGE_FROM_BRIDGE = 0x50, 0x42  # "P", "B"


def write_exchange(path: str | Path, chunks: list[tuple[int, bytes]]) -> None:
    """A recorded exchange: per chunk, one direction byte ("P" from PX4, "B" from the
    bridge), a little-endian uint32 length and the bytes as they crossed the socket."""
    with Path(path).open("wb") as f:
        for direction, data in chunks:
            f.write(bytes([direction]) + len(data).to_bytes(4, "little") + data)


def read_exchange(path: str | Path) -> list[tuple[int, bytes]]:
    raw = Path(path).read_bytes()
    out, i = [], 0
    while i + 5 <= len(raw):
        n = int.from_bytes(raw[i + 1 : i + 5], "little")
        out.append((raw[i], raw[i + 5 : i + 5 + n]))
        i += 5 + n
    return out


_TRUTH_COLUMNS = [
    "t_s",
    "armed",
    "pos_n_m",
    "pos_e_m",
    "pos_d_m",
    "vel_n_m_s",
    "vel_e_m_s",
    "vel_d_m_s",
    "roll_rad",
    "pitch_rad",
    "yaw_rad",
    "omega_x_rad_s",
    "omega_y_rad_s",
    "omega_z_rad_s",
    "wind_n_m_s",
    "wind_e_m_s",
    "wind_d_m_s",
    "rotor_cmd_0_rad_s",
    "rotor_cmd_1_rad_s",
    "rotor_cmd_2_rad_s",
    "rotor_cmd_3_rad_s",
]


def _truth_row(core: HilCore) -> list[Any]:
    q = core.quad
    rpy = euler_from_quat(q.q_ned_frd)
    vals = [core.t_s, int(core.armed), *q.pos_ned, *q.vel_ned, *rpy, *q.omega_frd]
    vals += [*core.wind_ned, *core.rotor_cmd]
    return [vals[0], vals[1], *(f"{float(v):.6g}" for v in vals[2:])]


# -- configuration and the command line -----------------------------------------------------------


def load_px4sim_config(path: str | Path | None) -> tuple[Any, Any]:
    """``[sensors]`` and ``[faults]`` of a ``configs/px4sim/*.toml`` file (both optional;
    a wrong key or value names itself and the allowed range)."""
    from hmmpc_common.configschema import load_toml
    from hmmpc_common.errors import ConfigError
    from sim_bridge.hil import HilFaults
    from sim_bridge.hil_sensors import HilSensorConfig

    if path is None:
        return HilSensorConfig(), HilFaults()
    table = load_toml(path)
    unknown = sorted(set(table) - {"sensors", "faults"})
    if unknown:
        raise ConfigError(f"{path}: unknown table {unknown[0]!r}; allowed: sensors, faults")
    return (
        HilSensorConfig.from_table(table.get("sensors", {}), "sensors."),
        HilFaults.from_table(table.get("faults", {}), "faults."),
    )


def run_from_args(args: Any) -> int:
    """``sim-bridge px4-sim``: serve one PX4 until it disconnects (or Ctrl-C)."""
    import json
    import signal
    import sys

    from hmmpc_common.vehicle import load_vehicle
    from sim_bridge.bridge import load_wind_model
    from sim_bridge.jit import precompile

    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(name)s: %(message)s")  # fmt: skip
    vehicle = load_vehicle(args.vehicle)
    sensors, faults = load_px4sim_config(args.config)
    precompile()  # numba kernels before PX4's clock starts, not mid-flight
    core = HilCore(
        vehicle,
        wind=load_wind_model(args.wind),
        sensors=sensors,
        faults=faults,
        seed=args.seed,
        initial_yaw_rad=math.radians(args.initial_yaw_deg),
    )
    core.step(), core.sample(), core.reset()  # first calls (wind filters) before PX4 connects
    sim = Px4Sim(
        core,
        port=args.port,
        speed=args.speed,
        truth_log=args.truth_log,
        max_sim_s=args.max_sim_s,
        record=args.record,
    )
    port = sim.listen()
    signal.signal(signal.SIGTERM, lambda *_: sim.stop())
    print(f"{READY_LINE_PX4SIM} 127.0.0.1:{port}", flush=True)
    try:
        sim.accept(args.accept_timeout_s)
        stats = sim.run()
    except TimeoutError:
        print("sim-bridge px4-sim: no PX4 connected", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        stats = sim.stats
    finally:
        sim.close()
    print(json.dumps({"px4sim": stats.as_dict()}), flush=True)
    return 0


def params_from_args(args: Any) -> int:
    """``sim-bridge px4-params``: PX4 parameters matching a vehicle file."""
    from hmmpc_common.vehicle import load_vehicle
    from sim_bridge.hil import px4_airframe_params

    params = px4_airframe_params(load_vehicle(args.vehicle))
    for name, value in params.items():
        if args.format == "env":
            print(f"export PX4_PARAM_{name}={value:g}")
        else:
            print(f"param set {name} {value:g}")
    return 0
