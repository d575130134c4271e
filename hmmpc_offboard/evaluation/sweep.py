"""What a campaign may sweep, and how a sweep point becomes one run's set-up.

Owns the registry of sweepable parameters (`PARAMS`: name, unit, allowed range, what it
changes), `apply_point` (a base `ScenarioConfig` and nominal vehicle plus one point ->
`RunSetup`: the scenario flown, the plant's scales, the simulator's delays, the controller's
limits) and the two designs of experiments, `grid` (every combination) and `latin_hypercube`
(scipy's `qmc.LatinHypercube`, seeded, so a campaign file always expands to the same points).

Every parameter has a neutral value (1 for scales, the base scenario's value otherwise) so a
point need not name all of them. Severity grows with the value for every parameter except
``rate_max_rad_s`` (a lower rate limit is harder), which the envelope report knows
(`SweepParam.harder_when_higher`), the model-error scales, severe either way from 1
(`SweepParam.two_sided`), and the controller options ``accel_limit_frac`` and
``angle_horizon``, not severities (`SweepParam.severity`).

Robustness: ``mass_scale`` / ``inertia_scale`` scale the flown plant only; controllers are
designed on the nominal vehicle (the mismatch case), as in `hmmpc compare`.

Conventions: SI units (in the names); NED/FRD.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.evaluation.scenario_config import (
    DrydenLayerConfig,
    ScenarioConfig,
)

__all__ = [
    "PARAMS",
    "RunSetup",
    "SweepParam",
    "apply_point",
    "check_point",
    "grid",
    "latin_hypercube",
]


@dataclasses.dataclass(frozen=True)
class RunSetup:
    """Everything one run needs beyond (controller, seed): see `apply_point`."""

    cfg: ScenarioConfig
    mass_scale: float = 1.0
    inertia_scale: float = 1.0
    sensor_delay_s: float = 0.0
    actuator_delay_s: float = 0.0
    rate_max_rad_s: tuple[float, float, float] | None = None
    accel_limit_frac: float = 0.0
    angle_horizon: int | None = None


Apply = Callable[[RunSetup, float], RunSetup]


@dataclasses.dataclass(frozen=True)
class SweepParam:
    name: str
    unit: str
    lo: float
    hi: float
    doc: str
    apply: Apply
    harder_when_higher: bool = True
    # False for a controller option (not a disturbance): the envelope does not rank it.
    severity: bool = True
    # A model-error scale: 1 is nominal and severity is |log(value)| either way.
    two_sided: bool = False

    def severity_key(self, value: float) -> float:
        """Orders values from mild to severe."""
        if self.two_sided:
            return abs(math.log(value)) if value > 0.0 else math.inf
        return value if self.harder_when_higher else -value


def _w20(s: RunSetup, v: float) -> RunSetup:
    d = s.cfg.wind.dryden
    # No Dryden layer in the base scenario: the paper's frozen-parameter one (15 m, 1 m/s).
    d = DrydenLayerConfig(w20_m_s=v, altitude_m=15.0, airspeed_m_s=1.0) if d is None else d
    wind = dataclasses.replace(s.cfg.wind, dryden=dataclasses.replace(d, w20_m_s=v, enabled=True))
    return dataclasses.replace(s, cfg=dataclasses.replace(s.cfg, wind=wind))


def _gusts(s: RunSetup, v: float) -> RunSetup:
    gusts = tuple(dataclasses.replace(g, peak_m_s=g.peak_m_s * v) for g in s.cfg.wind.gusts)
    wind = dataclasses.replace(s.cfg.wind, gusts=gusts)
    return dataclasses.replace(s, cfg=dataclasses.replace(s.cfg, wind=wind))


def _pulses(s: RunSetup, v: float) -> RunSetup:
    pulses = tuple(
        dataclasses.replace(p, tau_frd_nm=tuple(x * v for x in p.tau_frd_nm))
        for p in s.cfg.disturbance.pulses
    )
    dist = dataclasses.replace(s.cfg.disturbance, pulses=pulses)
    return dataclasses.replace(s, cfg=dataclasses.replace(s.cfg, disturbance=dist))


def _helix(field: str) -> Apply:
    def apply(s: RunSetup, v: float) -> RunSetup:
        helix = dataclasses.replace(s.cfg.helix, **{field: v})
        return dataclasses.replace(s, cfg=dataclasses.replace(s.cfg, helix=helix))

    return apply


def _field(field: str) -> Apply:
    return lambda s, v: dataclasses.replace(s, **{field: v})


def _rate_max(s: RunSetup, v: float) -> RunSetup:
    # Roll and pitch at v, yaw at PX4's default ratio (MC_YAWRATE_MAX / MC_ROLLRATE_MAX).
    return dataclasses.replace(s, rate_max_rad_s=(v, v, v * 200.0 / 220.0))


PARAMS: dict[str, SweepParam] = {
    p.name: p
    for p in (
        SweepParam("wind_w20_m_s", "m/s", 0.0, 30.0, "Dryden W20 (MIL-HDBK-1797)", _w20),
        SweepParam("gust_scale", "-", 0.0, 10.0, "x every 1-cosine gust's peak", _gusts),
        SweepParam("pulse_scale", "-", 0.0, 20.0, "x every torque pulse", _pulses),
        SweepParam(
            "mass_scale",
            "-",
            0.1,
            10.0,
            "flown mass / nominal",
            _field("mass_scale"),
            two_sided=True,
        ),
        SweepParam(
            "inertia_scale",
            "-",
            0.1,
            10.0,
            "flown inertia / nominal",
            _field("inertia_scale"),
            two_sided=True,
        ),
        SweepParam("sensor_delay_s", "s", 0.0, 0.2, "state seen late", _field("sensor_delay_s")),
        SweepParam(
            "actuator_delay_s", "s", 0.0, 0.2, "command applied late", _field("actuator_delay_s")
        ),
        SweepParam(
            "rate_max_rad_s",
            "rad/s",
            0.3,
            20.0,
            "angle loop's roll/pitch rate limit (yaw x 200/220, as PX4's defaults)",
            _rate_max,
            harder_when_higher=False,
        ),
        SweepParam(
            "accel_limit_frac",
            "-",
            0.0,
            1.0,
            "angle MPC's angular-acceleration bound / torque authority (0: none; mpc, hmmpc)",
            _field("accel_limit_frac"),
            severity=False,
        ),
        SweepParam(
            "angle_horizon",
            "steps",
            1.0,
            200.0,
            "angle MPC horizon in 250 Hz steps (default 10 = 40 ms; mpc, hmmpc), rounded",
            lambda s, v: dataclasses.replace(s, angle_horizon=round(v)),
            severity=False,
        ),
        SweepParam("helix_radius_m", "m", 0.0, 100.0, "helix radius", _helix("radius_m")),
        SweepParam("helix_freq_hz", "Hz", 0.0, 2.0, "helix revolutions / s", _helix("freq_hz")),
    )
}


def _param(name: str) -> SweepParam:
    p = PARAMS.get(name)
    if p is None:
        raise ConfigError(f"sweep parameter {name!r}: unknown; allowed: {', '.join(PARAMS)}")
    return p


def check_value(name: str, value: float) -> float:
    """``value`` as a float inside the parameter's range, else a `ConfigError` naming both."""
    p = _param(name)
    allowed = f"[{p.lo:g}, {p.hi:g}] {p.unit}"
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ConfigError(f"{name} = {value!r}: expected a number in {allowed}")
    if not p.lo <= value <= p.hi:
        raise ConfigError(f"{name} = {value!r}: out of range, allowed {allowed}")
    return float(value)


