"""Truth against what PX4 estimated, on the HIL flights (`hil_flight`): the bridge's plant in
PX4's local frame.

Owns `truth_metrics`: truth-based position RMSE and EKF2's position / velocity / attitude
error over a flight log's MISSION rows, from the bridge's ``--truth-log`` (50 Hz,
home-relative NED) moved into PX4's local frame (origin: EKF2's, `px4_origin`, from PX4's
ULog) and interpolated at the log's times (autopilot time; lockstep makes PX4's clock the
bridge's plus one 4 ms step). Also Table 3's largest true roll / pitch and heading error.
Units SI, NED, rad.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from hmmpc_offboard.realsitl.metrics import MISSION_PHASE
from hmmpc_offboard.runtime.flightlog import read_log

__all__ = ["px4_origin", "truth_metrics"]


def px4_origin(ulog: str | Path) -> tuple[float, float, float] | None:
    """PX4's local-frame origin (lat deg, lon deg, alt m): EKF2's, from its ULog."""
    from pyulog import ULog

    d = ULog(str(ulog), ["vehicle_local_position"]).get_dataset("vehicle_local_position").data
    ok = np.isfinite(d["ref_lat"]) & np.isfinite(d["ref_lon"]) & np.isfinite(d["ref_alt"])
    if not ok.any():
        return None
    i = int(np.flatnonzero(ok)[-1])
    return float(d["ref_lat"][i]), float(d["ref_lon"][i]), float(d["ref_alt"][i])


def truth_metrics(
    csv: Path, truth_csv: Path, ulog: str | Path | None, aligned_out: Path | None = None
) -> dict[str, float]:
    """Truth-based RMSE and EKF2's error against truth over the MISSION rows.

    Truth is the bridge's plant (``--truth-log``, 50 Hz, home-relative NED), moved into
    PX4's local frame (its origin: EKF2's first GPS fix, read from the ULog) and
    interpolated at the log's times. Both clients log autopilot time, and PX4's clock is
    the bridge's (lockstep: PX4 time = bridge time + one 4 ms step)."""
    from sim_bridge.hil_sensors import HilSensorConfig

    if ulog is None or not Path(truth_csv).is_file():
        return {}
    origin = px4_origin(ulog)
    if origin is None:
        return {"truth_rows": 0}
    home = HilSensorConfig()
    r = 6378137.0
    off = np.array([
        math.radians(origin[0] - home.home_lat_deg) * r,
        math.radians(origin[1] - home.home_lon_deg) * r * math.cos(math.radians(home.home_lat_deg)),
        -(origin[2] - home.home_alt_m),
    ])  # fmt: skip
    tr = np.genfromtxt(truth_csv, delimiter=",", names=True)
    t_truth = tr["t_s"] + 0.004
    cols = read_log(csv)
    m = cols["phase"] == MISSION_PHASE
    if not m.any():
        return {"truth_rows": 0}
    t = cols["t_s"][m]
    out: dict[str, float] = {"truth_rows": int(m.sum())}
    out["origin_offset_n_m"], out["origin_offset_e_m"], out["origin_offset_d_m"] = map(float, off)
    sq = 0.0
    aligned = {"t_s": t}
    for k, ax in enumerate(("n", "e", "d")):
        truth = np.interp(t, t_truth, tr[f"pos_{ax}_m"]) - off[k]
        aligned[f"truth_pos_{ax}_m"] = truth
        aligned[f"ref_{ax}_m"] = cols[f"ref_{ax}_m"][m]
        ref, est = cols[f"ref_{ax}_m"][m], cols[f"pos_{ax}_m"][m]
        rm = float(np.sqrt(np.mean((truth - ref) ** 2)))
        out[f"truth_rmse_{ax}_m"] = rm
        sq += rm * rm
        out[f"ekf_pos_err_{ax}_std_m"] = float(np.std(est - truth))
        out[f"ekf_pos_err_{ax}_mean_m"] = float(np.mean(est - truth))
        if f"vel_{ax}_m_s" in cols:
            vt = np.interp(t, t_truth, tr[f"vel_{ax}_m_s"])
            out[f"ekf_vel_err_{ax}_std_m_s"] = float(np.std(cols[f"vel_{ax}_m_s"][m] - vt))
    out["truth_rmse_m"] = math.sqrt(sq)
    if aligned_out is not None:  # MISSION rows, PX4's local frame: for plots
        names = list(aligned)
        np.savetxt(aligned_out, np.column_stack([aligned[n] for n in names]), delimiter=",",
                   header=",".join(names), comments="", fmt="%.6g")  # fmt: skip
    for ang in ("roll", "pitch", "yaw"):
        at = np.interp(t, t_truth, np.unwrap(tr[f"{ang}_rad"]))
        d = np.angle(np.exp(1j * (cols[f"{ang}_rad"][m] - at)))
        out[f"ekf_{ang}_err_rms_rad"] = float(np.sqrt(np.mean(d * d)))
        if ang == "yaw":
            # Table 3's yaw entry: the largest true heading error against the reference.
            e = np.angle(np.exp(1j * (at - cols["ref_yaw_rad"][m])))
            out["truth_yaw_err_max_rad"] = float(np.max(np.abs(e)))
        else:
            # Table 3's roll / pitch entries: the largest true |angle| (paper-notes.md).
            out[f"truth_{ang}_max_rad"] = float(np.max(np.abs(at)))
    return out
