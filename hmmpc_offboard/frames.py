"""Frame, quaternion and unit conversions: the only place they are written.

Conventions: world NED, body FRD, quaternions ``[w, x, y, z]`` (Hamilton product) rotating
body -> world, as MAVLink. Euler angles are ZYX (yaw, pitch, roll) about NED/FRD axes.
scipy uses ``[x, y, z, w]``; ENU appears only in plots.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "cross3",
    "deg_from_rad",
    "enu_from_ned",
    "euler_from_quat",
    "euler_from_quat_array",
    "quat_conj",
    "quat_error_rotvec",
    "quat_from_euler",
    "quat_from_rot",
    "quat_mul",
    "quat_to_scipy",
    "rot_from_quat",
    "wrap_pi",
]


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for 3-vectors; np.cross costs ~10 us on 3-vectors and this runs every tick."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a (x) b of ``[w, x, y, z]`` quaternions."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_conj(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


def rot_from_quat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix R (body -> world) of a unit quaternion."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_from_rot(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (w >= 0) of a rotation matrix (Shepperd's method, robust near 180 deg)."""
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif r[1, 1] > r[2, 2]:
        s = math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    out = np.array(q)
    out /= np.linalg.norm(out)
    return out if out[0] >= 0 else -out


def quat_from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """ZYX Euler angles (rad) -> ``q_ned_frd``."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def euler_from_quat(q: np.ndarray) -> np.ndarray:
    """``q_ned_frd`` -> [roll, pitch, yaw] (rad, ZYX)."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.array([roll, pitch, yaw])


def euler_from_quat_array(q: np.ndarray) -> np.ndarray:
    """Vectorised `euler_from_quat` for an (N, 4) array -> (N, 3)."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.column_stack([roll, pitch, yaw])


def quat_error_rotvec(q: np.ndarray, q_sp: np.ndarray) -> np.ndarray:
    """Rotation vector (FRD, rad) taking attitude q to q_sp the shortest way (angle-axis of
    q^-1 (x) q_sp). Written out in scalars: it runs in every attitude-loop tick."""
    aw, ax, ay, az = float(q[0]), -float(q[1]), -float(q[2]), -float(q[3])
    bw, bx, by, bz = float(q_sp[0]), float(q_sp[1]), float(q_sp[2]), float(q_sp[3])
    ew = aw * bw - ax * bx - ay * by - az * bz
    ex = aw * bx + ax * bw + ay * bz - az * by
    ey = aw * by - ax * bz + ay * bw + az * bx
    ez = aw * bz + ax * by - ay * bx + az * bw
    if ew < 0:
        ew, ex, ey, ez = -ew, -ex, -ey, -ez
    s = math.sqrt(ex * ex + ey * ey + ez * ez)
    k = 2.0 if s < 1e-9 else 2.0 * math.atan2(s, ew) / s
    return np.array([k * ex, k * ey, k * ez])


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
