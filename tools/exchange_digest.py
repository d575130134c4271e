"""Digest of every MAVLink byte exchanged on scripted, lockstep flights (both directions).

A refactor that must not change behaviour (issue 25) keeps these digests: the runner flies
a mission against the bundled SITL over the in-memory link (simulated time, no sockets,
fixed seeds), and the SHA-256 of the bytes each side wrote is printed per case. Run it before
and after a change and diff the output:

    python tools/exchange_digest.py > before.txt   # ... change ...
    python tools/exchange_digest.py | diff before.txt -
"""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path

from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.runtime.config import RunnerConfig
from hmmpc_offboard.runtime.missions import Mission
from hmmpc_offboard.runtime.runner import Runner
from hmmpc_offboard.runtime.simlink import InProcessSitl
from hmmpc_offboard.trajectory import Helix, Hover
from sim_bridge.bridge import BridgeConfig

ROOT = Path(__file__).resolve().parents[1]
HOVER = Hover((0.0, 0.0, -3.0))
CASES = {
    "px4_hover_hmmpc": ("px4", "hmmpc", Mission("hover", HOVER, 3.0)),
    "px4_helix_hinf": ("px4", "hinf", Mission("helix", Helix(), 6.0)),
    "ardupilot_hover_hmmpc": ("ardupilot", "hmmpc", Mission("hover", HOVER, 3.0)),
}


def digest(personality: str, controller: str, mission: Mission) -> tuple[str, str, int, str]:
    vehicle = load_vehicle(ROOT / "configs/vehicles/paper_quad.toml")
    params = {"GUID_OPTIONS": 8} if personality == "ardupilot" else None
    sitl = InProcessSitl(vehicle, config=BridgeConfig(personality=personality, seed=2),
                         params=params)  # fmt: skip
    up, down = hashlib.sha256(), hashlib.sha256()
    client_write = sitl.client_end.write
    bridge_send = sitl.bridge_side.send

    def tap_up(data: bytes) -> None:
        up.update(data)
        client_write(data)

    def tap_down(data: bytes) -> None:
        down.update(data)
        bridge_send(data)

    sitl.client_end.write = tap_up  # type: ignore[method-assign]
    sitl.bridge_side.send = tap_down  # type: ignore[method-assign]
    cfg = RunnerConfig(controller=controller, settle_s=1.0, takeoff_speed_m_s=1.5)
    runner = Runner(sitl.make_link(), NominalModel.from_params(vehicle), mission, cfg,
                    wall=sitl.wall)  # fmt: skip
    runner.setup()
    while runner.step(0.002):
        if sitl.t_s > 200.0:
            raise RuntimeError(f"{personality}/{controller}: no end by 200 s")
    runner.close()
    steps = round(sitl.t_s / 0.002)
    return up.hexdigest()[:16], down.hexdigest()[:16], steps, runner.result.outcome


def main() -> int:
    for name, case in CASES.items():
        u, d, n, outcome = digest(*case)
        print(f"{name:24s} up {u} down {d} steps {n} {outcome}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
