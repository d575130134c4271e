"""hmmpc against PX4's own position controller, on a real PX4 SIH SITL.

For each mission x controller x run: a clean start of PX4 SIH (parameters, dataman and
eeprom deleted; ``PX4_SYS_AUTOSTART=10040`` quadx, headless), wait for ``Ready for takeoff``
and then ``--settle-s`` (5 s), fly, stop PX4 (its own process group, by the pid started
here, never by name), compute the flight's metrics (`real_sitl_metrics.flight_metrics`,
MISSION rows only). Controllers:

- ``hmmpc``: ``python -m hmmpc_offboard.cli fly`` as a subprocess with the default
  controller config (body-rate setpoints; it requests ATTITUDE_QUATERNION at its 100 Hz tick
  rate and logs one row per tick);
- ``px4-own``: `px4_own.Px4OwnFlight`, position + velocity + acceleration + yaw setpoints
  from the same mission reference and take-off rule, PX4's mc_pos_control closing the
  loops (ATTITUDE_QUATERNION at 250 Hz, a row per sample).

Output in ``--out``: one CSV (+ ``.meta.json``) per flight, PX4's console output per flight
(``*.px4.log``), ``results.json`` (every flight, its outcome and metrics; rewritten after
each flight) and ``summary.md`` (medians per mission x controller over completed flights and
the ratio hmmpc / px4-own of each metric). A failed flight is recorded with its outcome and
the benchmark goes on; PX4 is stopped whatever happens (try/finally, atexit, SIGTERM).

Only one PX4 may run at a time (its UDP ports are fixed): a start waits for them to be free.

    python benchmarks/real_sitl.py --px4 /path/to/PX4-Autopilot/build/px4_sitl_default \\
        [--runs 1] [--missions hover,helix_paper] [--controllers hmmpc,px4-own] --out DIR

``--px4`` defaults to ``$HMMPC_PX4_BUILD``. Units SI; positions NED; times s.
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import json
import math
import os
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path[:0] = [str(HERE), str(ROOT)]  # run as a script: the sibling modules and the repo

from px4_own import fly_px4_own  # noqa: E402
from real_sitl_metrics import flight_metrics  # noqa: E402

from hmmpc_offboard.runtime.flightlog import read_log  # noqa: E402
from hmmpc_offboard.runtime.missions import load_mission  # noqa: E402

__all__ = ["CONTROLLERS", "Px4Sih", "fly_one", "main", "summary_markdown"]

CONTROLLERS = ("hmmpc", "px4-own")
CONNECT = "udpin://0.0.0.0:14540"
PX4_ENV = {
    "PX4_SYS_AUTOSTART": "10040",
    "PX4_SIMULATOR": "sihsim",
    "PX4_SIM_MODEL": "sihsim_quadx",
    "HEADLESS": "1",
}
# UDP ports an instance-0 PX4 SITL binds (its five MAVLink links) and our
# onboard-link listener; one taken means another PX4 or client is still there.
PX4_PORTS = (18570, 14580, 14280, 13030, 19450, 14540)
READY = "Ready for takeoff"
# Wait after READY before a controller starts: both then take off with an EKF of the same
# age (hmmpc's own start-up takes seconds more than the px4-own client's; PX4 still says
# "heading estimate not stable" around READY).
SETTLE_S = 5.0
# Console lines worth reporting (warnings, failsafes) after READY: the boot's own remarks
# (this build has no gyro_fft and no uXRCE-DDS client; no LED) are left out with it.
HARMLESS = ("IMU_GYRO_FFT_EN", "UXRCE_DDS", "uxrce_dds_client", "/dev/led0")
NOTEWORTHY = ("WARN", "ERROR", "fail", "Fail", "denied", "lost")


def _port_free(port: int) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("0.0.0.0", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


class SitlProcess:
    """A real autopilot SITL run as a process group of its own (setsid: a Ctrl-C here does
    not reach it, and `stop` ends its children with it), its console in ``console_log``.
    Only one runs at a time (fixed ports): `_live` is the one atexit / SIGTERM stop."""

    _live: SitlProcess | None = None

    def __init__(self, console_log: str | Path) -> None:
        self.console_log = Path(console_log)
        self.proc: subprocess.Popen[bytes] | None = None
        self.t_start_w = math.nan

    def _spawn(
        self, cmd: list[str], cwd: Path, marker: str, timeout_s: float, env: dict | None = None
    ) -> float:
        """Start ``cmd`` and wait until its console says ``marker``: seconds it took."""
        self.console_log.parent.mkdir(parents=True, exist_ok=True)
        out = self.console_log.open("wb")
        self.t_start_w = time.monotonic()
        self.proc = subprocess.Popen(
            cmd,
            cwd=cwd,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        out.close()
        SitlProcess._live = self
        while marker not in self.console_text():
            if self.proc.poll() is not None:
                raise RuntimeError(f"{cmd[0]} exited with {self.proc.returncode} before {marker!r}")
            if time.monotonic() - self.t_start_w > timeout_s:
                raise RuntimeError(f"{cmd[0]}: no {marker!r} within {timeout_s:g} s")
            time.sleep(0.1)
        return time.monotonic() - self.t_start_w

    def console_text(self) -> str:
        try:
            return self.console_log.read_text(errors="replace")
        except FileNotFoundError:
            return ""

    def stop(self) -> None:
        """SIGTERM to the process group started here, SIGKILL after 5 s."""
        p, self.proc = self.proc, None
        if SitlProcess._live is self:
            SitlProcess._live = None
        if p is None or p.poll() is not None:
            return
        for sig in (signal.SIGTERM, signal.SIGKILL):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, sig)
            try:
                p.wait(timeout=5.0)
                break
            except subprocess.TimeoutExpired:
                continue
        # Children (PX4's rcS shell and px4-* clients) may outlive the leader briefly.
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGKILL)

    @staticmethod
    def stop_live() -> None:
        if SitlProcess._live is not None:
            SitlProcess._live.stop()


atexit.register(SitlProcess.stop_live)


class Px4Sih(SitlProcess):
    """One PX4 SIH instance 0, started clean from ``build_dir`` (see the module doc)."""

    def __init__(self, build_dir: str | Path, console_log: str | Path) -> None:
        super().__init__(console_log)
        self.build = Path(build_dir).resolve()
        self.ready_after_s = math.nan

    def clean(self) -> None:
        root = self.build / "rootfs" / "0"
        for p in root.glob("parameters*.bson"):
            p.unlink()
        (root / "dataman").unlink(missing_ok=True)
        shutil.rmtree(root / "eeprom", ignore_errors=True)

    def start(self, ready_timeout_s: float = 60.0, ports_timeout_s: float = 60.0) -> None:
        if not (self.build / "bin" / "px4").is_file():
            raise FileNotFoundError(f"{self.build}/bin/px4: no PX4 SITL build there")
        end = time.monotonic() + ports_timeout_s
        while not all(_port_free(p) for p in PX4_PORTS):
            if time.monotonic() > end:
                busy = [p for p in PX4_PORTS if not _port_free(p)]
                raise RuntimeError(f"UDP ports {busy} still taken: another PX4 or client runs")
            time.sleep(1.0)
        self.clean()
        self.ready_after_s = self._spawn(
            ["./bin/px4", "-d", "-i", "0"],
            self.build,
            READY,
            ready_timeout_s,
            {**os.environ, **PX4_ENV},
        )

    def noteworthy_lines(self, limit: int = 40) -> list[str]:
        seen: list[str] = []
        text = self.console_text()
        for ln in text[text.find(READY) :].splitlines() if READY in text else text.splitlines():
            ln = ln.strip()
            if any(k in ln for k in NOTEWORTHY) and not any(h in ln for h in HARMLESS):
                if ln not in seen:
                    seen.append(ln)
        return seen[:limit]

    def newest_ulog(self) -> str | None:
        logs = sorted(
            (self.build / "rootfs" / "0" / "log").rglob("*.ulg"), key=lambda p: p.stat().st_mtime
        )
        if logs and logs[-1].stat().st_mtime >= time.time() - (time.monotonic() - self.t_start_w):
            return str(logs[-1])
        return None


def _on_sigterm(_sig: int, _frame: Any) -> None:
    raise SystemExit(143)  # through the finally blocks: PX4 is stopped


def run_hmmpc(
    mission: Path,
    csv: Path,
    stdout_path: Path,
    *,
    vehicle: Path,
    timeout_s: float,
    controller: Path | None = None,
    connect: str = CONNECT,
) -> dict[str, Any]:
    """``hmmpc fly`` as a subprocess; its result from the log's metadata."""
    cmd = [
        sys.executable, "-m", "hmmpc_offboard.cli", "fly", "--connect", connect,
        "--vehicle", str(vehicle), "--mission", str(mission), "--log", str(csv),
    ]  # fmt: skip
    if controller is not None:
        cmd += ["--controller", str(controller)]
    with stdout_path.open("wb") as out:
        p = subprocess.Popen(
            cmd, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT, start_new_session=True
        )
        try:
            rc = p.wait(timeout=timeout_s)
            timed_out = False
        except subprocess.TimeoutExpired:
            timed_out = True
            os.killpg(p.pid, signal.SIGINT)  # hmmpc's Ctrl-C: land
            try:
                rc = p.wait(timeout=90.0)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                rc = p.wait()
        finally:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
    meta_path = csv.with_name(csv.name + ".meta.json")
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    res = dict(meta.get("result") or {})
    if not res:
        tail = stdout_path.read_text(errors="replace").strip().splitlines()[-3:]
        res = {"outcome": "crashed", "reason": " | ".join(tail) or f"exit code {rc}"}
    if timed_out:
        res["outcome"], res["reason"] = "timeout", f"no end within {timeout_s:g} s"
    res["returncode"] = rc
    res["events"] = meta.get("events", [])
    res["command"] = " ".join(cmd)
    return res