def check_point(point: Mapping[str, float]) -> dict[str, float]:
    return {k: check_value(k, v) for k, v in point.items()}


def apply_point(cfg: ScenarioConfig, point: Mapping[str, float]) -> RunSetup:
    """The set-up of one run: ``cfg`` with the point's values applied, in registry order (so
    the result does not depend on the order the point lists them in)."""
    values = check_point(point)
    setup = RunSetup(cfg=cfg)
    for name in PARAMS:
        if name in values:
            setup = PARAMS[name].apply(setup, values[name])
    try:
        setup.cfg.validate()
    except ConfigError as exc:
        raise ConfigError(f"sweep point {dict(point)}: {exc}") from exc
    return setup


def grid(values: Mapping[str, Sequence[float]]) -> list[dict[str, float]]:
    """Every combination of the listed values, the first parameter varying slowest."""
    names = list(values)
    for n in names:
        if not values[n]:
            raise ConfigError(f"sweep parameter {n!r}: values is empty")
        for v in values[n]:
            check_value(n, v)
    return [
        dict(zip(names, (float(x) for x in combo), strict=True))
        for combo in itertools.product(*(values[n] for n in names))
    ]


def latin_hypercube(
    ranges: Mapping[str, tuple[float, float]],
    samples: int,
    seed: int,
    log: Sequence[str] = (),
) -> list[dict[str, float]]:
    """``samples`` points, one per stratum of every range (scipy's scrambled LHS, seeded);
    parameters in ``log`` are sampled uniformly in log space (their range must be > 0)."""
    from scipy.stats import qmc

    names = list(ranges)
    if not names:
        raise ConfigError("sweep: a latin hypercube needs at least one parameter with a range")
    if not 1 <= samples <= 1_000_000:
        raise ConfigError(f"sweep.samples = {samples!r}: allowed [1, 1000000]")
    lo = np.empty(len(names))
    hi = np.empty(len(names))
    for i, n in enumerate(names):
        a, b = (check_value(n, v) for v in ranges[n])
        if not a < b:
            raise ConfigError(f"sweep parameter {n!r}: range [{a:g}, {b:g}] must have lo < hi")
        if n in log:
            if a <= 0.0:
                raise ConfigError(f"sweep parameter {n!r}: log scale needs lo > 0, got {a:g}")
            a, b = math.log(a), math.log(b)
        lo[i], hi[i] = a, b
    u = qmc.LatinHypercube(d=len(names), seed=np.random.default_rng(seed)).random(samples)
    x = lo + u * (hi - lo)
    out = []
    for row in x:
        pt = {}
        for i, n in enumerate(names):
            v = math.exp(row[i]) if n in log else float(row[i])
            # exp(log(b)) can land an ulp outside [a, b]; keep the stated range exact.
            a, b = (float(v_) for v_ in ranges[n])
            pt[n] = min(max(v, a), b)
        out.append(pt)
    return out
