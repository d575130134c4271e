"""Typed runner configuration: controller stack, loop rate, limits, failsafes, geofence.

Owns `RunnerConfig` (``configs/controllers/*.toml``, table ``[runner]`` plus sub-tables) and
`Geofence`. Every value is validated at load with the key, the value and the allowed range
(`hmmpc_common.configschema`). SI units in the key names; angles in degrees only where the
key says so (they are converted once, here).
"""

from __future__ import annotations

import copy
import math
import re
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from hmmpc_common.configschema import from_table, load_toml, param
from hmmpc_offboard.control.attitude import AngleLoopConfig
from hmmpc_offboard.control.factory import CONTROLLERS, ControllerSpec
from hmmpc_offboard.control.position import PositionMPCConfig
from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.estimation import VELOCITY_SOURCES, EstimatorConfig

__all__ = [
    "AngleTuning",
    "FailsafeConfig",
    "Geofence",
    "LimitsConfig",
    "LinkConfig",
    "PositionTuning",
    "RunnerConfig",
    "load_controller_spec",
    "load_runner_config",
    "runner_spec",
]


@dataclass(frozen=True)
class Geofence:
    """Relative to the mission origin (NED). ``kind``: none, cylinder (radius + altitude
    band), box (north/east/altitude bands)."""

    kind: str = param("cylinder", choices=("none", "cylinder", "box"))
    radius_m: float = param(20.0, lo=1.0, hi=10_000.0, unit="m")
    north_m: tuple[float, ...] = param((-20.0, 20.0), length=2, unit="m")
    east_m: tuple[float, ...] = param((-20.0, 20.0), length=2, unit="m")
    alt_min_m: float = param(-2.0, lo=-100.0, hi=10_000.0, unit="m")
    alt_max_m: float = param(40.0, lo=0.5, hi=10_000.0, unit="m")

    def validate(self) -> None:
        if self.alt_max_m <= self.alt_min_m:
            raise ConfigError(
                f"geofence.alt_max_m = {self.alt_max_m} must exceed alt_min_m = {self.alt_min_m}"
            )
        for key, (lo, hi) in (("north_m", self.north_m), ("east_m", self.east_m)):
            if hi <= lo:
                raise ConfigError(f"geofence.{key} = [{lo}, {hi}]: max must exceed min")

    def breach(self, rel_ned: np.ndarray) -> str | None:
        """None inside, else a description of the breach."""
        if self.kind == "none":
            return None
        n, e, d = (float(x) for x in rel_ned)
        alt = -d
        if alt > self.alt_max_m:
            return f"altitude {alt:.1f} m above {self.alt_max_m:g} m"
        if alt < self.alt_min_m:
            return f"altitude {alt:.1f} m below {self.alt_min_m:g} m"
        if self.kind == "cylinder":
            r = math.hypot(n, e)
            if r > self.radius_m:
                return f"{r:.1f} m from the origin (radius {self.radius_m:g} m)"
            return None
        if not self.north_m[0] <= n <= self.north_m[1]:
            return f"north {n:.1f} m outside [{self.north_m[0]:g}, {self.north_m[1]:g}] m"
        if not self.east_m[0] <= e <= self.east_m[1]:
            return f"east {e:.1f} m outside [{self.east_m[0]:g}, {self.east_m[1]:g}] m"
        return None


@dataclass(frozen=True)
class LimitsConfig:
    max_tilt_deg: float = param(50.0, lo=5.0, hi=89.0, unit="deg")
    max_rate_rad_s: float = param(7.0, lo=0.5, hi=30.0, unit="rad/s")


@dataclass(frozen=True)
class FailsafeConfig:
    safe_mode: str = param("hold", choices=("hold", "land", "rtl"))
    attitude_max_age_s: float = param(0.1, lo=0.005, hi=2.0, unit="s")
    position_max_age_s: float = param(0.3, lo=0.01, hi=5.0, unit="s")
    telemetry_timeout_s: float = param(0.5, lo=0.05, hi=10.0, unit="s")
    link_timeout_s: float = param(2.5, lo=0.5, hi=30.0, unit="s")
    link_give_up_s: float = param(10.0, lo=1.0, hi=600.0, unit="s")
    solver_failures: int = param(10, lo=1, hi=10_000)
    mode_confirm_s: float = param(3.0, lo=0.5, hi=30.0, unit="s")
    mode_attempts: int = param(3, lo=1, hi=10)
    arm_attempts: int = param(3, lo=1, hi=10)
    # ArduCopter needs ~42 s after boot (GPS + EKF origin) before its pre-arm checks pass.
    prearm_timeout_s: float = param(120.0, lo=5.0, hi=3600.0, unit="s")
    # A body-rate command this large held this long while the vehicle does not rotate
    # (measured below a fifth of it): it cannot (ground, caught) or the estimate is wrong
    # (`runtime.response.RotationWatch`).
    unresponsive_rate_rad_s: float = param(1.5, lo=0.2, hi=30.0, unit="rad/s")
    unresponsive_s: float = param(1.0, lo=0.2, hi=10.0, unit="s")
    # The flight log failed mid-flight (a full disk, EIO, its folder gone): logging stops
    # either way; "continue" flies on, "land" lands as a first Ctrl-C does (confirmed).
    log_error: str = param("continue", choices=("continue", "land"))


