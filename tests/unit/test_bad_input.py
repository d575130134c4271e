"""Every bad input is one clear line and exit code 2: never a traceback, never a hang.

Each case below was a traceback, a hang or a silent acceptance before (the hardening issue's
list); the property-based part feeds random flag values and random file contents to the CLIs
and the loaders (hypothesis) and requires the same of all of them. Nothing here opens a
link that could start a flight: a case that got past its bad input would hit an unroutable
``udpin://127.0.0.1:9`` with a 0.1 s connect timeout and fail the "exit 2" check.
"""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hmmpc_common.errors import ConfigError
from hmmpc_common.signing import parse_signing_key
from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.cli import main as hmmpc
from hmmpc_offboard.runtime.config import load_runner_config
from hmmpc_offboard.runtime.missions import load_mission
from hmmpc_offboard.trajectory import WaypointTrajectory
from sim_bridge.bridge import Bridge, BridgeConfig
from sim_bridge.cli import main as sim_bridge
from sim_bridge.wind import load_wind

ROOT = Path(__file__).resolve().parents[2]
NOWHERE = ["--connect", "udpin://127.0.0.1:9", "--connect-timeout-s", "0.1"]


def one_clean_line(capsys, rc: int) -> str:
    cap = capsys.readouterr()
    err = cap.err.strip().splitlines()
    assert rc == 2, (rc, cap.out[-500:], cap.err[-500:])
    assert len(err) == 1 and "Traceback" not in cap.err, cap.err
    return err[0]


@pytest.fixture()
def files(tmp_path):
    f = {
        "dir": tmp_path,
        "big_t": tmp_path / "big_t.csv",
        "nan_t": tmp_path / "nan_t.csv",
        "short_row": tmp_path / "short.csv",
        "zero_dur": tmp_path / "zero.csv",
        "helix0": tmp_path / "helix0.toml",
        "nan_pos": tmp_path / "nan_pos.toml",
        "nan_step": tmp_path / "nan_step.toml",
        "dur_tiny": tmp_path / "tiny.toml",
        "dur_neg": tmp_path / "neg.toml",
        "missing_wp": tmp_path / "wp.toml",
        "g0": tmp_path / "g0.toml",
        "empty_log": tmp_path / "empty_log.csv",
        "file": tmp_path / "plain.txt",
    }
    f["big_t"].write_text("t_s,n_m,e_m,d_m\n0,0,0,-1\n1e9,0,0,-1\n")
    f["nan_t"].write_text("t_s,n_m,e_m,d_m\n0,0,0,-1\nnan,0,0,-1\n")
    f["short_row"].write_text("t_s,n_m,e_m,d_m\n0,0,0,-1\n5,0\n")
    f["zero_dur"].write_text("t_s,n_m,e_m,d_m\n0,0,0,-1\n")
    f["helix0"].write_text('kind = "helix"\nhelix_duration_s = 0\n')
    f["nan_pos"].write_text('kind = "hover"\npos_ned = [nan, 0.0, -2.0]\n')
    f["nan_step"].write_text('kind = "step"\nt_step_s = nan\n')
    f["dur_tiny"].write_text('kind = "hover"\nduration_s = 1e-300\n')
    f["dur_neg"].write_text('kind = "hover"\nduration_s = -5\n')
    f["missing_wp"].write_text('kind = "waypoints"\nfile = "nope.csv"\n')
    x500 = (ROOT / "configs/vehicles/x500.toml").read_text()
    f["g0"].write_text(x500.replace("gravity_m_s2 = 9.80665", "gravity_m_s2 = 0.0"))
    f["empty_log"].write_text("")
    f["file"].write_text("x")
    return f


