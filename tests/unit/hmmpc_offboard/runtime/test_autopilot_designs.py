"""The design ``hmmpc fly`` flies, the controller-file overlays, the vehicle-file check.

GIVEN no ``--controller``, WHEN the heartbeat names PX4 / ArduPilot (the bundled SITL's two
personalities over the in-memory link), THEN the PX4 / ArduPilot design is flown, its
controllers designed before the link opened, said in the first lines and in the log's
metadata; an explicit ``--controller`` wins. GIVEN an overlay (``extends``), WHEN loaded,
THEN it is the base with its keys replaced, exactly today's values for every shipped file;
errors name the file and key. GIVEN a vehicle file whose hover thrust is > 25 % from the
autopilot's hover parameter, WHEN set up, THEN a warning names both numbers.
"""

from __future__ import annotations

import dataclasses
import functools
import io
import json
import re
import shutil
import subprocess
import tomllib
from pathlib import Path

import pytest

from hmmpc_common.configschema import from_table
from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.runtime import app
from hmmpc_offboard.runtime.assembly import FlightParts
from hmmpc_offboard.runtime.config import RunnerConfig, load_runner_config
from hmmpc_offboard.runtime.designs import CONTROLLERS_DIR, AutopilotDesigns
from hmmpc_offboard.runtime.hovercheck import hover_mismatch
from hmmpc_offboard.runtime.missions import Mission
from hmmpc_offboard.runtime.runner import Runner
from hmmpc_offboard.runtime.simlink import InProcessSitl
from hmmpc_offboard.trajectory import Hover
from sim_bridge.bridge import BridgeConfig

ROOT = Path(__file__).resolve().parents[4]
VEHICLES = ROOT / "configs/vehicles"
PAPER = VEHICLES / "paper_quad.toml"
HOVER = Mission("hover", Hover((0.0, 0.0, -2.0)), 1.0)
# The last commit whose controller files were whole files (no `extends`): the overlays must
# load to exactly what those loaded to.
PRE_OVERLAY_COMMIT = "06b5c5d"
SHIPPED = ("hinf", "hmmpc", "hmmpc_ardupilot", "hmmpc_balanced", "hmmpc_calm", "hmmpc_px4",
           "hmmpc_radio", "px4")  # fmt: skip


# -- the overlays ---------------------------------------------------------------------------------


def _pre_overlay_text(name: str) -> str | None:
    if shutil.which("git") is None:
        return None
    out = subprocess.run(
        ["git", "-C", str(ROOT), "show", f"{PRE_OVERLAY_COMMIT}:configs/controllers/{name}.toml"],
        capture_output=True,
        text=True,
    )
    return out.stdout if out.returncode == 0 else None


# What a shipped file changed on purpose since PRE_OVERLAY_COMMIT (section -> keys -> value);
# every other key must still load as it did.
CHANGED_SINCE = {
    # 2026-12-25: ArduCopter SITL hover 0.0184 -> 0.003 m (EKF3's velocity bias).
    # 2026-12-25: the planned angle MPC on ArduCopter's rate shaping (yaw step 46 -> 8 deg).
    "hmmpc_ardupilot": {
        "angle": {
            "q_angle": (100.0, 100.0, 30.0),
            "rate_observer_hz": 8.0,
            "mpc_form": "planned",
            "accel_max_rad_s2": (19.2, 19.2, 3.0),
        },
        "position": {"velocity_source": "position"},
    },
}


@pytest.mark.parametrize("name", SHIPPED)
def test_each_overlay_loads_to_exactly_what_the_whole_file_loaded_to(name):
    old = _pre_overlay_text(name)
    if old is None:
        pytest.skip(f"no git history with {PRE_OVERLAY_COMMIT} (an installed copy)")
    # Today's way (before overlays): the [runner] table over the defaults.
    before = from_table(RunnerConfig, tomllib.loads(old).get("runner", {}), prefix="runner.")
    for section, keys in CHANGED_SINCE.get(name, {}).items():
        before = dataclasses.replace(
            before, **{section: dataclasses.replace(getattr(before, section), **keys)}
        )
    path = CONTROLLERS_DIR / f"{name}.toml"
    assert load_runner_config(path) == before
    if name != "hmmpc":  # an overlay: names the base, and only what it changes
        assert tomllib.loads(path.read_text())["extends"] == "hmmpc.toml"


def test_the_base_is_the_defaults():
    assert load_runner_config(CONTROLLERS_DIR / "hmmpc.toml") == RunnerConfig()


