"""The bundled SITL, composed: plant + wind + sensors + autopilot + MAVLink endpoint + clock.

Owns the fixed-step loop and the bridge's lifecycle:

- `SimCore` (no sockets, no wall clock): the 1 kHz RK4 plant, the wind model, the sensor /
  estimator model and the emulated autopilot, advanced one inner-loop period at a time
  (`step`, 250 Hz by default: 4 plant steps per autopilot update). Unit tests fly it
  directly.
- `Bridge`: a `SimCore` behind an `Endpoint`, paced by a `Clock`. Each tick it reads the
  links, steps the core, then sends what is due. At real time (or N x) each control step
  waits for its own wall-clock deadline (`ScaledClock`), so telemetry leaves at its nominal
  spacing instead of in catch-up bursts. `start()` runs the loop on a background
  thread (in-process use from tests), `run()` runs it in the calling thread (CLI),
  `stop()` ends either cleanly. With a `LockstepClock`, `advance(seconds)` runs exactly that
  much simulated time and returns.

`BridgeConfig` (how it runs) lives in `sim_bridge.bridge_config`, which the profile loader
shares, and is re-exported here; ``sim-bridge run`` is `config_from_args` + `run_from_args`.

Randomness: one seed -> `numpy.random.SeedSequence` -> independent generators for the
sensors and the wind, so a run is reproducible given the seed and the message timing.
"""

from __future__ import annotations

import gc
import logging
import math
import threading
from pathlib import Path
from typing import Any

import numpy as np

from hmmpc_common.errors import ConfigError
from hmmpc_common.vehicle import VehicleParams, load_vehicle
from sim_bridge.autopilot import Autopilot
from sim_bridge.bridge_config import BridgeConfig
from sim_bridge.clock import Clock, LockstepClock, ScaledClock
from sim_bridge.dynamics import Quadrotor
from sim_bridge.jit import CompileReport, precompile
from sim_bridge.link import (
    DEFAULT_RATES_HZ,
    BridgeTransport,
    Endpoint,
    TelemetrySource,
    UdpTransport,
    load_signing_key,
    open_transport,
    parse_bridge_connection,
)
from sim_bridge.link.ids import HIL_STATE_QUATERNION
from sim_bridge.personality import DEFAULT as DEFAULT_PERSONALITY
from sim_bridge.personality import resolve as resolve_personality
from sim_bridge.profile import load_bridge_profile
from sim_bridge.sensors import Estimate, GroundTruth, ImuSample, SensorConfig, Sensors

__all__ = ["READY_LINE", "Bridge", "BridgeConfig", "SimCore", "load_wind_model"]

# Logged by `sim-bridge run` once every link is open and the loop is about to start: what
# a supervisor (``hmmpc demo``) waits for before it starts its own timeouts.
READY_LINE = "ready: serving MAVLink"

log = logging.getLogger("sim_bridge")


def load_wind_model(path: str | Path | None) -> Any:
    """The wind model from a ``configs/wind/*.toml`` file, or None (calm)."""
    if path is None:
        return None
    from sim_bridge.wind import load_wind

    return load_wind(path)


