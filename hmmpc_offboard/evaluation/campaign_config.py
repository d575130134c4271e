"""A campaign file (``configs/campaigns/*.toml``): `CampaignConfig`, loaded and validated.

Owns the schema: the base scenario (a `ScenarioConfig` name or path), the controllers (stack
names or controller files, `evaluation.controllers`; ``champion`` and ``pairs`` name them by
their labels), the seeds, the swept parameters (a grid of listed values, or ranges for a
Latin hypercube; names and units from `hmmpc_offboard.evaluation.sweep.PARAMS`), what counts
as losing the vehicle and the tolerance a run must meet, and `CampaignConfig.points()` (the
expanded design).
``configs/campaigns/README.md`` documents every key with an example.

Conventions: SI units in the key names; angles in degrees only where the name says ``_deg``.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from hmmpc_common import configs
from hmmpc_common.configschema import from_table, load_toml, param
from hmmpc_offboard.control.factory import ControllerSpec
from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.evaluation import controllers as ctrl_list
from hmmpc_offboard.evaluation import sweep

__all__ = [
    "CampaignConfig",
    "OutcomeConfig",
    "SweepConfig",
    "SweepParamConfig",
    "ToleranceConfig",
    "load_campaign",
]


@dataclasses.dataclass(frozen=True, kw_only=True)
class SweepParamConfig:
    """``[[sweep.params]]``: ``values`` for a grid, ``range = [lo, hi]`` for a hypercube."""

    name: str = param(choices=tuple(sweep.PARAMS), doc="see hmmpc_offboard.evaluation.sweep")
    values: tuple[float, ...] = param((), lo=-1e9, hi=1e9, doc="grid: the values flown")
    range: tuple[float, ...] | None = param(None, lo=-1e9, hi=1e9, length=2, doc="lhs: [lo, hi]")
    log: bool = param(False, doc="lhs: sample uniformly in log space")

    def validate(self) -> None:
        for v in self.values:
            sweep.check_value(self.name, v)
        if self.range is not None:
            for v in self.range:
                sweep.check_value(self.name, v)


@dataclasses.dataclass(frozen=True, kw_only=True)
class SweepConfig:
    """``[sweep]``: the design of experiments."""

    design: str = param(
        "grid",
        choices=("grid", "lhs"),
        doc="grid: every combination of the params' values; lhs: a Latin hypercube of samples "
        "points over their ranges",
    )
    samples: int = param(0, lo=0, hi=1_000_000, doc="lhs: number of points")
    lhs_seed: int = param(0, lo=0, hi=2**63 - 1, doc="lhs: the points' random seed")
    params: tuple[SweepParamConfig, ...] = param(())

    def validate(self) -> None:
        names = [p.name for p in self.params]
        if len(set(names)) != len(names):
            raise ConfigError(f"sweep.params: {names} names one parameter twice")
        for i, p in enumerate(self.params):
            key = f"sweep.params[{i}] ({p.name})"
            if self.design == "grid" and (not p.values or p.range is not None):
                raise ConfigError(f"{key}: a grid needs 'values' (and no 'range')")
            if self.design == "lhs" and (p.range is None or p.values):
                raise ConfigError(f"{key}: a latin hypercube needs 'range' (and no 'values')")
        if self.design == "lhs" and self.params and self.samples < 1:
            raise ConfigError(f"sweep.samples = {self.samples}: a latin hypercube needs >= 1")


@dataclasses.dataclass(frozen=True, kw_only=True)
class OutcomeConfig:
    """``[outcome]``: when a run counts as a lost vehicle (or non-finite: always lost)."""

    lost_tilt_deg: float = param(
        80.0, lo=1.0, hi=180.0, unit="deg", doc="a run tilting beyond this counts as lost"
    )
    lost_position_error_m: float = param(5.0, lo=0.01, hi=1e4, unit="m", doc="max |e_pos|")


@dataclasses.dataclass(frozen=True, kw_only=True)
class ToleranceConfig:
    """``[tolerance]``: what a run that was not lost must also meet to be "in tolerance"."""

    rmse_3d_m: float = param(
        0.5,
        lo=0.0,
        lo_open=True,
        hi=1e4,
        unit="m",
        doc="in tolerance only with the whole-run 3-D position RMSE at most this",
    )
    max_att_err_rad: float = param(
        0.3,
        lo=0.0,
        lo_open=True,
        hi=math.pi,
        unit="rad",
        doc="in tolerance only with the largest attitude error (any axis) at most this",
    )
    envelope_rate: float = param(
        0.9, lo=0.0, hi=1.0, doc="the envelope's edge: in-tolerance fraction falls below this"
    )


@dataclasses.dataclass(frozen=True, kw_only=True)
class CampaignConfig:
    name: str = param("campaign", doc="in the results table, the progress bar and the report")
    scenario: str = param("paper", doc="name in configs/scenarios, or a TOML path")
    variant: str | None = param(None, doc="None: the scenario's")
    duration_s: float | None = param(
        None,
        lo=0.0,
        lo_open=True,
        hi=3600.0,
        unit="s",
        doc="seconds flown per run; unset: the scenario's",
    )
    controllers: tuple[str, ...] = param(
        ("pid", "adrc", "hmmpc"), doc="stack names or controller TOML paths"
    )
    seeds: int = param(5, lo=1, hi=1_000_000, doc="seeds 1..N")
    champion: str = param("hmmpc", doc="a label, paired against every other controller")
    pairs: tuple[str, ...] = param((), doc='more pairs of labels "a-b", also per swept level')
    sweep: SweepConfig = dataclasses.field(default_factory=SweepConfig)
    outcome: OutcomeConfig = dataclasses.field(default_factory=OutcomeConfig)
    tolerance: ToleranceConfig = dataclasses.field(default_factory=ToleranceConfig)
    source: str = param("", doc="file it was loaded from (set by load_campaign)")

    def validate(self) -> None:
        if ctrl_list.check_entries(self.controllers) != list(self.controllers):
            raise ConfigError(f"controllers: {list(self.controllers)}: an empty or padded entry")
        labels = self.labels()
        for i, spec in enumerate(self.pairs):
            a, _, b = spec.partition("-")
            if a not in labels or b not in labels or a == b:
                raise ConfigError(
                    f"pairs[{i}] = {spec!r}: expected 'a-b' with a != b among the controllers "
                    f"{', '.join(labels)}"
                )

    def labels(self) -> list[str]:
        """The controllers' labels (a stack's name, a controller file's stem), in order."""
        return ctrl_list.labels(self.controllers)

    def controller_specs(self) -> list[ControllerSpec]:
        """The controllers, loaded; a file resolved as `scenario_ref` resolves a path."""
        return ctrl_list.specs(self.controllers, resolve=self._resolve)

    def scenario_ref(self) -> str | Path:
        """The scenario as `load_scenario` takes it: a name, or a path resolved as
        `_resolve` resolves one."""
        if Path(self.scenario).suffix != ".toml":
            return self.scenario
        return self._resolve(self.scenario, "scenarios")

    def _resolve(self, path: str, kind: str = "controllers") -> Path:
        """``path`` as `hmmpc_common.configs.resolve` finds it: an existing file (relative
        to the working directory, then to the campaign file's folder), else the packaged
        file ``configs/<kind>/<file>`` names; as given when none exists (its loader says
        "file not found")."""
        base = Path(self.source).parent if self.source else None
        try:
            return configs.resolve(path, kind, base=base)
        except ConfigError:
            return Path(path)

    def points(self) -> list[dict[str, float]]:
        """The swept points (``[{}]``, the base scenario alone, without a sweep)."""
        s = self.sweep
        if not s.params:
            return [{}]
        if s.design == "grid":
            return sweep.grid({p.name: p.values for p in s.params})
        ranges = {p.name: (p.range[0], p.range[1]) for p in s.params if p.range is not None}
        logs = [p.name for p in s.params if p.log]
        return sweep.latin_hypercube(ranges, s.samples, s.lhs_seed, log=logs)


def load_campaign(path: str | Path) -> CampaignConfig:
    """Load and validate a campaign file; errors name the file and the key."""
    p = Path(path)
    table = load_toml(p)
    table.setdefault("source", str(p))
    try:
        return from_table(CampaignConfig, table)
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from exc
