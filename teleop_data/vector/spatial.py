"""Rotations over a leading batch axis, as MuJoCo's ``mju_quat2Mat`` / ``mju_mat2Quat`` compute
them one at a time (tested against MuJoCo's functions). The batched environment's readers run
their compiled form (``kernels.mat2quat`` / ``quat2mat``, tested against these bit for bit)."""

from __future__ import annotations

import numpy as np


def quat2mat(q: np.ndarray) -> np.ndarray:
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


def mat2quat(m: np.ndarray) -> np.ndarray:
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


# The Hamilton product's 16 terms a_i·b_j, per output component in the order the scalar
# formula sums them, with their signs: w = a0b0 − a1b1 − a2b2 − a3b3, and so on.
_TERMS = np.array([[0, 5, 10, 15], [1, 4, 11, 14], [2, 7, 8, 13], [3, 6, 9, 12]])
_SIGNS = np.array([[1, -1, -1, -1], [1, 1, 1, -1], [1, -1, 1, 1], [1, 1, -1, 1]], dtype=float)


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products ``a ⊗ b`` of (..., 4) float wxyz quaternions (broadcast; the one
    batched product: the env's inputs and ``conversions.kinematics``), term for term in
    the order of :func:`teleop_data.transforms.quat_mul`, so bit-identical to it row by row:
    all 16 products at once, signed (x − y is exactly x + (−y)), then summed left to right."""
    prod = a[..., :, None] * b[..., None, :]  # (..., 4, 4): a_i·b_j
    t = prod.reshape(*prod.shape[:-2], 16)[..., _TERMS] * _SIGNS  # (..., 4 components, 4 terms)
    return ((t[..., 0] + t[..., 1]) + t[..., 2]) + t[..., 3]


def norm(v: np.ndarray) -> np.ndarray:
    """(..., d) → (...,) Euclidean norms, summed in index order as ``np.linalg.norm`` of one
    small vector sums them (so bit-identical to it row by row; tested)."""
    sq = v[..., 0] * v[..., 0]
    for i in range(1, v.shape[-1]):
        sq = sq + v[..., i] * v[..., i]
    return np.sqrt(sq)
