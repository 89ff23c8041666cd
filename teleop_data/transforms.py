"""Rigid-body helpers on plain numpy arrays.

Conventions (docs/design.md § Contract): positions in metres, quaternions scalar-first ``wxyz``
as in MuJoCo.
Conversions to other conventions (Rerun ``xyzw``, WebXR y-up) happen once, at the boundary, and
the y-up → z-up one lives here.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

Array = np.ndarray

# WebXR reference spaces are y-up, -z forward, x right. MuJoCo's robot frame is z-up, x forward,
# y left. Rotation taking a vector expressed in the WebXR frame to the robot frame:
#   robot_x (forward) = -xr_z, robot_y (left) = -xr_x, robot_z (up) = xr_y.
R_ZUP_FROM_YUP: Array = np.array(
    [
        [0.0, 0.0, -1.0],
        [-1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
    ]
)

# Conjugating a rotation by the fixed rotation R keeps w and rotates the quaternion's vector part
# by R: exact, and much cheaper than a matrix round trip (yup_to_zup_quat runs every tick).
_QUAT_ZUP_FROM_YUP: Array = np.zeros((4, 4))
_QUAT_ZUP_FROM_YUP[0, 0] = 1.0
_QUAT_ZUP_FROM_YUP[1:, 1:] = R_ZUP_FROM_YUP


def quat_normalize(q: Array) -> Array:
    """Unit quaternion (wxyz) of ``q``; raises ValueError for a zero or non-finite one."""
    q = np.asarray(q, dtype=float)
    n = float(np.linalg.norm(q))
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError(f"cannot normalise quaternion {q!r}: norm {n}")
    return q / n


def quat_mul(a: Array, b: Array) -> Array:
    """Hamilton product ``a ⊗ b`` of two wxyz quaternions, shape (4,)."""
    # Python floats: indexing a small ndarray element by element is several times slower.
    a = a.tolist() if isinstance(a, np.ndarray) else a
    b = b.tolist() if isinstance(b, np.ndarray) else b
    return np.array(quat_mul_floats(a, b))


def quat_mul_floats(a: Sequence[float], b: Sequence[float]) -> list[float]:
    """:func:`quat_mul` of two wxyz quaternions given as 4 floats each, as a list of 4 floats
    (for chains of products that build one array at the end)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return [
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ]


def quat_conj(q: Array) -> Array:
    """Conjugate (the inverse for a unit quaternion), wxyz."""
    return np.array([q[0], -q[1], -q[2], -q[3]])