class SimCore(TelemetrySource):
    """Plant + wind + sensors + autopilot, stepped at the autopilot's inner-loop rate."""

    def __init__(
        self,
        vehicle: VehicleParams,
        *,
        wind: Any = None,
        config: BridgeConfig | None = None,
    ) -> None:
        self.config = config or BridgeConfig()
        self.config.validate()
        c = self.config
        self.vehicle = vehicle
        self.quad = Quadrotor(vehicle)
        self.wind = wind
        self.sensors = Sensors(c.sensors)
        # The personality's name resolved, once, to its class (`sim_bridge.personality`).
        self.personality = resolve_personality(c.personality)
        self.autopilot: Autopilot = self.personality.build(
            vehicle,
            self.quad.mixer,
            boot_time_s=c.boot_time_s,
            rate_controller=c.rate_controller,
        )
        for name, value in c.params:
            if not self.autopilot.params.set(name, float(value)):
                raise ConfigError(
                    f"params.{name} = {value!r}: not a {c.personality} parameter of the bridge, "
                    "or out of its range"
                )
        self.dt_s = 1.0 / c.control_rate_hz
        self.plant_dt_s = 1.0 / c.plant_rate_hz
        self.n_sub = round(c.plant_rate_hz / c.control_rate_hz)
        self.t_s = 0.0
        self._n = 0
        self.rotor_cmd = np.zeros(4)
        self.wind_ned = np.zeros(3)
        self._est: Estimate | None = None

    def reset(self) -> None:
        ss = np.random.SeedSequence(self.config.seed)
        s_sensors, s_wind = ss.spawn(2)
        if self.config.initial_yaw_rad:
            h = 0.5 * self.config.initial_yaw_rad
            self.quad.reset(q_ned_frd=[math.cos(h), 0.0, 0.0, math.sin(h)])
        else:
            self.quad.reset()
        self.sensors.reset(np.random.default_rng(s_sensors))
        if self.wind is not None:
            self.wind.reset(np.random.default_rng(s_wind))
        self.t_s = 0.0
        self._n = 0
        self.rotor_cmd = np.zeros(4)
        self._est = self._estimate()
        self.autopilot.reset(0.0, self._est)

    def _estimate(self) -> Estimate:
        q = self.quad
        return self.sensors.estimate(
            self.t_s,
            self.dt_s,
            q.pos_ned,
            q.vel_ned,
            q.q_ned_frd,
            q.omega_frd,
            self.autopilot.flight.armed,
        )

    def step(self) -> None:
        """One inner-loop period: estimate, autopilot update, plant sub-steps."""
        self._est = est = self._estimate()
        self.rotor_cmd = self.autopilot.update(self.t_s, self.dt_s, est)
        q = self.quad
        if self.wind is not None:
            self.wind_ned = np.asarray(self.wind.wind_ned(self.t_s, q.pos_ned, q.vel_ned), float)
            q.step(self.rotor_cmd, self.plant_dt_s, self.n_sub, wind_ned=self.wind_ned)
        else:
            q.step(self.rotor_cmd, self.plant_dt_s, self.n_sub)
        # Count ticks rather than summing dt: timers at whole seconds must not slip by a tick.
        self._n += 1
        self.t_s = self._n * self.dt_s

    def run_for(self, seconds: float) -> None:
        for _ in range(round(seconds / self.dt_s)):
            self.step()

    def warm_up(self, seconds: float = 0.1) -> CompileReport:
        """Pay every first-call cost before any client is served: compile (or load) all
        numba kernels for every path a flight takes (`sim_bridge.jit`; 5-10 s on a cold
        cache, ~0.5 s from it), then the Python-side ones (wind filter set-up, message
        packing: ~150 ms) on a scratch core. Otherwise a step stalls mid-flight: a
        telemetry gap that a client reads as a lost link. The scratch shares only the wind
        model, which the next `reset` re-seeds; call it before `reset`."""
        report = precompile()
        scratch = SimCore(self.vehicle, wind=self.wind, config=self.config)
        scratch.reset()
        scratch.run_for(seconds)
        ep = Endpoint(scratch.autopilot, scratch, [])
        for mid in (*DEFAULT_RATES_HZ, HIL_STATE_QUATERNION):
            ep.build_stream(mid, scratch.t_s)
        return report

    # TelemetrySource
    def now_s(self) -> float:
        return self.t_s

    def estimate(self) -> Estimate:
        assert self._est is not None
        return self._est

    def imu(self) -> ImuSample:
        q = self.quad
        f = q.specific_force_frd(self.wind_ned if self.wind is not None else None)
        return self.sensors.imu(self.t_s, q.omega_frd, f, q.q_ned_frd)

    def truth(self) -> GroundTruth:
        """The plant's state at `t_s` (HIL_STATE_QUATERNION, PX4's GROUND_TRUTH stream).
        For logging and evaluation only: the autopilot never sees it."""
        q = self.quad
        wind = self.wind_ned if self.wind is not None else None
        air = q.vel_ned - self.wind_ned  # zeros when calm
        return GroundTruth(
            self.t_s,
            q.pos_ned.copy(),
            q.vel_ned.copy(),
            q.q_ned_frd.copy(),
            q.omega_frd.copy(),
            q.accel_ned(wind),
            float(np.linalg.norm(air)),
        )


