"""Quaternion helpers and the WebXR y-up → robot z-up conversion."""

from __future__ import annotations

import numpy as np
import pytest

from teleop_data.transforms import (
    R_ZUP_FROM_YUP,
    axis_angle_to_quat,
    mat_to_quat,
    quat_angle,
    quat_conj,
    quat_mul,
    quat_normalize,
    quat_rotate,
    quat_slerp,
    quat_to_mat,
    quat_to_rotvec,
    yup_to_zup_position,
    yup_to_zup_quat,
)


def _random_quats(n: int, seed: int) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _same_rotation(a: np.ndarray, b: np.ndarray, tol: float) -> bool:
    return min(np.abs(a - b).max(), np.abs(a + b).max()) < tol


def test_quat_mul_matches_matrix_product() -> None:
    qs = _random_quats(200, seed=0)
    for a, b in zip(qs[:100], qs[100:], strict=True):
        np.testing.assert_allclose(
            quat_to_mat(quat_mul(a, b)), quat_to_mat(a) @ quat_to_mat(b), rtol=0, atol=1e-12
        )


def test_quat_conj_is_inverse() -> None:
    for q in _random_quats(20, seed=1):
        np.testing.assert_allclose(quat_mul(q, quat_conj(q)), [1, 0, 0, 0], atol=1e-12)