def _write(d: Path, name: str, text: str) -> Path:
    p = d / name
    p.write_text(text)
    return p


def test_an_overlay_replaces_only_its_keys_relative_to_its_own_folder(tmp_path):
    (tmp_path / "sub").mkdir()
    _write(tmp_path, "base.toml", "[runner]\nrate_hz = 125.0\n[runner.angle]\n"
           "rate_tau_s = [0.05, 0.05, 0.2]\nrate_delay_s = 0.03\n")  # fmt: skip
    over = _write(tmp_path / "sub", "o.toml", 'extends = "../base.toml"\n[runner.angle]\n'
                  "rate_tau_s = [0.04, 0.04, 0.1]\n")  # fmt: skip
    cfg = load_runner_config(over)
    assert cfg.rate_hz == 125.0  # the base's
    assert cfg.angle.rate_tau_s == (0.04, 0.04, 0.1)  # the overlay's, the whole array
    assert cfg.angle.rate_delay_s == 0.03  # the base's, beside an overlaid key


def test_an_overlay_of_an_overlay_chains(tmp_path):
    _write(tmp_path, "a.toml", "[runner]\nrate_hz = 125.0\nsettle_s = 2.0\n")
    _write(tmp_path, "b.toml", 'extends = "a.toml"\n[runner]\nsettle_s = 4.0\n')
    c = _write(tmp_path, "c.toml", 'extends = "b.toml"\n[runner]\nland_timeout_s = 30.0\n')
    cfg = load_runner_config(c)
    assert (cfg.rate_hz, cfg.settle_s, cfg.land_timeout_s) == (125.0, 4.0, 30.0)


def test_a_bad_value_names_the_file_that_set_it_and_the_key(tmp_path):
    base = _write(tmp_path, "base.toml", "[runner.angle]\ngamma_margin = 1.0\n")
    over = _write(tmp_path, "o.toml", 'extends = "base.toml"\n[runner]\nrate_hz = 100.0\n')
    with pytest.raises(ConfigError) as err:
        load_runner_config(over)
    msg = str(err.value)
    assert msg.startswith(f"{base} (a base of {over}): runner.angle.gamma_margin"), msg
    _write(tmp_path, "base.toml", "[runner]\nrate_hz = 100.0\n")
    _write(tmp_path, "o.toml", 'extends = "base.toml"\n[runner.angle]\nnope = 1\n')
    with pytest.raises(ConfigError, match=rf"^{over}: unknown key 'runner\.angle\.nope'"):
        load_runner_config(over)


def test_a_missing_base_and_a_cycle_are_clear_errors(tmp_path):
    over = _write(tmp_path, "o.toml", 'extends = "gone.toml"\n')
    with pytest.raises(ConfigError, match=r"o\.toml: extends = 'gone\.toml': base .*gone\.toml"):
        load_runner_config(over)
    _write(tmp_path, "a.toml", 'extends = "b.toml"\n')
    b = _write(tmp_path, "b.toml", 'extends = "a.toml"\n')
    with pytest.raises(ConfigError, match=r"extends cycle: .*b\.toml -> .*a\.toml -> .*b\.toml"):
        load_runner_config(b)
    bad = _write(tmp_path, "n.toml", "extends = 3\n")
    with pytest.raises(ConfigError, match=r"n\.toml: extends = 3: expected a file name"):
        load_runner_config(bad)


# -- the design per autopilot, over the in-memory SITL link ---------------------------------------


def _sitl(personality: str, params: dict | None = None) -> InProcessSitl:
    params = dict(params or {})
    if personality == "ardupilot":
        params.setdefault("GUID_OPTIONS", 8)
    return InProcessSitl(load_vehicle(PAPER), config=BridgeConfig(personality=personality,
                         seed=2), params=params)  # fmt: skip


def _on_sitl(monkeypatch, sitl: InProcessSitl) -> None:
    """`hmmpc fly`'s link and Runner on ``sitl`` (its link, its simulated clock)."""
    from hmmpc_offboard.mavlink import link

    monkeypatch.setattr(link, "open_link", lambda _spec, **kw: sitl.make_link(**kw))
    monkeypatch.setattr(app, "Runner", functools.partial(Runner, wall=sitl.wall))


