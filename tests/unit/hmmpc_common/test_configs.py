"""The packaged configs (`hmmpc_common.configs`): the resolver's three cases and its error,
every CLI default naming an existing packaged file, file-to-file references that work from
any directory, and ``hmmpc configs list`` / ``copy``."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from hmmpc_common import configs
from hmmpc_common.configschema import load_toml
from hmmpc_common.errors import ConfigError

ROOT = Path(__file__).resolve().parents[3]
PACKAGED = configs.root()


def _under_packaged(p: str | Path) -> bool:
    return Path(p).resolve().is_relative_to(PACKAGED.resolve())


# --------------------------------------------------------------------------------------
# the package data and the checkout's symlink
# --------------------------------------------------------------------------------------


def test_the_checkouts_configs_folder_is_the_packaged_one():
    assert (ROOT / "configs").is_symlink()
    assert (ROOT / "configs").resolve() == PACKAGED.resolve()
    assert PACKAGED == ROOT / "hmmpc_common" / "configs"


def test_every_kind_has_files_and_every_file_a_known_kind():
    for kind in configs.KINDS:
        assert configs.names(kind), kind
    folders = {p.name for p in PACKAGED.iterdir() if p.is_dir() and p.name != "__pycache__"}
    assert folders == set(configs.KINDS)


def test_every_packaged_toml_parses():
    for kind in configs.KINDS:
        for name in configs.names(kind):
            if name.endswith(".toml"):
                load_toml(PACKAGED / kind / name)


def test_package_data_globs_cover_every_file():
    """pyproject's package-data patterns (KIND/*.SUFFIX) match every packaged file."""
    table = load_toml(ROOT / "pyproject.toml")["tool"]["setuptools"]["package-data"]
    patterns = table["hmmpc_common.configs"]
    for kind in configs.KINDS:
        for name in configs.names(kind):
            rel = Path(kind, name)
            assert any(rel.match(p) for p in patterns), rel


# --------------------------------------------------------------------------------------
# resolve: (a) an existing file wins, (b) a packaged config, (c) a clear error
# --------------------------------------------------------------------------------------


def test_a_an_existing_file_wins_relative_to_cwd(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "x500.toml").write_text("# mine\n")
    (tmp_path / "configs" / "vehicles").mkdir(parents=True)
    (tmp_path / "configs" / "vehicles" / "x500.toml").write_text("# my copy\n")
    assert configs.resolve("x500.toml", "vehicles") == Path("x500.toml")
    got = configs.resolve("configs/vehicles/x500.toml", "vehicles")
    assert got == Path("configs/vehicles/x500.toml") and got.read_text() == "# my copy\n"
    absolute = tmp_path / "x500.toml"
    assert configs.resolve(absolute, "vehicles") == absolute


def test_a_then_relative_to_base(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "scen").mkdir()
    (tmp_path / "scen" / "quad.toml").write_text("")
    assert configs.resolve("quad.toml", "vehicles", base=tmp_path / "scen") == (
        tmp_path / "scen" / "quad.toml"
    )


@pytest.mark.parametrize(
    ("value", "kind", "expected"),
    [
        ("x500", "vehicles", "vehicles/x500.toml"),
        ("x500.toml", "vehicles", "vehicles/x500.toml"),
        ("configs/vehicles/x500.toml", "vehicles", "vehicles/x500.toml"),
        ("square", "missions", "missions/square.csv"),
        ("hmmpc_px4", "controllers", "controllers/hmmpc_px4.toml"),
        ("px4_sih", "bridge", "bridge/px4_sih.toml"),
        ("paper", "scenarios", "scenarios/paper.toml"),
        # A documented path names its own kind: the demo's wind file lives in missions/.
        ("configs/missions/demo_wind.toml", "wind", "missions/demo_wind.toml"),
    ],
)
def test_b_a_packaged_config_from_any_directory(tmp_path, monkeypatch, value, kind, expected):
    monkeypatch.chdir(tmp_path)  # nothing here: the packaged file
    assert configs.resolve(value, kind) == PACKAGED / expected


@pytest.mark.parametrize(
    "value", ["nope", "nope.toml", "configs/vehicles/nope.toml", "elsewhere/x500.toml"]
)
def test_c_an_unknown_value_names_the_value_the_kinds_and_the_names(tmp_path, monkeypatch, value):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError) as info:
        configs.resolve(value, "vehicles")
    msg = str(info.value)
    assert repr(value) in msg and "file not found" in msg
    assert all(kind in msg for kind in configs.KINDS)
    assert "x500" in msg and "paper_quad" in msg  # the available vehicles
    assert "\n" not in msg


def test_errors_for_an_empty_value_and_an_unknown_kind():
    with pytest.raises(ConfigError, match="empty"):
        configs.resolve(" ", "vehicles")
    with pytest.raises(ConfigError, match=r"config kind 'vehicle'.*vehicles"):
        configs.resolve("x500", "vehicle")