def _truth_samples(csv: Path) -> int | None:
    try:
        cols = read_log(csv)
    except Exception:
        return None
    if "truth_pos_n_m" not in cols:
        return None
    m = cols["phase"] == 6
    return int(sum(1 for v in cols["truth_pos_n_m"][m] if math.isfinite(v)))


def fly_one(
    px4_build: Path,
    mission: Path,
    controller: str,
    name: str,
    out_dir: Path,
    vehicle: Path,
    settle_s: float = SETTLE_S,
    hmmpc_controller: Path | None = None,
) -> dict[str, Any]:
    """One clean PX4 start, ``settle_s`` after its READY, one flight, PX4 stopped; the
    flight's record."""
    csv = out_dir / f"{name}.csv"
    rec: dict[str, Any] = {
        "name": name, "mission": mission.stem, "controller": controller, "csv": str(csv),
    }  # fmt: skip
    duration = load_mission(mission).duration_s
    px4 = Px4Sih(px4_build, out_dir / f"{name}.px4.log")

    def start() -> dict[str, Any]:
        px4.start()
        time.sleep(settle_s)
        return {"px4_ready_after_s": round(px4.ready_after_s, 2)}

    def fly() -> dict[str, Any]:
        hmmpc = {"vehicle": vehicle, "timeout_s": duration + 240, "controller": hmmpc_controller}
        return fly_controller(controller, mission, csv, out_dir / f"{name}.out", hmmpc, CONNECT)

    def stop() -> dict[str, Any]:
        px4.stop()
        return {"px4_noteworthy": px4.noteworthy_lines(), "ulog": px4.newest_ulog()}

    return run_flight(rec, csv, start, fly, stop)