class Bridge:
    """The SITL bridge: `SimCore` + `Endpoint`, paced by a clock.

    Parameters
    ----------
    vehicle : airframe parameters, or a path to a ``configs/vehicles/*.toml`` file.
    wind : a `WindModel`, a path to a wind TOML file, or None (calm).
    config : ports, personality, seed, rates, signing key.
    speed : real-time factor when ``clock`` is not given (``math.inf``: as fast as possible).
    lockstep : use a `LockstepClock` (drive it with `advance`).
    clock : an explicit clock (overrides ``speed`` / ``lockstep``).
    """

    def __init__(
        self,
        vehicle: VehicleParams | str | Path,
        *,
        wind: Any = None,
        config: BridgeConfig | None = None,
        speed: float = 1.0,
        lockstep: bool = False,
        clock: Clock | None = None,
    ) -> None:
        if isinstance(vehicle, str | Path):
            vehicle = load_vehicle(vehicle)
        if isinstance(wind, str | Path):
            wind = load_wind_model(wind)
        self.config = config or BridgeConfig()
        self.core = SimCore(vehicle, wind=wind, config=self.config)
        if clock is None:
            clock = LockstepClock() if lockstep else ScaledClock(speed)
        self.clock = clock
        self.endpoint: Endpoint | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self.ticks = 0
        self.compile_report: CompileReport | None = None

    # -- lifecycle ------------------------------------------------------------------------------
    def open(self) -> None:
        """Reset the simulation and open the links (raises on a busy port)."""
        c = self.config
        self.compile_report = self.core.warm_up()
        self.core.reset()
        self.clock.t_s = 0.0
        links: list[BridgeTransport] = []
        try:
            if c.onboard_port is not None:
                onboard = UdpTransport((c.host, c.onboard_port), c.onboard_remote, name="onboard")
                links.append(onboard)
            if c.gcs_port is not None:
                gcs = UdpTransport((c.host, c.gcs_port), c.gcs_remote, name="gcs", profile="gcs")
                links.append(gcs)
            if c.tcp_port is not None:
                spec = parse_bridge_connection(f"tcpin:{c.host}:{c.tcp_port}")
                links.append(open_transport(spec, name="tcp"))
            for i, s in enumerate(c.links):
                links.append(open_transport(parse_bridge_connection(s, c.host), name=f"link{i}"))
        except OSError as exc:
            for link in links:
                link.close()
            raise ConfigError(f"cannot open MAVLink link: {exc}") from exc
        self.endpoint = Endpoint(self.core.autopilot, self.core, links, signing_key=c.signing_key)

    @property
    def ports(self) -> dict[str, int]:
        """Actual local ports by link name (useful when a port of 0 was requested)."""
        out: dict[str, int] = {}
        assert self.endpoint is not None
        for st in self.endpoint.links:
            local = getattr(st.link, "local", None)
            if local:
                out[st.link.name] = local[1]
        return out

    def start(self) -> Bridge:
        """Open the links and run the loop on a background thread."""
        if self.endpoint is None:
            self.open()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run_guarded, name="sim-bridge", daemon=True)
        self._thread.start()
        return self

    def run(self) -> None:
        """Run the loop in the calling thread until `stop` (or KeyboardInterrupt).

        This is the dedicated-process path (``sim-bridge run``): everything built so far
        lives for the whole run, so it is moved out of the cyclic collector's view first. A
        full collection over it stalls the loop for tens of ms, a visible telemetry gap.
        (`start`, used in-process by tests, leaves the host process's collector alone.)
        """
        if self.endpoint is None:
            self.open()
        self._stop.clear()
        gc.collect()
        gc.freeze()
        try:
            self._loop()
        finally:
            self._close()

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        self.clock.release()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None
            self._close()

    def __enter__(self) -> Bridge:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _close(self) -> None:
        if self.endpoint is not None:
            self._final_drops = dict(self.endpoint.drops)
            self.endpoint.close()
            self.endpoint = None

    def _run_guarded(self) -> None:
        try:
            self._loop()
        except BaseException as exc:  # surfaced by advance()/check()
            self._error = exc
            log.exception("bridge loop crashed")

    def check(self) -> None:
        """Re-raise a crash of the background loop in the caller's thread."""
        if self._error is not None:
            raise RuntimeError("sim-bridge loop crashed") from self._error

    # -- loop -------------------------------------------------------------------------------------
    def _loop(self) -> None:
        ep = self.endpoint
        assert ep is not None
        core = self.core
        clock = self.clock
        clock.start()
        ep.service(core.t_s)
        wait = None if isinstance(clock, LockstepClock) else clock.wait_until
        while clock.pace(self._stop):
            ep.poll(core.t_s)
            core.step()
            # Send before publishing the new time: a lockstep caller woken by advance() then
            # finds everything due at that time already on the wire. Paced in real time, each
            # message waits for its own due time within the step (`Clock.wait_until`).
            ep.service(core.t_s, wait)
            self.ticks += 1
            clock.advance(core.dt_s)

    def advance(self, seconds: float, timeout_s: float = 60.0) -> None:
        """Lockstep only: run ``seconds`` of simulated time, return when done."""
        if not isinstance(self.clock, LockstepClock):
            raise RuntimeError("advance() needs lockstep=True")
        self.check()
        self.clock.grant(seconds)
        if not self.clock.wait_consumed(timeout_s):
            self.check()
            raise TimeoutError(f"bridge did not simulate {seconds} s within {timeout_s} s")
        self.check()

    @property
    def t_s(self) -> float:
        return self.core.t_s

    @property
    def autopilot(self) -> Autopilot:
        return self.core.autopilot

    def drop_counters(self) -> dict[str, int]:
        """Dropped packets by reason (kept after `stop`)."""
        if self.endpoint is not None:
            return dict(self.endpoint.drops)
        return dict(getattr(self, "_final_drops", {}))