@dataclass(frozen=True)
class LinkConfig:
    """What the link must carry before arming, and keep carrying in flight (``[runner.link]``).

    Before arming the runner measures the link for ``probe_s`` (autopilot seconds): the
    round trip (TIMESYNC), the loss (MAVLink sequence numbers), the achieved telemetry
    rates and bytes/s. A link that cannot carry the streams (a 57600-baud radio under the
    100 Hz defaults) is refused, or with ``on_poor_link = "degrade"`` flown at the fastest
    lower-rate attitude-output plan that fits (`mavlink.linkhealth.degraded_plan`); "warn"
    only says so. With ``delay_into_design`` the measured round trip is added to the angle
    loop's design delay (off by default, see the field). In flight a round trip
    or a loss beyond the failsafe limits is a failsafe.
    """

    probe_s: float = param(2.0, lo=0.0, hi=60.0, unit="s", doc="0: no measurement")
    on_poor_link: str = param("refuse", choices=("refuse", "degrade", "warn"))
    # 100 +- 30 ms each way (round trip 0.22 s) oscillated to a 52 deg tilt failsafe at
    # lift-off even with the angle loop designed for it (docs/links.md): refused now.
    max_rtt_s: float = param(0.15, lo=0.005, hi=5.0, unit="s", doc="round trip p90, pre-arm")
    max_loss: float = param(0.25, lo=0.0, hi=1.0, doc="lost fraction of frames, pre-arm")
    min_rate_fraction: float = param(0.6, lo=0.0, hi=1.0, doc="achieved / requested rate")
    # Off by default: on the bundled PX4 profile a round trip of 73 ms designed into the
    # angle loop (0.123 s) flew 10-30 deg tilt oscillations where the default design (0-100
    # ms robust) held the same link calm (docs/links.md).
    delay_into_design: bool = param(False)
    timesync_hz: float = param(2.0, lo=0.0, hi=50.0, unit="Hz", doc="in flight; 0: none")
    warn_rtt_s: float = param(0.15, lo=0.005, hi=10.0, unit="s")
    failsafe_rtt_s: float = param(0.5, lo=0.01, hi=30.0, unit="s")
    failsafe_loss: float = param(0.6, lo=0.0, hi=1.0, doc="over 2 s of flight")
    # HIGHRES_IMU feeds the hover-thrust estimator: a radio cannot spare it (0: not
    # requested; the hover thrust then stays at the autopilot's parameter).
    imu_rate_hz: float = param(50.0, lo=0.0, hi=500.0, unit="Hz", doc="0: off")
    # Message ids the autopilot streams by default that this flight does not read, turned
    # off (SET_MESSAGE_INTERVAL -1) before the link is measured: on a radio PX4's ATTITUDE
    # at 100 Hz, GLOBAL_POSITION_INT and ODOMETRY alone fill 57600 baud.
    streams_off: tuple[int, ...] = param((), lo=0, hi=65535, doc="MAVLink message ids")


def _like(base: object, name: str) -> Any:
    """Field ``name`` of ``base``'s config class, its rules (range, unit, doc) as declared
    there, with ``base``'s value as the default: one schema per loop, the runner's tables
    name which of its keys a controller file may set."""
    f = next(f for f in fields(base) if f.name == name)  # type: ignore[arg-type]
    return param(getattr(base, name), **f.metadata)


# The angle loop over MAVLink sits on a real autopilot's rate loop, which answers late and
# slowly: `hmmpc identify` measured 40-70 ms of delay and a 30-55 ms lag on roll / pitch of
# real PX4 SIH (yaw: 150-200 ms, 120-240 ms). Designed for that, with weights that keep it
# calm from 0 to 100 ms of delay (tests/unit/hmmpc_offboard/control/test_angle_delay.py);
# the in-process simulator's own angle loop (`AngleLoopConfig` defaults, on our rate MPC)
# is not this one: these defaults genuinely differ, so they are `AngleLoopConfig`'s with
# four values replaced.
_ANGLE = replace(
    AngleLoopConfig(),
    rate_tau_s=(0.045, 0.045, 0.15),
    rate_delay_s=0.05,
    q_angle=(300.0, 300.0, 30.0),
    r_rate_sp=(8.0, 8.0, 8.0),
)