def test_quat_to_mat_is_rotation() -> None:
    for q in _random_quats(50, seed=2):
        m = quat_to_mat(q)
        np.testing.assert_allclose(m @ m.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(m) == pytest.approx(1.0, abs=1e-12)


def test_mat_quat_round_trip() -> None:
    # Random rotations plus half-turns about each axis and a diagonal, to exercise all four
    # branches of mat_to_quat (trace > 0 and each largest-diagonal case).
    extra = [axis_angle_to_quat(ax, np.pi - 1e-3) for ax in (*np.eye(3), [1, 1, 1])]
    for q in [*_random_quats(200, seed=3), *extra]:
        back = mat_to_quat(quat_to_mat(q))
        assert back[0] >= 0
        assert _same_rotation(back, q, 1e-12)
        np.testing.assert_allclose(quat_to_mat(back), quat_to_mat(q), atol=1e-12)


def test_slerp_endpoints_and_midpoint() -> None:
    rng = np.random.default_rng(4)
    for a, b in zip(_random_quats(20, seed=5), _random_quats(20, seed=6), strict=True):
        if np.dot(a, b) < 0:
            b = -b
        np.testing.assert_allclose(quat_slerp(a, b, 0.0), a, atol=1e-12)
        np.testing.assert_allclose(quat_slerp(a, b, 1.0), b, atol=1e-12)
        mid = quat_slerp(a, b, 0.5)
        assert np.linalg.norm(mid) == pytest.approx(1.0, abs=1e-12)
        full = quat_angle(a, b)
        assert quat_angle(a, mid) == pytest.approx(full / 2, abs=1e-9)
        assert quat_angle(mid, b) == pytest.approx(full / 2, abs=1e-9)
        t = float(rng.uniform())
        assert quat_angle(a, quat_slerp(a, b, t)) == pytest.approx(t * full, abs=1e-9)


def test_slerp_takes_short_arc_for_negative_dot() -> None:
    a = axis_angle_to_quat([0, 0, 1], 0.2)
    b = -axis_angle_to_quat([0, 0, 1], 0.8)  # same rotation as +0.8 rad, opposite sign
    assert np.dot(a, b) < 0
    mid = quat_slerp(a, b, 0.5)
    assert _same_rotation(mid, axis_angle_to_quat([0, 0, 1], 0.5), 1e-12)
    assert quat_angle(a, mid) == pytest.approx(0.3, abs=1e-12)
    # lists are accepted too
    assert _same_rotation(quat_slerp(list(a), list(b), 0.5), mid, 1e-15)


def test_quat_angle_precise_for_small_angles() -> None:
    q = axis_angle_to_quat([0.3, -1, 2], 1e-8)
    assert quat_angle(np.array([1.0, 0, 0, 0]), q) == pytest.approx(1e-8, rel=1e-6)
    assert quat_angle(q, -q) == pytest.approx(0.0, abs=1e-15)
    assert quat_angle(axis_angle_to_quat([1, 0, 0], 3.0), np.array([1.0, 0, 0, 0])) == (
        pytest.approx(3.0, abs=1e-12)
    )


def test_axis_angle_and_rotvec() -> None:
    q = axis_angle_to_quat([0, 2, 0], 0.7)
    np.testing.assert_allclose(
        quat_rotate(q, [1, 0, 0]), [np.cos(0.7), 0, -np.sin(0.7)], atol=1e-12
    )
    np.testing.assert_allclose(quat_to_rotvec(q), [0, 0.7, 0], atol=1e-12)
    np.testing.assert_allclose(quat_to_rotvec(list(-q)), [0, 0.7, 0], atol=1e-12)


def test_quat_normalize() -> None:
    np.testing.assert_allclose(quat_normalize([2.0, 0, 0, 0]), [1, 0, 0, 0], atol=0)
    with pytest.raises(ValueError, match="cannot normalise"):
        quat_normalize([0.0, 0, 0, 0])
    with pytest.raises(ValueError, match="cannot normalise"):
        quat_normalize([np.nan, 0, 0, 1])


def test_yup_to_zup_axes() -> None:
    np.testing.assert_allclose(R_ZUP_FROM_YUP @ R_ZUP_FROM_YUP.T, np.eye(3), atol=0)
    assert np.linalg.det(R_ZUP_FROM_YUP) == pytest.approx(1.0, abs=1e-15)
    # WebXR forward (-z) → robot forward (+x); up (+y) → up (+z); right (+x) → robot -y (y is left)
    np.testing.assert_allclose(yup_to_zup_position([0, 0, -1]), [1, 0, 0], atol=0)
    np.testing.assert_allclose(yup_to_zup_position([0, 1, 0]), [0, 0, 1], atol=0)
    np.testing.assert_allclose(yup_to_zup_position([1, 0, 0]), [0, -1, 0], atol=0)


def test_yup_to_zup_quat_consistent_with_position() -> None:
    rng = np.random.default_rng(7)
    for q in _random_quats(100, seed=8):
        v = rng.normal(size=3)
        q_r = yup_to_zup_quat(q)
        assert q_r[0] >= 0
        assert np.linalg.norm(q_r) == pytest.approx(1.0, abs=1e-12)
        # rotate in the XR frame then convert == convert then rotate in the robot frame
        np.testing.assert_allclose(
            yup_to_zup_position(quat_rotate(q, v)),
            quat_rotate(q_r, yup_to_zup_position(v)),
            atol=1e-12,
        )
        np.testing.assert_allclose(
            quat_to_mat(q_r), R_ZUP_FROM_YUP @ quat_to_mat(q) @ R_ZUP_FROM_YUP.T, atol=1e-12
        )
        # a non-unit input is the same rotation
        np.testing.assert_allclose(yup_to_zup_quat(3.0 * q), q_r, atol=1e-12)
    # rotation about WebXR up (+y) is rotation about robot up (+z)
    q_r = yup_to_zup_quat(axis_angle_to_quat([0, 1, 0], 0.4))
    np.testing.assert_allclose(q_r, axis_angle_to_quat([0, 0, 1], 0.4), atol=1e-12)


def test_yup_to_zup_quat_invalid_gives_nan() -> None:
    assert np.isnan(yup_to_zup_quat([0.0, 0, 0, 0])).all()
    assert np.isnan(yup_to_zup_quat([np.nan, 0, 0, 1])).all()
    assert np.isnan(yup_to_zup_quat([np.inf, 0, 0, 1])).all()


def _slerp_numpy(a, b, t):
    """quat_slerp as numpy arithmetic (its former body): the float version must match it.

    The angle is libm's ``math.acos``, not ``np.arccos``: numpy builds that dispatch SIMD
    kernels on AVX-512 CPUs give an arccos one ulp away from libm's for ~10 % of inputs
    (measured on the project VM, AMD EPYC with AVX-512), so there the former body's doubles
    were the CPU's, not the code's. Everything after the angle is checked bit for bit."""
    import math

    d = float(np.dot(a, b))
    if d < 0.0:
        b, d = -b, -d
    if d > 0.9995:
        q = a + t * (b - a)
        return q / np.linalg.norm(q)
    th = math.acos(d)
    return (np.sin((1 - t) * th) * a + np.sin(t * th) * b) / np.sin(th)


def test_quat_slerp_is_bit_identical_to_its_numpy_form():
    from teleop_data.transforms import quat_slerp

    rng = np.random.default_rng(0)
    for i in range(3000):
        a = rng.normal(size=4)
        a /= np.linalg.norm(a)
        b = a + rng.choice([1e-4, 0.01, 1.0]) * rng.normal(size=4)
        b = (b if i % 3 else -b) / np.linalg.norm(b)
        t = rng.uniform(0.0, 1.0)
        np.testing.assert_array_equal(quat_slerp(a, b, t), _slerp_numpy(a, b, t))


def _bits(x) -> bytes:
    return np.asarray(x, dtype=float).tobytes()


def test_vec_norm_is_bit_identical_to_linalg_norm():
    from teleop_data.transforms import vec_norm

    rng = np.random.default_rng(1)
    for i in range(2000):
        v = rng.normal(size=(3, 4, (2, 3))[i % 3]) * rng.choice([1e-6, 1.0, 50.0])
        assert _bits(vec_norm(v)) == _bits(np.linalg.norm(v))


def test_slerp_path_gives_quat_slerp_at_every_t():
    from teleop_data.transforms import slerp_path

    a, b = _random_quats(2, 4)
    near = (a + 1e-5) / np.linalg.norm(a + 1e-5)
    for bb in (b, -b, near):  # the arc, the short way round, the near-parallel lerp
        path = slerp_path(a, bb)
        for t in np.linspace(0.0, 1.0, 37):
            assert _bits(path(t)) == _bits(_slerp_numpy(a, bb, t))


def test_basis_axis_quat_and_float_product_match_the_array_functions():
    """Bit for bit, signed zeros included: the hand orientations the operators build."""
    from teleop_data.transforms import basis_axis_quat, quat_mul_floats

    rng = np.random.default_rng(2)
    angles = [0.0, -0.0, np.pi, -np.pi / 2, 5e-324, *rng.uniform(-7.0, 7.0, 500)]
    for i, axis in enumerate(np.eye(3)):
        for angle in angles:
            assert _bits(basis_axis_quat(i, angle)) == _bits(axis_angle_to_quat(axis, angle))
    for a, b in zip(_random_quats(300, 5), _random_quats(300, 6), strict=True):
        assert _bits(quat_mul_floats(a.tolist(), b.tolist())) == _bits(quat_mul(a, b))


def test_math_trig_is_numpys_float64_trig() -> None:
    """The scripted operators take sines and cosines of Python floats with ``math`` (libm),
    where the numpy they replaced gave the same doubles: numpy's float64 sin / cos call libm.
    Were a numpy build to use its own (SIMD) ones, this says so before any trajectory does."""
    import math

    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(-4.0, 4.0, 20000), rng.uniform(-400.0, 400.0, 5000)])
    assert np.sin(x).tolist() == [math.sin(v) for v in x.tolist()]
    assert np.cos(x).tolist() == [math.cos(v) for v in x.tolist()]