def _prepare(monkeypatch, tmp_path, personality, *, controller=None, vehicle=PAPER, params=None):
    """`app._fly`'s assembly up to the prepared flight (set up, not flown)."""
    sitl = _sitl(personality, params)
    _on_sitl(monkeypatch, sitl)
    opts = app.FlyOptions(connect="udpin://127.0.0.1:14540", vehicle=vehicle,
                          controller=controller, log=tmp_path / "f.csv")  # fmt: skip
    model = NominalModel.from_params(load_vehicle(vehicle))
    design, designs = app._design(opts, model)
    parts = FlightParts(opts, app.parse_client_connection(opts.connect), model, design.cfg,
                        HOVER, None, design)  # fmt: skip
    prepared = app._prepare_pymavlink(parts, designs, lambda: None)
    try:
        prepared.flight.setup()
    finally:
        prepared.flight.close()
        prepared.close()
    meta = json.loads((tmp_path / "f.csv.meta.json").read_text())
    return prepared, meta


@pytest.mark.parametrize(
    ("personality", "stem", "label"),
    [("px4", "hmmpc_px4", "PX4"), ("ardupilot", "hmmpc_ardupilot", "ArduPilot")],
)
def test_no_controller_flies_the_design_for_the_autopilot_the_heartbeat_names(
    monkeypatch, tmp_path, personality, stem, label
):
    prepared, meta = _prepare(monkeypatch, tmp_path, personality)
    file = CONTROLLERS_DIR / f"{stem}.toml"
    assert prepared.design is not None
    assert prepared.design.line == (
        f"controller: {stem} (chosen for {label}; --controller FILE to override)"
    )
    assert prepared.flight.cfg == load_runner_config(file)
    assert meta["controller_file"] == str(file)
    assert meta["controller_chosen_by"] == "autopilot"
    assert meta["runner_config"] == repr(load_runner_config(file))


def test_the_candidates_are_designed_before_the_link_opens(monkeypatch):
    from hmmpc_offboard.mavlink import link

    model = NominalModel.from_params(load_vehicle(PAPER))
    designs = AutopilotDesigns(model)
    designs.prebuild()
    built = dict(designs._built)
    assert len(built) == 6  # three designs, each a controller and its fallback
    monkeypatch.setattr(link, "open_link", lambda *_a, **_k: pytest.fail("link opened"))
    cfg = designs.cfgs["px4"]
    make = designs.factory(lambda: cfg)
    assert make("hmmpc") is built[(cfg, "hmmpc")]  # the prebuilt one, not a new design
    assert make("hmmpc") is not built[(cfg, "hmmpc")]  # handed out once; then designed anew


def test_an_explicit_controller_wins(monkeypatch, tmp_path):
    calm = CONTROLLERS_DIR / "hmmpc_calm.toml"
    prepared, meta = _prepare(monkeypatch, tmp_path, "px4", controller=str(calm))
    assert prepared.design.line == f"controller: hmmpc_calm (--controller {calm})"
    assert prepared.flight.cfg == load_runner_config(calm)
    assert meta["controller_file"] == str(calm)
    assert meta["controller_chosen_by"] == "user"


def test_hmmpc_fly_says_the_chosen_design_in_its_first_lines(monkeypatch, tmp_path):
    sitl = _sitl("px4")
    _on_sitl(monkeypatch, sitl)
    opts = app.FlyOptions(connect="udpin://127.0.0.1:14540", vehicle=PAPER,
                          log=tmp_path / "f.csv")  # fmt: skip
    out = io.StringIO()
    res = app._fly(opts, HOVER, out)
    lines = out.getvalue().splitlines()
    assert lines[0] == "hmmpc fly: hmmpc -> udpin://127.0.0.1:14540 (hover, 1 s)", lines[:3]
    assert lines[1] == "controller: hmmpc_px4 (chosen for PX4; --controller FILE to override)"
    assert res.ok, res


def test_the_mavsdk_backend_flies_the_px4_design_known_before_connecting():
    opts = app.FlyOptions(connect="udpin://127.0.0.1:14540", vehicle=PAPER, backend="mavsdk")
    design, designs = app._design(opts, NominalModel.from_params(load_vehicle(PAPER)))
    assert designs is None and design.chosen_by == "autopilot"
    assert design.cfg == load_runner_config(CONTROLLERS_DIR / "hmmpc_px4.toml")
    assert design.line == (
        "controller: hmmpc_px4 (chosen for PX4, the MAVSDK backend's; --controller FILE to "
        "override)"
    )


