"""Quaternion and small-vector helpers shared by the bridge and (re-exported through
`hmmpc_offboard.frames`) by the controller package, so the maths is written once.

Conventions: ``[w, x, y, z]`` Hamilton quaternions rotating body (FRD) -> world (NED); ZYX
Euler angles. Scalar arithmetic on purpose: these run every control tick, where numpy's
per-call overhead on 3- and 4-vectors exceeds the arithmetic.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "cross3",
    "euler_from_quat",
    "px4_attitude_error",
    "quat_conj",
    "quat_error_tilt_first_xyz",
    "quat_from_euler",
    "quat_from_rot",
    "quat_mul",
    "rot_from_quat",
    "yaw_from_quat",
]


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for 3-vectors (np.cross costs ~10 us on 3-vectors)."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a (x) b."""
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
    """Unit quaternion of a rotation matrix (Shepperd's method, robust near 180 deg).
    The sign is whatever the branch yields; callers that need w >= 0 flip it."""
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
    return out / np.linalg.norm(out)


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


def yaw_from_quat(q: np.ndarray) -> float:
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def euler_from_quat(q: np.ndarray) -> tuple[float, float, float]:
    """``q_ned_frd`` -> (roll, pitch, yaw), rad, ZYX."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    return roll, pitch, yaw_from_quat(q)


def _tilt_twist(q: np.ndarray, qd: np.ndarray) -> tuple[float, ...] | None:
    """The rotation from ``q`` to ``qd`` in the body frame, ``c = q^-1 (x) qd``, split into a
    tilt (the shortest rotation of the body's z axis onto the setpoint's, about a horizontal
    axis) and a twist about z: ``c = [rw, rx, ry, 0] (x) Rz(psi)``. Returns (rw, rx, ry, tilt
    angle, psi in (-pi, pi]), or None where the z axes are opposite (no shortest tilt)."""
    aw, ax, ay, az = q.tolist() if type(q) is np.ndarray else (float(v) for v in q)
    bw, bx, by, bz = qd.tolist() if type(qd) is np.ndarray else (float(v) for v in qd)
    cw = aw * bw + ax * bx + ay * by + az * bz
    cx = aw * bx - ax * bw - ay * bz + az * by
    cy = aw * by + ax * bz - ay * bw - az * bx
    cz = aw * bz - ax * by + ay * bx - az * bw
    # The setpoint's z axis seen from the body: the third column of R(c).
    zx = 2.0 * (cx * cz + cw * cy)
    zy = 2.0 * (cy * cz - cw * cx)
    zz = 1.0 - 2.0 * (cx * cx + cy * cy)
    if zz < -0.999:
        return None
    # About e3 x z = (-zy, zx, 0). |z| = 1, so zz = cos(tilt) and sin(tilt/2) / sin(tilt) =
    # 0.5 / cos(tilt/2).
    rw = math.sqrt(max(0.5 * (1.0 + zz), 0.0))
    rx, ry = -zy * 0.5 / rw, zx * 0.5 / rw
    tw = rw * cw + rx * cx + ry * cy
    tz = rw * cz - rx * cy + ry * cx
    if tw < 0.0:
        tw, tz = -tw, -tz
    return rw, rx, ry, math.atan2(math.hypot(zx, zy), zz), 2.0 * math.atan2(tz, tw)


def _full_error(q: np.ndarray, qd: np.ndarray) -> tuple[float, float, float, float]:
    """``q^-1 (x) qd``, canonical (w >= 0)."""
    c = quat_mul(quat_conj(np.asarray(q, float)), np.asarray(qd, float)).tolist()
    return tuple(c) if c[0] >= 0.0 else tuple(-v for v in c)


def quat_error_tilt_first_xyz(q: np.ndarray, qd: np.ndarray) -> tuple[float, float, float]:
    """The attitude error (FRD, rad) as tilt and yaw apart: the tilt's rotation vector (roll /
    pitch components only), and the twist about z left after it as the third component.

    For small errors it equals the shortest rotation's rotation vector to first order. For a
    large yaw error it does not tilt the vehicle: the shortest rotation to a setpoint 180 deg
    away in yaw and a few degrees away in tilt turns about an axis far from vertical, and a
    law acting on that rotation vector tilts the vehicle by tens of degrees on the way. The
    split is PX4's (`px4_attitude_error`) with the yaw kept whole, because the law's yaw gain
    says how hard yaw is chased. Opposite z axes (a flip): the shortest rotation's vector."""
    tt = _tilt_twist(q, qd)
    if tt is None:
        cw, cx, cy, cz = _full_error(q, qd)
        s = math.sqrt(cx * cx + cy * cy + cz * cz)
        k = 2.0 if s < 1e-9 else 2.0 * math.atan2(s, cw) / s
        return k * cx, k * cy, k * cz
    _rw, rx, ry, tilt, psi = tt
    s = math.hypot(rx, ry)
    k = tilt / s if s > 1e-12 else 2.0
    return k * rx, k * ry, psi


def px4_attitude_error(q: np.ndarray, qd: np.ndarray, yaw_weight: float) -> np.ndarray:
    """PX4's attitude error (``AttitudeControl::update``, FRD): ``2 imag(q^-1 (x) qd')`` with
    ``qd'`` the reduced attitude (the body's z axis turned the shortest way onto the
    setpoint's) followed by ``yaw_weight`` of the yaw left.

    ``yaw_weight`` in [0, 1] de-prioritises yaw against tilt. PX4 divides its yaw gain by it
    (``setProportionalGain``), so a small yaw error gets ``MC_YAW_P`` whatever the weight;
    callers multiply the z component by ``yaw_p / yaw_weight``. Opposite z axes have no
    reduced attitude; the full setpoint is used."""
    tt = _tilt_twist(q, qd)
    if tt is None:
        _cw, cx, cy, cz = _full_error(q, qd)
        return np.array([2.0 * cx, 2.0 * cy, 2.0 * cz])
    rw, rx, ry, _, psi = tt
    h = 0.5 * min(max(yaw_weight, 0.0), 1.0) * psi
    c, s = math.cos(h), math.sin(h)
    # [rw, rx, ry, 0] (x) [c, 0, 0, s]; w = rw c >= 0, so it is canonical.
    return np.array([2.0 * (rx * c + ry * s), 2.0 * (ry * c - rx * s), 2.0 * rw * s])
