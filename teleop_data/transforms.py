"""Rigid-body helpers on plain numpy arrays: the one home of the project's quaternion and
rotation maths.

Conventions (docs/design.md § Contract): positions in metres, quaternions scalar-first ``wxyz``
as in MuJoCo.
Conversions to other conventions (Rerun ``xyzw``, WebXR y-up) happen once, at the boundary, and
the y-up → z-up one lives here.

The Hamilton product is written once, in :func:`hamilton`; it runs on Python floats
(:func:`quat_mul`, :func:`quat_mul_floats`), elementwise on arrays over a leading batch axis
(:func:`quat_mul_batch`) and compiled (``teleop_data.vector.kernels`` jits the same function),
so every form gives the same doubles. The batched section at the end holds the rotations over a
leading axis as MuJoCo's ``mju_quat2Mat`` / ``mju_mat2Quat`` compute them one at a time.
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


def hamilton(aw, ax, ay, az, bw, bx, by, bz):
    """The Hamilton product ``a ⊗ b`` of two wxyz quaternions given component by component:
    its four components (w, x, y, z), each summed left to right. The one written form of the
    product: the components may be floats or arrays (elementwise, broadcast), and
    ``teleop_data.vector.kernels`` compiles this very function, so all give the same doubles."""
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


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
    return [*hamilton(aw, ax, ay, az, bw, bx, by, bz)]


def quat_conj(q: Array) -> Array:
    """Conjugate (the inverse for a unit quaternion), wxyz."""
    return np.array([q[0], -q[1], -q[2], -q[3]])


def quat_to_mat(q: Array) -> Array:
    """3×3 rotation matrix of a unit wxyz quaternion."""
    w, x, y, z = (float(v) for v in q)  # Python floats: the same doubles, without numpy scalars
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_left_matrix(q: Array, conj: bool = False) -> Array:
    """4×4 L with ``q ⊗ p == L @ p`` (wxyz): the product in matrix form, for many ``p`` under
    one ``q`` (rows ``P @ L.T``); ``conj`` uses q's conjugate."""
    w, x, y, z = (float(v) for v in q)
    if conj:
        x, y, z = -x, -y, -z
    return np.array([[w, -x, -y, -z], [x, w, -z, y], [y, z, w, -x], [z, -y, x, w]])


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


def xyzw_batch(q_wxyz: Array) -> Array:
    """:func:`xyzw_from_wxyz` over a leading batch axis: (..., 4) wxyz → (..., 4) xyzw."""
    q = np.asarray(q_wxyz, dtype=float)
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def wxyz_from_xyzw(q: Array) -> Array:
    """Reorder an xyzw quaternion into wxyz (MuJoCo)."""
    return np.array([q[3], q[0], q[1], q[2]])


# ----------------------------------------------------------------------------- batched
def quat2mat_batch(q: np.ndarray) -> np.ndarray:
    """(..., 4) wxyz unit quaternions → (..., 3, 3) rotation matrices."""
    w, x, y, z = (q[..., i] for i in range(4))
    q00, q01, q02, q03 = w * w, w * x, w * y, w * z
    q11, q12, q13 = x * x, x * y, x * z
    q22, q23, q33 = y * y, y * z, z * z
    out = np.empty((*q.shape[:-1], 3, 3))
    out[..., 0, 0] = q00 + q11 - q22 - q33
    out[..., 1, 1] = q00 - q11 + q22 - q33
    out[..., 2, 2] = q00 - q11 - q22 + q33
    out[..., 0, 1] = 2 * (q12 - q03)
    out[..., 0, 2] = 2 * (q13 + q02)
    out[..., 1, 0] = 2 * (q12 + q03)
    out[..., 1, 2] = 2 * (q23 - q01)
    out[..., 2, 0] = 2 * (q13 - q02)
    out[..., 2, 1] = 2 * (q23 + q01)
    ident = (w == 1.0) & (x == 0.0) & (y == 0.0) & (z == 0.0)
    if ident.any():
        out[ident] = np.eye(3)
    return out