def fly_controller(
    controller: str,
    mission: Path,
    csv: Path,
    stdout_path: Path,
    hmmpc: dict[str, Any],
    connect: str,
    own: tuple[str, Callable[..., dict[str, Any]]] = ("px4-own", fly_px4_own),
) -> dict[str, Any]:
    """One flight by ``controller``: hmmpc (``hmmpc``: `run_hmmpc`'s keywords) or the
    autopilot's own position controller (``own``: its name and its flight function)."""
    if controller == "hmmpc":
        return run_hmmpc(mission, csv, stdout_path, connect=connect, **hmmpc)
    if controller == own[0]:
        return own[1](mission, csv, connect=connect)
    raise ValueError(f"controller {controller!r}: allowed hmmpc, {own[0]}")


def run_flight(
    rec: dict[str, Any],
    csv: Path,
    start: Callable[[], dict[str, Any]],
    fly: Callable[[], dict[str, Any]],
    stop: Callable[[], dict[str, Any]],
) -> dict[str, Any]:
    """Start the SITL, fly, stop it whatever happened, score the log: the flight's record.
    A failure is recorded in it (outcome "error"); the benchmark goes on."""
    w0 = time.monotonic()
    try:
        rec.update(start())
        w1 = time.monotonic()
        res = fly()
        rec["flight_wall_s"] = round(time.monotonic() - w1, 1)
        rec.update(res)
    except Exception as exc:
        rec["outcome"], rec["reason"] = "error", f"{type(exc).__name__}: {exc}"
    finally:
        rec.update(stop())
        rec["wall_s"] = round(time.monotonic() - w0, 1)
    if csv.is_file():
        try:
            rec["metrics"] = flight_metrics(csv)
        except Exception as exc:
            rec["metrics_error"] = f"{type(exc).__name__}: {exc}"
        rec["truth_samples"] = _truth_samples(csv)
    return rec