FLY_CASES = {
    # mission values
    "csv t_s 1e9 (was MemoryError)": (["--mission", "{big_t}"], "t_s"),
    "csv t_s nan": (["--mission", "{nan_t}"], "t_s"),
    "csv short row (was TypeError)": (["--mission", "{short_row}"], "expected a number"),
    "csv one row, duration 0": (["--mission", "{zero_dur}"], "at least 0.1 s"),
    "helix_duration_s 0 (was ZeroDivisionError)": (["--mission", "{helix0}"], "helix_duration"),
    "pos_ned nan (was armed)": (["--mission", "{nan_pos}"], "pos_ned[0]"),
    "t_step_s nan (was 'completed')": (["--mission", "{nan_step}"], "t_step_s"),
    "duration_s 1e-300": (["--mission", "{dur_tiny}"], "duration_s"),
    "duration_s -5": (["--mission", "{dur_neg}"], "duration_s"),
    "missing waypoint file (was FileNotFoundError)": (["--mission", "{missing_wp}"], "nope.csv"),
    # paths that are not files (were IsADirectory / NotADirectory / OSError tracebacks)
    "--vehicle a directory": (["--vehicle", "{dir}"], "not a regular file"),
    "--vehicle /dev/full (was an endless read)": (["--vehicle", "/dev/full"], "regular file"),
    "--controller a directory": (["--controller", "{dir}"], "not a regular file"),
    "--log a directory": (["--log", "{dir}"], "directory"),
    "--log under a file": (["--log", "{file}/x.csv"], "Not a directory"),
    # flags
    "--connect-timeout-s nan (was a hang)": (["--connect-timeout-s", "nan"], "not finite"),
    "--source-system 300 (was struct.error)": (["--source-system", "300"], "[1, 255]"),
    "--target-system 0": (["--target-system", "0"], "[1, 255]"),
    "--time-scale -1": (["--time-scale", "-1"], "time-scale"),
    "--baud abc": (["--baud", "abc"], "integer"),
    "--signing-key empty (was an unsigned link)": (["--signing-key", ""], "empty"),
    "vehicle gravity 0 (was accepted)": (["--vehicle", "{g0}"], "gravity_m_s2"),
}


OTHER_CASES = {
    "demo --duration-s 0 (flew, then NaN comparisons)": (["demo", "--duration-s", "0"], "[1,"),
    "demo --duration-s -5": (["demo", "--duration-s", "-5"], "duration-s"),
    "demo --seed -3 (waited 30 s, then 'no HEARTBEAT')": (["demo", "--seed", "-3"], "seed"),
    "demo --out under a file": (["demo", "--out", "{file}/out"], "Not a directory"),
    "compare --seeds 1e9 (silent for 25 s)": (
        ["compare", "--seeds", "1000000000", "--out", "{dir}"],
        "10000",
    ),
    "compare --jobs 0": (["compare", "--jobs", "0", "--out", "{dir}"], "jobs"),
    "plot a missing log": (["plot", "{dir}/none.csv"], "no such flight log"),
    "plot an empty log": (["plot", "{empty_log}"], "empty"),
    "plot a file of other columns": (["plot", "{big_t}"], "not an hmmpc flight log"),
    "plot a directory": (["plot", "{dir}"], "no such flight log"),
    "simulate --duration-s inf": (["simulate", "--duration-s", "inf"], "not finite"),
}


# Every case: the program, its arguments ({name} from the `files` fixture), the text its one
# clean error line must contain.
CLI_CASES = {
    **{f"fly {k}": (hmmpc, ["fly", *NOWHERE, *a], n) for k, (a, n) in FLY_CASES.items()},
    **{k: (hmmpc, a, n) for k, (a, n) in OTHER_CASES.items()},
}


WIND = ["wind", "--altitude-m", "10", "--w20-m-s", "7", "--airspeed-m-s", "5"]
WIND += ["--out", "{dir}/w.csv"]
BRIDGE_CASES = {
    "--onboard-port 99999 (was OverflowError)": (["run", "--onboard-port", "99999"], "65535"),
    "--onboard-port -3": (["run", "--onboard-port", "-3"], "65535"),
    "--vehicle a directory": (["run", "--vehicle", "{dir}"], "not a regular file"),
    "--vehicle with gravity 0": (["run", "--vehicle", "{g0}"], "gravity_m_s2"),
    "--signing-key all zeros": (["run", "--signing-key", "0" * 64], "all-zero"),
    "--speed nan": (["run", "--speed", "nan"], "not finite"),
    "wind --duration-s 1e12 (was MemoryError)": ([*WIND, "--duration-s", "1e12"], "duration-s"),
    "wind 1e5 s at 1 ms": (
        [*WIND, "--duration-s", "1e5", "--dt-s", "0.001"],
        "samples",
    ),
}


CLI_CASES.update({f"sim-bridge {k}": (sim_bridge, a, n) for k, (a, n) in BRIDGE_CASES.items()})


@pytest.mark.parametrize("program, argv, needle", CLI_CASES.values(), ids=CLI_CASES.keys())
def test_bad_input_gets_one_clean_line_naming_it(files, capsys, program, argv, needle):
    argv = [a.format(**files) for a in argv]
    line = one_clean_line(capsys, program(argv))
    assert needle in line, line