def test_float_norms_are_numpys_short_dot_products() -> None:
    """``norm3`` and the slerp's lerp take norms of 3- and 4-vectors in Python floats, squares
    summed in index order, where ``vec_norm`` took ``sqrt(v·v)`` with numpy's dot: the same
    doubles (numpy's dot of a short vector sums in order, without fused multiply-adds)."""
    import math

    from teleop_data.transforms import norm3, vec_norm

    rng = np.random.default_rng(1)
    scale = rng.choice([1e-4, 1.0, 40.0], size=(20000, 1))
    for d in (3, 4):
        for x in rng.normal(size=(20000, d)) * scale:
            v = x.tolist()
            sq = v[0] * v[0]
            for c in v[1:]:  # in order (builtin sum() compensates since Python 3.12)
                sq = sq + c * c
            assert math.sqrt(sq) == vec_norm(x)
    for x in rng.normal(size=(5000, 3)):
        assert norm3(*x.tolist()) == vec_norm(x)


def test_quat_slerp_floats_is_quat_slerp() -> None:
    """Both branches (lerp near a·b = ±1, the arc otherwise) and the short-way flip."""
    from teleop_data.transforms import quat_slerp, quat_slerp_floats

    rng = np.random.default_rng(2)
    seen = {"lerp": 0, "arc": 0, "flip": 0}
    for _ in range(3000):
        a = rng.normal(size=4)
        a /= np.linalg.norm(a)
        b = a + rng.normal(size=4) * rng.choice([1e-3, 0.3, 3.0])
        b *= rng.choice([1.0, -1.0]) / np.linalg.norm(b)
        t = float(rng.uniform(0.0, 1.0))
        got = quat_slerp_floats(a.tolist(), b.tolist(), t)
        assert _bits(got) == _bits(quat_slerp(a, b, t))
        d = float(a @ b)
        seen["flip"] += d < 0
        seen["lerp" if abs(d) > 0.9995 else "arc"] += 1
    assert min(seen.values()) > 100
