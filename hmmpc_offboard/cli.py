"""`hmmpc` command line: demo, fly, plot, identify, tune, simulate, compare, campaign, design,
configs.

Owns argument parsing and user-facing messages only; the work lives in the modules it calls.
Bad arguments or configs print one clear line and exit with code 2.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hmmpc_common import configs
from hmmpc_common.cliargs import SEED, SYSID, OneLineParser, UsageError, number
from hmmpc_offboard.errors import ConfigError, DesignError, LinkError

DURATION = number(0.1, 3600.0, unit="s")

__all__ = ["main"]

VEHICLE = configs.arg("vehicles")  # a file, configs/vehicles/NAME.toml or a bare name


def _default_vehicle() -> str:
    return configs.default("vehicles", "paper_quad.toml")


def _cmd_simulate_mission(args: argparse.Namespace) -> int:
    from hmmpc_offboard.evaluation.mission_run import mission_run

    res, summary = mission_run(
        Path(args.mission),
        vehicle_path=Path(args.vehicle),
        controller=args.controller,
        duration_s=args.duration_s,
        seed=args.seed,
        w20_m_s=args.w20_m_s or 0.0,
        gust_m_s=args.gust_m_s or 0.0,
    )
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        res.to_csv(Path(args.out), detail=True)
        summary["log"] = str(args.out)
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0 if summary["outcome"] == "completed" else 1
    rm, lost = summary["position_rmse_m"], summary["outcome"] == "lost"
    print(f"{summary['vehicle']}: {summary['controller']} flew {summary['mission']} in-process")
    print(
        f"  position RMSE  N {rm[0]:.3f}  E {rm[1]:.3f}  D {rm[2]:.3f} m (3-D "
        f"{summary['position_rmse_3d_m']:.3f} m), max deviation "
        f"{summary['max_deviation_m']:.3f} m, max tilt {summary['max_tilt_deg']:.1f} deg"
    )
    if lost:
        print(f"  LOST at t = {summary['lost_t_s']:.2f} s: {summary['lost_reason']}")
    rtf = summary["realtime_factor"]
    print(f"  {summary['sim_time_s']:.1f} s simulated ({rtf:.0f}x real time)")
    return 1 if lost else 0


def _cmd_simulate(args: argparse.Namespace) -> int:
    from hmmpc_offboard.evaluation.scenarios import hover_gust_run

    if args.mission:
        return _cmd_simulate_mission(args)
    res, summary = hover_gust_run(
        vehicle_path=Path(args.vehicle),
        controller=args.controller,
        duration_s=60.0 if args.duration_s is None else args.duration_s,
        seed=args.seed,
        w20_m_s=7.71666 if args.w20_m_s is None else args.w20_m_s,
        gust_m_s=3.0 if args.gust_m_s is None else args.gust_m_s,
        wall_clock=time.perf_counter,
    )
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        res.to_csv(out)
        summary["log"] = str(out)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(
            f"{summary['vehicle']}: {summary['controller']} hover {summary['duration_s']:.0f} s in "
            f"Dryden W20 = {summary['w20_m_s']:.2f} m/s + {summary['gust_m_s']:.1f} m/s gust "
            f"at t = {summary['gust_t_s']:.0f} s"
        )
        rm = summary["position_rmse_m"]
        print(f"  position RMSE  N {rm[0]:.3f}  E {rm[1]:.3f}  D {rm[2]:.3f} m")
        print(
            f"  max deviation  {summary['max_deviation_m']:.3f} m (quiet: "
            f"{summary['max_deviation_quiet_m']:.3f} m), max tilt {summary['max_tilt_deg']:.1f} deg"
        )
        print(
            f"  {summary['sim_time_s']:.0f} s simulated in {summary['wall_time_s']:.2f} s wall "
            f"({summary['realtime_factor']:.0f}x real time)"
        )
        if args.out:
            print(f"  log: {args.out}")
    return 0


def _cmd_design(args: argparse.Namespace) -> int:
    from hmmpc_common.vehicle import load_vehicle
    from hmmpc_offboard.evaluation.design_report import design_report

    rep = design_report(load_vehicle(args.vehicle))
    if args.json:
        print(json.dumps(rep, indent=2))
        return 0
    al = rep["angle_loop"]
    print(
        f"{rep['vehicle']}: angle loop at {al['rate_hz']:.0f} Hz, rate-loop lag "
        f"{al['rate_loop_lag_s']} s, gamma = {al['gamma_margin']} x gamma_opt"
    )
    for name, ax in al["axes"].items():
        k = ax["K"][0]
        print(
            f"  {name:5s} gamma_opt {ax['gamma_opt']:.5f}  gamma {ax['gamma']:.5f}  "
            f"K [{k[0]:.4f}, {k[1]:.4f}]  |pole| {ax['closed_loop_pole_radius']:.4f}  "
            f"||Tzd|| {ax['achieved_norm_hamiltonian']:.5f} (sweep "
            f"{ax['achieved_norm_sweep']:.5f}, LQR {ax['lqr_norm_same_weights']:.5f})"
        )
    print(f"  rate loop torque limits {rep['rate_loop']['torque_limits_nm']} N m")
    return 0


def _cmd_compare_hil(args: argparse.Namespace) -> int:
    from hmmpc_offboard.evaluation.hil_compare import run_hil_comparison, table_markdown

    controllers = args.controllers.split(",") if args.controllers else ["px4-own", "hmmpc"]
    summary = run_hil_comparison(
        args.scenario,
        controllers=controllers,
        seeds=args.seeds,
        out_dir=Path(args.out),
        px4=args.px4 or os.environ.get("HMMPC_PX4_BUILD"),
        wind=args.wind,
        vehicle=args.vehicle,
    )
    print(table_markdown(summary))
    print(f"wrote {args.out}/: {', '.join(summary['files'])}")
    done = all(v["completed"] == v["flights"] for v in summary["controllers"].values())
    return 0 if done else 1


def _cmd_compare(args: argparse.Namespace) -> int:
    from hmmpc_offboard.evaluation.compare import run_comparison

    if args.autopilot == "px4-sitl":
        return _cmd_compare_hil(args)
    for flag in ("px4", "wind", "vehicle"):
        if getattr(args, flag) is not None:
            raise ConfigError(f"--{flag} is for --autopilot px4-sitl")
    if args.controllers is None:
        args.controllers = "pid,adrc,hinf,mpc,hmmpc"
    from hmmpc_offboard.evaluation.engines import make_engine
    from hmmpc_offboard.evaluation.report import format_table

    engine = None
    if args.engine != "local" or args.address is not None:
        engine = make_engine(args.engine, args.jobs, args.address)
    try:
        summary = run_comparison(
            args.scenario,
            controllers=args.controllers.split(","),
            seeds=args.seeds,
            out_dir=Path(args.out),
            variant=args.variant,
            mass_scale=args.mass_scale,
            inertia_scale=args.inertia_scale,
            jobs=args.jobs,
            duration_s=args.duration_s,
            engine=engine,
        )
    finally:
        getattr(engine, "shutdown", lambda: None)()
    print(format_table(summary))
    print(
        f"\n{len(summary['seeds']) * len(summary['controllers'])} runs in "
        f"{summary['wall_time_s']:.1f} s wall; wrote {args.out}/: {', '.join(summary['files'])}"
    )
    return 0


def _cmd_campaign(args: argparse.Namespace) -> int:
    from hmmpc_offboard.evaluation.campaign import run_campaign
    from hmmpc_offboard.evaluation.campaign_config import load_campaign
    from hmmpc_offboard.evaluation.engines import make_engine

    camp = load_campaign(args.campaign)
    engine = make_engine(args.engine, args.workers, args.address)
    try:
        s = run_campaign(camp, args.out, engine=engine, max_runs=args.max_runs)
    finally:
        getattr(engine, "shutdown", lambda: None)()
    print(
        f"{s['campaign']}: {s['runs_done_now']} runs now ({s['runs_skipped']} already done) "
        f"of {s['runs_total']} on {s['engine']} x{s['workers']} in {s['wall_time_s']:.1f} s "
        f"({s['runs_per_s']:.2f} runs/s); outcomes {s['outcomes']}; peak RSS "
        f"{s['peak_rss_mb']:.0f} MB (largest worker {s['peak_child_rss_mb']:.0f} MB)"
    )
    if s["torn_journal_lines"]:
        print(f"  dropped {s['torn_journal_lines']} torn journal line(s) (a killed run)")
    print(f"wrote {args.out}/: {', '.join(s['files'])}")
    if (Path(args.out) / "report.md").exists() and s["runs_in_table"] == s["runs_total"]:
        print((Path(args.out) / "report.md").read_text(encoding="utf-8"))
    return 0


def _cmd_fly(args: argparse.Namespace) -> int:
    from hmmpc_offboard.runtime.app import FlyOptions, fly, summary_lines
    from hmmpc_offboard.runtime.logplots import plot_log

    log = Path(args.log) if args.log else Path("logs") / time.strftime("fly-%Y%m%d-%H%M%S.csv")
    opts = FlyOptions(
        vehicle=Path(args.vehicle),
        controller=args.controller,
        mission=args.mission,
        log=log,
        **_link_options(args),
    )
    res, _ = fly(opts)
    for line in summary_lines(res):
        print(line)
    print(f"  log: {log}")
    if args.plots:
        print(f"  plots: {', '.join(str(p) for p in plot_log(log))}")
    return 0 if res.ok else 1


def _link_options(args: argparse.Namespace) -> dict[str, Any]:
    """The `FlyOptions` of the connection options `_add_link_args` added (fly, tune)."""
    # A flag the chosen backend would ignore is refused (the connection string, and --baud on
    # a link that is not serial, are checked where they are parsed: `parse_client_connection`).
    if args.no_gps and args.backend == "mavsdk":
        raise ConfigError(
            "--no-gps: ArduCopter's GUIDED_NOGPS is for --backend pymavlink; the MAVSDK backend "
            "flies PX4 only and would ignore it"
        )
    return {
        "connect": args.connect,
        "time_scale": args.time_scale,
        "target_system": args.target_system,
        "source_system": args.source_system,
        "source_component": args.source_component,
        "heartbeat": args.heartbeat,
        "signing_key": args.signing_key,
        "baud": args.baud,
        "backend": args.backend,
        "ardupilot_gps": not args.no_gps,
        "connect_timeout_s": args.connect_timeout_s,
    }


def _cmd_tune(args: argparse.Namespace) -> int:
    from hmmpc_offboard.runtime.app import FlyOptions
    from hmmpc_offboard.runtime.tune import TuneOptions, TuneStopped, tune

    flight = FlyOptions(
        vehicle=Path(args.vehicle), controller=args.controller, **_link_options(args)
    )
    opts = TuneOptions(
        flight=flight,
        out_dir=Path(args.out),
        ident_mission=args.mission,
        hover_mission=args.hover_mission,
        min_r2=args.min_r2,
    )
    try:
        tune(opts)
    except TuneStopped as exc:
        print(f"hmmpc tune: stopped at {exc.step}: {exc}", file=sys.stderr)
        print(f"hmmpc tune: kept what was written in {args.out}/ (tune.json)", file=sys.stderr)
        return exc.code
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    from hmmpc_offboard.runtime.logplots import plot_log

    for p in plot_log(args.log, args.out):
        print(p)
    return 0


def _cmd_identify(args: argparse.Namespace) -> int:
    import hashlib

    from hmmpc_common.vehicle import load_vehicle
    from hmmpc_offboard.identify import (
        angle_tuning_toml,
        hover_throttle,
        identified_controller_toml,
        identified_vehicle_toml,
        identify,
    )
    from hmmpc_offboard.runtime.config import AngleTuning, load_runner_config

    if Path(args.log).suffix.lower() == ".ulg":  # PX4's own log: mapped onto our columns
        from hmmpc_offboard.ulog import read_ulog as read_log
    else:
        from hmmpc_offboard.runtime.flightlog import read_log

    # The base files are read (and validated) first: a wrong path fails before the fit.
    if args.vehicle_out and not args.vehicle:
        raise ConfigError("--vehicle-out needs --vehicle BASE.toml: the vehicle the log flew")
    base = load_vehicle(args.vehicle) if args.vehicle else None
    base_ctrl = load_runner_config(args.controller) if args.controller_out else None
    ident = identify(read_log(args.log), max_delay_s=args.max_delay_s)
    print(f"{args.log}: {ident.rows} rows of body-rate setpoints, tick {1e3 * ident.dt_s:.1f} ms")
    for f in ident.axes:
        print(
            f"  {f.axis}: delay {1e3 * f.delay_s:5.1f} ms  lag {1e3 * f.tau_s:6.1f} ms  "
            f"gain {f.gain:5.2f}  R^2 {f.r2:.3f}{'' if f.trusted else '  (not trusted)'}"
        )
    if ident.hover_thrust is not None:
        print(f"  hover thrust {ident.hover_thrust:.3f} (normalised)")
    snippet = angle_tuning_toml(ident, AngleTuning().rate_tau_s)  # type: ignore[arg-type]
    print(snippet, end="")
    if args.out:
        Path(args.out).write_text(snippet)
        print(f"written: {args.out}")
    texts: list[tuple[str, str]] = []  # built (and refused) before anything is written
    sha = hashlib.sha256(Path(args.log).read_bytes()).hexdigest()
    log_name = Path(args.log).name
    if base is not None:
        if ident.hover_thrust is not None:
            print(
                f"  {args.vehicle} predicts hover thrust {hover_throttle(base):.4f} "
                f"(weight / max thrust); identified {ident.hover_thrust:.4f}"
            )
        if args.vehicle_out:
            text, vehicle = identified_vehicle_toml(
                base,
                ident,
                base_name=Path(args.vehicle).name,
                log_name=log_name,
                sha256=sha,
                force=args.force,
            )
            texts.append((args.vehicle_out, text))
            print(
                f"  vehicle: rotor_speed_max_rad_s {base.rotor_speed_max_rad_s:.6g} -> "
                f"{vehicle.rotor_speed_max_rad_s:.6g} rad/s: predicts hover thrust "
                f"{hover_throttle(vehicle):.4f}"
            )
    if base_ctrl is not None:
        text, _ = identified_controller_toml(
            base_ctrl,
            ident,
            base_name=Path(args.controller).name,
            log_name=log_name,
            sha256=sha,
            force=args.force,
        )
        texts.append((args.controller_out, text))
    for path, text in texts:
        Path(path).write_text(text)
        print(f"written: {path}")
    if args.vehicle_out:  # what `hmmpc fly --vehicle` will read
        load_vehicle(args.vehicle_out)
    if args.controller_out:
        load_runner_config(args.controller_out)
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from hmmpc_offboard.runtime.demo import demo

    if args.speed is not None and not args.realtime:
        print("hmmpc demo: --speed is the --realtime flight's rate; add --realtime (the "
              "default flight is lockstep, on simulated time)", file=sys.stderr)  # fmt: skip
        return 2
    return demo(
        out_dir=Path(args.out),
        realtime=args.realtime,
        speed=4.0 if args.speed is None else args.speed,
        seed=args.seed,
        duration_s=args.duration_s,
        controller=args.controller,
        ideal_sensors=args.ideal_sensors,
    )


def _cmd_configs(args: argparse.Namespace) -> int:
    """``hmmpc configs list [KIND]`` / ``hmmpc configs copy DIR [--force]``."""
    if args.action == "list":
        for kind in [args.kind] if args.kind else configs.KINDS:
            for name in configs.names(kind):
                print(f"{kind}/{name}")
        return 0
    written = configs.copy_to(args.dir, force=args.force)
    print(f"wrote {len(written)} files to {args.dir}/KIND/NAME (hmmpc configs list names them)")
    return 0


def _add_configs(sub: Any) -> None:
    """``hmmpc configs``."""
    c = sub.add_parser("configs", help="list the packaged config files, or copy them to edit")
    act = c.add_subparsers(dest="action", required=True, parser_class=OneLineParser)
    ls = act.add_parser("list", help="KIND/NAME, one per line")
    ls.add_argument("kind", nargs="?", choices=configs.KINDS, help="only this kind")
    cp = act.add_parser("copy", help="editable copies of every packaged config in DIR/KIND/")
    cp.add_argument("dir", help="target directory (created)")
    cp.add_argument("--force", action="store_true", help="overwrite existing files")


def _add_simulate(sub: Any) -> None:
    """``hmmpc simulate``."""
    p = sub.add_parser("simulate", help="in-process flight: hover-and-gust, or a mission")
    p.add_argument("--vehicle", type=VEHICLE, default=_default_vehicle(), help="vehicle TOML")
    p.add_argument("--controller", default="px4", help="controller name (default px4)")
    p.add_argument("--mission", type=configs.arg("missions"), default=None,
                   help="mission TOML / CSV (docs/trajectories.md)")  # fmt: skip
    p.add_argument("--duration-s", type=DURATION, default=None, help="60 s; a mission: its own")
    p.add_argument("--seed", type=SEED, default=1)
    p.add_argument("--w20-m-s", type=number(0.0, 50.0), default=None,
                   help="Dryden W20 (7.7; a mission: 0)")  # fmt: skip
    p.add_argument("--gust-m-s", type=number(0.0, 50.0), default=None,
                   help="gust peak, m/s (3; a mission: 0)")  # fmt: skip
    p.add_argument("--out", default=None, help="write the time history CSV here")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")


def _add_demo(sub: Any) -> None:
    """``hmmpc demo``."""
    dm = sub.add_parser(
        "demo",
        help="fly the paper's helix in Dryden wind with H-MMPC over MAVLink against the "
        "bundled SITL, lockstep (same numbers on any machine)",
    )
    dm.add_argument(
        "--realtime",
        action="store_true",
        help="fly on the wall clock instead: the SITL as a subprocess over loopback UDP",
    )
    dm.add_argument(
        "--speed", type=number(0.1, 50.0), default=None, help="--realtime: x real time (4)"
    )
    dm.add_argument("--seed", type=SEED, default=1)
    dm.add_argument("--duration-s", type=number(1.0, 3600.0), default=None, help="mission (50 s)")
    dm.add_argument("--controller", default="hmmpc", help="controller name (default hmmpc)")
    dm.add_argument("--out", default="demo_out", help="log + plots directory")
    dm.add_argument(
        "--ideal-sensors", action="store_true", help="noise-free SITL sensors (isolates MAVLink)"
    )


def _add_fly(sub: Any) -> None:
    """``hmmpc fly``."""
    f = sub.add_parser("fly", help="fly a mission on a PX4 / ArduPilot over MAVLink")
    f.add_argument(
        "--vehicle", type=VEHICLE, default=_default_vehicle(), help="vehicle TOML (model)"
    )
    f.add_argument(
        "--controller",  # a stack name is not a file: resolved in runtime.app
        default=None,
        help="configs/controllers/*.toml or a controller name (default: the design for the "
        "autopilot the heartbeat names: hmmpc_px4.toml, hmmpc_ardupilot.toml, else hmmpc.toml)",
    )
    f.add_argument(
        "--mission",
        type=configs.arg("missions"),
        default=configs.default("missions", "hover.toml"),
        help="configs/missions/*.toml or a waypoint CSV (t_s,n_m,e_m,d_m[,yaw_rad])",
    )
    f.add_argument("--log", default=None, help="flight log CSV (default logs/fly-DATE.csv)")
    f.add_argument("--plots", action="store_true", help="write the standard plots afterwards")
    _add_link_args(f)


def _add_link_args(p: argparse.ArgumentParser) -> None:
    """The connection options of every command that flies (fly, tune): `_link_options`."""
    p.add_argument(
        "--connect",
        required=True,
        help="udpin://0.0.0.0:14540, udpout:HOST:PORT, tcp:HOST:5760, tcpin:..., "
        "serial:///dev/ttyACM0:57600 or /dev/ttyACM0,57600 (MAVSDK or pymavlink syntax)",
    )
    p.add_argument(
        "--time-scale", type=number(0.01, 1000.0), default=1.0, help="SITL speed-up (1 on hardware)"
    )
    p.add_argument("--target-system", type=SYSID, default=None, help="autopilot sysid to fly")
    p.add_argument("--source-system", type=SYSID, default=245)
    p.add_argument("--source-component", type=SYSID, default=190)
    p.add_argument("--heartbeat", choices=("gcs", "onboard"), default="gcs")
    p.add_argument("--signing-key", default=None, help="64 hex digits, a key file, or passphrase")
    p.add_argument(
        "--baud",
        type=number(50, 20_000_000, integer=True),
        default=None,
        help="serial baud, for a bare device path (refused on UDP / TCP)",
    )
    p.add_argument("--backend", choices=("pymavlink", "mavsdk"), default="pymavlink")
    p.add_argument("--no-gps", action="store_true", help="ArduCopter: GUIDED_NOGPS")
    p.add_argument("--connect-timeout-s", type=number(0.1, 3600.0), default=30.0)


def _add_tune(sub: Any) -> None:
    """``hmmpc tune``."""
    t = sub.add_parser(
        "tune",
        help="fly the identification mission, fit, write tuned vehicle and controller files, "
        "fly a hover with and without them and compare",
    )
    t.add_argument("--vehicle", type=VEHICLE, required=True, help="the vehicle TOML to tune (base)")
    t.add_argument(
        "--controller",
        default=configs.default("controllers", "hmmpc.toml"),
        help="base controller TOML or name (flies the identification and the untuned hover)",
    )
    t.add_argument(
        "--out", required=True, help="directory: vehicle.toml, controller.toml, logs, tune.json"
    )
    t.add_argument(
        "--mission",
        type=configs.arg("missions"),
        default=configs.default("missions", "rate_steps_tune.toml"),
        help="identification mission (body-rate doublets)",
    )
    t.add_argument(
        "--hover-mission",
        type=configs.arg("missions"),
        default=configs.default("missions", "hover.toml"),
        help="the hover both verification flights fly",
    )
    t.add_argument(
        "--min-r2",
        type=number(0.8, 1.0),
        default=0.8,
        help="least R^2 of every axis's rate-loop fit (default 0.8; only stricter)",
    )
    _add_link_args(t)


def _add_plot(sub: Any) -> None:
    """``hmmpc plot``."""
    pl = sub.add_parser("plot", help="standard PNG plots of a flight log")
    pl.add_argument("log", help="flight log CSV written by hmmpc fly / demo")
    pl.add_argument("--out", default=None, help="directory (default: next to the log)")


def _add_identify(sub: Any) -> None:
    """``hmmpc identify``."""
    idn = sub.add_parser("identify", help="fit the autopilot's rate loop from a flight log")
    idn.add_argument("log", help="flight log CSV written by hmmpc fly, or a PX4 ULog (.ulg)")
    idn.add_argument("--max-delay-s", type=number(0.0, 0.5), default=0.2)
    idn.add_argument("--out", default=None, help="write the [runner.angle] lines here")
    idn.add_argument(
        "--vehicle", type=VEHICLE, default=None, help="the vehicle TOML the log flew (base)"
    )
    idn.add_argument(
        "--vehicle-out", default=None, help="write --vehicle with the identified hover thrust"
    )
    idn.add_argument(
        "--controller",
        type=configs.arg("controllers"),
        default=configs.default("controllers", "hmmpc.toml"),
        help="base controller TOML for --controller-out",
    )
    idn.add_argument(
        "--controller-out", default=None, help="write --controller with the identified lag"
    )
    idn.add_argument(
        "--force", action="store_true", help="write files from untrusted fits (R^2 < 0.8)"
    )


def _add_design(sub: Any) -> None:
    """``hmmpc design``."""
    d = sub.add_parser("design", help="H-infinity / MPC design report")
    d.add_argument("--vehicle", type=VEHICLE, default=_default_vehicle(), help="vehicle TOML")
    d.add_argument("--json", action="store_true", help="full report as JSON")


def _add_compare(sub: Any) -> None:
    """``hmmpc compare``."""
    p = sub.add_parser("compare", help="controllers x seeds on a scenario (the paper's Table 3)")
    p.add_argument("--scenario", default="paper", help="name in configs/scenarios or a path")
    p.add_argument("--seeds", type=number(1, 10_000, integer=True), default=10, help="N seeds")
    p.add_argument(
        "--controllers",
        default=None,
        help="comma-separated stack names or controller TOML files, labelled by their stem "
        "(default pid,adrc,hinf,mpc,hmmpc; px4-sitl: px4-own,hmmpc)",
    )
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--variant", default=None, help="clean | faithful (default: the scenario's)")
    p.add_argument("--mass-scale", type=number(0.1, 10.0), default=1.0, help="plant mass x")
    p.add_argument("--inertia-scale", type=number(0.1, 10.0), default=1.0, help="plant inertia x")
    p.add_argument("--jobs", type=number(1, 256, integer=True), default=2, help="processes")
    p.add_argument("--duration-s", type=DURATION, default=None, help="override the scenario's")
    p.add_argument("--engine", choices=("local", "ray"), default="local", help="where runs go")
    p.add_argument("--address", default=None, help="ray: an existing cluster")
    p.add_argument(
        "--autopilot",
        choices=("sim", "px4-sitl"),
        default="sim",
        help="sim: in-process; px4-sitl: real PX4 firmware on the bridge (docs/px4-hil.md)",
    )
    p.add_argument("--px4", default=None, help="px4-sitl: PX4 build dir (default $HMMPC_PX4_BUILD)")
    p.add_argument("--wind", default=None, help="px4-sitl: wind TOML (default W20 15 kt Dryden)")
    p.add_argument("--vehicle", default=None, help="px4-sitl: vehicle TOML (default x500)")


def _add_campaign(sub: Any) -> None:
    """``hmmpc campaign``."""
    c = sub.add_parser("campaign", help="a Monte Carlo campaign: controllers x seeds x sweep")
    c.add_argument("campaign", type=configs.arg("campaigns"),
                   help="campaign TOML (configs/campaigns/*.toml or a name)")  # fmt: skip
    c.add_argument("--out", required=True, help="output directory (rerun on it to resume)")
    c.add_argument("--engine", choices=("local", "ray"), default="local")
    c.add_argument("--address", default=None, help="ray: an existing cluster (ray start --head)")
    c.add_argument(
        "--workers", type=number(1, 100_000, integer=True), default=None, help="default: CPUs"
    )
    c.add_argument(
        "--max-runs",
        type=number(1, 10_000_000, integer=True),
        default=None,
        help="stop after this many new runs (resume later)",
    )


def _build_parser() -> argparse.ArgumentParser:
    ap = OneLineParser(prog="hmmpc", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True, parser_class=OneLineParser)
    for add in (
        _add_simulate,
        _add_demo,
        _add_fly,
        _add_plot,
        _add_identify,
        _add_tune,
        _add_design,
        _add_compare,
        _add_campaign,
        _add_configs,
    ):
        add(sub)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    ap = _build_parser()
    # One BLAS thread: every matrix here is small, and OpenBLAS's pool only adds wake-ups
    # (latency in `fly`, ~20 % CPU in the simulator; evaluation/simulate.py says the same).
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1, user_api="blas")
    try:
        args = ap.parse_args(argv)
    except UsageError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    try:
        if args.cmd == "simulate":
            return _cmd_simulate(args)
        if args.cmd == "demo":
            return _cmd_demo(args)
        if args.cmd == "fly":
            return _cmd_fly(args)
        if args.cmd == "plot":
            return _cmd_plot(args)
        if args.cmd == "identify":
            return _cmd_identify(args)
        if args.cmd == "tune":
            return _cmd_tune(args)
        if args.cmd == "compare":
            return _cmd_compare(args)
        if args.cmd == "campaign":
            return _cmd_campaign(args)
        if args.cmd == "design":
            return _cmd_design(args)
        if args.cmd == "configs":
            return _cmd_configs(args)
    except (ConfigError, DesignError, ValueError) as exc:
        print(f"hmmpc {args.cmd}: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a directory, /dev/full, a file used as a folder, a full disk
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"hmmpc {args.cmd}: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except LinkError as exc:
        print(f"hmmpc {args.cmd}: {exc}", file=sys.stderr)
        return 1
    return 2  # pragma: no cover


if __name__ == "__main__":
    raise SystemExit(main())

_ = np  # numpy is imported early so import errors surface before work starts