# -- summary ------------------------------------------------------------------------------
SUMMARY_METRICS = (
    ("rmse_m", "position RMSE norm [m]"),
    ("rmse_n_m", "RMSE N [m]"),
    ("rmse_e_m", "RMSE E [m]"),
    ("rmse_d_m", "RMSE D [m]"),
    ("omega_x_rms_rad_s", "omega_x RMS [rad/s]"),
    ("omega_y_rms_rad_s", "omega_y RMS [rad/s]"),
    ("omega_z_rms_rad_s", "omega_z RMS [rad/s]"),
    ("roll_std_rad", "roll std [rad]"),
    ("pitch_std_rad", "pitch std [rad]"),
    ("omega_x_peak_hz", "omega_x peak [Hz]"),
    ("omega_x_frac_above_2hz", "omega_x power > 2 Hz"),
    ("omega_y_peak_hz", "omega_y peak [Hz]"),
    ("omega_y_frac_above_2hz", "omega_y power > 2 Hz"),
    ("max_tilt_rad", "max tilt [rad]"),
    ("yaw_err_rms_rad", "yaw error RMS [rad]"),
    ("samples", "MISSION samples"),
    ("rate_hz", "log rate [Hz]"),
)


def _median(records: list[dict[str, Any]], key: str) -> float:
    vals = [r["metrics"][key] for r in records if math.isfinite(r["metrics"].get(key, math.nan))]
    return float(statistics.median(vals)) if vals else math.nan


def _fmt(x: float) -> str:
    if not math.isfinite(x):
        return "-"
    return f"{x:.0f}" if abs(x) >= 100 else f"{x:.3g}"


def summary_markdown(
    records: list[dict[str, Any]],
    header: str = "",
    *,
    baseline: str = "px4-own",
    title: str = "hmmpc vs PX4's own controller on PX4 SIH",
) -> str:
    """Medians per mission x controller (completed flights with MISSION rows) and the
    ratio hmmpc / ``baseline`` of each metric; then every flight's outcome."""
    lines = [f"# {title}", ""]
    if header:
        lines += [header, ""]
    missions = list(dict.fromkeys(r["mission"] for r in records))
    for mission in missions:
        good = {
            c: [
                r
                for r in records
                if r["mission"] == mission
                and r["controller"] == c
                and r.get("outcome") == "completed"
                and r.get("metrics", {}).get("samples", 0) > 0
            ]
            for c in ("hmmpc", baseline)
        }
        lines += [
            f"## {mission}",
            "",
            f"Medians over completed flights (hmmpc n = {len(good['hmmpc'])}, "
            f"{baseline} n = {len(good[baseline])}); MISSION rows only.",
            "",
            f"| metric | hmmpc | {baseline} | hmmpc / {baseline} |",
            "|---|---|---|---|",
        ]
        for key, label in SUMMARY_METRICS:
            a, b = _median(good["hmmpc"], key), _median(good[baseline], key)
            ratio = a / b if math.isfinite(a) and math.isfinite(b) and b != 0 else math.nan
            lines.append(f"| {label} | {_fmt(a)} | {_fmt(b)} | {_fmt(ratio)} |")
        lines.append("")
    lines += ["## Flights", "", "| flight | outcome | reason | wall s | truth rows |"]
    lines.append("|---|---|---|---|---|")
    for r in records:
        reason = str(r.get("reason", "")).replace("|", "/")[:90]
        lines.append(
            f"| {r['name']} | {r.get('outcome', '?')} | {reason} | {r.get('wall_s', '-')} "
            f"| {r.get('truth_samples', '-')} |"
        )
    return "\n".join(lines) + "\n"