def test_an_autopilot_without_a_design_gets_the_base_with_a_warning():
    designs = AutopilotDesigns(NominalModel.from_params(load_vehicle(PAPER)))
    choice = designs.choose(None, 8)
    assert choice.cfg == RunnerConfig() and choice.file == CONTROLLERS_DIR / "hmmpc.toml"
    assert choice.line.startswith("controller: hmmpc (WARNING: no design for MAV_AUTOPILOT 8")


# -- the vehicle file against the autopilot's hover parameter -------------------------------------


def _warnings(prepared) -> list[str]:
    return [e for _, e in prepared.flight.events if e.startswith("WARNING vehicle file")]


def _numbers(warning: str, param: str) -> tuple[float, float, int]:
    """The vehicle file's hover thrust, the autopilot's parameter and the % apart it names."""
    m = re.search(rf"hovers at thrust ([0-9.]+) .* {param} is ([0-9.]+): (\d+) % apart", warning)
    assert m is not None, warning
    return float(m[1]), float(m[2]), int(m[3])


def test_a_vehicle_file_that_agrees_with_the_autopilot_is_not_warned_about(monkeypatch, tmp_path):
    # x500 hovers at 0.574 by its file, the bridge's paper_quad at 0.4995: 15 % apart.
    prepared, _ = _prepare(monkeypatch, tmp_path, "px4", vehicle=VEHICLES / "x500.toml")
    assert _warnings(prepared) == []


def test_a_heavier_vehicle_file_than_the_autopilots_vehicle_is_a_warning(monkeypatch, tmp_path):
    # paper_quad_loaded: 0.699 by its file; the bridge's MPC_THR_HOVER from paper_quad: 0.4995
    loaded = VEHICLES / "paper_quad_loaded.toml"
    prepared, _ = _prepare(monkeypatch, tmp_path, "px4", vehicle=loaded)
    (w,) = _warnings(prepared)
    file_hover, ap_hover, apart = _numbers(w, "MPC_THR_HOVER")
    assert file_hover == pytest.approx(0.699, abs=6e-4)
    assert ap_hover == pytest.approx(0.4995, abs=6e-4)
    assert apart == pytest.approx(40, abs=1)


@pytest.mark.parametrize(
    ("personality", "param", "value"),
    [("px4", "MPC_THR_HOVER", 0.75), ("ardupilot", "MOT_THST_HOVER", 0.3)],
)
def test_an_autopilot_hover_parameter_far_from_the_vehicle_file_is_a_warning_and_a_note(
    monkeypatch, tmp_path, personality, param, value
):
    sitl = _sitl(personality, {param: value})
    _on_sitl(monkeypatch, sitl)
    notes: list[dict] = []
    opts = app.FlyOptions(connect="udpin://127.0.0.1:14540", vehicle=PAPER, controller="hinf")
    model = NominalModel.from_params(load_vehicle(PAPER))
    design, _ = app._design(opts, model)
    parts = FlightParts(opts, app.parse_client_connection(opts.connect), model, design.cfg,
                        HOVER, notes.append, design)  # fmt: skip
    prepared = app._prepare_pymavlink(parts, None, lambda: None)
    try:
        prepared.flight.setup()
    finally:
        prepared.close()
    (w,) = _warnings(prepared)
    file_hover, ap_hover, apart = _numbers(w, param)
    assert file_hover == pytest.approx(0.4995, abs=6e-4)
    assert ap_hover == pytest.approx(value, abs=6e-4)
    assert apart == pytest.approx(100 * hover_mismatch(0.4995, value), abs=1)
    assert any(n.get("note") == w for n in notes)
    # Before take-off: the warning precedes anything streamed or armed.
    assert prepared.flight.setpoints_sent == 0


def test_no_heartbeat_ends_the_log_aborted_with_no_design_chosen(tmp_path):
    import socket

    from hmmpc_offboard.errors import LinkError

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    opts = app.FlyOptions(connect=f"udpin://127.0.0.1:{port}", vehicle=PAPER,
                          log=tmp_path / "f.csv", connect_timeout_s=0.5, quiet=True)  # fmt: skip
    with pytest.raises(LinkError, match="no HEARTBEAT"):
        app._fly(opts, HOVER, io.StringIO())
    meta = json.loads((tmp_path / "f.csv.meta.json").read_text())
    assert meta["result"]["outcome"] == "aborted" and "LinkError" in meta["result"]["reason"]
    assert meta["controller_file"] is None and meta["controller_chosen_by"] == "autopilot"
