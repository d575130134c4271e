"""Which controller design ``hmmpc fly`` flies: the user's, or the autopilot's.

Owns the choice and what is said about it. With ``--controller`` the user's file (or stack
name, or a `RunnerConfig` given in code) is flown. Without it the design is the one for the
autopilot the first heartbeat names (`AUTOPILOT_DESIGNS`: PX4 -> ``hmmpc_px4.toml``,
ArduPilot -> ``hmmpc_ardupilot.toml``; anything else: the base ``hmmpc.toml``, with a
warning). A design is built (discretised, DARE, OSQP set-up) before the link is opened --
a stall on a live link reads as a loss -- so `AutopilotDesigns` builds every candidate
first (each is ~0.1-0.2 s) and `AutopilotDesigns.factory` hands the chosen one's
controllers to the flight. `DesignChoice` carries the line the user sees and the log's
metadata keys (``controller_file``, ``controller_chosen_by``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hmmpc_common import configs
from hmmpc_offboard.control.cascade import Cascade
from hmmpc_offboard.control.factory import CONTROLLERS, build_controller
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.runtime.config import RunnerConfig, load_runner_config, runner_spec

__all__ = [
    "AUTOPILOT_DESIGNS",
    "BASE_DESIGN",
    "CONTROLLERS_DIR",
    "AutopilotDesigns",
    "DesignChoice",
    "build_design",
    "user_choice",
]

BASE_DESIGN = "hmmpc.toml"
CONTROLLERS_DIR = configs.packaged("controllers", BASE_DESIGN).parent  # the packaged designs
# Autopilot profile name (`mavlink.profiles`) -> its design, and how the user calls it.
AUTOPILOT_DESIGNS = {"px4": "hmmpc_px4.toml", "ardupilot": "hmmpc_ardupilot.toml"}
_AUTOPILOT_LABEL = {"px4": "PX4", "ardupilot": "ArduPilot"}
_OVERRIDE = "--controller FILE to override"


@dataclass(frozen=True)
class DesignChoice:
    """The configuration flown, the file it came from (None: a stack name or a config given
    in code), who chose it ("user" | "autopilot"), and the line that says so."""

    cfg: RunnerConfig
    file: Path | None
    chosen_by: str
    line: str

    def meta(self) -> dict[str, Any]:
        """The log's metadata keys."""
        return {
            "controller_file": None if self.file is None else str(self.file),
            "controller_chosen_by": self.chosen_by,
        }


def user_choice(spec: str | Path | RunnerConfig) -> DesignChoice:
    """``--controller``: a `RunnerConfig`, a stack name (its defaults) or a controller file."""
    if isinstance(spec, RunnerConfig):
        return DesignChoice(spec, None, "user", f"controller: {spec.controller} (given)")
    if isinstance(spec, str) and spec in CONTROLLERS:
        cfg = RunnerConfig(controller=spec)
        return DesignChoice(cfg, None, "user", f"controller: {spec} (--controller)")
    path = configs.resolve(spec, "controllers")
    return DesignChoice(
        load_runner_config(path), path, "user", f"controller: {path.stem} (--controller {path})"
    )


def build_design(cfg: RunnerConfig, name: str, model: NominalModel) -> Cascade:
    """Controller ``name`` designed from ``cfg``: what a flight's default factory builds
    (`FlightSupervisor._default_controller`)."""
    return build_controller(
        runner_spec(cfg, name),
        model,
        output=cfg.output,  # type: ignore[arg-type]
        inner_hz=cfg.rate_hz,
    )


class AutopilotDesigns:
    """The candidate designs for a flight with no ``--controller``, loaded from
    ``designs_dir``; `prebuild` designs each one's controller and fallback."""

    def __init__(self, model: NominalModel, designs_dir: Path = CONTROLLERS_DIR) -> None:
        self.model = model
        self.dir = designs_dir
        names = {None: BASE_DESIGN, **AUTOPILOT_DESIGNS}
        self.files = {ap: designs_dir / name for ap, name in names.items()}
        self.cfgs = {ap: load_runner_config(path) for ap, path in self.files.items()}
        self._built: dict[tuple[RunnerConfig, str], Cascade] = {}

    def prebuild(self) -> None:
        """Design every candidate's controllers now (before the link opens)."""
        for cfg in self.cfgs.values():
            for name in (cfg.controller, cfg.fallback):
                if name != "none" and (cfg, name) not in self._built:
                    self._built[(cfg, name)] = build_design(cfg, name, self.model)

    def choose(self, profile: str | None, autopilot_id: int | None = None) -> DesignChoice:
        """The design for the autopilot profile ``profile`` ("px4", "ardupilot"; None: one
        without a design, ``autopilot_id`` naming it in the warning)."""
        if profile in AUTOPILOT_DESIGNS:
            path = self.files[profile]
            line = f"controller: {path.stem} (chosen for {_AUTOPILOT_LABEL[profile]}; {_OVERRIDE})"
            return DesignChoice(self.cfgs[profile], path, "autopilot", line)
        path = self.files[None]
        line = (
            f"controller: {path.stem} (WARNING: no design for MAV_AUTOPILOT {autopilot_id}; "
            f"the base design; {_OVERRIDE})"
        )
        return DesignChoice(self.cfgs[None], path, "autopilot", line)

    def factory(self, current: Callable[[], RunnerConfig]) -> Callable[[str], Cascade]:
        """A flight's ``controller_factory``: the prebuilt controller for the flight's
        configuration as it is when called (``current()``), each handed out once; a
        configuration changed since (a degraded link) is designed then, as by default."""

        def make(name: str) -> Cascade:
            cfg = current()
            hit = self._built.pop((cfg, name), None)
            return hit if hit is not None else build_design(cfg, name, self.model)

        return make