def test_the_argparse_type_turns_an_error_into_a_usage_error(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    parse = configs.arg("vehicles")
    assert parse("x500") == str(PACKAGED / "vehicles" / "x500.toml")
    with pytest.raises(argparse.ArgumentTypeError, match="'nope'"):
        parse("nope")


# --------------------------------------------------------------------------------------
# every default names an existing packaged file
# --------------------------------------------------------------------------------------


def _subparsers(parser: argparse.ArgumentParser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield name, sub
                for inner, subsub in _subparsers(sub):
                    yield f"{name} {inner}", subsub


def _path_defaults(parser: argparse.ArgumentParser):
    """(command, flag, default) of every flag whose default is a config file path."""
    out = []
    for cmd, sub in _subparsers(parser):
        for action in sub._actions:
            d = action.default
            if isinstance(d, str) and d.endswith((".toml", ".csv")):
                out.append((cmd, action.option_strings[0], d))
    return out


def _cli_defaults():
    from hmmpc_offboard.cli import _build_parser
    from sim_bridge.cli import build_parser

    return [("hmmpc", *d) for d in _path_defaults(_build_parser())] + [
        ("sim-bridge", *d) for d in _path_defaults(build_parser())
    ]


def test_the_cli_defaults_are_found():
    flags = {(prog, cmd, flag) for prog, cmd, flag, _ in _cli_defaults()}
    expected = {
        ("hmmpc", "simulate", "--vehicle"),
        ("hmmpc", "fly", "--vehicle"),
        ("hmmpc", "fly", "--mission"),
        ("hmmpc", "identify", "--controller"),
        ("hmmpc", "design", "--vehicle"),
        ("sim-bridge", "run", "--vehicle"),
        ("sim-bridge", "px4-sim", "--vehicle"),
        ("sim-bridge", "px4-params", "--vehicle"),
    }
    assert expected <= flags


@pytest.mark.parametrize("default", _cli_defaults(), ids=lambda d: " ".join(d[:3]))
def test_every_cli_default_is_an_existing_packaged_file(default):
    *_, path = default
    assert Path(path).is_absolute() and Path(path).is_file() and _under_packaged(path)


def test_parsed_defaults_resolve_from_an_empty_directory(tmp_path, monkeypatch):
    """What the commands get: the defaults go through the flags' types, from anywhere."""
    from hmmpc_offboard.cli import _build_parser
    from sim_bridge.cli import build_parser

    monkeypatch.chdir(tmp_path)
    fly = _build_parser().parse_args(["fly", "--connect", "udpin://127.0.0.1:14540"])
    for p in (fly.vehicle, fly.mission):
        assert Path(p).is_file() and _under_packaged(p)
    # No --controller: the design the heartbeat names, from the packaged designs.
    from hmmpc_offboard.runtime.designs import AUTOPILOT_DESIGNS, CONTROLLERS_DIR

    assert fly.controller is None
    for name in AUTOPILOT_DESIGNS.values():
        assert _under_packaged(CONTROLLERS_DIR / name) and (CONTROLLERS_DIR / name).is_file()
    for argv in (["run"], ["px4-sim"], ["px4-params"]):
        assert _under_packaged(build_parser().parse_args(argv).vehicle)
    run = build_parser().parse_args(["run", "--vehicle", "hummingbird", "--profile", "px4_sih"])
    assert run.vehicle == str(PACKAGED / "vehicles" / "hummingbird.toml")
    assert run.profile == str(PACKAGED / "bridge" / "px4_sih.toml")
    sim = build_parser().parse_args(["px4-sim", "--config", "gps_glitch", "--wind", "calm"])
    assert sim.config == str(PACKAGED / "px4sim" / "gps_glitch.toml")
    assert sim.wind == str(PACKAGED / "wind" / "calm.toml")


def test_library_defaults_are_packaged_files():
    from hmmpc_offboard.evaluation import hil_compare
    from hmmpc_offboard.evaluation.hil_flight import HilOptions

    opts = HilOptions(px4="build")
    for p in (hil_compare.DEFAULT_WIND, hil_compare.DEFAULT_VEHICLE, opts.vehicle, opts.wind):
        assert Path(p).is_file() and _under_packaged(p)


def test_a_bad_config_flag_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys):
    from hmmpc_offboard.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["design", "--vehicle", "nope"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--vehicle" in err and "'nope'" in err and "x500" in err


# --------------------------------------------------------------------------------------
# files that name other configs keep working installed (from any directory)
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", [n for n in configs.names("scenarios")])
def test_packaged_scenarios_find_their_vehicle_from_any_directory(tmp_path, monkeypatch, name):
    from hmmpc_offboard.evaluation.scenario_config import load_scenario

    monkeypatch.chdir(tmp_path)
    cfg = load_scenario(Path(name).stem)
    assert _under_packaged(cfg.vehicle_path()) and cfg.vehicle_path().is_file()


def test_a_scenario_copy_next_to_its_vehicle(tmp_path, monkeypatch):
    """A user's scenario naming a vehicle beside it (relative to its own folder)."""
    from hmmpc_offboard.evaluation.scenario_config import load_scenario

    folder = tmp_path / "mine"
    folder.mkdir()
    text = (PACKAGED / "scenarios" / "paper.toml").read_text()
    (folder / "s.toml").write_text(
        text.replace('"configs/vehicles/paper_quad.toml"', '"quad.toml"', 1)
    )
    (folder / "quad.toml").write_bytes((PACKAGED / "vehicles" / "x500.toml").read_bytes())
    monkeypatch.chdir(tmp_path)
    assert load_scenario(folder / "s.toml").vehicle_path() == folder / "quad.toml"
    (folder / "s.toml").write_text(text.replace("paper_quad.toml", "nope.toml", 1))
    with pytest.raises(ConfigError, match=r"s\.toml: vehicle = .*nope\.toml"):
        load_scenario(folder / "s.toml").vehicle_path()


@pytest.mark.parametrize("name", [n for n in configs.names("campaigns") if n.endswith(".toml")])
def test_packaged_campaigns_load_from_any_directory(tmp_path, monkeypatch, name):
    from hmmpc_offboard.evaluation.campaign_config import load_campaign
    from hmmpc_offboard.evaluation.scenario_config import load_scenario

    monkeypatch.chdir(tmp_path)
    camp = load_campaign(configs.resolve(Path(name).stem, "campaigns"))
    load_scenario(camp.scenario_ref()).vehicle_path()
    assert camp.controller_specs()


def test_a_campaign_names_a_packaged_controller_file(tmp_path, monkeypatch):
    from hmmpc_offboard.evaluation.campaign_config import load_campaign

    text = (PACKAGED / "campaigns" / "smoke.toml").read_text()
    assert 'controllers = ["pid", "hmmpc"]' in text
    path = tmp_path / "c.toml"
    path.write_text(
        text.replace(
            'controllers = ["pid", "hmmpc"]',
            'controllers = ["pid", "configs/controllers/hmmpc_px4.toml"]',
        )
    )
    monkeypatch.chdir(tmp_path)
    camp = load_campaign(path)
    assert camp._resolve("configs/controllers/hmmpc_px4.toml") == (
        PACKAGED / "controllers" / "hmmpc_px4.toml"
    )
    assert [s.label for s in camp.controller_specs()] == ["pid", "hmmpc_px4"]


def test_the_packaged_waypoint_mission_finds_its_csv(tmp_path, monkeypatch):
    from hmmpc_offboard.runtime.missions import load_mission

    monkeypatch.chdir(tmp_path)
    assert load_mission(configs.resolve("waypoints", "missions")).duration_s > 0


# --------------------------------------------------------------------------------------
# hmmpc configs list / copy
# --------------------------------------------------------------------------------------


def test_configs_list(capsys):
    from hmmpc_offboard.cli import main

    assert main(["configs", "list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines == [f"{k}/{n}" for k in configs.KINDS for n in configs.names(k)]
    assert "vehicles/x500.toml" in lines and "missions/square.csv" in lines
    assert main(["configs", "list", "wind"]) == 0
    assert capsys.readouterr().out.splitlines() == [f"wind/{n}" for n in configs.names("wind")]
    assert main(["configs", "list", "vehicle"]) == 2
    assert "invalid choice" in capsys.readouterr().err


def test_configs_copy_refuses_to_overwrite_unless_forced(tmp_path, capsys):
    from hmmpc_offboard.cli import main

    dest = tmp_path / "my"
    assert main(["configs", "copy", str(dest)]) == 0
    out = capsys.readouterr().out
    copied = sorted(p.relative_to(dest) for p in dest.rglob("*") if p.is_file())
    expected = sorted(Path(k, n) for k in configs.KINDS for n in configs.names(k))
    assert copied == expected and f"wrote {len(expected)} files" in out
    for rel in expected:
        assert (dest / rel).read_bytes() == (PACKAGED / rel).read_bytes()
    # An edited copy is never overwritten without --force (and nothing else is written).
    mine = dest / "vehicles" / "x500.toml"
    mine.write_text("# edited\n")
    (dest / "wind" / "calm.toml").unlink()
    assert main(["configs", "copy", str(dest)]) == 2
    err = capsys.readouterr().err
    assert "exists" in err and "--force" in err and err.count("\n") == 1
    assert mine.read_text() == "# edited\n" and not (dest / "wind" / "calm.toml").exists()
    assert main(["configs", "copy", str(dest), "--force"]) == 0
    assert mine.read_bytes() == (PACKAGED / "vehicles" / "x500.toml").read_bytes()
    assert (dest / "wind" / "calm.toml").is_file()  # --force writes the missing one back


def test_copied_configs_in_cwd_win_over_the_packaged_ones(tmp_path, monkeypatch):
    from hmmpc_offboard.cli import main
    from hmmpc_offboard.evaluation.scenario_config import load_scenario

    monkeypatch.chdir(tmp_path)
    assert main(["configs", "copy", "configs"]) == 0
    cfg = load_scenario("configs/scenarios/paper.toml")
    assert cfg.vehicle_path() == Path("configs/vehicles/paper_quad.toml")
    assert not _under_packaged(cfg.vehicle_path())