# --------------------------------------------------------------------------------------------
# `sim-bridge run` (the parser lives in sim_bridge.cli; this is the handler's body)
# --------------------------------------------------------------------------------------------


def _host_port(text: str, what: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    try:
        p = int(port)
    except ValueError:
        raise ConfigError(f"{what} {text!r}: expected HOST:PORT") from None
    if not 0 < p < 65536:
        raise ConfigError(f"{what} {text!r}: port out of range")
    return host or "127.0.0.1", p


def config_from_args(args: Any) -> BridgeConfig:
    """The `BridgeConfig` of ``sim-bridge run``'s arguments: the profile's (``--profile``),
    else the defaults of ``--personality``, with the command line's links, ports and seed."""
    key = load_signing_key(args.signing_key) if args.signing_key is not None else None
    base = BridgeConfig(personality=args.personality or DEFAULT_PERSONALITY)
    if args.profile:
        base = load_bridge_profile(args.profile)
        if args.personality not in (None, base.personality):
            raise ConfigError(
                f"--personality {args.personality}: profile {args.profile} emulates "
                f"{base.personality!r}"
            )
    tcp_port = args.tcp_port
    if tcp_port is None:
        tcp_port = resolve_personality(base.personality).default_tcp_port
    return BridgeConfig(
        personality=base.personality,
        params=base.params,
        seed=args.seed,
        boot_time_s=args.boot_time,
        host=args.host,
        onboard_port=None if args.onboard_port == 0 else args.onboard_port,
        onboard_remote=_host_port(args.onboard_remote, "--onboard-remote"),
        gcs_port=None if args.no_gcs else args.gcs_port,
        gcs_remote=_host_port(args.gcs_remote, "--gcs-remote"),
        tcp_port=tcp_port,
        links=tuple(args.connect or ()),
        signing_key=key,
        sensors=base.sensors if not args.ideal_sensors else SensorConfig.ideal(),
    )


def _stop_on_signals(bridge: Bridge) -> list[str]:
    """Ctrl-C / SIGTERM set the bridge's stop flag instead of raising KeyboardInterrupt:
    raised inside numba's compiler (start-up) it is swallowed by llvmlite's callbacks and the
    process never exits; raised mid-step it could leave a half-written datagram. A second
    Ctrl-C raises as usual, for a loop that does not stop. Returns the list the signals'
    names are appended to."""
    import signal

    stop_reason: list[str] = []

    def _on_signal(signum: int, frame: Any) -> None:
        if stop_reason and signum == signal.SIGINT:
            raise KeyboardInterrupt
        stop_reason.append("Ctrl-C" if signum == signal.SIGINT else signal.Signals(signum).name)
        bridge._stop.set()

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    return stop_reason


def run_from_args(args: Any) -> int:
    """Handler of ``sim-bridge run``: build the bridge from CLI arguments and run it in the
    foreground until Ctrl-C / SIGTERM. Events (mode changes, arming, failsafes) go to stderr
    through `logging`."""
    import sys

    logging.basicConfig(
        stream=sys.stderr,
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    cfg = config_from_args(args)
    speed = math.inf if args.speed == 0 else args.speed
    bridge = Bridge(args.vehicle, wind=args.wind, config=cfg, speed=speed)
    stop_reason = _stop_on_signals(bridge)
    log.info("preparing the plant kernels (numba: compiled on the first run, then cached)")
    bridge.open()
    assert bridge.endpoint is not None and bridge.compile_report is not None
    log.info("%s", bridge.compile_report.describe())
    desc = ", ".join(
        f"{st.link.name}={getattr(st.link, 'local', ('?', 0))[1]}"
        + (f"->{st.link.remote[1]}" if getattr(st.link, "remote", None) else "")
        for st in bridge.endpoint.links
    )
    log.info(
        "sim-bridge %s: vehicle %s, wind %s, speed %sx, seed %d, links %s%s",
        cfg.personality,
        bridge.core.vehicle.name,
        args.wind or "calm",
        "max" if math.isinf(speed) else f"{speed:g}",
        cfg.seed,
        desc,
        ", signing on" if cfg.signing_key else "",
    )
    if stop_reason:
        log.info("%s during start-up: stopped before serving", stop_reason[0])
        bridge._close()
        return 0
    log.info("%s", READY_LINE)
    try:
        bridge.run()
    except KeyboardInterrupt:
        stop_reason.append("Ctrl-C")
    finally:
        bridge._stop.set()
        bridge._close()
    if stop_reason:
        log.info("%s: shutting down", stop_reason[0])
    drops = bridge.drop_counters()
    log.info("stopped at t=%.1f s simulated; dropped packets: %s", bridge.t_s, drops or "none")
    return 0