def _args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--px4", default=os.environ.get("HMMPC_PX4_BUILD"),
                    help="PX4 build dir (px4_sitl_default); default $HMMPC_PX4_BUILD")  # fmt: skip
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--missions", default="hover,helix_paper",
                    help="names in configs/missions/ or paths to mission files")  # fmt: skip
    ap.add_argument("--controllers", default=",".join(CONTROLLERS))
    ap.add_argument("--vehicle", default=str(ROOT / "configs/vehicles/px4_sih_quadx.toml"))
    ap.add_argument("--hmmpc-controller", default=None,
                    help="controller TOML for hmmpc (default: hmmpc fly's own)")  # fmt: skip
    ap.add_argument("--settle-s", type=float, default=SETTLE_S,
                    help="wait after PX4's 'Ready for takeoff' before flying")  # fmt: skip
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    if not a.px4:
        ap.error("--px4 or $HMMPC_PX4_BUILD is required")
    for c in a.controllers.split(","):
        if c not in CONTROLLERS:
            ap.error(f"--controllers: {c!r}: allowed {', '.join(CONTROLLERS)}")
    return a


def _tree_state() -> str:
    """The checkout hmmpc flies from: commit, and whether tracked files differ from it
    (read-only git; "unknown" without git)."""
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=ROOT,
            capture_output=True,
            text=True,
        ).stdout.splitlines()
    except OSError:
        return "unknown"
    return f"{head or 'unknown'}" + (f" + {len(dirty)} modified files" if dirty else "")


def _mission_path(spec: str) -> Path:
    p = Path(spec)
    return p if p.suffix in (".toml", ".csv") else ROOT / "configs" / "missions" / f"{spec}.toml"


def main(argv: list[str] | None = None) -> int:
    a = _args(argv)
    signal.signal(signal.SIGTERM, _on_sigterm)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    missions = [_mission_path(m) for m in a.missions.split(",")]
    controllers = a.controllers.split(",")
    header = (
        f"PX4 build `{a.px4}`; vehicle `{a.vehicle}`; hmmpc controller "
        f"`{a.hmmpc_controller or 'default'}`; runs {a.runs}; settle {a.settle_s:g} s "
        "after PX4's READY; started "
        f"{time.strftime('%Y-%m-%d %H:%M:%S')} on checkout {_tree_state()}."
    )

    def one(mission: Path, ctrl: str, name: str) -> dict[str, Any]:
        return fly_one(
            Path(a.px4),
            mission,
            ctrl,
            name,
            out,
            Path(a.vehicle),
            a.settle_s,
            Path(a.hmmpc_controller) if a.hmmpc_controller else None,
        )

    return run_campaign(out, missions, controllers, a.runs, header, one, Px4Sih.stop_live)


def run_campaign(
    out: Path,
    missions: list[Path],
    controllers: list[str],
    runs: int,
    header: str,
    fly: Callable[[Path, str, str], dict[str, Any]],
    stop_live: Callable[[], None],
    *,
    suffix: str = "",
    summary: Callable[[list[dict[str, Any]], str], str] | None = None,
    before_each: Callable[[], None] | None = None,
) -> int:
    """Every mission x run x controller, one clean SITL start each (``fly``); results and
    summary rewritten after each flight. Exit 0 only if every flight completed."""
    records: list[dict[str, Any]] = []
    write = summary or summary_markdown

    def save(head: str) -> None:
        (out / "results.json").write_text(json.dumps(records, indent=2, default=str))
        (out / "summary.md").write_text(write(records, head))

    try:
        for mission in missions:
            for run in range(runs):
                for ctrl in controllers:
                    name = f"{mission.stem}-{ctrl}{suffix}-{run}"
                    print(f"== {name}", flush=True)
                    if before_each is not None:
                        before_each()
                    rec = fly(mission, ctrl, name)
                    records.append(rec)
                    m = rec.get("metrics", {})
                    print(
                        f"   {rec.get('outcome')}: {rec.get('reason')}; RMSE "
                        f"{m.get('rmse_m', math.nan):.3f} m, omega_x RMS "
                        f"{m.get('omega_x_rms_rad_s', math.nan):.3f} rad/s, wall "
                        f"{rec.get('wall_s')} s",
                        flush=True,
                    )
                    save(header)
    finally:
        stop_live()
        header += f" Ended {time.strftime('%H:%M:%S')} on checkout {_tree_state()}."
        save(header)
    print((out / "summary.md").read_text())
    return 0 if records and all(r.get("outcome") == "completed" for r in records) else 1


if __name__ == "__main__":
    raise SystemExit(main())