def test_a_second_bridge_on_a_busy_port_is_refused_not_silently_shared():
    # Before: SO_REUSEADDR let two bridges bind one UDP port; the client then aborted with
    # "position inf s old" (its datagrams were split between them).
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    cfg = BridgeConfig(onboard_port=port, onboard_remote=("127.0.0.1", 9), gcs_port=None)
    try:
        with pytest.raises(ConfigError, match="in use"):
            Bridge(ROOT / "configs/vehicles/x500.toml", config=cfg).open()
    finally:
        s.close()


def test_the_cli_entry_points_print_no_traceback_as_processes_either():
    r = subprocess.run(
        [sys.executable, "-m", "hmmpc_offboard.cli", "fly", *NOWHERE, "--source-system", "300"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr


# -- property-based: random flag values and random file contents ------------------------------
FUZZ = settings(
    max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
NUMERIC_FLAGS = [
    ("fly", "--connect-timeout-s"),
    ("fly", "--time-scale"),
    ("fly", "--source-system"),
    ("fly", "--target-system"),
    ("fly", "--baud"),
    ("demo", "--duration-s"),
    ("demo", "--speed"),
    ("demo", "--seed"),
    ("compare", "--seeds"),
    ("compare", "--mass-scale"),
    ("simulate", "--duration-s"),
]
TEXT = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(min_value=-(2**70), max_value=2**70).map(str),
    st.text(max_size=12),
)


@pytest.mark.slow
@FUZZ
@given(flag=st.sampled_from(NUMERIC_FLAGS), value=TEXT)
def test_fuzz_hmmpc_numeric_flags(capsys, tmp_path, flag, value):
    cmd, name = flag
    # A missing vehicle/mission makes any value that passes its own check fail right after
    # parsing, so nothing is ever flown or simulated here.
    tail = {
        "fly": [*NOWHERE, "--vehicle", str(tmp_path / "none.toml")],
        "demo": ["--out", str(tmp_path / "f" / "x"), "--controller", "no-such"],
        "compare": ["--out", str(tmp_path), "--scenario", str(tmp_path / "none.toml")],
        "simulate": ["--vehicle", str(tmp_path / "none.toml")],
    }[cmd]
    if cmd == "demo":
        (tmp_path / "f").write_text("a file where a directory should be")
    rc = hmmpc([cmd, f"{name}={value}", *tail])
    one_clean_line(capsys, rc)


LOADERS = [
    ("mission.toml", load_mission),
    ("vehicle.toml", load_vehicle),
    ("controller.toml", load_runner_config),
    ("wind.toml", load_wind),
    ("waypoints.csv", WaypointTrajectory.from_csv),
    ("waypoints.csv", load_mission),
    ("key.bin", parse_signing_key),
]
TOML_VALUES = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(
        lambda x: (
            "nan"
            if x != x
            else ("inf" if x == float("inf") else "-inf" if x == float("-inf") else repr(x))
        )
    ),
    st.integers(min_value=-(2**63), max_value=2**63 - 1).map(str),
    st.sampled_from(
        [
            '"hover"',
            '"helix"',
            '"step"',
            '"waypoints"',
            "true",
            "[]",
            "[1, 2]",
            "[nan, 0, -1]",
            '"x.csv"',
            '""',
        ]
    ),
)
KEYS = st.sampled_from([
    "kind", "duration_s", "pos_ned", "yaw_rad", "radius_m", "freq_hz", "helix_duration_s",
    "t_step_s", "file", "origin", "mass_kg", "controller", "rate_hz", "w20_m_s",
])  # fmt: skip


def _toml_doc(pairs, section):
    body = "\n".join(f"{k} = {v}" for k, v in pairs)
    return f"[{section}]\n{body}\n" if section else body + "\n"


@FUZZ
@given(
    loader=st.sampled_from(LOADERS),
    pairs=st.lists(st.tuples(KEYS, TOML_VALUES), max_size=6, unique_by=lambda kv: kv[0]),
    section=st.sampled_from(["", "vehicle", "runner", "dryden"]),
    junk=st.binary(max_size=64),
    use_junk=st.booleans(),
)
def test_fuzz_loaders_raise_only_config_errors(tmp_path, loader, pairs, section, junk, use_junk):
    name, load = loader
    f = tmp_path / name
    if name.endswith(".csv"):
        rows = ["t_s,n_m,e_m,d_m"] + [",".join(v for _, v in pairs[i : i + 4]) for i in range(3)]
        f.write_bytes(junk if use_junk else "\n".join(rows).encode())
    elif name.endswith(".bin"):
        f.write_bytes(junk)
    else:
        f.write_bytes(junk if use_junk else _toml_doc(pairs, section).encode())
    arg = str(f)
    try:
        load(arg)
    except ConfigError as exc:
        assert str(exc).strip() and "\n" not in str(exc).strip()