def mat2quat_batch(m: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices → (..., 4) unit wxyz quaternions (largest-component
    branch, then normalised, as ``mju_mat2Quat``)."""
    a = m.reshape(*m.shape[:-2], 9)
    m0, m1, m2, m3, m4, m5, m6, m7, m8 = (a[..., i] for i in range(9))
    q = np.empty((*m.shape[:-2], 4))
    tr = m0 + m4 + m8
    b0 = tr > 0
    if b0.all():  # the common case: no branch to select (same arithmetic as below)
        s0 = 0.5 * np.sqrt(1 + tr)
        q[..., 0] = s0
        q[..., 1] = 0.25 * (m7 - m5) / s0
        q[..., 2] = 0.25 * (m2 - m6) / s0
        q[..., 3] = 0.25 * (m3 - m1) / s0
    else:
        _branches(q, b0, tr, (m0, m1, m2, m3, m4, m5, m6, m7, m8))
    n = np.sqrt(q[..., 0] ** 2 + q[..., 1] ** 2 + q[..., 2] ** 2 + q[..., 3] ** 2)
    return q / n[..., None]


def _branches(q: np.ndarray, b0: np.ndarray, tr: np.ndarray, mm: tuple) -> None:
    """mat2quat's four branches (the largest quaternion component first), into ``q``."""
    m0, m1, m2, m3, m4, m5, m6, m7, m8 = mm
    b1 = ~b0 & (m0 > m4) & (m0 > m8)
    b2 = ~b0 & ~b1 & (m4 > m8)
    b3 = ~b0 & ~b1 & ~b2
    with np.errstate(invalid="ignore", divide="ignore"):
        s0 = 0.5 * np.sqrt(1 + tr)
        s1 = 0.5 * np.sqrt(1 + m0 - m4 - m8)
        s2 = 0.5 * np.sqrt(1 - m0 + m4 - m8)
        s3 = 0.5 * np.sqrt(1 - m0 - m4 + m8)
        cand = (
            (s0, 0.25 * (m7 - m5) / s0, 0.25 * (m2 - m6) / s0, 0.25 * (m3 - m1) / s0),
            (0.25 * (m7 - m5) / s1, s1, 0.25 * (m1 + m3) / s1, 0.25 * (m2 + m6) / s1),
            (0.25 * (m2 - m6) / s2, 0.25 * (m1 + m3) / s2, s2, 0.25 * (m5 + m7) / s2),
            (0.25 * (m3 - m1) / s3, 0.25 * (m2 + m6) / s3, 0.25 * (m5 + m7) / s3, s3),
        )
    for i in range(4):
        q[..., i] = np.select([b0, b1, b2, b3], [c[i] for c in cand])


def quat_mul_batch(a: Array, b: Array) -> Array:
    """Hamilton products ``a ⊗ b`` of (..., 4) float wxyz quaternions (broadcast): the one
    batched product (the batched env's operators, ``teleop_data.kinematics``), :func:`hamilton`
    elementwise, so bit-identical to :func:`quat_mul` row by row."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    parts = hamilton(*(a[..., i] for i in range(4)), *(b[..., i] for i in range(4)))
    return np.stack(parts, axis=-1)


def quat_rotate_batch(q: Array, v: Array) -> Array:
    """Rotate vectors ``v`` (…, 3) by unit wxyz quaternions ``q`` (…, 4)."""
    q = np.asarray(q, dtype=float)
    v = np.asarray(v, dtype=float)
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def norm_batch(v: np.ndarray) -> np.ndarray:
    """(..., d) → (...,) Euclidean norms, summed in index order as ``np.linalg.norm`` of one
    small vector sums them (so bit-identical to it row by row; tested)."""
    sq = v[..., 0] * v[..., 0]
    for i in range(1, v.shape[-1]):
        sq = sq + v[..., i] * v[..., i]
    return np.sqrt(sq)
