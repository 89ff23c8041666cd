"""The compiled kernels against the numpy code they replace, bit for bit."""

from __future__ import annotations

from bisect import bisect_right

import numpy as np
import pytest

from teleop_data import transforms
from teleop_data.operators import make_operator
from teleop_data.operators.base import HISTORY_LEN
from teleop_data.vector import kernels
from teleop_data.vector.operators import (
    _KERNEL_COLS,
    DriveState,
    OperatorBatch,
    correct,
    drive,
    emit,
)


def _random_rows(rng: np.random.Generator, n: int) -> OperatorBatch:
    """An OperatorBatch of n operators whose packed rows hold random frame state: intended-pose
    changes on gripped and released arms, ~30 % of the arms unchanged since the last frame,
    corrections near and past the limit, random correcting / engaged flags."""

    def unit(shape):
        q = rng.normal(size=(*shape, 4))
        return q / np.linalg.norm(q, axis=-1, keepdims=True)

    batch = OperatorBatch([make_operator("pick_place") for _ in range(n)])
    r = batch.rows
    r["plan_pos"][:] = rng.normal(0.3, 0.1, (n, 2, 3))
    r["plan_quat"][:] = unit((n, 2))
    r["correction"][:] = rng.normal(0.0, 0.04, (n, 2, 3))
    r["_sent_pos"][:] = rng.normal(0.3, 0.1, (n, 2, 3))
    r["_sent_quat"][:] = unit((n, 2))
    r["grip"][:] = (rng.random((n, 2)) < 0.6) * 1.0
    r["ctrl_pos"][:] = rng.normal(0.0, 0.3, (n, 2, 3))
    r["ctrl_quat"][:] = unit((n, 2))
    same = rng.random((n, 2)) < 0.3
    r["_sent_pos"][same] = (r["plan_pos"] + r["correction"])[same]
    r["_sent_quat"][same] = r["plan_quat"][same]
    r["_correcting"][:] = rng.random((n, 2)) < 0.7
    r["engaged_belief"][:] = rng.random((n, 2)) < 0.8
    batch.dt[:] = rng.choice([1 / 72, 1 / 80, 1 / 90], n)
    batch.gain[:] = 4.0
    batch.limit[:] = 0.06
    return batch


def _random_histories(rng: np.random.Generator, n: int):
    """Per operator, scene and plan histories as the operators' lists hold them: increasing
    times (s), hand / plan positions (m), lengths from empty (plans) to one past the trim
    (scenes; every fifth plan history is one short of it)."""
    out = []
    for k in range(n):
        ls, lp = int(rng.integers(1, HISTORY_LEN + 2)), int(rng.integers(0, HISTORY_LEN + 1))
        lp = HISTORY_LEN if k % 5 == 0 else lp  # the next plan trims these
        st = np.cumsum(rng.uniform(0.01, 0.03, ls)).tolist()
        pt = (st[0] - 0.2 + np.cumsum(rng.uniform(0.008, 0.02, lp))).tolist()
        out.append((st, list(rng.normal(0.3, 0.1, (ls, 2, 3))), pt,
                    list(rng.normal(0.3, 0.1, (lp, 2, 3)))))  # fmt: skip
    return out


def _load_histories(batch: OperatorBatch, hists) -> None:
    st, sh, sn, pt, pv, pn = batch._hist
    for k, (s_t, s_h, p_t, p_v) in enumerate(hists):
        sn[k], pn[k] = len(s_t), len(p_t)
        st[k, : sn[k]], pt[k, : pn[k]] = s_t, p_t
        sh[k, : sn[k]] = s_h
        if p_v:
            pv[k, : pn[k]] = p_v