def quat_to_mat(q: Array) -> Array:
    """3×3 rotation matrix of a unit wxyz quaternion."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def mat_to_quat(m: Array) -> Array:
    """Unit wxyz quaternion (w ≥ 0) of a 3×3 rotation matrix."""
    m = np.asarray(m, dtype=float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array(
            [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
        )
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array(
            [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
        )
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array(
            [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
        )
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array(
            [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
        )
    q = q / np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def quat_rotate(q: Array, v: Array) -> Array:
    """Rotate vector ``v`` (3,) by unit quaternion ``q``."""
    return quat_to_mat(q) @ np.asarray(v, dtype=float)


def quat_angle(a: Array, b: Array) -> float:
    """Geodesic angle between two unit quaternions, radians in [0, π]."""
    # atan2 of the relative rotation, not arccos(|a·b|): arccos loses ~1e-8 rad near zero.
    r = quat_mul(quat_conj(np.asarray(a, dtype=float)), np.asarray(b, dtype=float))
    return 2.0 * float(np.arctan2(np.linalg.norm(r[1:]), abs(r[0])))


def norm3(x: float, y: float, z: float) -> float:
    """:func:`vec_norm` of a 3-vector given as floats: ``sqrt`` of the squares summed in index
    order, the doubles numpy's ``v·v`` gives for such short vectors (tested), without building
    an array."""
    return math.sqrt(x * x + y * y + z * z)


def vec_norm(v: Array) -> float:
    """``np.linalg.norm`` of a float vector (or matrix: Frobenius), bit for bit: numpy computes
    it as ``sqrt(v·v)`` with ``ndarray.dot``, which this calls directly, skipping the wrapper
    (~2 µs of a ~2.5 µs call; the scripted operators take several norms a frame)."""
    x = v.ravel()
    return math.sqrt(x.dot(x))


def quat_slerp(a: Array, b: Array, t: float) -> Array:
    """Spherical interpolation from ``a`` (t=0) to ``b`` (t=1) along the short arc."""
    return slerp_path(a, b)(t)


def quat_slerp_floats(a: Sequence[float], b: Sequence[float], t: float) -> list[float]:
    """:func:`quat_slerp` of two wxyz quaternions given as 4 floats each, as 4 floats (the
    same doubles, without the arrays: the door operator's ``track`` slerps every frame)."""
    aw, ax, ay, az, bw, bx, by, bz, d = _short_arc(a, b)
    if d > _LERP_DOT:
        return _lerp(aw, ax, ay, az, bw, bx, by, bz, t)
    th = math.acos(d)
    return _arc(aw, ax, ay, az, bw, bx, by, bz, th, math.sin(th), t)


_LERP_DOT = 0.9995
"""Above this |a·b| the slerp is a normalised lerp (the arc's sine would lose precision)."""


def _short_arc(a: Sequence[float], b: Sequence[float]) -> tuple[float, ...]:
    """The 8 components and the dot product, ``b`` negated if that is the shorter way round
    (q and -q are the same rotation)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    d = aw * bw + ax * bx + ay * by + az * bz
    if d < 0.0:
        bw, bx, by, bz, d = -bw, -bx, -by, -bz, -d
    return aw, ax, ay, az, bw, bx, by, bz, d


def _lerp(aw, ax, ay, az, bw, bx, by, bz, t: float) -> list[float]:
    qw, qx, qy, qz = aw + t * (bw - aw), ax + t * (bx - ax), ay + t * (by - ay), az + t * (bz - az)
    n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)  # vec_norm's doubles (tested)
    return [qw / n, qx / n, qy / n, qz / n]


def _arc(aw, ax, ay, az, bw, bx, by, bz, th: float, st: float, t: float) -> list[float]:
    s0, s1 = math.sin((1 - t) * th), math.sin(t * th)
    return [
        (s0 * aw + s1 * bw) / st,
        (s0 * ax + s1 * bx) / st,
        (s0 * ay + s1 * by) / st,
        (s0 * az + s1 * bz) / st,
    ]


def slerp_path(a: Array, b: Array) -> Callable[[float], Array]:
    """``t ↦ quat_slerp(a, b, t)`` with the part that does not depend on t (the short-arc
    flip, the angle and its sine) done once: a minimum-jerk segment evaluates one path at
    every frame."""
    # Python floats, in the order numpy's dot, norm, arccos and sin give (the same doubles: the
    # scripted operator calls this every frame, where numpy's per-call cost dominated).
    aw, ax, ay, az, bw, bx, by, bz, d = _short_arc(
        np.asarray(a, dtype=float).tolist(), np.asarray(b, dtype=float).tolist()
    )
    if d > _LERP_DOT:
        return lambda t: np.array(_lerp(aw, ax, ay, az, bw, bx, by, bz, t))
    th = math.acos(d)
    st = math.sin(th)
    return lambda t: np.array(_arc(aw, ax, ay, az, bw, bx, by, bz, th, st, t))


def axis_angle_to_quat(axis: Array, angle: float) -> Array:
    """wxyz quaternion for a rotation of ``angle`` rad about ``axis`` (normalised here)."""
    axis = np.asarray(axis, dtype=float)
    n = np.linalg.norm(axis)
    if n < 1e-12:
        return np.array([1.0, 0.0, 0.0, 0.0])
    axis = axis / n
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


_BASIS = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


def basis_axis_quat(i: int, angle: float) -> list[float]:
    """``axis_angle_to_quat(e_i, angle)`` for the unit axis e_i (i = 0, 1, 2: x, y, z) as 4
    floats, bit for bit (the axis needs no normalising; a zero angle needs no cos/sin call:
    cos(±0) = 1 and sin(±0) = ±0 exactly)."""
    h = angle / 2
    if h == 0.0:
        c, s = 1.0, float(h)
    else:
        c, s = math.cos(h), math.sin(h)  # libm's, as numpy's float64 cos/sin (tested)
    ex, ey, ez = _BASIS[i]
    return [c, s * ex, s * ey, s * ez]


def quat_to_rotvec(q: Array) -> Array:
    """Rotation vector (axis × angle, rad) of a unit wxyz quaternion, short arc."""
    q = np.asarray(q, dtype=float)
    q = q if q[0] >= 0 else -q
    v = q[1:]
    s = np.linalg.norm(v)
    if s < 1e-12:
        return 2.0 * v
    return 2.0 * np.arctan2(s, q[0]) * v / s


def yup_to_zup_position(p: Array) -> Array:
    """WebXR (y-up, -z forward) position to the robot's z-up, x-forward frame."""
    return R_ZUP_FROM_YUP @ np.asarray(p, dtype=float)


def yup_to_zup_quat(q: Array) -> Array:
    """WebXR orientation (wxyz) to the robot frame: conjugation by the fixed axis change.

    Returns the unit quaternion (w ≥ 0) of ``R_ZUP_FROM_YUP · R(q) · R_ZUP_FROM_YUP^T``. A zero or
    non-finite ``q`` gives all-NaN, so that downstream validity checks reject it.
    """
    q = np.asarray(q, dtype=float)
    w, x, y, z = q.tolist()  # plain floats: much cheaper than numpy reductions on 4 elements
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not 1e-12 < n < math.inf:
        return np.full(4, np.nan)
    out = _QUAT_ZUP_FROM_YUP @ q
    out *= 1.0 / n if w >= 0 else -1.0 / n
    return out


def xyzw_from_wxyz(q: Array) -> Array:
    """Reorder a wxyz quaternion into xyzw (Rerun, WebXR, SciPy)."""
    return np.array([q[1], q[2], q[3], q[0]])


def wxyz_from_xyzw(q: Array) -> Array:
    """Reorder an xyzw quaternion into wxyz (MuJoCo)."""
    return np.array([q[3], q[0], q[1], q[2]])