@dataclass(frozen=True)
class AngleTuning:
    """The angle loop's design over MAVLink (H-infinity / H-MMPC / LQR / MPC controllers):
    the keys of `AngleLoopConfig` a controller file sets, with the MAVLink defaults `_ANGLE`.

    It runs at ``runner.rate_hz`` and is designed (discretised, DARE, MPC model) at that
    rate. ``rate_tau_s`` and ``rate_delay_s`` are the lag and delay of the rate loop it sits
    on -- the autopilot's, as seen over the link: the defaults fit real PX4 SIH (see
    `_ANGLE`); `hmmpc identify LOG` fits your vehicle's from a flight log.
    """

    rate_tau_s: tuple[float, ...] = _like(_ANGLE, "rate_tau_s")
    rate_delay_s: float = _like(_ANGLE, "rate_delay_s")
    q_angle: tuple[float, ...] = _like(_ANGLE, "q_angle")
    q_rate: tuple[float, ...] = _like(_ANGLE, "q_rate")
    r_rate_sp: tuple[float, ...] = _like(_ANGLE, "r_rate_sp")
    gamma_margin: float = _like(_ANGLE, "gamma_margin")
    horizon: int = _like(_ANGLE, "horizon")
    rate_observer_hz: float = _like(_ANGLE, "rate_observer_hz")
    mpc_form: str = _like(_ANGLE, "mpc_form")
    accel_limit_frac: float = _like(_ANGLE, "accel_limit_frac")
    plan_horizon_s: float = _like(_ANGLE, "plan_horizon_s")
    plan_limit: str = _like(_ANGLE, "plan_limit")
    accel_max_rad_s2: tuple[float, ...] | None = _like(_ANGLE, "accel_max_rad_s2")
    error_form: str = _like(_ANGLE, "error_form")

    def angle_config(self, rate_hz: float) -> AngleLoopConfig:
        """`_ANGLE` with this table's values, at ``rate_hz``."""
        return replace(
            _ANGLE, rate_hz=rate_hz, **{f.name: getattr(self, f.name) for f in fields(self)}
        )


_POS = PositionMPCConfig()
# Degrees between the position loop's tilt cap and the tilt failsafe (`RunnerConfig.validate`):
# room for the attitude loop's overshoot and an identification doublet on top of the cap.
# With 5 (a 45 deg cap) the bundled ArduCopter's rate doublets tripped the 50 deg failsafe.
TILT_FAILSAFE_MARGIN_DEG = 10.0


@dataclass(frozen=True)
class PositionTuning:
    """The position MPC's weights and disturbance observer over MAVLink (the MPC-based
    controllers: the keys of `PositionMPCConfig` a controller file sets, its defaults), and
    the velocity the position loop flies (`EstimatorConfig`). The trade it sets on a real
    autopilot: the autopilot's estimate wanders
    (EKF2 on PX4 SIH: 0.2 m/s velocity error), and tracking it tightly (low ``r_acc``, a
    fast observer) is low RMSE against the estimate bought with body-rate motion; measured
    on the bridge's PX4 SIH profile in docs/real-sitl.md."""

    q_pos: tuple[float, ...] = _like(_POS, "q_pos")
    q_vel: tuple[float, ...] = _like(_POS, "q_vel")
    r_acc: tuple[float, ...] = _like(_POS, "r_acc")
    rd_acc: tuple[float, ...] = _like(_POS, "rd_acc")
    disturbance_tau_s: float = _like(_POS, "disturbance_tau_s")
    disturbance_max_m_s2: float = _like(_POS, "disturbance_max_m_s2")
    disturbance_heading_tau_s: float = _like(_POS, "disturbance_heading_tau_s")
    disturbance_smooth_s: float = _like(_POS, "disturbance_smooth_s")
    # Agile flight (docs/mpc.md): the limits and feed-forward of the position loop.
    tilt_cap_rad: float = _like(_POS, "tilt_cap_rad")
    thrust_max_frac: float = _like(_POS, "thrust_max_frac")
    lead_s: float = _like(_POS, "lead_s")
    rate_feedforward: bool = _like(_POS, "rate_feedforward")
    drag_feedforward: bool = _like(_POS, "drag_feedforward")
    rd_reference_relative: bool = _like(_POS, "rd_reference_relative")
    preview_horizon: int = _like(_POS, "preview_horizon")
    preview_dt_s: float = _like(_POS, "preview_dt_s")
    # The velocity the position loop flies (`estimation.PositionConsistentVelocity`):
    # "autopilot" flies the reported one; "position" one consistent with the reported
    # position below `velocity_filter_hz` (EKF2's velocity on PX4 SIH is not).
    velocity_source: str = param("autopilot", choices=VELOCITY_SOURCES)
    velocity_filter_hz: tuple[float, ...] = param(
        (0.3, 0.3, 0.3), lo=0.01, hi=10.0, length=3, unit="Hz", doc="N, E, D crossover"
    )
    velocity_innovation_gain: float = param(
        0.0, lo=0.0, hi=1.0, doc="0: reported velocity minus a bias; 1: full split"
    )

    def mpc_config(self) -> PositionMPCConfig:
        """The position MPC's config (same field names; the rest keep its defaults)."""
        return PositionMPCConfig(
            **{f.name: getattr(self, f.name) for f in fields(self) if f.name not in _ESTIMATOR}
        )

    def estimator_config(self, **base: float) -> EstimatorConfig:
        """The state estimator's config: ``base`` (its staleness limits) plus the velocity
        source options above."""
        return EstimatorConfig(
            **base,
            velocity_source=self.velocity_source,
            velocity_filter_hz=tuple(self.velocity_filter_hz),  # type: ignore[arg-type]
            velocity_innovation_gain=self.velocity_innovation_gain,
        )