def _numpy_round(batch: OperatorBatch, hists, idx, t_frame, delay) -> None:
    """The per-operator path of one round on the lists (``record_plan``, the look-ups of
    ``correction_inputs``), then the numpy kernels: correct() and drive()."""
    r = batch.rows
    corr_at, planned, seen = [], [], []
    for i, k in enumerate(idx.tolist()):
        s_t, s_h, p_t, p_v = hists[k]
        p_v.append(r["plan_pos"][k].copy())
        p_t.append(t_frame[i])
        if len(p_v) > HISTORY_LEN:
            del p_v[: HISTORY_LEN // 2], p_t[: HISTORY_LEN // 2]
        if not (r["_correcting"][k] & r["engaged_belief"][k]).any():
            continue
        si = max(bisect_right(s_t, t_frame[i] - delay[k]) - 1, 0)
        pj = max(bisect_right(p_t, s_t[si]) - 1, 0)
        corr_at.append(i)
        planned.append(p_v[pj])
        seen.append(s_h[si])
    k = idx[corr_at]
    active = r["_correcting"][k] & r["engaged_belief"][k]
    r["correction"][k] = correct(
        r["correction"][k], active, np.array(planned), np.array(seen), batch.gain[k],
        batch.dt[k], batch.limit[k],
    )  # fmt: skip
    s = DriveState(*(r[f][idx].copy() for f in (
        "plan_pos", "plan_quat", "correction", "_sent_pos", "_sent_quat", "grip", "ctrl_pos",
        "ctrl_quat",
    )))  # fmt: skip
    out = drive(s)
    r["_sent_pos"][idx], r["_sent_quat"][idx] = out.sent_pos, out.sent_quat
    r["ctrl_pos"][idx], r["ctrl_quat"][idx] = out.ctrl_pos, out.ctrl_quat


def test_frame_round_matches_the_lists_then_correct_then_drive():
    """40 of 64 operators in a round with random histories: every packed float and history
    entry the per-operator look-ups and the numpy kernels give, the kernel gives, bit for bit;
    the other rows are untouched."""
    rng = np.random.default_rng(6)
    n = 64
    a = _random_rows(rng, n)
    b = OperatorBatch([make_operator("pick_place") for _ in range(n)])
    b._f[:], b._b[:] = a._f, a._b
    hists = _random_histories(rng, n)
    _load_histories(b, hists)
    before = a._f.copy()
    idx = np.sort(rng.permutation(n)[:40])
    t_frame = np.array([hists[k][0][-1] + rng.uniform(0.0, 0.02) for k in idx.tolist()])
    delay = rng.uniform(0.15, 0.25, n)
    _numpy_round(a, hists, idx, t_frame, delay)
    kernels.frame_round(b._f, b._b, idx, t_frame, delay, b._hist, HISTORY_LEN, _KERNEL_COLS)
    np.testing.assert_array_equal(b._f, a._f)
    others = np.setdiff1d(np.arange(n), idx)
    np.testing.assert_array_equal(b._f[others], before[others])
    assert (a._f[idx] != before[idx]).any(axis=1).mean() > 0.5  # most rows changed
    lim = np.linalg.norm(a.rows["correction"][idx], axis=2)
    assert (lim >= 0.06 - 1e-12).sum() > 5  # and the limit was reached
    _, _, _, pt, pv, pn = b._hist
    for k, (_, _, p_t, p_v) in enumerate(hists):  # the plan histories, trims included
        assert pt[k, : pn[k]].tolist() == p_t
        np.testing.assert_array_equal(pv[k, : pn[k]], np.array(p_v).reshape(-1, 2, 3))
    assert (pn == HISTORY_LEN // 2 + 1).any()  # some were trimmed


def test_append_rows_keeps_what_a_trimmed_list_keeps():
    rng = np.random.default_rng(9)
    n, steps = 3, 300
    times, values = np.zeros((n, HISTORY_LEN + 1)), np.zeros((n, HISTORY_LEN + 1, 2, 3))
    length = np.array([1, 0, 5])
    lists = [([0.0], [np.zeros((2, 3))]), ([], []), ([0.0] * 5, [np.zeros((2, 3))] * 5)]
    for t in range(steps):
        rows = np.flatnonzero(rng.random(n) < 0.8)
        v = rng.normal(size=(rows.size, 2, 3))
        kernels.append_rows(times, values, length, rows, np.full(rows.size, t + 1.0), v,
                            HISTORY_LEN)  # fmt: skip
        for i, k in enumerate(rows.tolist()):
            lt, lv = lists[k]
            lt.append(t + 1.0)
            lv.append(v[i])
            if len(lt) > HISTORY_LEN:
                del lt[: HISTORY_LEN // 2], lv[: HISTORY_LEN // 2]
    for k, (lt, lv) in enumerate(lists):
        assert times[k, : length[k]].tolist() == lt
        np.testing.assert_array_equal(values[k, : length[k]], np.array(lv))


def test_emit_rows_matches_emit():
    rng = np.random.default_rng(10)
    batch = _random_rows(rng, 20)
    r = batch.rows
    r["tremor_f"][:] = rng.uniform(0.5, 3.0, (20, 2, 3))
    r["tremor_a"][:] = rng.uniform(0.0, 0.002, (20, 2, 3))
    r["tremor_phase"][:] = rng.uniform(0.0, 2 * np.pi, (20, 2, 3))
    batch.amp_rad[:] = rng.uniform(0.0, 0.01, 20)
    r["trigger"][:] = rng.random((20, 2))
    has = np.sort(rng.permutation(20)[:13])
    t = rng.uniform(0.0, 60.0, has.size)
    out = (np.zeros(20), np.zeros((20, 2, 3)), np.zeros((20, 2, 4)), np.zeros((20, 2)),
           np.zeros((20, 2)))  # fmt: skip
    kernels.emit_rows(batch._f, has, t, _KERNEL_COLS, out)
    pos, quat = emit(r["ctrl_pos"][has], r["ctrl_quat"][has], t,
                     tuple(r[f][has] for f in ("tremor_f", "tremor_a", "tremor_phase")),
                     batch.amp_rad[has])  # fmt: skip
    np.testing.assert_array_equal(out[0][has], t)
    np.testing.assert_array_equal(out[1][has], pos)
    np.testing.assert_array_equal(out[2][has], quat)
    np.testing.assert_array_equal(out[3][has], r["grip"][has])
    np.testing.assert_array_equal(out[4][has], r["trigger"][has])
    assert not out[1][np.setdiff1d(np.arange(20), has)].any()


def test_frame_round_refuses_a_degenerate_controller_quaternion():
    rng = np.random.default_rng(7)
    batch = _random_rows(rng, 4)
    batch.rows["grip"][:] = 1.0
    batch.rows["ctrl_quat"][2, 0] = 0.0
    batch.rows["_sent_pos"][2, 0] += 0.01  # so arm 0 of row 2 moves
    with pytest.raises(ValueError, match="operator row 2"):
        kernels.frame_round(
            batch._f, batch._b, np.arange(4), np.zeros(4), np.zeros(4), batch._hist,
            HISTORY_LEN, _KERNEL_COLS,
        )  # fmt: skip


def _rotations(rng: np.random.Generator, m: int) -> np.ndarray:
    """Unit quaternions spread over all of mat2quat's branches, the identity among them."""
    q = rng.normal(size=(m, 4))
    q[: m // 4, 0] *= 1e-3  # near half-turns: negative traces
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[0] = [1.0, 0.0, 0.0, 0.0]
    return q


def test_compiled_rotations_match_the_numpy_ones():
    rng = np.random.default_rng(8)
    q = _rotations(rng, 800).reshape(400, 2, 4)
    mats = transforms.quat2mat_batch(q)
    np.testing.assert_array_equal(kernels.quat2mat(q), mats)
    np.testing.assert_array_equal(kernels.mat2quat(mats), transforms.mat2quat_batch(mats))
    tr = np.trace(mats, axis1=-2, axis2=-1).ravel()
    m = mats.reshape(-1, 3, 3)
    diag = np.stack([m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    branch = np.where(tr > 0, 0, 1 + np.argmax(diag, axis=1))
    assert np.bincount(branch, minlength=4).min() > 20  # every branch exercised
    pos = (tr > 0).reshape(400, 2).all(axis=1)
    np.testing.assert_array_equal(kernels.mat2quat(mats[pos]), transforms.mat2quat_batch(mats[pos]))


def test_clutch_mapping_is_robot_frame_of_the_engaged_arms():
    """The compiled clutch front maps exactly the arms that stay engaged, as ``robot_frame``
    (the numpy form of ``to_robot_frame``) maps them, zero and non-finite orientations
    included, and finds the arms that stay released."""
    from teleop_data.vector.inputs import robot_frame

    rng = np.random.default_rng(11)
    n, m = 12, 9
    rows = np.sort(rng.permutation(n)[:m])
    pos = rng.normal(0.0, 0.4, (m, 2, 3))
    quat = rng.normal(size=(m, 2, 4))
    quat[0, 0], quat[1, 1], quat[2, 0, 1] = 0.0, np.nan, np.inf
    grip = rng.uniform(0.0, 1.0, (m, 2))
    grip[3, 0] = np.nan
    engaged, locked = rng.random((n, 2)) < 0.7, rng.random((n, 2)) < 0.2
    engaged[rows[:3]] = True
    grip[:3] = 0.9
    pos_off = rng.normal(size=(n, 2, 3))
    quat_off = rng.normal(size=(n, 2, 4, 4))
    stay, idle, pairs, q, tp, good, offsets = kernels._clutch_front(
        rows, pos, quat, grip, engaged, locked, pos_off, quat_off, 0.6, 0.4, 1.0,
        kernels._RT, kernels._QT,
    )  # fmt: skip
    g = np.where(np.isfinite(grip), grip, 0.0)
    want_stay = engaged[rows] & (g > 0.4)
    np.testing.assert_array_equal(stay, want_stay)
    np.testing.assert_array_equal(idle, ~engaged[rows] & ~locked[rows] & (g < 0.6))
    i, a = np.nonzero(want_stay)
    np.testing.assert_array_equal(pairs, np.stack([i, a, rows[i]], axis=1))
    p, rq = robot_frame(pos[i, a], quat[i, a])
    np.testing.assert_array_equal(q, rq)  # NaN where robot_frame gives NaN
    np.testing.assert_array_equal(tp, pos_off[rows[i], a] + p)
    np.testing.assert_array_equal(good, np.isfinite(tp.sum(axis=1)) & ~np.isnan(rq[:, 0]))
    np.testing.assert_array_equal(offsets, quat_off[rows[i], a])
    assert not good.all() and good.sum() > 5
