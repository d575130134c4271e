"""Frame, quaternion and unit conversions: the only place they are written.

Conventions: world NED, body FRD, quaternions ``[w, x, y, z]`` (Hamilton product) rotating
body -> world, as MAVLink. Euler angles are ZYX (yaw, pitch, roll) about NED/FRD axes.
scipy uses ``[x, y, z, w]``; ENU appears only in plots.
"""

from __future__ import annotations

import math

import numpy as np

# The scalar quaternion maths lives once, in the bridge's dependency-free module (the bridge
# may not import this package); this module is still the one place the product imports it from.
from hmmpc_common.quat import (
    cross3,
    px4_attitude_error,
    quat_conj,
    quat_error_tilt_first_xyz,
    quat_from_euler,
    quat_mul,
    rot_from_quat,
)
from hmmpc_common.quat import euler_from_quat as _euler_tuple
from hmmpc_common.quat import quat_from_rot as _quat_from_rot_any_sign

__all__ = [
    "cross3",
    "deg_from_rad",
    "enu_from_ned",
    "euler_from_quat",
    "euler_from_quat_array",
    "px4_attitude_error",
    "quat_conj",
    "quat_error_rotvec",
    "quat_error_tilt_first_xyz",
    "quat_error_xyz",
    "quat_from_euler",
    "quat_from_rot",
    "quat_mul",
    "quat_to_scipy",
    "rot_from_quat",
    "wrap_pi",
]


def quat_from_rot(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (w >= 0) of a rotation matrix."""
    out = _quat_from_rot_any_sign(r)
    return out if out[0] >= 0 else -out


def euler_from_quat(q: np.ndarray) -> np.ndarray:
    """``q_ned_frd`` -> [roll, pitch, yaw] (rad, ZYX)."""
    return np.array(_euler_tuple(q))


def euler_from_quat_array(q: np.ndarray) -> np.ndarray:
    """Vectorised `euler_from_quat` for an (N, 4) array -> (N, 3)."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.column_stack([roll, pitch, yaw])


def _floats(a: np.ndarray) -> list[float]:
    # tolist is the cheap way from a small array to Python floats; sequences work too.
    return a.tolist() if isinstance(a, np.ndarray) else [float(v) for v in a]


def quat_error_rotvec(q: np.ndarray, q_sp: np.ndarray) -> np.ndarray:
    """Rotation vector (FRD, rad) taking attitude q to q_sp the shortest way (angle-axis of
    q^-1 (x) q_sp)."""
    return np.array(quat_error_xyz(q, q_sp))


def quat_error_xyz(q: np.ndarray, q_sp: np.ndarray) -> tuple[float, float, float]:
    """`quat_error_rotvec` as three Python floats. Written out in scalars: it runs in every
    attitude-loop tick, whose callers go on in scalars too."""
    if type(q) is np.ndarray and type(q_sp) is np.ndarray:  # the per-tick case
        aw, ax, ay, az = q.tolist()
        bw, bx, by, bz = q_sp.tolist()
    else:
        aw, ax, ay, az = _floats(q)
        bw, bx, by, bz = _floats(q_sp)
    ax, ay, az = -ax, -ay, -az
    ew = aw * bw - ax * bx - ay * by - az * bz
    ex = aw * bx + ax * bw + ay * bz - az * by
    ey = aw * by - ax * bz + ay * bw + az * bx
    ez = aw * bz + ax * by - ay * bx + az * bw
    if ew < 0:
        ew, ex, ey, ez = -ew, -ex, -ey, -ez
    s = math.sqrt(ex * ex + ey * ey + ez * ez)
    k = 2.0 if s < 1e-9 else 2.0 * math.atan2(s, ew) / s
    return k * ex, k * ey, k * ez


def deg_from_rad(a: float) -> float:
    """Radians (or rad/s) -> degrees (deg/s). Only the MAVSDK adapter needs degrees: its
    offboard API takes ``AttitudeRate`` in deg/s and ``Attitude`` in deg."""
    return float(a) * (180.0 / math.pi)


def wrap_pi(a: float | np.ndarray) -> float | np.ndarray:
    """Wrap an angle (or array) to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def quat_to_scipy(q_wxyz: np.ndarray) -> np.ndarray:
    """``[w, x, y, z]`` -> scipy's ``[x, y, z, w]``."""
    return np.array([q_wxyz[1], q_wxyz[2], q_wxyz[3], q_wxyz[0]])


def enu_from_ned(v_ned: np.ndarray) -> np.ndarray:
    """NED vector(s) (..., 3) -> ENU, for plots only."""
    v = np.asarray(v_ned)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)