_ESTIMATOR = frozenset({"velocity_source", "velocity_filter_hz", "velocity_innovation_gain"})


@dataclass(frozen=True)
class RunnerConfig:
    """How the runner flies: the controller stack, its fallback, rate, limits, failsafes."""

    controller: str = param("hmmpc", choices=CONTROLLERS)
    fallback: str = param("hinf", choices=(*CONTROLLERS, "none"))
    output: str = param("rate", choices=("rate", "attitude"))
    rate_hz: float = param(100.0, lo=10.0, hi=500.0, unit="Hz")
    position_rate_hz: float = param(50.0, lo=5.0, hi=200.0, unit="Hz")
    prestream_s: float = param(1.2, lo=1.0, hi=10.0, unit="s")
    takeoff_speed_m_s: float = param(1.0, lo=0.2, hi=5.0, unit="m/s")
    settle_s: float = param(3.0, lo=0.0, hi=60.0, unit="s")
    land_timeout_s: float = param(60.0, lo=5.0, hi=600.0, unit="s")
    hover_estimator: bool = param(True)
    # SITL only: request the simulator's ground truth (HIL_STATE_QUATERNION, PX4 SITL's
    # GROUND_TRUTH stream) to log it and score the true trajectory. Never used for control.
    ground_truth: bool = param(False)
    # SITL only: wait on the ground until the autopilot's clock reads this (s since its
    # boot) before the flight starts. In lockstep (sim-bridge px4-sim) the flight then
    # starts at the same simulated instant on every run, so a seed's wind meets the same
    # flight: what makes a run reproducible. 0: start as soon as the estimate is healthy.
    start_at_autopilot_s: float = param(0.0, lo=0.0, hi=3600.0, unit="s")
    ardupilot_thrust: str = param("require-thrust", choices=("require-thrust", "climb-rate"))
    angle: AngleTuning = field(default_factory=AngleTuning)
    position: PositionTuning = field(default_factory=PositionTuning)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    failsafe: FailsafeConfig = field(default_factory=FailsafeConfig)
    geofence: Geofence = field(default_factory=Geofence)
    link: LinkConfig = field(default_factory=LinkConfig)

    def validate(self) -> None:
        # The position loop's tilt limit must leave the attitude loop room below the tilt
        # failsafe: a manoeuvre at the limit overshoots it by a few degrees.
        cap_deg = math.degrees(self.position.tilt_cap_rad)
        if cap_deg > self.limits.max_tilt_deg - TILT_FAILSAFE_MARGIN_DEG:
            raise ConfigError(
                f"runner.position.tilt_cap_rad = {self.position.tilt_cap_rad:g} "
                f"({cap_deg:.1f} deg): allowed up to runner.limits.max_tilt_deg - "
                f"{TILT_FAILSAFE_MARGIN_DEG:g} deg = "
                f"{math.radians(self.limits.max_tilt_deg - TILT_FAILSAFE_MARGIN_DEG):.3f} rad"
            )
        if self.controller == "adrc" and self.output == "rate":
            raise ConfigError(
                "runner.controller = 'adrc' has no body-rate output: use output = 'attitude'"
            )


def load_runner_config(path: str | Path | None) -> RunnerConfig:
    """``configs/controllers/NAME.toml`` (a ``[runner]`` table), or the defaults.

    A file may name a base, ``extends = "hmmpc.toml"`` (relative to its own folder), and
    state only what it changes: its tables are merged over the base's, key by key (an array
    replaces the base's whole), then the result is validated as one file. An error names
    the file that set the key; a missing base or an ``extends`` cycle is an error."""
    if path is None:
        return RunnerConfig()
    table, origin = _merged_runner_table(Path(path), ())
    try:
        return from_table(RunnerConfig, table, prefix="runner.")
    except ConfigError as exc:
        raise ConfigError(f"{_origin_of(str(exc), origin, Path(path))}: {exc}") from exc


def _merged_runner_table(
    path: Path, chain: tuple[Path, ...]
) -> tuple[dict[str, Any], dict[str, Path]]:
    """``path``'s ``[runner]`` table merged over its bases', and which file set each key
    (dotted ``runner.`` keys -> path)."""
    real = path.resolve()
    if real in chain:
        loop = " -> ".join(str(p) for p in (*chain, real))
        raise ConfigError(f"{path}: extends cycle: {loop}")
    table = load_toml(path)
    unknown = sorted(set(table) - {"runner", "extends"})
    if unknown:
        raise ConfigError(f"{path}: unknown table {unknown[0]!r}; expected [runner]")
    own = table.get("runner", {})
    if not isinstance(own, dict):
        raise ConfigError(f"{path}: runner = {own!r}: expected a table")
    base_name = table.get("extends")
    if base_name is None:
        merged: dict[str, Any] = {}
        origin: dict[str, Path] = {}
    else:
        if not isinstance(base_name, str) or not base_name:
            raise ConfigError(f"{path}: extends = {base_name!r}: expected a file name")
        base = path.parent / base_name
        if not base.is_file():
            raise ConfigError(f"{path}: extends = {base_name!r}: base {base} not found")
        merged, origin = _merged_runner_table(base, (*chain, real))
    _merge_into(merged, origin, own, path, "runner.")
    return merged, origin


def _merge_into(
    into: dict[str, Any], origin: dict[str, Path], over: dict[str, Any], path: Path, prefix: str
) -> None:
    """``over``'s keys into ``into`` (sub-tables merged, anything else replaced)."""
    for key, value in over.items():
        dotted = prefix + key
        if isinstance(value, dict) and isinstance(into.get(key), dict):
            _merge_into(into[key], origin, value, path, dotted + ".")
            continue
        into[key] = copy.deepcopy(value)
        origin[dotted] = path
        if isinstance(value, dict):
            _merge_into({}, origin, value, path, dotted + ".")  # its keys' origin


def _origin_of(message: str, origin: dict[str, Path], top: Path) -> str:
    """The file that set the key ``message`` is about (``top``, the file asked for, when
    no key in it was set by a file; "A (extends chain of B)" when a base set it)."""
    for m in re.finditer(r"runner(?:\.[A-Za-z_0-9]+)+", message):
        key = m.group(0)
        while key not in origin and "." in key:
            key = key.rsplit(".", 1)[0]
        if key in origin and origin[key].resolve() != top.resolve():
            return f"{origin[key]} (a base of {top})"
        if key in origin:
            return str(top)
    return str(top)


def runner_spec(cfg: RunnerConfig, name: str | None = None, *, label: str = "") -> ControllerSpec:
    """The controller ``name`` (default ``cfg.controller``; the fallback flies the same
    tuning) with the angle and position tuning of ``cfg``."""
    return ControllerSpec(
        name or cfg.controller,
        angle=cfg.angle.angle_config(cfg.rate_hz),
        position=cfg.position.mpc_config(),
        label=label,
    )


def load_controller_spec(controller: str | Path) -> ControllerSpec:
    """A stack name (its default, the simulator's tuning) or a controller file
    (``configs/controllers/NAME.toml``, read by `load_runner_config` as ``hmmpc fly
    --controller FILE`` reads it; labelled by its stem). Of a file, only the stack and its
    ``[runner.angle]`` / ``[runner.position]`` tuning are a spec: the rates, failsafes and
    the velocity source are the runner's."""
    if isinstance(controller, str) and controller in CONTROLLERS:
        return ControllerSpec(controller)
    return runner_spec(load_runner_config(controller), label=Path(controller).stem)
